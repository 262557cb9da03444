"""What the documentation shows holds when a reader runs it (docs/events.md, README.md)."""

from __future__ import annotations

import contextlib
import io
import json
import math
import re

import numpy as np
import pandas as pd
import pytest
import tomli_w
from conftest import REPO
from typer.testing import CliRunner

from arxfdi.cli import app
from arxfdi.live.service import run_monitor
from arxfdi.model.annealing import ANNEALING_STRUCTURE as S
from arxfdi.model.annealing import annealing_config, simulate_annealing
from arxfdi.model.faults import inject_fault

EVENT_KEYS = {
    "id", "revision", "output", "detected_at", "occurred_at", "location", "shape", "magnitude",
    "t_statistic", "reported_at", "candidates", "isolation",
}  # fmt: skip
TIME_KEYS = {"detected_time", "occurred_time", "reported_time"}
STORE_KEYS = {"row_id", "subsystem", "sample", "sample_time", "committed_at", "alarm_state"}


def _blocks(page: str, lang: str) -> list[str]:
    text = (REPO / "docs" / page).read_text()
    return re.findall(rf"^```{lang}\n(.*?)^```", text, flags=re.S | re.M)


def _close(a, b) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_close(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return len(a) == len(b) and all(_close(x, y) for x, y in zip(a, b, strict=True))
    if isinstance(a, float):
        return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)
    return a == b


def test_events_md_example_prints_the_json_shown():
    """docs/events.md: "This is the output of the script below, not typed in"."""
    (script,) = _blocks("events.md", "python")
    (shown,) = _blocks("events.md", "json")
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(script, "docs/events.md", "exec"), {})
    dec = json.JSONDecoder()

    def parse(text):
        objs, i, text = [], 0, text.strip()
        while i < len(text):
            obj, i = dec.raw_decode(text, i)
            objs.append(obj)
            while i < len(text) and text[i].isspace():
                i += 1
        return objs

    got, want = parse(out.getvalue()), parse(shown)
    assert len(want) == 2 and [e["isolation"] for e in want] == ["pending", "final"]
    assert _close(got, want)
    assert set(got[0]) == EVENT_KEYS


def test_store_events_carry_the_keys_events_md_lists(tmp_path):
    """docs/events.md: a live store's events (``arxfdi events --json``) are the file's events
    with row_id, subsystem, sample (= reported_at), sample_time, committed_at, alarm_state."""
    y, u = simulate_annealing(900, sigma_e=0.2, rng=11)
    y, u = inject_fault(S, y, u, location="T3", shape="step", onset=500, omega=2.0)
    frame = pd.DataFrame(np.column_stack([y, u]), columns=[S.output, *S.input_names])
    frame.insert(0, "time", 1000.0 + np.arange(len(y)))
    frame.to_csv(tmp_path / "data.csv", index=False)
    cfg = annealing_config(sigma1=0.2)
    cfg["detection"] = {"mode": "default", "half_window": 10, "warmup": 100}
    cfg["data"] = {"time": "time", "period": 1.0}
    (tmp_path / "offline.toml").write_text(tomli_w.dumps(cfg))
    cfg["live"] = {"source": "replay", "file": "data.csv", "speed": 0.0}
    (tmp_path / "live.toml").write_text(tomli_w.dumps(cfg))
    run_monitor(tmp_path / "live.toml", str(tmp_path / "s.db"), print_event=None,
                install_signals=False)  # fmt: skip
    runner = CliRunner()
    res = runner.invoke(app, ["events", "--store", str(tmp_path / "s.db"), "--json"])
    assert res.exit_code == 0, res.output
    stored = [json.loads(line) for line in res.stdout.splitlines() if line.strip()]
    res = runner.invoke(app, ["diagnose", str(tmp_path / "data.csv"), "--config",
                              str(tmp_path / "offline.toml"), "--events",
                              str(tmp_path / "e.jsonl")])  # fmt: skip
    assert res.exit_code == 0, res.output
    written = [json.loads(x) for x in (tmp_path / "e.jsonl").read_text().splitlines()]
    assert len(stored) == len(written) >= 2
    for s, w in zip(stored, written, strict=True):
        assert set(s) == EVENT_KEYS | TIME_KEYS | STORE_KEYS
        assert set(w) == EVENT_KEYS | TIME_KEYS
        assert {k: s[k] for k in set(w)} == w
        assert s["sample"] == s["reported_at"]
        assert s["sample_time"] == pytest.approx(1000.0 + s["reported_at"])
        assert s["subsystem"] == "T2"
    assert [s["row_id"] for s in stored] == sorted(s["row_id"] for s in stored)
