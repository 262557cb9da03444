"""The monitor: source values -> aligner -> the offline diagnosers -> one store transaction.

:class:`Monitor` is synchronous and free of I/O except the store: a source thread puts
``("v", key, ts, value, arrival)`` tuples (and ``"bad"``, ``"gap"``, ``"eof"`` items) on a queue,
:meth:`Monitor.run` takes them, :class:`UnitRunner` aligns them on the grid
(:class:`~arxfdi.live.align.Aligner`) and feeds the closed slots to the *same*
:class:`arxfdi.Diagnoser` / :class:`arxfdi.plant.PlantDiagnoser` ``update`` that ``arxfdi
diagnose`` loops over, and :meth:`Monitor.commit` writes what the slots produced.

Slot to diagnoser (the file policy of docs/data.md, sample by sample): every grid slot is one
``update``; a slot without any value is a missing sample (NaN); a run of ``n`` missing slots
with ``n <= [data] interpolate`` is filled by linear interpolation between its neighbours; with
``n > [data] max_missing`` it is a gap: the missing samples are processed, then
``new_segment()``, then the slot after the gap.  Event sample indices are grid indices of the
unit (0 = its first slot), event times ``*_time = t0 + index * period`` as for a numeric time
column.

Commits (:meth:`Monitor.commit`, one transaction): the events of the slots, their alarm
changes and outbox rows, each unit's last processed slot, the processed samples themselves and
the trace, the values of slots still open (so a graceful stop loses nothing), and, every
``[live] checkpoint_interval`` seconds, each diagnoser's checkpoint (taken between queue items
while none is waiting, :meth:`Monitor.take_checkpoints`; ``0``: in every regular commit).  A
commit happens right after the queue item whose values produced an event (it carries only the
units with events, no new checkpoint), every ``[live] commit_interval`` seconds, and on stop.
Only the units that received values since the last commit (or took a checkpoint) are visited
by a commit.
While :meth:`Monitor.run` runs, a commit builds its :class:`~arxfdi.live.store.Batch` and hands
it to the store writer thread (:mod:`arxfdi.live.writer`: group commit, one transaction for
whatever was handed over during the previous fsync), and processing goes on at once; outside
``run`` (and with ``writer=False``) it commits in the calling thread.  Either way the events
are announced (``on_event``, ``on_commit``) only once their transaction is durable.

Restart (:meth:`Monitor.resume`): each diagnoser is loaded from its checkpoint and the stored
samples after it are run through it again; the events this re-derives are those already stored
(the store drops what it holds, by ``(subsystem, id, revision)``), so the state is exactly that
after the last commit, and the source resumes after the last stored sample time.
"""

from __future__ import annotations

import json
import logging
import math
import queue
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from arxfdi.diagnoser import MAX_ABS_VALUE, Diagnoser
from arxfdi.errors import ConfigError
from arxfdi.live.align import Aligner, Slot
from arxfdi.live.config import MonitorConfig, UnitSpec
from arxfdi.live.store import Batch, EventRecord, Store
from arxfdi.live.writer import Job, StoreWriter, write_jobs

__all__ = ["Monitor", "UnitRunner", "checkpoint_bytes", "diagnoser_from_bytes"]

log = logging.getLogger("arxfdi.live")

#: How many bad inputs are logged one by one before only every 1000th is (all are counted).
LOG_FIRST_BAD = 100
#: Seconds between two prunings of the trace and samples older than ``[live] retention``.
PRUNE_INTERVAL = 60.0
#: A burst of messages is over when the source has been quiet this long (seconds): only then
#: does the monitor spend time on a regular commit or a checkpoint (an event commits at once).
QUIET = 0.01
#: Seconds of checkpointing one idle moment spends at most (at least one checkpoint): at a
#: thousand units a whole interval's checkpoints fell due at once, and the commit after them
#: carried hundreds of them (a transaction of megabytes that could still be running when the
#: next burst came, the events' commits waiting behind it).  Spread out, each commit carries a
#: few; the idle loop runs at least five times a second, so at 3 ms a checkpoint this keeps up
#: with 30 checkpoints per second (1,000 units every 60 s need 17).
CHECKPOINT_BUDGET = 0.02


# ---------------------------------------------------------------------- checkpoints
def checkpoint_bytes(diag: Any) -> bytes:
    """A diagnoser's checkpoint (``to_bytes``, or its ``save`` file's content)."""
    to_bytes = getattr(diag, "to_bytes", None)
    if to_bytes is not None:
        return to_bytes()
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "ck.npz"
        diag.save(p)
        return p.read_bytes()


def diagnoser_from_bytes(kind: str, data: bytes, engine: str = "auto") -> Any:
    """The diagnoser of a unit of ``kind`` restored from :func:`checkpoint_bytes`."""
    if kind == "subsystem":
        return Diagnoser.from_bytes(data, engine=engine)
    from arxfdi.plant import PlantDiagnoser

    from_bytes = getattr(PlantDiagnoser, "from_bytes", None)
    if from_bytes is not None:
        return from_bytes(data, engine=engine)
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "ck.npz"
        p.write_bytes(data)
        return PlantDiagnoser.load(p, engine=engine)


