"""The fleet runner killed with SIGKILL: `arxfdi fleet diagnose --workers 2` is killed three
times in the middle of a run (after a new checkpoint was committed), its worker processes end
with it, and running the same command again gives the serial result (events and final
checkpoints, byte for byte), no event twice (docs/fleet.md).  Every process a cycle starts
is stopped by pid before the next."""

from __future__ import annotations

import contextlib
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import psutil
from test_fleet_segment import write_fleet

from arxfdi.fleet import diagnose_serial, read_events
from arxfdi.fleet.store import Store

LOOPS, ROWS = 8, 8000  # 8 loops cut into pieces of 700 rows: about 100 commits per run
TIMEOUT = 300.0  # seconds for one fleet run on a loaded 2-core machine


def _checkpoints(out: Path) -> int:
    root = out / "checkpoints"
    return len(list(root.rglob("*.npz"))) if root.exists() else 0


def _stop(proc: subprocess.Popen, kids: list[psutil.Process]) -> None:
    with contextlib.suppress(ProcessLookupError):
        os.kill(proc.pid, signal.SIGKILL)
    proc.wait(30)
    for k in kids:
        with contextlib.suppress(psutil.NoSuchProcess):
            k.kill()
            k.wait(10)


def test_runner_killed_three_times_then_rerun_equals_serial(tmp_path):
    data, configs = write_fleet(tmp_path, LOOPS, ROWS)
    expected, kept = diagnose_serial(data, configs, keep=True)
    final = tmp_path / "serial-final"
    for name, (diag, state, _) in kept.items():
        Store(final).write_checkpoint(name, diag, state)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "arxfdi", "fleet", "diagnose", str(data), "--config",
           str(configs), "--out", str(out), "--workers", "2", "--unit-seconds", "0.004",
           "--max-rows", "700"]  # fmt: skip
    rng = random.Random(7)
    killed_mid_run = 0
    for _ in range(3):
        before = _checkpoints(out)
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        kids: list[psutil.Process] = []
        try:
            deadline = time.monotonic() + TIMEOUT
            while proc.poll() is None and time.monotonic() < deadline:
                with contextlib.suppress(psutil.NoSuchProcess):
                    kids = psutil.Process(proc.pid).children(recursive=True) or kids
                if _checkpoints(out) > before:
                    break
                time.sleep(0.01)
            time.sleep(rng.uniform(0.0, 0.3))
            finished = proc.poll() is not None
            if not finished:
                os.kill(proc.pid, signal.SIGKILL)
                proc.wait(30)
                killed_mid_run += 1
                # the workers and their nannies end with the runner (no orphans left behind)
                end = time.monotonic() + 30
                while any(k.is_running() and k.status() != psutil.STATUS_ZOMBIE for k in kids):
                    assert time.monotonic() < end, "a worker outlived the killed runner"
                    time.sleep(0.1)
        finally:
            _stop(proc, kids)
    assert killed_mid_run >= 1
    committed = sum(Store(out).newest(f"L{i:04d}") for i in range(LOOPS))
    assert committed < LOOPS * ROWS  # something was left to resume
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=TIMEOUT)
    assert res.returncode == 0, res.stderr[-2000:]
    got = read_events(out)
    pd.testing.assert_frame_equal(got, expected)
    assert not got.duplicated(["loop", "id", "revision"]).any()
    for name in kept:  # and every loop's final state, byte for byte
        assert (
            Store(out).final_checkpoint(name).read_bytes()
            == Store(final).final_checkpoint(name).read_bytes()
        )
