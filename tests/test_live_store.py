"""The live store (arxfdi.live.store): the contract the web view builds on, on SQLite."""

from __future__ import annotations

import glob
import json
import os
import shutil
import sqlite3
import subprocess
import time

import pytest

from arxfdi.errors import ConfigError
from arxfdi.live import alarms as isa
from arxfdi.live.store import Batch, EventRecord, Store


def _event(id_, rev=0, *, shape="step", location="T3", t=8.0, magnitude=1.5):
    return {
        "id": id_,
        "revision": rev,
        "output": "T2",
        "detected_at": 100,
        "occurred_at": 98,
        "location": location,
        "shape": shape,
        "magnitude": magnitude,
        "t_statistic": t,
        "reported_at": 120,
        "candidates": [],
    }


def _pg_bin() -> str | None:
    found = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"))
    return os.path.dirname(found[-1]) if found else None


@pytest.fixture(scope="module")
def pg_server():
    """A PostgreSQL server of Debian's package on a free port of 127.0.0.1 (stopped after)."""
    from arxfdi.live.broker import free_port

    bindir = _pg_bin()
    if bindir is None:
        if os.environ.get("CI") == "true":
            raise RuntimeError("PostgreSQL is not installed: `make sysdeps` installs it (CI)")
        pytest.skip("PostgreSQL not installed (make sysdeps installs it)")
    import tempfile
    from pathlib import Path

    folder = Path(tempfile.mkdtemp(prefix="arxfdi-pg-"))  # postgres must reach it: not tmp_path
    as_user = ["runuser", "-u", "postgres", "--"] if os.geteuid() == 0 else []
    if as_user:
        shutil.chown(folder, "postgres")
    data, port = folder / "data", free_port()
    subprocess.run([*as_user, f"{bindir}/initdb", "-D", str(data), "-A", "trust", "-U", "arxfdi"],
                   check=True, capture_output=True)  # fmt: skip
    subprocess.run(
        [*as_user, f"{bindir}/pg_ctl", "-D", str(data), "-l", str(folder / "log"), "-w", "-o",
         f"-p {port} -k {folder} -h 127.0.0.1 -F", "start"],
        check=True, capture_output=True,
    )  # fmt: skip
    try:
        yield f"postgresql://arxfdi@127.0.0.1:{port}"
    finally:
        subprocess.run(
            [*as_user, f"{bindir}/pg_ctl", "-D", str(data), "-m", "fast", "-w", "stop"],
            capture_output=True,
        )
        shutil.rmtree(folder, ignore_errors=True)


_DB = iter(range(10**6))


@pytest.fixture(params=["sqlite", "postgresql"])
def where(request, tmp_path):
    """A new, empty store location: a SQLite file, or a new database on the server."""
    if request.param == "sqlite":
        return str(tmp_path / "s.db")
    import psycopg

    base = request.getfixturevalue("pg_server")
    name = f"t{os.getpid()}_{next(_DB)}_{int(time.time() * 1000) % 10**6}"
    with psycopg.connect(f"{base}/postgres", autocommit=True) as con:
        con.execute(f"CREATE DATABASE {name}")
    return f"{base}/{name}"


@pytest.fixture
def store(where):
    s = Store.open(where)
    s.register(
        [{"name": "T2", "kind": "subsystem", "signals": ["T2", "T1", "T3"]}],
        [
            {
                "name": "T2",
                "unit": "T2",
                "output": "T2",
                "inputs": ["T1", "T3"],
                "signals": ["T2", "T1", "T3"],
                "parameter_names": ["a1", "b1"],
            }
        ],
        webhooks=["http://127.0.0.1:9/hook"],
    )
    yield s
    s.close()


def test_sqlite_is_wal_with_full_sync(tmp_path):
    store = Store.open(tmp_path / "s.db")
    con = sqlite3.connect(tmp_path / "s.db")
    assert con.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    assert store._conn.execute("PRAGMA synchronous").fetchone()[0] == 2  # FULL
    assert store.integrity_check() == "ok"
    store.close()