def _new_diagnoser(spec: UnitSpec, engine: str) -> Any:
    if spec.kind == "subsystem":
        return Diagnoser(spec.config, engine=engine)
    from arxfdi.plant import PlantDiagnoser

    return PlantDiagnoser(spec.config, engine=engine)


def _finite_or_none(x: float) -> float | None:
    return float(x) if x is not None and math.isfinite(x) else None


# ---------------------------------------------------------------------- one unit
@dataclass
class Produced:
    """What processing slots produced, waiting for the next commit."""

    events: list[EventRecord] = field(default_factory=list)
    samples: list[tuple] = field(default_factory=list)
    trace: list[tuple] = field(default_factory=list)
    gaps: list[tuple] = field(default_factory=list)


class UnitRunner:
    """One unit: its aligner and its diagnoser; turns closed slots into store rows."""

    def __init__(self, spec: UnitSpec, *, lateness: float | None, engine: str = "auto"):
        self.spec = spec
        self.name = spec.name
        self.index = 0  # its place in the monitor's units (Monitor sets it)
        self.engine = engine
        self.diag = _new_diagnoser(spec, engine)
        lag = 1 if lateness is None else max(1, math.ceil(lateness / spec.period - 1e-9))
        self.aligner = Aligner(len(spec.signals), spec.period, lag=lag, jitter=spec.jitter)
        self.paper_mode = spec.kind == "subsystem" and self.diag.mode == "paper"
        self.n_signals = len(spec.signals)
        self.keys = list(spec.keys)  # the signals' keys, in signal order
        self.order = list(range(self.n_signals))
        self.last_values: list[float] | np.ndarray | None = None  # of the last processed slot
        self.checkpointed_k = -1
        self.checkpointed_at = -math.inf  # monotonic time of the last checkpoint
        self.written_t0: float | None = None  # what the store holds of the aligner's state
        self.written_pending = True
        self.touched = False  # values arrived since the last commit
        self.ck: tuple[int, bytes] | None = None  # a checkpoint taken, not yet in a commit
        self.out = Produced()

    # ------------------------------------------------------------------ info
    def register_info(self) -> tuple[dict[str, Any], list[dict[str, Any]]]:
        spec = self.spec
        unit = {"name": spec.name, "kind": spec.kind, "signals": list(spec.signals)}
        subs = []
        if spec.kind == "subsystem":
            s = self.diag.structure
            subs.append(
                {
                    "name": spec.name,
                    "unit": spec.name,
                    "kind": "subsystem",
                    "output": s.output,
                    "inputs": list(s.input_names),
                    "signals": [s.output, *s.input_names],
                    "parameter_names": list(s.param_names),
                    "mode": self.diag.mode,
                    "labels": list(self.diag.labels),
                    "period": spec.period,
                }
            )
        else:
            p = self.diag
            subs.append(
                {
                    "name": spec.name,
                    "unit": spec.name,
                    "kind": "plant",
                    "output": None,
                    "inputs": [],
                    "signals": list(p.signals),
                    "parameter_names": [],
                    "members": [f"{spec.name}.{n}" for n in p.names],
                    "mode": "fusion",
                    "period": spec.period,
                }
            )
            for name, d in zip(p.names, p.subsystems, strict=True):
                s = d.structure
                subs.append(
                    {
                        "name": f"{spec.name}.{name}",
                        "unit": spec.name,
                        "kind": "subsystem",
                        "output": s.output,
                        "inputs": list(s.input_names),
                        "signals": [s.output, *s.input_names],
                        "parameter_names": list(s.param_names),
                        "mode": d.mode,
                        "labels": list(d.labels),
                        "period": spec.period,
                    }
                )
        return unit, subs

    def subsystem_state(self) -> dict[str, dict[str, Any]]:
        k = self.aligner.last_k
        t = self.aligner.time_of(k) if k >= 0 and self.aligner.t0 is not None else None
        if self.spec.kind == "subsystem":
            d = self.diag
            return {
                self.name: {
                    "theta": [v if v - v == 0.0 else None for v in d.theta.tolist()],
                    "noise_scale": d.noise_scale,
                    "threshold": d.detection_threshold,
                    "last_sample": k,
                    "last_sample_time": t,
                    "samples": d.n_samples,
                }
            }
        p = self.diag
        out = {
            self.name: {
                "threshold": p.threshold,
                "last_sample": k,
                "last_sample_time": t,
                "samples": p.n_samples,
            }
        }
        sig = p.sigmas
        for j, (name, d) in enumerate(zip(p.names, p.subsystems, strict=True)):
            out[f"{self.name}.{name}"] = {
                "theta": [_finite_or_none(v) for v in d.theta],
                "noise_scale": _finite_or_none(sig[j]),
                "threshold": d.detection_threshold,
                "last_sample": k,
                "last_sample_time": t,
                "samples": d.n_samples,
            }
        return out

    def warm_up(self, n: int = 400, seed: int = 0) -> None:
        """Run a throwaway diagnoser of the same configuration on ``n`` random samples with a
        step on the first signal halfway, so the compiled kernels are loaded (numba's cache)
        and the code of a detection and its isolation has run once before the first live
        sample arrives (the first event of a process took 10-40 ms more without it)."""
        d = _new_diagnoser(self.spec, self.engine)
        x = np.random.default_rng(seed).normal(size=(n, len(self.spec.signals)))
        x[n // 2 :, 0] += 8.0
        for row in x:
            if self.spec.kind == "subsystem":
                d.update(row[0], row[1:])
            else:
                d.update(row)

    # ------------------------------------------------------------------ samples
    def add(self, i: int, ts: float, value: float) -> str:
        return self.aligner.add(i, ts, value)

    def process_ready(self) -> int:
        """Process every closed slot; returns how many events they produced."""
        n = 0
        for slot in self.aligner.pop_ready():
            n += self._process_slot(slot)
        return n

    def _process_slot(self, slot: Slot) -> int:
        return self.process_row(slot.k, slot.values.tolist(), slot.missing_before)

    def process_row(self, k: int, values: list[float], miss: int) -> int:
        """Process the closed slot ``k`` (``values`` in signal order, NaN where missing) after
        ``miss`` slots without any value; returns how many events it produced."""
        spec = self.spec
        n_before = len(self.out.events)
        segment = 0
        if miss > 0:
            k0 = k - miss
            if miss <= spec.interpolate and self.last_values is not None:
                a, b = np.asarray(self.last_values, float), np.asarray(values, float)
                for j in range(1, miss + 1):
                    w = j / (miss + 1)
                    v = (1 - w) * a + w * b
                    self._step(k0 - 1 + j, v, store=True)
            else:
                nan = np.full(len(spec.signals), np.nan)
                for j in range(miss):
                    self._step(k0 + j, nan, store=False)
                if miss > spec.max_missing:
                    segment = 1
                    t_a = self.aligner.time_of(k0)
                    t_b = self.aligner.time_of(k - 1)
                    self.out.gaps.append(
                        (self.name, t_a, t_b, miss, f"{miss} missing samples > max_missing")
                    )
                    self._new_segment(k)
        self._step(k, values, store=True, segment=segment)
        self.last_values = values
        return len(self.out.events) - n_before

    def _times(self, d: dict[str, Any]) -> dict[str, Any]:
        t0, period = self.aligner.t0, self.spec.period
        for key in ("detected_at", "occurred_at", "reported_at", "ended_at"):  # ended: stuck
            if key in d:
                d[key.replace("_at", "_time")] = float(t0 + int(d[key]) * period)
        return d

    def _record(self, events: list, k: int) -> None:
        t = self.aligner.time_of(k)
        for ev in events:
            self.out.events.append(
                EventRecord(self.name, k, t, self._times(ev.to_dict()), paper_mode=self.paper_mode)
            )

    def _new_segment(self, k: int) -> None:
        self._record(self.diag.new_segment(), k)

    def _probe(self, eng: Any) -> None:
        """The engine's readers :meth:`_step` calls per sample, looked up once per engine:
        ``last_t_absmax`` (the compiled engines) and ``threshold`` (what
        ``Diagnoser.detection_threshold`` calls when the engine has it)."""
        self._probed = eng
        self._absmax = getattr(eng, "last_t_absmax", None)
        thr = getattr(eng, "threshold", None)
        self._threshold = thr if callable(thr) else None

    _probed: Any = None

    def _step(
        self, k: int, values: list[float] | np.ndarray, *, store: bool, segment: int = 0
    ) -> None:
        """One ``update`` with the slot's values; its events, sample and trace rows."""
        spec = self.spec
        vals = values if type(values) is list else values.tolist()
        x = [v if -MAX_ABS_VALUE <= v <= MAX_ABS_VALUE else math.nan for v in vals]  # data.md
        t = self.aligner.time_of(k)
        if spec.kind == "subsystem":
            d = self.diag
            events = d.update(x[0], x[1:])
            if events:
                self._record(events, k)
            # what Diagnoser.last_step reports, read without building it (no theta copy)
            eng = d._engine
            if eng is not self._probed:
                self._probe(eng)
            if self._absmax is not None:
                stat = self._absmax()
            else:
                t_row = eng.last_t_row
                stat = float(np.abs(t_row).max()) if t_row is not None and t_row.size else np.nan
            sig = getattr(eng, "scale", None)
            sig = np.nan if sig is None else sig
            thr = d.threshold if self._threshold is None else float(self._threshold())
            self.out.trace.append((self.name, k, t, eng.last_z, sig, stat, thr))
        else:
            p = self.diag
            events = p.update(np.array(x))
            self._record(events, k)
            row = p.last_row
            self.out.trace.append((self.name, k, t, np.nan, np.nan, row["stat"], p.threshold))
            for j, (name, d) in enumerate(zip(p.names, p.subsystems, strict=True)):
                self.out.trace.append(
                    (
                        f"{self.name}.{name}",
                        k,
                        t,
                        row["z"][j],
                        row["sigma"][j],
                        row["paper_t"][j],
                        d.detection_threshold,
                    )
                )
        if store:  # the values as received; written as text by the store (sample_text),
            # in the writer thread: formatting floats is microseconds each, off this path
            self.out.samples.append((self.name, k, t, segment, vals))

    # ------------------------------------------------------------------ restart
    def resume(self, store: Store, state: dict[str, Any] | None) -> int:
        """Restore the state after the last commit; returns how many samples were re-run."""
        t0 = store.get_meta(f"t0:{self.name}")
        self.aligner.t0 = t0
        self.written_t0 = t0
        if state is None or state.get("last_sample") is None:
            return 0
        last = int(state["last_sample"])
        ck = state.get("checkpoint")
        after = -1
        if ck is not None:
            diag = diagnoser_from_bytes(self.spec.kind, ck, self.engine)
            if diag.config.to_dict() != self.spec.config.to_dict():
                raise ConfigError(
                    f"{store.where}: unit {self.name!r} was monitored with another configuration; "
                    "use a new --store (or the configuration it was written with)"
                )
            self.diag = diag
            after = int(state["checkpoint_sample"])
            self.checkpointed_k = after
        rows = store.unit_samples(self.name, min(after, last - 1), last)
        prev = after
        nan = np.full(len(self.spec.signals), np.nan)
        n = 0
        for k, _t, seg, vals in rows:
            values = np.array([np.nan if v is None else v for v in vals], float)
            if k > after:
                for j in range(prev + 1, k):
                    self._step(j, nan, store=False)
                if seg:
                    self._new_segment(k)
                self._step(k, values, store=False)
                prev = k
                n += 1
            self.last_values = values
        if prev != last or self.diag.n_samples != last + 1:
            raise ConfigError(
                f"{store.where}: unit {self.name!r}: stored samples end at {prev}, the last "
                f"commit says {last}; the store is not consistent"
            )
        self.aligner.last_k = last
        pend = store.get_meta(f"pending:{self.name}")
        if pend:
            self.aligner.restore(pend.get("slots", []), pend.get("newest_ts"))
        self.out.samples.clear()
        self.out.trace.clear()
        self.out.gaps.clear()
        return n


# ---------------------------------------------------------------------- the monitor
class Monitor:
    """Runs the units of a monitor configuration against a store (see the module docstring).

    ``on_event(record)`` is called for each stored event after its commit is durable,
    ``on_commit(info)`` after each durable transaction (``info``: ``samples``, ``last_sample``,
    ``last_time``, ``events``, ``checkpoint``, ``ms`` its duration, ``durable`` its
    ``time.time()``; with the writer thread one transaction may carry several commits: ``info``
    then describes their sum and the last of them).  ``writer``: commit from a writer thread
    while :meth:`run` runs (default); ``timing``: each event gets ``EventRecord.timing``, the
    ``time.time()`` of its steps (``read``: its sample's last value read from the source,
    ``taken``: off the queue, ``updated``: the diagnoser's update done, ``handoff``: the commit
    built, ``started`` / ``durable``: its transaction).
    """

    def __init__(
        self,
        config: MonitorConfig,
        store: Store,
        *,
        engine: str = "auto",
        on_event: Callable[[EventRecord], None] | None = None,
        on_commit: Callable[[dict[str, Any]], None] | None = None,
        max_batch: int = 100000,
        writer: bool = True,
        timing: bool = False,
    ):
        self.config = config
        self.live = config.live
        self.store = store
        self.on_event = on_event
        self.on_commit = on_commit
        self.max_batch = max_batch
        self.use_writer = writer
        self.timing = timing
        self._writer: StoreWriter | None = None
        self._taken: float | None = None  # when the current queue item was taken (timing)
        self._ck_scan_at = -math.inf  # take_checkpoints looks for due units from then on
        self._ck_busy_scan_at = -math.inf  # ... and, while items wait, from then on
        self.units = [
            UnitRunner(u, lateness=self.live.lateness, engine=engine) for u in config.units
        ]
        self.route: dict[str, tuple[UnitRunner, int]] = {}
        for j, r in enumerate(self.units):
            r.index = j
            for i, key in enumerate(r.spec.keys):
                self.route[key] = (r, i)
        self.counters: dict[str, float] = {}
        self.bad: list[tuple] = []
        self.gaps: list[tuple] = []
        self._n_bad = 0
        self._last_commit = time.monotonic()
        self._last_prune = -math.inf
        self._counts_seen: dict[str, dict[str, int]] = {}
        self._pending_samples = 0
        self._new_events = 0
        self._event_units: list[UnitRunner] = []  # units with events since the last commit
        self._rest: tuple | None = None  # a ("vals", ...) item's values after an event's
        self._in_loop = False  # Monitor._loop is running (an event ends an item early)
        self._dirty = False
        self._newest: tuple[float, float] | None = None  # (arrival, ts) of the newest value
        self.total_events = 0
        self.ended = False  # the source said end of data
        self.source: Any = None  # set by the service that runs it
        # the newest ("ack", n) item handled: the source's values up to n are in the units
        # (processed samples or open slots), so a regular commit makes them durable
        self._ack_seen: int | None = None

    # ------------------------------------------------------------------ start
    def resume(self) -> dict[str, Any]:
        """Register the units and restore each from the store; returns the resume point."""
        units, subs = [], []
        for r in self.units:
            u, s = r.register_info()
            units.append(u)
            subs.extend(s)
        self.store.register(
            units,
            subs,
            webhooks=[w.url for w in self.live.webhooks],
            config=self.config.raw,
        )
        state = self.store.resume_state()
        rerun = 0
        for r in self.units:
            rerun += r.resume(self.store, state.get(r.name))
        # The re-run re-derives events of the stored samples; one transaction per commit means
        # they are all stored already, and the store keeps each (subsystem, id, revision) once:
        # committing them again changes nothing unless the store lost a row (then it is back).
        if any(r.out.events for r in self.units):
            self.store.commit(Batch(events=[e for r in self.units for e in r.out.events]))
            for r in self.units:
                r.out.events.clear()
        for r in self.units:
            self._counts_seen[r.name] = dict(r.aligner.counts)
        warmed = set()
        for r in self.units:  # one throwaway run per distinct configuration
            key = json.dumps(r.spec.config.to_dict(), sort_keys=True)
            if key not in warmed:
                warmed.add(key)
                r.warm_up()
        times = [
            st.get("last_sample_time")
            for st in state.values()
            if st.get("last_sample_time") is not None
        ]
        return {"rerun_samples": rerun, "resume_after": min(times) if times else None}

    # ------------------------------------------------------------------ input
    def put_value(
        self,
        key: str,
        ts: float,
        value: float,
        arrival: float | None = None,
        redelivered: bool = False,
    ) -> None:
        """One value of signal ``key``; ``redelivered``: the source delivers it again (MQTT's
        DUP flag), counted ``redelivered`` instead of late or duplicate if it is stored."""
        hit = self.route.get(key)
        if hit is None:
            self.put_bad(key, "unknown signal", "")
            self._count("unknown_topics")
            return
        r, i = hit
        r.aligner.add(i, ts, value, redelivered)
        r.touched = True
        # close slots at once: what counts as late or duplicate depends only on the order
        if r.aligner.maybe_ready:
            before = len(r.out.samples)
            n = r.process_ready()
            if n:
                self._new_events += n
                self._event_units.append(r)
                if self.timing:
                    self._stamp(r.out.events[-n:], arrival)
            self._pending_samples += len(r.out.samples) - before
        if arrival is not None:
            self._newest = (arrival, ts)

    def put_values(
        self,
        keys: list[str],
        times: list[float],
        values: list[float],
        arrival: float,
        *,
        stop_at_event: bool = False,
    ) -> int:
        """:meth:`put_value` for each value in turn, with the same result; a run of one
        value per signal of a unit at one time (a unit's sample as a PLC publishes it) goes
        to the aligner at once (:meth:`Aligner.add_row`) and its slot to the diagnoser.
        ``stop_at_event``: return right after the values that produced an event (so that its
        commit is not delayed by the rest of a burst).  Returns how many values were used."""
        route = self.route
        n = len(keys)
        j = 0
        while j < n:
            hit = route.get(keys[j])
            if hit is not None:
                r = hit[0]
                e = j + r.n_signals
                ts = times[j]
                run = times[j:e]
                if e <= n and run.count(ts) == len(run):
                    if hit[1] == 0 and keys[j:e] == r.keys:  # in signal order (compared in C)
                        idx = r.order
                    else:
                        idx = [hit[1]]
                        for jj in range(j + 1, e):
                            h = route.get(keys[jj])
                            if h is None or h[0] is not r:
                                break
                            idx.append(h[1])
                    if len(idx) == r.n_signals:
                        last = r.aligner.last_k
                        row = r.aligner.add_row(idx, ts, values[j:e])
                        if row is not None:
                            r.touched = True
                            before = len(r.out.samples)
                            n_ev = r.process_row(r.aligner.last_k, row, r.aligner.last_k - last - 1)
                            self._pending_samples += len(r.out.samples) - before
                            j = e
                            if n_ev:
                                self._new_events += n_ev
                                self._event_units.append(r)
                                if self.timing:
                                    self._stamp(r.out.events[-n_ev:], arrival)
                                if stop_at_event:
                                    break
                            continue
            events_before = self._new_events
            self.put_value(keys[j], times[j], values[j], arrival)
            j += 1
            if stop_at_event and self._new_events > events_before:
                break
        if j:
            self._newest = (arrival, times[j - 1])
        return j

    def source_lag(self) -> float | None:
        """Seconds from the newest value's sample time to its arrival (``source_lag_s``): on
        the wall clock, or on the source's own clock when it has one (a replay plays old
        sample times: :meth:`arxfdi.live.sources.ReplaySource.lag`); None before the first
        value or when the source has no clock (a replay as fast as possible)."""
        if self._newest is None:
            return None
        clock = getattr(self.source, "lag", None)
        arrival, ts = self._newest
        return arrival - ts if clock is None else clock(arrival, ts)

    def _stamp(self, records: list[EventRecord], arrival: float | None) -> None:
        now = time.time()
        for rec in records:
            rec.timing = {"read": arrival, "taken": self._taken, "updated": now}

    def put_bad(self, topic: str, reason: str, payload: str, when: float | None = None) -> None:
        self._n_bad += 1
        self._count("bad_payloads")
        when = time.time() if when is None else when
        if len(self.bad) < 1000:
            self.bad.append((when, topic, reason, payload))
        if self._n_bad <= LOG_FIRST_BAD or self._n_bad % 1000 == 0:
            log.warning("bad input #%d on %s: %s (%s)", self._n_bad, topic, reason, payload[:80])
        self._dirty = True

    def put_gap(self, start: float | None, end: float | None, reason: str) -> None:
        for r in self.units:
            self.gaps.append((r.name, start, end, None, reason))
        log.warning("source gap: %s", reason)
        self._dirty = True

    def _count(self, name: str, n: float = 1) -> None:
        self.counters[name] = self.counters.get(name, 0) + n

    # ------------------------------------------------------------------ processing
    def process(self) -> int:
        """Process every closed slot of every unit; commits right away after an event."""
        n_events, self._new_events = self._new_events, 0
        for r in self.units:
            if r.aligner.maybe_ready:  # (put_value closes slots as values come)
                before = len(r.out.samples)
                n = r.process_ready()
                if n:
                    self._event_units.append(r)
                    if self.timing:
                        self._stamp(r.out.events[-n:], None)
                n_events += n
                self._pending_samples += len(r.out.samples) - before
                r.touched = True
        if n_events or self._pending_samples >= self.max_batch:
            self.commit(urgent=bool(n_events))
        return n_events

    def commit_due(self) -> bool:
        return (
            self._pending_samples > 0 or self._dirty
        ) and time.monotonic() - self._last_commit >= self.live.commit_interval

    def commit(self, *, final: bool = False, urgent: bool = False) -> None:
        """Write everything produced since the last commit in one transaction.

        ``urgent`` (a commit for an event): only the units with new events and no new
        checkpoint, so that it is built at once; the other units go with the next regular
        commit.  With the writer thread running, the batch is handed over (the transaction
        follows, :mod:`arxfdi.live.writer`), otherwise committed here."""
        b = Batch()
        now_m = time.monotonic()
        # checkpoints are taken between queue items (take_checkpoints); in the commit itself
        # only on stop, or in every regular commit with checkpoint_interval = 0
        in_commit = final or (self.live.checkpoint_interval <= 0 and not urgent)
        n_samples = 0
        last_k, last_t = -1, None
        # only the units that received values or took a checkpoint have anything new; an
        # event's commit carries only the units with events (the others follow in the next)
        if final:
            units = self.units
        elif urgent:  # (in the units' order, as a scan of them would give)
            units = sorted({r for r in self._event_units if r.out.events}, key=lambda r: r.index)
        else:
            units = [r for r in self.units if r.touched or r.ck is not None]
        for r in units:
            a = r.aligner
            if a.t0 is not None:
                if r.written_t0 != a.t0:
                    b.meta[f"t0:{r.name}"] = a.t0
                if a.has_open or r.written_pending:  # open slots, or none any more
                    pend = a.pending()
                    b.meta[f"pending:{r.name}"] = {"slots": pend, "newest_ts": a.newest_ts()}
            b.events += r.out.events
            b.samples += r.out.samples
            b.trace += r.out.trace
            b.gaps += r.out.gaps
            n_samples += len(r.out.samples)
            if a.last_k >= 0 and (r.out.samples or r.out.events):
                b.units[r.name] = (a.last_k, a.time_of(a.last_k))
                b.subsystems.update(r.subsystem_state())
            ck, r.ck = r.ck, None
            if in_commit and a.last_k > max(r.checkpointed_k, -1 if ck is None else ck[0]):
                ck = (a.last_k, checkpoint_bytes(r.diag))
                r.checkpointed_at = now_m
            if ck is not None and ck[0] > r.checkpointed_k:
                b.units.setdefault(r.name, (a.last_k, a.time_of(a.last_k)))
                b.checkpoints[r.name] = ck[1]
                b.checkpoint_samples[r.name] = ck[0]
            seen = self._counts_seen.setdefault(r.name, {})
            for key, v in a.counts.items():
                if key == "values":
                    continue
                d = v - seen.get(key, 0)
                if d:
                    b.counters[key] = b.counters.get(key, 0) + d
            self._counts_seen[r.name] = dict(a.counts)
        if b.units:  # the newest sample this commit makes durable (also by a checkpoint)
            last_k, last_t = max(b.units.values(), key=lambda kt: kt[0])
        if n_samples:
            b.counters["samples"] = b.counters.get("samples", 0) + n_samples
        for k, v in self.counters.items():
            b.counters[k] = b.counters.get(k, 0) + v
        lag = self.source_lag()
        if lag is not None:
            b.gauges["source_lag_s"] = lag
        b.gaps += self.gaps
        b.bad_inputs = self.bad
        if b.empty() and not b.meta and not b.gaps and not b.checkpoints:
            self._last_commit = now_m
            return
        self._event_units = [r for r in self._event_units if r.out.events and r not in units]
        for r in units:  # what the store holds once this batch is written
            r.touched = False
            if f"t0:{r.name}" in b.meta:
                r.written_t0 = r.aligner.t0
            if f"pending:{r.name}" in b.meta:
                r.written_pending = bool(b.meta[f"pending:{r.name}"]["slots"])
            if r.name in b.checkpoints:
                r.checkpointed_k = b.checkpoint_samples[r.name]
            r.out = Produced()
        prune = None
        if final or (not urgent and now_m - self._last_prune >= PRUNE_INTERVAL):
            prune = self._prune_args()  # after this batch, so after its checkpoints
            self._last_prune = now_m
        self.counters = {}
        self.bad = []
        self.gaps = []
        self._pending_samples -= n_samples
        self._dirty = False
        if not urgent:
            self._last_commit = now_m
        self.total_events += len(b.events)
        info = {"samples": n_samples, "last_sample": last_k, "last_time": last_t,
                "checkpoint": bool(b.checkpoints)}  # fmt: skip
        if not urgent:  # every unit with new values is in it: the source may acknowledge
            info["ack"] = self._ack_seen
        job = Job(b, info, prune)
        if self._writer is not None:
            self._writer.submit(job)  # blocks only while the writer is MAX_PENDING behind
        else:
            job.handoff = time.time()
            write_jobs(self.store, [job], self._done)

    def _done(self, jobs: list[Job], merged: Batch, started: float, durable: float) -> None:
        """After the transaction of ``jobs`` is durable (the writer's thread, or this one):
        the source acknowledges what they hold (``[live] ack = "commit"``), events and the
        commit are announced."""
        acks = [j.info["ack"] for j in jobs if j.info.get("ack") is not None]
        release = getattr(self.source, "release", None)
        if acks and release is not None:
            release(max(acks))
        if self.timing:
            for j in jobs:
                for rec in j.batch.events:
                    if rec.timing is not None:
                        rec.timing.update(handoff=j.handoff, started=started, durable=durable)
        if self.on_event is not None:
            for rec in merged.events:
                self.on_event(rec)
        if self.on_commit is not None:
            last = max(jobs, key=lambda j: j.info["last_sample"]).info
            self.on_commit(
                {"samples": sum(j.info["samples"] for j in jobs),
                 "last_sample": last["last_sample"], "last_time": last["last_time"],
                 "events": len(merged.events),
                 "checkpoint": any(j.info["checkpoint"] for j in jobs),
                 "ms": (durable - started) * 1e3, "durable": durable}
            )  # fmt: skip

    def take_checkpoints(self, items: queue.Queue) -> int:
        """Checkpoint the units whose checkpoint is older than ``[live] checkpoint_interval``,
        oldest first, while no source item is waiting; with items waiting, only one that is
        overdue by another interval; at most :data:`CHECKPOINT_BUDGET` seconds of them in one
        call.  A checkpoint costs milliseconds (3 ms for the annealing subsystem): taken in the
        idle time between bursts, none delays a sample; the next commit stores it (at its own
        sample, ``Batch.checkpoint_samples``).  Returns how many."""
        ivl = self.live.checkpoint_interval
        now_m = time.monotonic()
        if ivl <= 0 or now_m < self._ck_scan_at:
            return 0  # every commit has them / none was due a moment ago
        if not items.empty():  # a burst: only one overdue twice, looked for now and then
            if now_m < self._ck_busy_scan_at:
                return 0
            self._ck_busy_scan_at = now_m + min(ivl / 10, 1.0)
        due = [
            r
            for r in self.units
            if now_m - r.checkpointed_at >= ivl
            and r.aligner.last_k > max(r.checkpointed_k, -1 if r.ck is None else r.ck[0])
        ]
        if not due:  # look again in a tenth of the interval (at most 1 s)
            self._ck_scan_at = now_m + min(ivl / 10, 1.0)
            return 0
        due.sort(key=lambda r: r.checkpointed_at)
        n = 0
        for r in due:
            if not items.empty() and (n or now_m - r.checkpointed_at < 2 * ivl):
                break
            if n and time.monotonic() - now_m >= CHECKPOINT_BUDGET:
                break  # the rest in the next idle moments
            r.ck = (r.aligner.last_k, checkpoint_bytes(r.diag))
            r.checkpointed_at = now_m
            n += 1
        if n:
            self._dirty = True  # the next regular commit stores them
        return n

    def _prune_args(self) -> tuple[float, dict[str, int]] | None:
        """What :meth:`Store.prune` deletes: rows older than ``retention`` before the newest
        sample, except what a restart from each unit's checkpoint needs."""
        times = [r.aligner.time_of(r.aligner.last_k) for r in self.units if r.aligner.last_k >= 0]
        if not times:
            return None
        before = max(times) - self.live.retention
        return before, {r.name: r.checkpointed_k for r in self.units}

    # ------------------------------------------------------------------ loop
    def run(self, items: queue.Queue, *, should_stop: Callable[[], bool]) -> None:
        """Take source items until ``eof`` or ``should_stop()``; commit; return once every
        commit is durable.  The commits go through a writer thread (``writer=True``); a failure
        of the store raises :class:`~arxfdi.live.writer.StoreWriterError`."""
        if self.use_writer:
            self._writer = StoreWriter(self.store, on_done=self._done).start()
        ok = False
        try:
            self._loop(items, should_stop)
            ok = True
        finally:
            w, self._writer = self._writer, None
            if w is not None:
                w.close(raise_error=ok)  # what was handed over is committed first

    def _loop(self, items: queue.Queue, should_stop: Callable[[], bool]) -> None:
        self._in_loop = True
        while True:
            if should_stop():
                break
            if self._writer is not None:
                self._writer.check()
            timeout = max(0.01, self.live.commit_interval - (time.monotonic() - self._last_commit))
            if self._rest is not None:  # the values after the last event's, first
                item, self._rest = self._rest, None
            else:
                try:
                    item = items.get(timeout=min(timeout, 0.2))
                except queue.Empty:
                    item = None
            eof = False
            n = 0
            while item is not None:
                if self.timing:
                    self._taken = time.time()
                eof = self.handle(item) or eof
                n += 1
                if n >= 5000 or eof or self._new_events:  # an event: commit it at once
                    break
                try:
                    item = items.get_nowait()
                except queue.Empty:
                    item = self._quiet_get(items)
            self.process()
            if eof:
                self.ended = True
                break
            # a regular commit once the burst is over (the source quiet: the loop above ran
            # out of items), or one interval overdue; not between the events of a burst, whose
            # own commits would wait behind its transaction in the writer
            over = item is None or time.monotonic() - self._last_commit >= (
                2 * self.live.commit_interval
            )
            if over and self.commit_due():
                self.commit()
            if self._rest is None:
                self.take_checkpoints(items)
        self._in_loop = False
        while self._rest is not None:  # (stopped right after an event)
            item, self._rest = self._rest, None
            self.handle(item)
        self.process()
        self.commit(final=True)

    def _quiet_get(self, items: queue.Queue) -> tuple | None:
        """The next item if one comes within :data:`QUIET` seconds: the rest of a burst is
        processed before a regular commit or a checkpoint (milliseconds of work at a hundred
        units) delays it; at most until the commit is one ``commit_interval`` overdue."""
        if time.monotonic() - self._last_commit >= 2 * self.live.commit_interval:
            return None
        try:
            return items.get(timeout=QUIET)
        except queue.Empty:
            return None

    def handle(self, item: tuple) -> bool:
        """Apply one source item; True for end of data."""
        kind = item[0]
        if kind == "vals":
            _, arrival, keys, times, values = item
            used = self.put_values(keys, times, values, arrival, stop_at_event=self._in_loop)
            if used < len(keys):  # an event: committed first, the rest next (Monitor._loop)
                self._rest = ("vals", arrival, keys[used:], times[used:], values[used:])
            return False
        if kind == "many":
            eof = False
            for it in item[1]:
                if it[0] == "v":
                    self.put_value(it[1], it[2], it[3], it[4])
                else:
                    eof = self.handle(it) or eof
            return eof
        if kind == "v":
            _, key, ts, value, arrival = item
            self.put_value(key, ts, value, arrival)
        elif kind == "vr":  # a value the source delivers again (MQTT DUP)
            _, key, ts, value, arrival = item
            self.put_value(key, ts, value, arrival, redelivered=True)
        elif kind == "vi":
            _, key, ts, value, arrival = item
            hit = self.route.get(key)
            if hit is not None and hit[0].aligner.t0 is None:
                self._count("initial_values_skipped")
            else:
                self.put_value(key, ts, value, arrival)
        elif kind == "bad":
            _, topic, reason, payload, when = item
            self.put_bad(topic, reason, payload, when)
        elif kind == "gap":
            _, start, end, reason = item
            self.put_gap(start, end, reason)
        elif kind == "count":
            self._count(item[1], item[2])
            self._dirty = True
        elif kind == "ack":  # the source's values up to this batch are in the units
            self._ack_seen = item[1]
        elif kind == "eof":
            return True
        return False
