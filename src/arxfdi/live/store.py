"""The durable event and alarm store of the live monitor (SQLite, or PostgreSQL as the same store).

One :class:`Store` holds, per monitor:

* ``events``: every fault event and every revision, with the subsystem, the grid sample and its
  time, the commit time; ``(subsystem, id, revision)`` is unique, so a retried commit can never
  store an event twice;
* ``alarms`` and ``alarm_history``: the ISA-18.2 state of every fault id and every state change
  with time, user and comment (:mod:`arxfdi.live.alarms`);
* ``units``: the checkpoint of every diagnoser (``Diagnoser.to_bytes``) and its last processed
  sample; ``samples``: the aligned input samples since (so a restart re-runs them, exactly, from
  the checkpoint); ``trace``: the per-sample residual, noise scale, statistic and threshold of each
  subsystem for :meth:`Store.recent`, kept for ``[live] retention`` seconds;
* ``outbox``: webhook deliveries written with what they announce, sent only after the commit;
* counters (bad payloads, late, duplicate, out-of-order values, gaps) and a log of bad inputs.

Everything one processed batch of samples changes is written by :meth:`Store.commit` in **one
transaction**, so a crash at any instant leaves the store as it was after some commit.  SQLite
runs in WAL mode with ``synchronous=FULL`` (a committed transaction survives a power cut);
readers (``arxfdi events``, the web view) never block the writer.

Row ids of ``events`` and ``alarm_history`` come from one counter (table ``rowseq``) incremented
inside the writing transaction: they increase in commit order across both tables, which is what
:meth:`Store.changes` (server-sent events with ``Last-Event-ID``) needs.  All times are float
seconds since the epoch (UTC); a name with ``sample`` is an index on the monitor's sample grid.
The web layer (``arxfdi.live.web``) uses only the public methods here, never SQL of its own.
"""

from __future__ import annotations

import json
import math
import sqlite3
import threading
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from itertools import pairwise
from pathlib import Path
from typing import Any

from arxfdi.errors import ConfigError
from arxfdi.live import alarms as isa

__all__ = ["Batch", "EventRecord", "Store", "json_safe", "merge_batches"]

SCHEMA_VERSION = 1

_DDL = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS rowseq (id INTEGER PRIMARY KEY, last BIGINT NOT NULL);
CREATE TABLE IF NOT EXISTS units (
    name TEXT PRIMARY KEY, kind TEXT NOT NULL, signals TEXT NOT NULL,
    last_sample BIGINT, last_sample_time DOUBLE, checkpoint BLOB, checkpoint_sample BIGINT,
    updated_at DOUBLE);
CREATE TABLE IF NOT EXISTS subsystems (
    name TEXT PRIMARY KEY, unit TEXT NOT NULL, info TEXT NOT NULL, theta TEXT,
    noise_scale DOUBLE, threshold DOUBLE, last_sample BIGINT, last_sample_time DOUBLE,
    samples BIGINT NOT NULL DEFAULT 0, state TEXT NOT NULL DEFAULT 'normal');
CREATE TABLE IF NOT EXISTS events (
    row_id BIGINT PRIMARY KEY, subsystem TEXT NOT NULL, id BIGINT NOT NULL,
    revision BIGINT NOT NULL, sample BIGINT NOT NULL, sample_time DOUBLE,
    committed_at DOUBLE NOT NULL, location TEXT, data TEXT NOT NULL,
    UNIQUE (subsystem, id, revision));
CREATE INDEX IF NOT EXISTS events_sub ON events (subsystem, id);
CREATE TABLE IF NOT EXISTS alarms (
    alarm_id TEXT PRIMARY KEY, subsystem TEXT NOT NULL, event_id BIGINT NOT NULL,
    state TEXT NOT NULL, active INTEGER NOT NULL, acked INTEGER NOT NULL,
    shelved INTEGER NOT NULL, oos INTEGER NOT NULL, shelved_until DOUBLE,
    raised_at DOUBLE NOT NULL, updated_at DOUBLE NOT NULL, last_row_id BIGINT NOT NULL,
    location TEXT, shape TEXT, raised_sample_time DOUBLE);
CREATE TABLE IF NOT EXISTS alarm_history (
    row_id BIGINT PRIMARY KEY, alarm_id TEXT NOT NULL, time DOUBLE NOT NULL,
    sample_time DOUBLE, from_state TEXT NOT NULL, to_state TEXT NOT NULL,
    username TEXT NOT NULL, comment TEXT NOT NULL);
CREATE INDEX IF NOT EXISTS history_alarm ON alarm_history (alarm_id);
CREATE TABLE IF NOT EXISTS outbox (
    key TEXT NOT NULL, url TEXT NOT NULL, payload TEXT NOT NULL, created_at DOUBLE NOT NULL,
    attempts INTEGER NOT NULL DEFAULT 0, next_attempt DOUBLE NOT NULL,
    delivered_at DOUBLE, last_error TEXT, PRIMARY KEY (key, url));
CREATE TABLE IF NOT EXISTS samples (
    unit TEXT NOT NULL, sample BIGINT NOT NULL, time DOUBLE NOT NULL,
    segment INTEGER NOT NULL, vals TEXT NOT NULL, PRIMARY KEY (unit, sample));
CREATE TABLE IF NOT EXISTS trace (
    subsystem TEXT NOT NULL, sample BIGINT NOT NULL, time DOUBLE NOT NULL,
    residual DOUBLE, sigma DOUBLE, statistic DOUBLE, threshold DOUBLE,
    PRIMARY KEY (subsystem, sample));
CREATE INDEX IF NOT EXISTS trace_time ON trace (subsystem, time);
CREATE TABLE IF NOT EXISTS counters (name TEXT PRIMARY KEY, value DOUBLE NOT NULL);
CREATE TABLE IF NOT EXISTS gaps (
    row_id BIGINT PRIMARY KEY, unit TEXT NOT NULL, start_time DOUBLE, end_time DOUBLE,
    samples BIGINT, reason TEXT NOT NULL, recorded_at DOUBLE NOT NULL);
CREATE TABLE IF NOT EXISTS bad_inputs (
    row_id BIGINT PRIMARY KEY, time DOUBLE NOT NULL, topic TEXT NOT NULL,
    reason TEXT NOT NULL, payload TEXT NOT NULL);