def test_commit_events_alarms_outbox_in_one_transaction(store):
    b = Batch(
        units={"T2": (120, 1120.0)},
        checkpoints={"T2": b"ck"},
        samples=[("T2", 120, 1120.0, 0, json.dumps([1.0, 2.0, 3.0]))],
        trace=[("T2", 120, 1120.0, 0.1, 0.2, 3.0, 5.5)],
        events=[EventRecord("T2", 120, 1120.0, _event(0))],
        subsystems={"T2": {"theta": [0.5, 0.25], "noise_scale": 0.2, "samples": 121}},
        counters={"samples": 1},
    )
    last = store.commit(b, now=1000.0)
    evs = store.events()
    assert [(e["subsystem"], e["id"], e["revision"]) for e in evs] == [("T2", 0, 0)]
    assert evs[0]["sample_time"] == 1120.0 and evs[0]["committed_at"] == 1000.0
    assert evs[0]["magnitude"] == 1.5 and evs[0]["row_id"] == 1
    (alarm,) = store.alarms()
    assert alarm["alarm_id"] == "T2/0" and alarm["state"] == "active_unack"
    hist = store.alarm_history("T2/0")
    assert [(h["from_state"], h["to_state"]) for h in hist] == [("normal", "active_unack")]
    assert last == hist[-1]["row_id"] == 2
    keys = sorted(o["key"] for o in store.outbox())
    assert keys == ["alarm:T2/0/2/active_unack", "event:T2/0/0"]
    st = store.resume_state()["T2"]
    assert st["checkpoint"] == b"ck" and st["last_sample"] == 120
    assert store.unit_samples("T2", 119) == [(120, 1120.0, 0, [1.0, 2.0, 3.0])]
    (sub,) = store.subsystems()
    assert sub["parameters"] == {"a1": 0.5, "b1": 0.25} and sub["state"] == "active_unack"
    m = store.metrics()
    assert m["samples"] == 1 and m["events"] == 1 and m["alarms_by_state"]["active_unack"] == 1


def test_a_failed_commit_leaves_nothing(store):
    bad = Batch(
        units={"T2": (5, 5.0)},
        events=[EventRecord("T2", 5, 5.0, _event(0))],
        samples=[("T2", 5, 5.0, 0, "[1]"), ("T2", 5, 5.0, 0, "[1]")],  # duplicate key
    )
    with pytest.raises(Exception, match=r"(?i)unique|duplicate"):
        store.commit(bad)
    assert store.events() == [] and store.alarms() == [] and store.outbox() == []
    assert store.resume_state()["T2"]["last_sample"] is None
    assert store.last_row_id() == 0


def test_an_event_is_never_stored_twice(store):
    rec = EventRecord("T2", 120, 1.0, _event(0))
    store.commit(Batch(events=[rec]))
    store.commit(Batch(events=[rec, EventRecord("T2", 130, 2.0, _event(0, 1))]))
    assert [(e["id"], e["revision"]) for e in store.events()] == [(0, 0), (0, 1)]
    assert [e["revision"] for e in store.event("T2", 0)] == [0, 1]


def test_alarm_lifecycle_and_history(store):
    store.commit(Batch(events=[EventRecord("T2", 1, 1.0, _event(0))]), now=10.0)
    with pytest.raises(ConfigError, match="'T2/9' not found"):
        store.alarm_action("T2/9", "ack", user="ann")
    with pytest.raises(ConfigError, match="unknown; allowed"):
        store.alarm_action("T2/0", "silence", user="ann")
    a = store.alarm_action("T2/0", "ack", user="ann", comment="seen it", now=11.0)
    assert a["state"] == "active_ack"
    with pytest.raises(ConfigError, match="only active_unack or rtn_unack"):
        store.alarm_action("T2/0", "ack", user="ann")
    # a revision whose magnitude is no longer significant: returned to normal (acked: normal)
    store.commit(Batch(events=[EventRecord("T2", 2, 2.0, _event(0, 1, t=1.0))]), now=12.0)
    assert store.alarms()[0]["state"] == "normal"
    # significant again: active and unacknowledged again
    store.commit(Batch(events=[EventRecord("T2", 3, 3.0, _event(0, 2, t=9.0))]), now=13.0)
    assert store.alarms()[0]["state"] == "active_unack"
    a = store.alarm_action("T2/0", "shelve", user="bob", until=100.0, now=14.0)
    assert a["state"] == "shelved" and a["shelved_until"] == 100.0
    with pytest.raises(ConfigError, match="expiry in the future"):
        store.alarm_action("T2/0", "shelve", user="bob", until=5.0, now=14.0)
    store.commit(Batch(), now=101.0)  # the shelf expires: back to what it tracks
    assert store.alarms()[0]["state"] == "active_unack"
    store.alarm_action("T2/0", "out_of_service", user="bob", now=102.0)
    store.alarm_action("T2/0", "in_service", user="bob", now=103.0)
    hist = store.alarm_history("T2/0")
    assert [(h["to_state"], h["user"]) for h in hist] == [
        ("active_unack", "monitor"),
        ("active_ack", "ann"),
        ("normal", "monitor"),
        ("active_unack", "monitor"),
        ("shelved", "bob"),
        ("active_unack", "system"),
        ("out_of_service", "bob"),
        ("active_unack", "bob"),
    ]
    assert hist[1]["comment"] == "seen it" and hist[1]["time"] == 11.0
    # every history row has an outbox row with its own key
    keys = [o["key"] for o in store.outbox() if o["key"].startswith("alarm:")]
    assert len(keys) == len(set(keys)) == len(hist)


