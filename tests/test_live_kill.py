"""kill -9 of ``arxfdi monitor`` at random instants: the store ends exactly as an uninterrupted
offline diagnosis of the same data, with no event twice and a sound SQLite file."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from test_live_monitor import (
    assert_store_consistent,
    faulty_frame,
    offline_events,
    stored_events,
    write_case,
)

from arxfdi.live.store import Store

pytestmark = pytest.mark.slow

KILLS = 20


def _monitor(cfg, store, log):
    return subprocess.Popen(
        [sys.executable, "-m", "arxfdi", "monitor", str(cfg), "--store", str(store),
         "--commits", "--quiet"],
        stdout=subprocess.PIPE,
        stderr=log,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )  # fmt: skip


def test_kill_9_at_random_instants_leaves_exactly_the_offline_events(tmp_path):
    rng = np.random.default_rng(20261217)
    whole = faulty_frame(n=3000)
    shown = 1500  # rows in the replayed file; more are appended if it ends before the 20th kill
    frame = whole.iloc[:shown]
    # about 8 samples per commit, a checkpoint every few commits: restarts re-run samples
    cfg = write_case(
        tmp_path, frame, {"speed": 400.0, "commit_interval": 0.02, "checkpoint_interval": 0.1}
    )
    store = tmp_path / "s.db"
    kills, cycles = 0, 0
    log = open(tmp_path / "monitor.log", "ab")
    try:
        while kills < KILLS and cycles < 4 * KILLS:
            cycles += 1
            p = _monitor(cfg, store, log)
            try:
                target = int(rng.integers(1, 6))
                seen = 0
                for line in p.stdout:
                    if line.startswith(b"commit "):
                        seen += 1
                        if seen >= target:
                            break
                if p.poll() is None:
                    time.sleep(float(rng.uniform(0.0, 0.03)))  # anywhere, even mid-commit
                    os.kill(p.pid, signal.SIGKILL)
                    kills += 1
                p.wait(timeout=60)
                assert p.returncode in (0, -signal.SIGKILL), (tmp_path / "monitor.log").read_text()
                if p.returncode == 0:  # the file was played to its end before the kill (a
                    # loaded machine reads the handshake late): the stream goes on, as a live
                    # one would, with the next rows of the same simulation
                    if shown == len(whole):
                        break
                    shown = min(len(whole), shown + 300)
                    frame = whole.iloc[:shown]
                    frame.to_csv(tmp_path / "data.csv", index=False)
            finally:
                if p.poll() is None:
                    p.kill()
                    p.wait(timeout=30)
                p.stdout.close()
        assert kills >= KILLS
        final = _monitor(cfg, store, log)  # the last run plays the rest of the file
        final.communicate(timeout=300)
        assert final.returncode == 0, (tmp_path / "monitor.log").read_text()
    finally:
        log.close()
    assert stored_events(store) == offline_events(tmp_path)
    assert assert_store_consistent(store) == len(frame)
    with Store.open(store, readonly=True) as s:
        m = s.metrics()
    assert m["missing"] == 0 and m["gaps"] == 0 and m["samples"] == len(frame)
