"""The store writer thread (arxfdi.live.writer): group commit, back-pressure, stop, failure."""

from __future__ import annotations

import json
import queue
import sqlite3
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from test_live_monitor import faulty_frame, offline_events, stored_events, write_case

from arxfdi.live.config import load_monitor_config
from arxfdi.live.monitor import Monitor
from arxfdi.live.store import Batch, EventRecord, Store, merge_batches
from arxfdi.live.writer import Job, StoreWriter, StoreWriterError

UNITS = ("A", "B")


def _open(path) -> Store:
    s = Store.open(path)
    subsystem = {"output": "y", "inputs": ["u"], "signals": ["y", "u"], "parameter_names": []}
    s.register(
        [{"name": u, "kind": "subsystem", "signals": ["y", "u"]} for u in UNITS],
        [{"name": u, "unit": u, **subsystem} for u in UNITS],
        webhooks=["http://127.0.0.1:9/hook"],
    )
    return s


def _event(unit, id_, rev, k):
    return EventRecord(
        unit, k, 1000.0 + k,
        {"id": id_, "revision": rev, "output": "y", "detected_at": k - 3, "occurred_at": k - 5,
         "location": "u", "shape": "step", "magnitude": 1.0 + rev, "t_statistic": 8.0 - 3 * rev,
         "reported_at": k, "candidates": []},
    )  # fmt: skip