"""

#: Columns of the events table that are not part of the event's own JSON.
_EVENT_COLS = "row_id, subsystem, sample, sample_time, committed_at, data"
_ALARM_COLS = (
    "alarm_id, subsystem, event_id, state, active, acked, shelved, oos, shelved_until, "
    "raised_at, updated_at, last_row_id, location, shape, raised_sample_time"
)
BAD_PAYLOAD_KEEP = 256  # characters of a bad payload kept in the log table


def json_safe(value: Any) -> Any:
    """``value`` with non-finite floats as strings ("inf", "nan"): strict JSON everywhere."""
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value


def _dumps(value: Any) -> str:
    return json.dumps(json_safe(value), separators=(",", ":"), allow_nan=False)


def _finite_floats_text(values: list) -> str | None:
    """``json.dumps(values, separators=(",", ":"))`` for a list of finite Python floats, else
    None: ``json.dumps`` writes a float with ``float.__repr__`` (which round-trips), so the
    list's ``repr`` without its spaces is the same text (``tests/test_live_fastpath.py``);
    every value is finite when their sum is."""
    try:
        total = sum(values)
    except TypeError:  # None or anything else
        return None
    if total - total == 0.0 and all(type(v) is float for v in values):
        return repr(values).replace(" ", "")
    return None


def _dumps_floats(values: Any) -> str:
    """:func:`_dumps` of ``values``, without :func:`json_safe` for a list of finite floats (a
    subsystem's ``theta``, written for every unit by every commit)."""
    if type(values) is list and values:
        text = _finite_floats_text(values)
        if text is not None:
            return text
    return _dumps(values)


def sample_text(vals: Any) -> str:
    """The ``vals`` column of a sample: its values as received, JSON, ``null`` where not
    finite; a string is taken as that text already."""
    if type(vals) is str:
        return vals
    vals = list(vals)
    text = _finite_floats_text(vals)
    if text is not None:
        return text
    return "[" + ",".join([repr(v) if v - v == 0.0 else "null" for v in vals]) + "]"


def _num(x: Any) -> float | None:
    """A float for a column, ``None`` for NaN/None (SQL NULL)."""
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


@dataclass
class EventRecord:
    """One fault event (or revision) to store: ``data`` is its ``to_dict()``."""

    subsystem: str
    sample: int
    sample_time: float | None
    data: dict[str, Any]
    paper_mode: bool = False  # paper-mode events are momentary alarms (alarms.condition_active)
    #: times along the monitor's path (``arxfdi monitor --timings``; not stored)
    timing: dict[str, float | None] | None = None


@dataclass
class Batch:
    """What one commit writes (all of it or nothing).

    ``units`` maps a unit name to ``(last_sample, last_sample_time)``; ``checkpoints`` maps a
    unit to its checkpoint bytes at that sample (at ``checkpoint_samples[unit]`` when given: a
    merged batch, :func:`merge_batches`).  ``samples`` rows are
    ``(unit, sample, time, segment, values)`` (the values as a list, or their text already:
    :func:`sample_text`); ``trace`` rows are
    ``(subsystem, sample, time, residual, sigma, statistic, threshold)``; ``subsystems`` maps a
    subsystem name to the fields of :meth:`Store.subsystems` that changed.
    """

    units: dict[str, tuple[int, float | None]] = field(default_factory=dict)
    checkpoints: dict[str, bytes] = field(default_factory=dict)
    checkpoint_samples: dict[str, int] = field(default_factory=dict)
    samples: list[tuple] = field(default_factory=list)
    trace: list[tuple] = field(default_factory=list)
    events: list[EventRecord] = field(default_factory=list)
    subsystems: dict[str, dict[str, Any]] = field(default_factory=dict)
    counters: dict[str, float] = field(default_factory=dict)  # increments
    gauges: dict[str, float] = field(default_factory=dict)  # set to the value
    gaps: list[tuple] = field(default_factory=list)  # (unit, start_time, end_time, samples, why)
    bad_inputs: list[tuple] = field(default_factory=list)  # (time, topic, reason, payload)
    meta: dict[str, Any] = field(default_factory=dict)  # JSON values (set_meta, same transaction)

    def empty(self) -> bool:
        return not (self.units or self.events or self.samples or self.counters or self.bad_inputs)


def merge_batches(batches: Sequence[Batch]) -> Batch:
    """One batch whose commit leaves the store as committing ``batches`` in order would.

    Rows (events, samples, trace, gaps, bad inputs) are concatenated in order, so events meet
    their alarms and get their row ids in the same order; counters are increments and add up;
    what is set (unit and subsystem states, gauges, meta, checkpoints) takes the latest value,
    field by field; each checkpoint keeps the sample of the batch it came with.
    """
    if len(batches) == 1:
        return batches[0]
    out = Batch()
    for b in batches:
        for unit, blob in b.checkpoints.items():
            out.checkpoints[unit] = blob
            out.checkpoint_samples[unit] = b.checkpoint_samples.get(unit, b.units[unit][0])
        out.units.update(b.units)
        out.samples += b.samples
        out.trace += b.trace
        out.events += b.events
        for name, fields in b.subsystems.items():
            out.subsystems.setdefault(name, {}).update(fields)
        for name, inc in b.counters.items():
            out.counters[name] = out.counters.get(name, 0) + inc
        out.gauges.update(b.gauges)
        out.gaps += b.gaps
        out.bad_inputs += b.bad_inputs
        out.meta.update(b.meta)
    return out


class _Dialect:
    """The few places where SQLite and PostgreSQL differ."""

    def __init__(self, name: str):
        self.name = name

    def sql(self, text: str) -> str:
        if self.name == "postgresql":
            return text.replace("?", "%s")
        return text

    def ddl(self) -> list[str]:
        text = _DDL
        if self.name == "postgresql":
            text = text.replace("BLOB", "BYTEA").replace("DOUBLE", "DOUBLE PRECISION")
        else:
            text = text.replace("DOUBLE", "REAL")
        return [s.strip() for s in text.split(";") if s.strip()]


def _set_wal(conn: sqlite3.Connection, wait: float = 30.0) -> None:
    """Put the SQLite file in WAL mode (persistent in the file).  Switching the journal mode
    does not wait on SQLite's busy handler, so a connection that meets another one creating
    the same new file retries for up to ``wait`` seconds."""
    deadline = time.monotonic() + wait
    while True:
        try:
            if conn.execute("PRAGMA journal_mode").fetchone()[0].lower() == "wal":
                return
            conn.execute("PRAGMA journal_mode=WAL")
            return
        except sqlite3.OperationalError as exc:
            if "locked" not in str(exc) or time.monotonic() > deadline:
                raise
            time.sleep(0.05)


class Store:
    """The monitor's durable store; open with :meth:`Store.open` (see the module docstring)."""

    def __init__(self, conn: Any, dialect: _Dialect, *, readonly: bool, where: str):
        self._conn = conn
        self._d = dialect
        self.readonly = readonly
        self.where = where
        self._lock = threading.RLock()

    # ------------------------------------------------------------------ opening
    @classmethod
    def open(cls, url_or_path: str | Path, *, readonly: bool = False, create: bool = True) -> Store:
        """Open (and, unless ``readonly`` or ``create = False``, create) the store at a SQLite
        path or a ``postgresql://`` URL; a SQLite store that must exist and does not is a
        one-line error ("store not found")."""
        where = str(url_or_path)
        if where.startswith(("postgresql://", "postgres://")):
            try:
                import psycopg
            except ImportError:
                raise ConfigError(
                    f"{where}: a PostgreSQL store needs psycopg (pip install 'psycopg[binary]')"
                ) from None
            try:
                conn = psycopg.connect(where, autocommit=True)
            except psycopg.Error as exc:
                msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
                raise ConfigError(f"{_redact(where)}: cannot connect: {msg}") from None
            if readonly:
                conn.execute("SET default_transaction_read_only = on")
            store = cls(conn, _Dialect("postgresql"), readonly=readonly, where=_redact(where))
        else:
            path = Path(where)
            if (readonly or not create) and not path.is_file():
                raise ConfigError(f"{path}: store not found")
            if not readonly and path.parent and not path.parent.is_dir():
                raise ConfigError(f"{path}: folder {path.parent} does not exist")
            try:
                if readonly:
                    conn = sqlite3.connect(
                        f"file:{path.resolve()}?mode=ro",
                        uri=True,
                        isolation_level=None,
                        check_same_thread=False,
                        timeout=30,
                    )
                else:
                    conn = sqlite3.connect(
                        str(path), isolation_level=None, check_same_thread=False, timeout=30
                    )
                    _set_wal(conn)
                    conn.execute("PRAGMA synchronous=FULL")
                conn.execute("PRAGMA busy_timeout=30000")
                conn.execute("PRAGMA foreign_keys=OFF")
            except sqlite3.DatabaseError as exc:
                raise ConfigError(f"{path}: not an arxfdi store ({exc})") from None
            store = cls(conn, _Dialect("sqlite"), readonly=readonly, where=str(path))
        if not readonly:
            store._create()
        store._check_schema()
        return store

    def close(self) -> None:
        with self._lock:
            self._conn.close()

    def __enter__(self) -> Store:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def _create(self) -> None:
        with self._tx() as cur:
            for stmt in self._d.ddl():
                cur.execute(stmt)
            cur.execute(self._d.sql("SELECT value FROM meta WHERE key = ?"), ("schema",))
            if cur.fetchone() is None:
                cur.execute(
                    self._d.sql("INSERT INTO meta (key, value) VALUES (?, ?)"),
                    ("schema", str(SCHEMA_VERSION)),
                )
                cur.execute(self._d.sql("INSERT INTO rowseq (id, last) VALUES (?, ?)"), (0, 0))

    def _check_schema(self) -> None:
        try:
            rows = self._query("SELECT value FROM meta WHERE key = ?", ("schema",))
        except Exception as exc:  # sqlite3.DatabaseError / psycopg.Error
            raise ConfigError(f"{self.where}: not an arxfdi store ({exc})") from None
        if not rows or rows[0][0] != str(SCHEMA_VERSION):
            got = rows[0][0] if rows else None
            raise ConfigError(
                f"{self.where}: not an arxfdi store of schema {SCHEMA_VERSION} (schema {got})"
            )

    # ------------------------------------------------------------------ plumbing
    class _Tx:
        def __init__(self, store: Store):
            self.s = store

        def __enter__(self):
            self.s._lock.acquire()
            try:
                self.cur = self.s._conn.cursor()
                if self.s._d.name == "sqlite":
                    self.cur.execute("BEGIN IMMEDIATE")
                else:
                    self.cur.execute("BEGIN")
            except BaseException:
                self.s._lock.release()
                raise
            return _Cursor(self.cur, self.s._d)

        def __exit__(self, exc_type, exc, tb):
            try:
                if exc_type is None:
                    self.cur.execute("COMMIT")
                else:
                    self.cur.execute("ROLLBACK")
            finally:
                self.cur.close()
                self.s._lock.release()
            return False

    def _tx(self) -> Store._Tx:
        if self.readonly:
            raise ConfigError(f"{self.where}: opened read-only")
        return Store._Tx(self)

    def _query(self, sql: str, params: Sequence[Any] = ()) -> list[tuple]:
        with self._lock:
            cur = self._conn.cursor()
            try:
                cur.execute(self._d.sql(sql), tuple(params))
                return list(cur.fetchall())
            finally:
                cur.close()

    # ------------------------------------------------------------------ meta
    def get_meta(self, key: str, default: Any = None) -> Any:
        """A JSON value stored with :meth:`set_meta` (or ``default``)."""
        rows = self._query("SELECT value FROM meta WHERE key = ?", (key,))
        return json.loads(rows[0][0]) if rows else default

    def set_meta(self, **values: Any) -> None:
        with self._tx() as cur:
            for k, v in values.items():
                cur.upsert("meta", {"key": k, "value": _dumps(v)}, ("key",))

    def register(
        self,
        units: Sequence[dict[str, Any]],
        subsystems: Sequence[dict[str, Any]],
        *,
        webhooks: Sequence[str] = (),
        config: dict[str, Any] | None = None,
    ) -> None:
        """Declare the monitor's units (``name``, ``kind``, ``signals``) and subsystems
        (``name``, ``unit``, ``output``, ``inputs``, ``parameters``...) and the webhook URLs.

        Existing units keep their checkpoints; a unit that is not declared any more is kept.
        """
        with self._tx() as cur:
            for u in units:
                cur.execute(
                    "SELECT name FROM units WHERE name = ?",
                    (u["name"],),
                )
                if cur.fetchone() is None:
                    cur.execute(
                        "INSERT INTO units (name, kind, signals) VALUES (?, ?, ?)",
                        (u["name"], u["kind"], _dumps(list(u["signals"]))),
                    )
                else:
                    cur.execute(
                        "UPDATE units SET kind = ?, signals = ? WHERE name = ?",
                        (u["kind"], _dumps(list(u["signals"])), u["name"]),
                    )
            for s in subsystems:
                info = {k: v for k, v in s.items() if k not in ("name", "unit")}
                cur.execute("SELECT name FROM subsystems WHERE name = ?", (s["name"],))
                if cur.fetchone() is None:
                    cur.execute(
                        "INSERT INTO subsystems (name, unit, info) VALUES (?, ?, ?)",
                        (s["name"], s["unit"], _dumps(info)),
                    )
                else:
                    cur.execute(
                        "UPDATE subsystems SET unit = ?, info = ? WHERE name = ?",
                        (s["unit"], _dumps(info), s["name"]),
                    )
            cur.upsert("meta", {"key": "webhooks", "value": _dumps(list(webhooks))}, ("key",))
            if config is not None:
                cur.upsert("meta", {"key": "config", "value": _dumps(config)}, ("key",))

    # ------------------------------------------------------------------ writing
    def commit(self, batch: Batch, *, now: float | None = None) -> int:
        """Write ``batch`` in one transaction; returns the last row id used.

        Each event updates its alarm (raised by revision 0, condition from
        :func:`arxfdi.live.alarms.condition_active`); every new event, revision and alarm state
        change gets an outbox row per webhook.  An event already stored (same subsystem, id,
        revision) is skipped, never stored twice.  Expired shelves are lifted.
        """
        now = time.time() if now is None else now
        with self._tx() as cur:
            hooks = self._webhooks(cur)
            for rec in batch.events:
                self._write_event(cur, rec, now, hooks)
            if batch.units:
                cur.executemany(
                    "UPDATE units SET last_sample = ?, last_sample_time = ?, updated_at = ? "
                    "WHERE name = ?",
                    [(int(k), _num(t), now, u) for u, (k, t) in batch.units.items()],
                )
            for unit, blob in batch.checkpoints.items():
                sample = batch.checkpoint_samples.get(unit, batch.units[unit][0])
                cur.execute(
                    "UPDATE units SET checkpoint = ?, checkpoint_sample = ? WHERE name = ?",
                    (blob, int(sample), unit),
                )
            if batch.samples:
                cur.executemany(
                    "INSERT INTO samples (unit, sample, time, segment, vals) "
                    "VALUES (?, ?, ?, ?, ?)",
                    [
                        (u, int(k), float(t), int(g), sample_text(v))
                        for u, k, t, g, v in batch.samples
                    ],
                )
            if batch.trace:
                cur.executemany(
                    "INSERT INTO trace (subsystem, sample, time, residual, sigma, statistic, "
                    "threshold) VALUES (?, ?, ?, ?, ?, ?, ?)",
                    [
                        (s, int(k), float(t), _num(z), _num(sg), _num(st), _num(th))
                        for s, k, t, z, sg, st, th in batch.trace
                    ],
                )
            by_cols: dict[tuple[str, ...], list[tuple]] = {}
            for name, fields in batch.subsystems.items():
                cols = {k: v for k, v in fields.items() if k in _SUBSYSTEM_FIELDS}
                if "theta" in cols:
                    cols["theta"] = _dumps_floats(cols["theta"])
                for k in ("noise_scale", "threshold", "last_sample_time"):
                    if k in cols:
                        cols[k] = _num(cols[k])
                if cols:
                    by_cols.setdefault(tuple(cols), []).append((*cols.values(), name))
            for cols, rows in by_cols.items():
                sets = ", ".join(f"{k} = ?" for k in cols)
                cur.executemany(f"UPDATE subsystems SET {sets} WHERE name = ?", rows)
            for name, inc in batch.counters.items():
                cur.execute("SELECT value FROM counters WHERE name = ?", (name,))
                row = cur.fetchone()
                value = (row[0] if row else 0.0) + float(inc)
                cur.upsert("counters", {"name": name, "value": value}, ("name",))
            for name, value in batch.gauges.items():
                cur.upsert("counters", {"name": name, "value": float(value)}, ("name",))
            for unit, t0, t1, n, why in batch.gaps:
                cur.execute(
                    "INSERT INTO gaps (row_id, unit, start_time, end_time, samples, reason, "
                    "recorded_at) VALUES (?, ?, ?, ?, ?, ?, ?)",
                    (self._next_gap_id(cur), unit, _num(t0), _num(t1), n, why, now),
                )
            for t, topic, reason, payload in batch.bad_inputs:
                cur.execute(
                    "INSERT INTO bad_inputs (row_id, time, topic, reason, payload) "
                    "VALUES (?, ?, ?, ?, ?)",
                    (self._next_bad_id(cur), float(t), topic, reason, payload[:BAD_PAYLOAD_KEEP]),
                )
            for k, v in batch.meta.items():
                cur.upsert("meta", {"key": k, "value": _dumps(v)}, ("key",))
            self._expire_shelves(cur, now, hooks)
            cur.execute("SELECT last FROM rowseq WHERE id = 0")
            return int(cur.fetchone()[0])

    def prune(self, before: float, keep_from: dict[str, int] | None = None) -> int:
        """Delete trace and sample rows older than ``before`` (the retention window), keeping
        every sample a restart needs (at or after each unit's checkpoint, ``keep_from``)."""
        with self._tx() as cur:
            # one subsystem at a time, so that the (subsystem, time) index finds the rows
            # instead of a scan of the whole table
            cur.execute("SELECT name FROM subsystems")
            names = [r[0] for r in cur.fetchall()]
            n = 0
            for name in names:
                cur.execute("DELETE FROM trace WHERE subsystem = ? AND time < ?", (name, before))
                n += cur.rowcount
            for unit, k in (keep_from or {}).items():
                cur.execute(
                    "DELETE FROM samples WHERE unit = ? AND time < ? AND sample < ?",
                    (unit, before, int(k)),
                )
                n += cur.rowcount
            return n

    def _webhooks(self, cur: _Cursor) -> list[str]:
        cur.execute("SELECT value FROM meta WHERE key = ?", ("webhooks",))
        row = cur.fetchone()
        return json.loads(row[0]) if row else []

    def _next_rows(self, cur: _Cursor, n: int = 1) -> int:
        """Reserve ``n`` row ids; returns the first.  The row lock serialises writers."""
        cur.execute("UPDATE rowseq SET last = last + ? WHERE id = 0", (n,))
        cur.execute("SELECT last FROM rowseq WHERE id = 0")
        return int(cur.fetchone()[0]) - n + 1

    def _next_gap_id(self, cur: _Cursor) -> int:
        cur.execute("SELECT COALESCE(MAX(row_id), 0) FROM gaps")
        return int(cur.fetchone()[0]) + 1

    def _next_bad_id(self, cur: _Cursor) -> int:
        cur.execute("SELECT COALESCE(MAX(row_id), 0) FROM bad_inputs")
        return int(cur.fetchone()[0]) + 1

    def _write_event(self, cur: _Cursor, rec: EventRecord, now: float, hooks: list[str]) -> None:
        d = rec.data
        eid, rev = int(d["id"]), int(d.get("revision", 0))
        cur.execute(
            "SELECT row_id FROM events WHERE subsystem = ? AND id = ? AND revision = ?",
            (rec.subsystem, eid, rev),
        )
        if cur.fetchone() is not None:
            return  # already stored: never twice
        row_id = self._next_rows(cur)
        cur.execute(
            "INSERT INTO events (row_id, subsystem, id, revision, sample, sample_time, "
            "committed_at, location, data) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
            (
                row_id,
                rec.subsystem,
                eid,
                rev,
                int(rec.sample),
                _num(rec.sample_time),
                now,
                str(d.get("location", "")),
                _dumps(d),
            ),
        )
        payload = {
            "kind": "event",
            "row_id": row_id,
            "subsystem": rec.subsystem,
            "sample_time": rec.sample_time,
            "committed_at": now,
            **d,
        }
        self._outbox(cur, f"event:{rec.subsystem}/{eid}/{rev}", payload, now, hooks)
        alarm_id = f"{rec.subsystem}/{eid}"
        active = isa.condition_active(d, paper_mode=rec.paper_mode)
        cur.execute(f"SELECT {_ALARM_COLS} FROM alarms WHERE alarm_id = ?", (alarm_id,))
        row = cur.fetchone()
        if row is None:
            flags = isa.AlarmFlags()  # normal, acknowledged
            cur.execute(
                f"INSERT INTO alarms ({_ALARM_COLS}) VALUES "
                "(?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    alarm_id, rec.subsystem, eid, "normal", 0, 1, 0, 0, None, now, now, row_id,
                    str(d.get("location", "")), str(d.get("shape", "")), _num(rec.sample_time),
                ),
            )  # fmt: skip
            # a new alarm: raised (active, unacknowledged), then possibly returned at once
            steps = [isa.apply_condition(flags, True)]
            if not active:
                steps.append(isa.apply_condition(steps[0], False))
        else:
            flags = _flags(row)
            steps = [isa.apply_condition(flags, active)]
        cur.execute(
            "UPDATE alarms SET last_row_id = ?, location = ?, shape = ? WHERE alarm_id = ?",
            (row_id, str(d.get("location", "")), str(d.get("shape", "")), alarm_id),
        )
        user = "monitor"
        for new in steps:
            # what the monitor saw: a fault (or its revision) active, or its return to normal
            comment = "fault detected" if new.active else "returned to normal"
            if rev:
                comment = f"revision {rev}: {comment}" if not new.active else f"revision {rev}"
            self._set_alarm(cur, alarm_id, flags, new, now, user, comment, rec.sample_time, hooks)
            flags = new

    def _set_alarm(
        self,
        cur: _Cursor,
        alarm_id: str,
        old: isa.AlarmFlags,
        new: isa.AlarmFlags,
        now: float,
        user: str,
        comment: str,
        sample_time: float | None,
        hooks: list[str],
    ) -> dict[str, Any] | None:
        """Write the flags; a history row and outbox rows when the state name changed."""
        s0, s1 = isa.state_of(old), isa.state_of(new)
        cur.execute(
            "UPDATE alarms SET state = ?, active = ?, acked = ?, shelved = ?, oos = ?, "
            "shelved_until = ?, updated_at = ? WHERE alarm_id = ?",
            (
                s1,
                int(new.active),
                int(new.acked),
                int(new.shelved),
                int(new.out_of_service),
                new.shelved_until,
                now,
                alarm_id,
            ),
        )
        if s0 == s1:
            return None
        row_id = self._next_rows(cur)
        cur.execute(
            "INSERT INTO alarm_history (row_id, alarm_id, time, sample_time, from_state, "
            "to_state, username, comment) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
            (row_id, alarm_id, now, _num(sample_time), s0, s1, user, comment),
        )
        if s1 == "active_unack":
            cur.execute(
                "UPDATE alarms SET raised_at = ?, raised_sample_time = ? WHERE alarm_id = ?",
                (now, _num(sample_time), alarm_id),
            )
        cur.execute("UPDATE alarms SET last_row_id = ? WHERE alarm_id = ?", (row_id, alarm_id))
        entry = {
            "row_id": row_id,
            "alarm_id": alarm_id,
            "time": now,
            "sample_time": sample_time,
            "from_state": s0,
            "to_state": s1,
            "user": user,
            "comment": comment,
        }
        self._outbox(cur, f"alarm:{alarm_id}/{row_id}/{s1}", {"kind": "alarm", **entry}, now, hooks)
        return entry

    def _outbox(
        self, cur: _Cursor, key: str, payload: dict[str, Any], now: float, hooks: list[str]
    ) -> None:
        if not hooks:
            return
        body = _dumps({"idempotency_key": key, **payload})
        for url in hooks:
            cur.execute(
                "INSERT INTO outbox (key, url, payload, created_at, attempts, next_attempt) "
                "VALUES (?, ?, ?, ?, 0, ?)",
                (key, url, body, now, now),
            )

    def _expire_shelves(self, cur: _Cursor, now: float, hooks: list[str]) -> None:
        cur.execute(
            f"SELECT {_ALARM_COLS} FROM alarms WHERE shelved = 1 AND shelved_until <= ?", (now,)
        )
        for row in cur.fetchall():
            old = _flags(row)
            new = isa.AlarmFlags(old.active, old.acked, False, old.out_of_service, None)
            self._set_alarm(cur, row[0], old, new, now, "system", "shelf expired", None, hooks)

    # ------------------------------------------------------------------ operator actions
    def alarm_action(
        self,
        alarm_id: str,
        action: str,
        *,
        user: str,
        comment: str = "",
        until: float | None = None,
        now: float | None = None,
    ) -> dict[str, Any]:
        """Apply an operator action (``ack``, ``shelve`` with ``until``, ``unshelve``,
        ``out_of_service``, ``in_service``); returns the alarm after it.  The history row and
        the outbox rows are written in the same transaction.  A bad id or action, or an action
        the state does not allow, is a one-line :class:`~arxfdi.errors.ConfigError`."""
        if action not in isa.ACTIONS:
            raise ConfigError(f"alarm action {action!r} is unknown; allowed: {list(isa.ACTIONS)}")
        if not str(user).strip():
            raise ConfigError("an alarm action needs a user name (--user NAME)")
        now = time.time() if now is None else now
        with self._tx() as cur:
            hooks = self._webhooks(cur)
            self._expire_shelves(cur, now, hooks)
            cur.execute(f"SELECT {_ALARM_COLS} FROM alarms WHERE alarm_id = ?", (alarm_id,))
            row = cur.fetchone()
            if row is None:
                raise ConfigError(
                    f"alarm {alarm_id!r} not found; alarm ids are '<subsystem>/<id>' "
                    "(see arxfdi alarms list)"
                )
            old = _flags(row)
            new = isa.apply_action(old, action, alarm_id=alarm_id, now=now, until=until)
            text = comment or action
            self._set_alarm(cur, alarm_id, old, new, now, str(user), text, None, hooks)
            cur.execute(f"SELECT {_ALARM_COLS} FROM alarms WHERE alarm_id = ?", (alarm_id,))
            return _alarm_dict(cur.fetchone())

    def expire_shelves(self, now: float | None = None) -> None:
        """Lift every shelf whose expiry has passed (user ``system``)."""
        now = time.time() if now is None else now
        with self._tx() as cur:
            self._expire_shelves(cur, now, self._webhooks(cur))

    # ------------------------------------------------------------------ outbox
    def outbox_due(self, now: float | None = None, limit: int = 100) -> list[dict[str, Any]]:
        """Undelivered webhook messages whose next attempt is due, oldest first."""
        now = time.time() if now is None else now
        rows = self._query(
            "SELECT key, url, payload, attempts FROM outbox WHERE delivered_at IS NULL "
            "AND next_attempt <= ? ORDER BY created_at, key LIMIT ?",
            (now, int(limit)),
        )
        return [{"key": k, "url": u, "payload": p, "attempts": a} for k, u, p, a in rows]

    def outbox_result(
        self,
        key: str,
        url: str,
        *,
        ok: bool,
        error: str = "",
        next_attempt: float | None = None,
        now: float | None = None,
    ) -> None:
        """Record a delivery attempt: delivered, or failed with the time of the next try."""
        now = time.time() if now is None else now
        with self._tx() as cur:
            if ok:
                cur.execute(
                    "UPDATE outbox SET delivered_at = ?, attempts = attempts + 1, last_error = "
                    "NULL WHERE key = ? AND url = ?",
                    (now, key, url),
                )
            else:
                cur.execute(
                    "UPDATE outbox SET attempts = attempts + 1, last_error = ?, next_attempt = ? "
                    "WHERE key = ? AND url = ?",
                    (error[:500], now if next_attempt is None else next_attempt, key, url),
                )

    def outbox(self, *, pending_only: bool = False) -> list[dict[str, Any]]:
        """Every outbox row (``key``, ``url``, ``attempts``, ``delivered_at``, ``last_error``)."""
        where = " WHERE delivered_at IS NULL" if pending_only else ""
        rows = self._query(
            "SELECT key, url, attempts, delivered_at, last_error, next_attempt, created_at "
            f"FROM outbox{where} ORDER BY created_at, key"
        )
        keys = (
            "key",
            "url",
            "attempts",
            "delivered_at",
            "last_error",
            "next_attempt",
            "created_at",
        )
        return [dict(zip(keys, r, strict=True)) for r in rows]

    # ------------------------------------------------------------------ restart
    def resume_state(self) -> dict[str, dict[str, Any]]:
        """Per unit: ``last_sample``, ``last_sample_time``, ``checkpoint`` (bytes or None) and
        ``checkpoint_sample``."""
        rows = self._query(
            "SELECT name, last_sample, last_sample_time, checkpoint, checkpoint_sample FROM units"
        )
        return {
            n: {
                "last_sample": ls,
                "last_sample_time": lt,
                "checkpoint": None if ck is None else bytes(ck),
                "checkpoint_sample": cs,
            }
            for n, ls, lt, ck, cs in rows
        }

    def unit_samples(self, unit: str, after: int, upto: int | None = None) -> list[tuple]:
        """Stored samples ``(sample, time, segment, values)`` of ``unit`` after ``after``."""
        if upto is None:
            rows = self._query(
                "SELECT sample, time, segment, vals FROM samples WHERE unit = ? AND sample > ? "
                "ORDER BY sample",
                (unit, int(after)),
            )
        else:
            rows = self._query(
                "SELECT sample, time, segment, vals FROM samples WHERE unit = ? AND sample > ? "
                "AND sample <= ? ORDER BY sample",
                (unit, int(after), int(upto)),
            )
        return [(int(k), float(t), int(g), json.loads(v)) for k, t, g, v in rows]

    # ------------------------------------------------------------------ reading
    def subsystems(self) -> list[dict[str, Any]]:
        """Every subsystem: name, unit, output, inputs, parameters (names and current theta),
        noise_scale, threshold, last_sample_time, samples, state (the worst alarm state)."""
        rows = self._query(
            "SELECT name, unit, info, theta, noise_scale, threshold, last_sample, "
            "last_sample_time, samples FROM subsystems ORDER BY name"
        )
        worst = self._worst_states()
        out = []
        for name, unit, info, theta, ns, th, ls, lt, n in rows:
            d = {"name": name, "unit": unit, **json.loads(info)}
            d["theta"] = json.loads(theta) if theta else None
            names = d.get("parameter_names", [])
            d["parameters"] = {
                p: (d["theta"][i] if d["theta"] and i < len(d["theta"]) else None)
                for i, p in enumerate(names)
            }
            d.update(
                noise_scale=ns,
                threshold=th,
                last_sample=ls,
                last_sample_time=lt,
                samples=int(n or 0),
                state=worst.get(unit, worst.get(name, "normal")),
            )
            out.append(d)
        return out

    def _worst_states(self) -> dict[str, str]:
        order = {s: i for i, s in enumerate(isa.STATES)}
        out: dict[str, str] = {}
        for sub, state in self._query("SELECT subsystem, state FROM alarms"):
            if sub not in out or order[state] < order[out[sub]]:
                out[sub] = state
        return out

    def events(
        self,
        *,
        since: int | None = None,
        subsystem: str | None = None,
        location: str | None = None,
        state: str | None = None,
        limit: int = 500,
        offset: int = 0,
        since_time: float | None = None,
    ) -> list[dict[str, Any]]:
        """Stored events in row order: each ``row_id``, ``subsystem``, ``sample``,
        ``sample_time``, ``committed_at`` and the event's own keys (docs/events.md);
        ``since`` is a row id (exclusive), ``since_time`` a sample time (inclusive), ``state``
        the state of the event's alarm."""
        where, params = [], []
        if since is not None:
            where.append("e.row_id > ?")
            params.append(int(since))
        if since_time is not None:
            where.append("e.sample_time >= ?")
            params.append(float(since_time))
        if subsystem is not None:
            where.append("e.subsystem = ?")
            params.append(subsystem)
        if location is not None:
            where.append("e.location = ?")
            params.append(location)
        if state is not None:
            if state not in isa.STATES:
                raise ConfigError(f"alarm state {state!r} is unknown; allowed: {list(isa.STATES)}")
            where.append("a.state = ?")
            params.append(state)
        sql = (
            "SELECT e.row_id, e.subsystem, e.sample, e.sample_time, e.committed_at, e.data, "
            "a.state FROM events e LEFT JOIN alarms a ON a.subsystem = e.subsystem AND "
            "a.event_id = e.id"
        )
        if where:
            sql += " WHERE " + " AND ".join(where)
        sql += " ORDER BY e.row_id LIMIT ? OFFSET ?"
        rows = self._query(sql, (*params, int(limit), int(offset)))
        return [_event_dict(r[:6], alarm_state=r[6]) for r in rows]

    def event(self, subsystem: str, id: int) -> list[dict[str, Any]]:
        """Every revision of one fault, oldest first."""
        rows = self._query(
            f"SELECT {_EVENT_COLS} FROM events WHERE subsystem = ? AND id = ? ORDER BY revision",
            (subsystem, int(id)),
        )
        return [_event_dict(r) for r in rows]

    def alarms(
        self,
        *,
        state: str | None = None,
        subsystem: str | None = None,
        limit: int = 500,
        offset: int = 0,
        now: float | None = None,
    ) -> list[dict[str, Any]]:
        """Alarms, newest raised first: ``alarm_id``, ``subsystem``, ``event_id``, ``state``,
        ``shelved_until``, ``raised_at``, ``updated_at``, ``last_row_id``, ``location``,
        ``shape``.  A shelf that has expired shows the state it returns to."""
        where, params = [], []
        if state is not None:
            if state not in isa.STATES:
                raise ConfigError(f"alarm state {state!r} is unknown; allowed: {list(isa.STATES)}")
            where.append("state = ?")
            params.append(state)
        if subsystem is not None:
            where.append("subsystem = ?")
            params.append(subsystem)
        sql = f"SELECT {_ALARM_COLS} FROM alarms"
        if where:
            sql += " WHERE " + " AND ".join(where)
        sql += " ORDER BY raised_at DESC, alarm_id LIMIT ? OFFSET ?"
        rows = self._query(sql, (*params, int(limit), int(offset)))
        now = time.time() if now is None else now
        out = []
        for r in rows:
            d = _alarm_dict(r)
            if d["state"] == "shelved" and d["shelved_until"] is not None:
                if d["shelved_until"] <= now:  # not yet lifted by a writer
                    f = _flags(r)
                    d["state"] = isa.state_of(isa.AlarmFlags(f.active, f.acked))
            out.append(d)
        return out

    def alarm_history(self, alarm_id: str) -> list[dict[str, Any]]:
        """Every state change of one alarm: row_id, time, sample_time, from_state, to_state,
        user, comment (oldest first)."""
        rows = self._query(
            "SELECT row_id, alarm_id, time, sample_time, from_state, to_state, username, comment "
            "FROM alarm_history WHERE alarm_id = ? ORDER BY row_id",
            (alarm_id,),
        )
        return [_history_dict(r) for r in rows]

    def changes(self, since_row: int, limit: int = 1000) -> list[dict[str, Any]]:
        """Every committed event and alarm-history row after ``since_row``, in row order:
        ``{"row_id", "kind": "event" | "alarm", "data": {...}}``."""
        ev = self._query(
            f"SELECT {_EVENT_COLS} FROM events WHERE row_id > ? ORDER BY row_id LIMIT ?",
            (int(since_row), int(limit)),
        )
        hist = self._query(
            "SELECT row_id, alarm_id, time, sample_time, from_state, to_state, username, comment "
            "FROM alarm_history WHERE row_id > ? ORDER BY row_id LIMIT ?",
            (int(since_row), int(limit)),
        )
        out = [{"row_id": r[0], "kind": "event", "data": _event_dict(r)} for r in ev]
        out += [{"row_id": r[0], "kind": "alarm", "data": _history_dict(r)} for r in hist]
        out.sort(key=lambda c: c["row_id"])
        return out[: int(limit)]

    def last_row_id(self) -> int:
        return int(self._query("SELECT last FROM rowseq WHERE id = 0")[0][0])

    def recent(
        self, subsystem: str, t0: float, t1: float, max_points: int = 1000
    ) -> dict[str, Any]:
        """The per-sample trace of ``subsystem`` with sample times in ``[t0, t1]``.

        Returns ``{"time", "signals": {name: [...]}, "residual", "sigma", "statistic",
        "threshold"}``.  With more than ``max_points`` samples the series are a min/max
        envelope: the samples are cut into ``max_points // 2`` buckets of equal sample count,
        and each bucket gives two points, at its first and its last time, with the minimum and
        the maximum of every series over the bucket (missing values are ``None``).
        """
        sub = self._query("SELECT unit, info FROM subsystems WHERE name = ?", (subsystem,))
        if not sub:
            raise ConfigError(f"subsystem {subsystem!r} not found; see Store.subsystems()")
        unit, info = sub[0][0], json.loads(sub[0][1])
        unit_signals = json.loads(
            self._query("SELECT signals FROM units WHERE name = ?", (unit,))[0][0]
        )
        want = [s for s in info.get("signals", unit_signals) if s in unit_signals]
        pos = [unit_signals.index(s) for s in want]
        rows = self._query(
            "SELECT t.time, t.residual, t.sigma, t.statistic, t.threshold, s.vals FROM trace t "
            "LEFT JOIN samples s ON s.unit = ? AND s.sample = t.sample WHERE t.subsystem = ? "
            "AND t.time >= ? AND t.time <= ? ORDER BY t.sample",
            (unit, subsystem, float(t0), float(t1)),
        )
        cols: dict[str, list] = {"time": [], "residual": [], "sigma": [], "statistic": []}
        cols["threshold"] = []
        sig: dict[str, list] = {s: [] for s in want}
        for t, z, sg, st, th, vals in rows:
            cols["time"].append(t)
            cols["residual"].append(z)
            cols["sigma"].append(sg)
            cols["statistic"].append(st)
            cols["threshold"].append(th)
            v = json.loads(vals) if vals else None
            for s, p in zip(want, pos, strict=True):
                sig[s].append(None if v is None else v[p])
        max_points = max(2, int(max_points))
        if len(cols["time"]) > max_points:
            cols, sig = _envelope(cols, sig, max_points // 2)
        return {**cols, "signals": sig}

    def metrics(self) -> dict[str, Any]:
        """Counts: samples, events, alarms_by_state, bad_payloads, source_lag_s, gaps, late,
        redelivered, duplicates, out_of_order, missing, outbox_pending, outbox_delivered,
        last_sample_time and every other counter the monitor keeps."""
        counters = dict(self._query("SELECT name, value FROM counters"))
        by_state = {s: 0 for s in isa.STATES}
        for state, n in self._query("SELECT state, COUNT(*) FROM alarms GROUP BY state"):
            by_state[state] = int(n)
        n_events = int(self._query("SELECT COUNT(*) FROM events")[0][0])
        n_gaps = int(self._query("SELECT COUNT(*) FROM gaps")[0][0])
        pending = int(self._query("SELECT COUNT(*) FROM outbox WHERE delivered_at IS NULL")[0][0])
        delivered = int(
            self._query("SELECT COUNT(*) FROM outbox WHERE delivered_at IS NOT NULL")[0][0]
        )
        last = self._query("SELECT MAX(last_sample_time) FROM units")[0][0]
        out: dict[str, Any] = {
            "samples": int(counters.pop("samples", 0)),
            "events": n_events,
            "alarms_by_state": by_state,
            "bad_payloads": int(counters.pop("bad_payloads", 0)),
            "source_lag_s": counters.pop("source_lag_s", None),
            "gaps": n_gaps,
            "outbox_pending": pending,
            "outbox_delivered": delivered,
            "last_sample_time": last,
        }
        for k, v in counters.items():
            out[k] = int(v) if float(v).is_integer() else v
        for k in ("late", "redelivered", "duplicates", "out_of_order", "missing", "unknown_topics"):
            out.setdefault(k, 0)
        return out

    def gaps(self) -> list[dict[str, Any]]:
        """Recorded gaps: unit, start_time, end_time, samples, reason, recorded_at."""
        rows = self._query(
            "SELECT unit, start_time, end_time, samples, reason, recorded_at FROM gaps "
            "ORDER BY row_id"
        )
        keys = ("unit", "start_time", "end_time", "samples", "reason", "recorded_at")
        return [dict(zip(keys, r, strict=True)) for r in rows]

    def bad_inputs(self, limit: int = 100) -> list[dict[str, Any]]:
        """The newest logged bad inputs: time, topic, reason, payload (its first characters)."""
        rows = self._query(
            "SELECT time, topic, reason, payload FROM bad_inputs ORDER BY row_id DESC LIMIT ?",
            (int(limit),),
        )
        return [dict(zip(("time", "topic", "reason", "payload"), r, strict=True)) for r in rows]

    def alarm_kpis(
        self, *, now: float | None = None, window: float = 600.0, stale_after: float = 86400.0
    ) -> dict[str, Any]:
        """ISA-18.2 key figures (clause 16, "alarm system performance monitoring") on the
        times alarms were raised (their sample times, so replays are judged on plant time):

        * ``alarms_per_10min``: mean over the 10-minute windows from the first raise to the
          last, and ``max_per_10min``;
        * ``floods``: 10-minute windows (aligned on the first raise) with more than 10 raises,
          ``flood_percent`` of the windows;
        * ``chattering``: (subsystem, location, shape) raised 3 or more times within 60 s;
        * ``stale``: alarms active for more than 24 h (wall clock ``now``).
        """
        now = time.time() if now is None else now
        raises = self._query(
            "SELECT h.alarm_id, COALESCE(h.sample_time, h.time), a.subsystem, a.location, "
            "a.shape FROM alarm_history h JOIN alarms a ON a.alarm_id = h.alarm_id "
            "WHERE h.to_state = 'active_unack' ORDER BY 2"
        )
        times = [float(r[1]) for r in raises]
        per: list[int] = []
        if times:
            n_win = int((times[-1] - times[0]) // window) + 1
            per = [0] * n_win
            for t in times:
                per[int((t - times[0]) // window)] += 1
        floods = sum(1 for n in per if n > 10)
        groups: dict[tuple, list[float]] = {}
        for _, t, sub, loc, shape in raises:
            groups.setdefault((sub, loc, shape), []).append(float(t))
        chattering = []
        for key, ts in groups.items():
            ts.sort()
            if any(ts[i + 2] - ts[i] <= 60.0 for i in range(len(ts) - 2)):
                chattering.append({"subsystem": key[0], "location": key[1], "shape": key[2]})
        stale = [
            r[0]
            for r in self._query(
                "SELECT alarm_id FROM alarms WHERE active = 1 AND raised_at < ?",
                (now - stale_after,),
            )
        ]
        return {
            "alarms": len(times),
            "windows": len(per),
            "alarms_per_10min": (sum(per) / len(per)) if per else 0.0,
            "max_per_10min": max(per) if per else 0,
            "floods": floods,
            "flood_percent": 100.0 * floods / len(per) if per else 0.0,
            "chattering": chattering,
            "stale": stale,
        }

    def integrity_check(self) -> str:
        """``PRAGMA integrity_check`` for SQLite ("ok" when sound); "ok" for PostgreSQL."""
        if self._d.name != "sqlite":
            return "ok"
        return str(self._query("PRAGMA integrity_check")[0][0])


_SUBSYSTEM_FIELDS = (
    "theta",
    "noise_scale",
    "threshold",
    "last_sample",
    "last_sample_time",
    "samples",
)


class _Cursor:
    """A DB-API cursor that takes ``?`` placeholders on both dialects, plus an upsert."""

    def __init__(self, cur: Any, dialect: _Dialect):
        self._c = cur
        self._d = dialect

    def execute(self, sql: str, params: Sequence[Any] = ()) -> None:
        self._c.execute(self._d.sql(sql), tuple(params))

    def executemany(self, sql: str, rows: Iterable[Sequence[Any]]) -> None:
        self._c.executemany(self._d.sql(sql), [tuple(r) for r in rows])

    def fetchone(self) -> tuple | None:
        return self._c.fetchone()

    def fetchall(self) -> list[tuple]:
        return list(self._c.fetchall())

    @property
    def rowcount(self) -> int:
        return int(self._c.rowcount)

    def upsert(self, table: str, values: dict[str, Any], key: Sequence[str]) -> None:
        cols = list(values)
        sets = ", ".join(f"{c} = excluded.{c}" for c in cols if c not in key)
        sql = (
            f"INSERT INTO {table} ({', '.join(cols)}) VALUES ({', '.join('?' for _ in cols)}) "
            f"ON CONFLICT ({', '.join(key)}) DO UPDATE SET {sets}"
        )
        self.execute(sql, list(values.values()))


def _redact(url: str) -> str:
    """A connection URL without its password (for messages)."""
    if "@" in url and "://" in url:
        scheme, rest = url.split("://", 1)
        cred, host = rest.rsplit("@", 1)
        user = cred.split(":", 1)[0]
        return f"{scheme}://{user}@{host}"
    return url


def _flags(row: tuple) -> isa.AlarmFlags:
    # _ALARM_COLS order: ... state(3), active(4), acked(5), shelved(6), oos(7), until(8)
    return isa.AlarmFlags(
        active=bool(row[4]),
        acked=bool(row[5]),
        shelved=bool(row[6]),
        out_of_service=bool(row[7]),
        shelved_until=row[8],
    )


def _alarm_dict(row: tuple) -> dict[str, Any]:
    keys = [k.strip() for k in _ALARM_COLS.split(",")]
    d = dict(zip(keys, row, strict=True))
    for k in ("active", "acked", "shelved", "oos"):
        d[k] = bool(d[k])
    d["out_of_service"] = d.pop("oos")
    return d


def _event_dict(row: tuple, alarm_state: str | None = None) -> dict[str, Any]:
    row_id, subsystem, sample, sample_time, committed_at, data = row
    d = {
        "row_id": int(row_id),
        "subsystem": subsystem,
        "sample": int(sample),
        "sample_time": sample_time,
        "committed_at": committed_at,
    }
    d.update(json.loads(data))
    if alarm_state is not None:
        d["alarm_state"] = alarm_state
    return d


def _history_dict(row: tuple) -> dict[str, Any]:
    keys = ("row_id", "alarm_id", "time", "sample_time", "from_state", "to_state", "user")
    d = dict(zip(keys, row[:7], strict=True))
    d["comment"] = row[7]
    return d


def _envelope(
    cols: dict[str, list], sig: dict[str, list], n_buckets: int
) -> tuple[dict[str, list], dict[str, list]]:
    n = len(cols["time"])
    edges = [round(i * n / n_buckets) for i in range(n_buckets + 1)]

    def mm(values: list, a: int, b: int) -> tuple[Any, Any]:
        vals = [v for v in values[a:b] if v is not None and v == v]
        return (min(vals), max(vals)) if vals else (None, None)

    out: dict[str, list] = {k: [] for k in cols}
    out_sig: dict[str, list] = {k: [] for k in sig}
    for a, b in pairwise(edges):
        if b <= a:
            continue
        out["time"] += [cols["time"][a], cols["time"][b - 1]]
        for k in cols:
            if k != "time":
                out[k] += list(mm(cols[k], a, b))
        for k in sig:
            out_sig[k] += list(mm(sig[k], a, b))
    return out, out_sig
