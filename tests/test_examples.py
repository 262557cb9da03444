"""The scripts in examples/ run as they are and say what they claim."""

import subprocess
import sys

from conftest import REPO


def _run(name: str) -> str:
    proc = subprocess.run(
        [sys.executable, str(REPO / "examples" / name)], capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def test_streaming_example():
    out = _run("streaming.py")
    assert "fault 0 rev 0: T3/step from 800" in out
    assert "candidates: T3/step" in out


def test_custom_shape_example():
    out = _run("custom_shape.py")
    assert "first event: noise/temporary at 900" in out