def _batches(rng, n=12):
    """A seeded run of commits of two units: samples, trace, events and their revisions,
    checkpoints at their own samples, counters, gauges, meta."""
    out, k = [], {u: 0 for u in UNITS}
    ids = dict.fromkeys(UNITS, 0)
    for _ in range(n):
        b = Batch()
        for u in UNITS:
            if rng.random() < 0.3:
                continue
            for _j in range(int(rng.integers(1, 4))):
                k[u] += 1
                b.samples.append((u, k[u], 1000.0 + k[u], 0, json.dumps([float(k[u]), 1.0])))
                b.trace.append((u, k[u], 1000.0 + k[u], 0.1, 0.2, float(rng.random()), 5.0))
            b.units[u] = (k[u], 1000.0 + k[u])
            b.subsystems[u] = {"samples": k[u], "theta": [float(rng.random()), 0.5]}
            if rng.random() < 0.4:
                b.events.append(_event(u, ids[u] // 2, ids[u] % 2, k[u]))
                ids[u] += 1
            if rng.random() < 0.5:
                b.checkpoints[u] = f"{u}@{k[u]}".encode()
            b.meta[f"pending:{u}"] = {"slots": [[k[u] + 1, [None, 1.0], [False, True]]]}
        b.counters = {"samples": len(b.samples), "late": int(rng.integers(3))}
        b.gauges = {"source_lag_s": float(rng.random())}
        out.append(b)
    return out


def _dump(path) -> dict:
    con = sqlite3.connect(path)
    try:
        q = {
            "events": "SELECT row_id, subsystem, sample, data FROM events ORDER BY row_id",
            "alarms": "SELECT * FROM alarms ORDER BY 1",
            "history": "SELECT row_id, alarm_id, from_state, to_state FROM alarm_history "
            "ORDER BY row_id",
            "outbox": "SELECT key, url FROM outbox ORDER BY 1, 2",
            "units": "SELECT name, last_sample, checkpoint, checkpoint_sample FROM units "
            "ORDER BY name",
            "subsystems": "SELECT name, theta, samples, last_sample FROM subsystems ORDER BY 1",
            "samples": "SELECT unit, sample, vals FROM samples ORDER BY 1, 2",
            "trace": "SELECT subsystem, sample, statistic FROM trace ORDER BY 1, 2",
            "counters": "SELECT name, value FROM counters ORDER BY 1",
            "meta": "SELECT key, value FROM meta WHERE key LIKE 'pending:%' ORDER BY 1",
        }
        return {name: con.execute(sql).fetchall() for name, sql in q.items()}
    finally:
        con.close()


def test_a_merged_batch_leaves_the_store_as_its_batches_one_by_one(tmp_path):
    batches = _batches(np.random.default_rng(7))
    groups = ((0, 5), (5, 6), (6, 12))  # three transactions of 5, 1 and 6 commits
    # a checkpoint followed by later samples of its unit in the same transaction
    assert any(
        u in batches[i].checkpoints and u in batches[j].units
        for lo, hi in groups
        for i in range(lo, hi)
        for j in range(i + 1, hi)
        for u in UNITS
    )
    one, merged = _open(tmp_path / "one.db"), _open(tmp_path / "merged.db")
    for b in batches:
        one.commit(b, now=100.0)
    for lo, hi in groups:
        merged.commit(merge_batches(batches[lo:hi]), now=100.0)
    one.close()
    merged.close()
    a, b = _dump(tmp_path / "one.db"), _dump(tmp_path / "merged.db")
    assert a["events"] and a["alarms"] and a["history"] and a["outbox"]
    for _name, _k, blob, at in b["units"]:  # each checkpoint at its own sample
        assert blob.decode().endswith(f"@{at}")
    assert a == b


def _locker(path):
    """Another connection holding SQLite's write lock: the writer's commit waits for it."""
    con = sqlite3.connect(path, isolation_level=None, timeout=30)
    con.execute("BEGIN IMMEDIATE")
    return con


def _wait(cond, what, timeout=60.0):
    done = threading.Event()
    for _ in range(int(timeout / 0.01)):
        if cond():
            return
        done.wait(0.01)
    raise AssertionError(f"timed out waiting for {what}")


def test_back_pressure_and_group_commit_while_the_store_is_busy(tmp_path):
    batches = _batches(np.random.default_rng(3), n=6)
    store = _open(tmp_path / "s.db")
    done_jobs: list[int] = []
    seen_by_reader: list[int] = []

    def on_done(jobs, merged, started, durable):
        done_jobs.extend(j.info["n"] for j in jobs)
        with Store.open(tmp_path / "s.db", readonly=True) as r:  # durable: another reader sees
            seen_by_reader.append(r.metrics()["samples"])

    w = StoreWriter(store, on_done=on_done, max_pending=2).start()
    lock = _locker(tmp_path / "s.db")
    try:
        w.submit(Job(batches[0], {"n": 0}))
        _wait(lambda: w.in_flight == 1, "the writer to start writing the first batch alone")
        w.submit(Job(batches[1], {"n": 1}))
        w.submit(Job(batches[2], {"n": 2}))  # the queue is full now
        blocked = threading.Event()
        returned = threading.Event()

        def fourth():
            blocked.set()
            w.submit(Job(batches[3], {"n": 3}))
            returned.set()

        t = threading.Thread(target=fourth)
        t.start()
        blocked.wait(30)
        assert not returned.wait(0.5)  # back-pressure: it waits for room
        assert done_jobs == []  # nothing is announced before it is durable
    finally:
        lock.execute("ROLLBACK")
        lock.close()
    t.join(60)
    assert returned.is_set()
    w.submit(Job(batches[4], {"n": 4}))
    w.close()
    assert done_jobs == [0, 1, 2, 3, 4]
    assert w.transactions < 5  # batches 1 and 2 waited together: one transaction
    total = sum(b.counters["samples"] for b in batches[:5])
    assert seen_by_reader[-1] == total
    store.close()


def test_stop_while_a_commit_is_pending_commits_it_first(tmp_path):
    batches = _batches(np.random.default_rng(5), n=3)
    store = _open(tmp_path / "s.db")
    w = StoreWriter(store).start()
    lock = _locker(tmp_path / "s.db")
    closed = threading.Event()
    try:
        for i, b in enumerate(batches):
            w.submit(Job(b, {"n": i}))
        t = threading.Thread(target=lambda: (w.close(), closed.set()))
        t.start()
        assert not closed.wait(0.5)  # close waits for the pending commits
    finally:
        lock.execute("ROLLBACK")
        lock.close()
    t.join(60)
    assert closed.is_set()
    assert store.metrics()["samples"] == sum(b.counters["samples"] for b in batches)
    store.close()


FAIL_AT = 600  # the store refuses samples from here on (a trigger: a real SQLite error)


def _failing_store(path):
    con = sqlite3.connect(path)
    con.execute(
        f"CREATE TRIGGER full BEFORE INSERT ON samples WHEN NEW.sample >= {FAIL_AT} "
        "BEGIN SELECT RAISE(ABORT, 'database or disk is full'); END"
    )
    con.commit()
    con.close()


def test_a_writer_failure_stops_the_monitor_with_a_clear_message(tmp_path):
    frame = faulty_frame()
    cfg_path = write_case(tmp_path, frame, {"commit_interval": 0.05})
    path = tmp_path / "s.db"
    cfg = load_monitor_config(cfg_path)
    with Store.open(path) as store:
        mon = Monitor(cfg, store)
        mon.resume()
        _failing_store(path)
        q: queue.Queue = queue.Queue()
        for row in frame.itertuples(index=False):
            for sig in ("T2", "T1", "T3", "df1", "df2"):
                q.put(("v", sig, float(row.time), float(getattr(row, sig)), None))
        # no eof: without the failure it would wait for more values until the deadline
        deadline = time.monotonic() + 300  # (the failure comes long before)
        with pytest.raises(StoreWriterError, match=r"s\.db: writing to the store failed .*full"):
            mon.run(q, should_stop=lambda: time.monotonic() > deadline)
    with Store.open(path, readonly=True) as s:  # as after the last commit that succeeded
        st = s.resume_state()["T2"]
        assert st["last_sample"] < FAIL_AT
        assert s.metrics()["samples"] == st["last_sample"] + 1
        assert s.integrity_check() == "ok"
    stored = stored_events(path)  # the events of the samples it holds: a prefix of offline's
    assert stored and stored == offline_events(tmp_path)[: len(stored)]


def test_the_cli_says_so_in_one_line(tmp_path):
    frame = faulty_frame()
    cfg_path = write_case(tmp_path, frame, {"commit_interval": 0.05})
    path = tmp_path / "s.db"
    Store.open(path).close()
    _failing_store(path)
    p = subprocess.run(
        [sys.executable, "-m", "arxfdi", "monitor", str(cfg_path), "--store", str(path),
         "--quiet"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert p.returncode != 0
    assert "Traceback" not in p.stderr
    assert "writing to the store failed (IntegrityError: database or disk is full)" in p.stderr