def test_outliers_and_paper_mode_are_momentary(store):
    store.commit(
        Batch(
            events=[
                EventRecord("T2", 1, 1.0, _event(0, shape="outlier")),
                EventRecord("T2", 2, 2.0, _event(1, shape="step"), paper_mode=True),
                EventRecord("T2", 3, 3.0, _event(2, shape="drift")),
            ]
        )
    )
    states = {a["alarm_id"]: a["state"] for a in store.alarms()}
    assert states == {"T2/0": "rtn_unack", "T2/1": "rtn_unack", "T2/2": "active_unack"}
    store.alarm_action("T2/0", "ack", user="ann")
    assert store.alarms(state="normal")[0]["alarm_id"] == "T2/0"
    assert [e["id"] for e in store.events(state="rtn_unack")] == [1]


def test_an_alarm_first_is_active_until_its_isolation_says_otherwise(store):
    """Alarm first (docs/events.md): revision 0 ``pending`` raises the alarm whatever shape its
    first samples suggest; the isolation (revision 1) decides: an outlier returns to normal, a
    withdrawn alarm too, a step stays active."""

    def ev(id_, rev, shape, isolation):
        return {**_event(id_, rev, shape=shape), "isolation": isolation}

    store.commit(
        Batch(
            events=[
                EventRecord("T2", 1, 1.0, ev(0, 0, "outlier", "pending")),
                EventRecord("T2", 1, 1.0, ev(1, 0, "drift", "pending")),
                EventRecord("T2", 1, 1.0, ev(2, 0, "outlier", "pending")),
            ]
        )
    )
    assert {a["alarm_id"]: a["state"] for a in store.alarms()} == {
        "T2/0": "active_unack", "T2/1": "active_unack", "T2/2": "active_unack",
    }  # fmt: skip
    store.commit(
        Batch(
            events=[
                EventRecord("T2", 2, 2.0, ev(0, 1, "outlier", "final")),
                EventRecord("T2", 2, 2.0, ev(1, 1, "step", "withdrawn")),
                EventRecord("T2", 2, 2.0, ev(2, 1, "step", "final")),
            ]
        )
    )
    assert {a["alarm_id"]: a["state"] for a in store.alarms()} == {
        "T2/0": "rtn_unack", "T2/1": "rtn_unack", "T2/2": "active_unack",
    }  # fmt: skip
    assert [e["isolation"] for e in store.event("T2", 1)] == ["pending", "withdrawn"]
    # the history says what happened at each change
    steps = [(h["to_state"], h["comment"]) for h in store.alarm_history("T2/0")]
    assert steps == [
        ("active_unack", "fault detected"),
        ("rtn_unack", "revision 1: returned to normal"),
    ]
    assert [h["comment"] for h in store.alarm_history("T2/2")] == ["fault detected"]


def test_an_alarm_raised_and_returned_at_once_says_both(store):
    store.commit(Batch(events=[EventRecord("T2", 1, 1.0, _event(0, shape="outlier"))]))
    steps = [(h["to_state"], h["comment"]) for h in store.alarm_history("T2/0")]
    assert steps == [("active_unack", "fault detected"), ("rtn_unack", "returned to normal")]


def test_changes_interleave_events_and_alarms_in_row_order(store):
    store.commit(Batch(events=[EventRecord("T2", 1, 1.0, _event(0))]))
    store.alarm_action("T2/0", "ack", user="ann")
    store.commit(Batch(events=[EventRecord("T2", 2, 2.0, _event(1, shape="outlier"))]))
    ch = store.changes(0)
    assert [c["row_id"] for c in ch] == list(range(1, len(ch) + 1))
    assert [c["kind"] for c in ch] == ["event", "alarm", "alarm", "event", "alarm", "alarm"]
    assert store.changes(3) == ch[3:]
    assert store.changes(0, limit=2) == ch[:2]


def test_recent_downsamples_to_a_min_max_envelope(store):
    n = 400
    samples = [("T2", k, 1000.0 + k, 0, json.dumps([float(k), 0.0, -float(k)])) for k in range(n)]
    trace = [("T2", k, 1000.0 + k, (-1.0) ** k * k, 0.2, float(k % 7), 5.0) for k in range(n)]
    store.commit(Batch(samples=samples, trace=trace))
    full = store.recent("T2", 1000.0, 1099.0, max_points=1000)
    assert len(full["time"]) == 100 and full["signals"]["T1"][:3] == [0.0, 0.0, 0.0]
    assert full["signals"]["T2"][:3] == [0.0, 1.0, 2.0] and full["sigma"][0] == 0.2
    env = store.recent("T2", 0.0, 1e9, max_points=100)
    assert len(env["time"]) == 100
    assert env["time"][0] == 1000.0 and env["time"][-1] == 1000.0 + n - 1
    assert min(v for v in env["residual"] if v is not None) == min(t[3] for t in trace)
    assert max(env["signals"]["T2"]) == n - 1 and min(env["signals"]["T3"]) == -(n - 1)
    with pytest.raises(ConfigError, match="subsystem 'nope' not found"):
        store.recent("nope", 0, 1)


def test_prune_keeps_what_a_restart_needs(store):
    samples = [("T2", k, float(k), 0, "[0,0,0]") for k in range(10)]
    trace = [("T2", k, float(k), 0.0, 0.1, 0.0, 5.0) for k in range(10)]
    store.commit(Batch(samples=samples, trace=trace))
    store.prune(8.0, keep_from={"T2": 3})
    assert [s[0] for s in store.unit_samples("T2", -1)] == list(range(3, 10))
    assert len(store.recent("T2", 0, 100)["time"]) == 2


def test_readonly_store_reads_but_never_writes(store, where, tmp_path):
    store.commit(Batch(events=[EventRecord("T2", 1, 1.0, _event(0))]))
    ro = Store.open(where, readonly=True)
    try:
        assert len(ro.events()) == 1
        with pytest.raises(ConfigError, match="read-only"):
            ro.alarm_action("T2/0", "ack", user="ann")
    finally:
        ro.close()
    with pytest.raises(ConfigError, match="store not found"):
        Store.open(tmp_path / "missing.db", readonly=True)
    (tmp_path / "junk.db").write_bytes(b"not a database at all" * 100)
    with pytest.raises(ConfigError, match="not an arxfdi store"):
        Store.open(tmp_path / "junk.db")


def test_kpis_floods_chattering_stale(store):
    evs = [EventRecord("T2", k, 100.0 + k, _event(k, shape="outlier")) for k in range(12)]
    store.commit(Batch(events=evs), now=0.0)
    k = store.alarm_kpis(now=200000.0)
    assert k["alarms"] == 12 and k["floods"] == 1 and k["max_per_10min"] == 12
    assert k["chattering"] == [{"subsystem": "T2", "location": "T3", "shape": "outlier"}]
    assert k["stale"] == []
    store.commit(Batch(events=[EventRecord("T2", 50, 5000.0, _event(50))]), now=0.0)
    assert store.alarm_kpis(now=200000.0)["stale"] == ["T2/50"]


def test_state_machine_rejects_what_isa_does_not_allow():
    f = isa.AlarmFlags()
    assert isa.state_of(f) == "normal"
    with pytest.raises(ConfigError, match="only active_unack or rtn_unack"):
        isa.apply_action(f, "ack", alarm_id="a", now=0.0)
    f = isa.apply_condition(f, True)
    assert isa.state_of(f) == "active_unack"
    f = isa.apply_condition(f, False)
    assert isa.state_of(f) == "rtn_unack"
    f = isa.apply_action(f, "ack", alarm_id="a", now=0.0)
    assert isa.state_of(f) == "normal"
    with pytest.raises(ConfigError, match="not shelved"):
        isa.apply_action(f, "unshelve", alarm_id="a", now=0.0)
    assert isa.condition_active({"shape": "step", "revision": 2, "t_statistic": "nan"})
    assert not isa.condition_active({"shape": "step", "status": "withdrawn", "revision": 1})
    assert isa.condition_active({"shape": "step", "revision": 1, "t_statistic": "inf"})
