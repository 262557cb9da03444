"""Calibration and replay: the offline decision equals a direct run for any threshold."""

from __future__ import annotations

import tomllib

import numpy as np
import pandas as pd
import pytest
import tomli_w
from typer.testing import CliRunner

from arxfdi import Diagnoser
from arxfdi.bench.scenarios import annealing_plant, fault_scenario
from arxfdi.cli import app
from arxfdi.errors import ConfigError
from arxfdi.io.config import load_config
from arxfdi.model.annealing import annealing_config, simulate_annealing
from arxfdi.tune.calibrate import (
    alarm_centres,
    calibrate,
    count_alarms,
    replay,
    segments_from_trace,
)


def _events_key(events):
    return [(e.detected_at, e.occurred_at, f"{e.location}/{e.shape}") for e in events]


@pytest.fixture(scope="module")
def faulty():
    p = annealing_plant(0.2)
    sc = fault_scenario(p, "T3", "step", 5.0, 1, root_seed=5, onset_range=(400, 400), tail=400)
    return p, sc


@pytest.mark.parametrize("method", ["robust", "fixed"])
@pytest.mark.parametrize("threshold", [3.5, 4.5, 5.0])
def test_replay_equals_a_direct_run(faulty, method, threshold):
    p, sc = faulty
    base = Diagnoser.from_config(p.config(method, threshold=6.0))
    trace = base.process(sc.y, sc.u, trace=True).trace
    direct = Diagnoser.from_config(p.config(method, threshold=threshold))
    events = direct.process(sc.y, sc.u, trace=False).events
    got = replay(base, trace, threshold)
    assert [(d.detected_at, d.occurred_at, lab) for d, lab in got] == _events_key(events)
    assert len(events) > 0
    for (d, _), ev in zip(got, events, strict=True):
        assert d.magnitude == pytest.approx(ev.magnitude, rel=1e-9, abs=1e-12)
        assert d.t_statistic == pytest.approx(ev.t_statistic, rel=1e-9)
    centres, maxabs, _ = segments_from_trace(trace)
    assert alarm_centres(centres, maxabs, threshold, base.m).tolist() == [
        e.detected_at for e in events
    ]


def test_replay_on_a_subset_equals_a_smaller_bank(faulty):
    p, sc = faulty
    base = Diagnoser.from_config(p.config("robust"))
    trace = base.process(sc.y, sc.u, trace=True).trace
    cfg = p.config("robust", threshold=4.0)
    cfg["faults"]["locations"] = ["T2", "T1", "T3", "df1", "df2"]  # the paper's N = 15
    small = Diagnoser.from_config(cfg)
    events = small.process(sc.y, sc.u, trace=False).events
    got = replay(base, trace, 4.0, labels=small.bank.labels)
    assert [(d.detected_at, d.occurred_at, lab) for d, lab in got] == _events_key(events)
    with pytest.raises(ConfigError, match="unknown signature"):
        replay(base, trace, 4.0, labels=["T9/step"])


def _brute_force(segments, m, target):
    """Walk the recorded values downwards while the rate stays within the target.

    The count only changes at recorded values (an alarm needs max|t| >= h), so when the rate at
    a value ``v`` exceeds the target, the smallest admissible threshold is just above ``v``.
    """
    n = sum(len(c) for c, _, _ in segments)
    values = np.unique(np.concatenate([a for _, a, _ in segments]))[::-1]
    best = np.nextafter(values[0], np.inf)  # above every value: no alarm
    for v in values:
        if 1e6 * count_alarms(segments, v, m) / n > target:
            return np.nextafter(v, np.inf)
        best = v
    return best


def test_calibration_threshold_may_lie_between_recorded_values():
    # alarms at 5 and 9; one alarm allowed: any h in (5, 9] gives one alarm, 5.001 is the answer
    a = np.zeros(100)
    a[10], a[50] = 5.0, 9.0
    cal = calibrate([(np.arange(100), a, False)], 1, 1e4)
    assert cal.threshold == 5.001 and cal.n_alarms == 1


def test_calibration_finds_the_smallest_threshold_within_the_target(rng):
    m = 3
    segs = []
    for _ in range(2):
        a = np.abs(rng.standard_t(6, size=2000))
        segs.append((np.arange(2000), a, False))
    for target in (100.0, 2000.0, 20000.0):
        cal = calibrate(segs, m, target)
        assert cal.rate_per_million <= target
        v = _brute_force(segs, m, target)
        assert v <= cal.threshold <= np.ceil(v * 1000) / 1000
        assert cal.n_monitored == 4000
        # the per-window exceedance rate bounds the alarm rate from above
        assert cal.exceedance_per_million >= cal.rate_per_million
        assert cal.rate_per_million <= 1e6 / (2 * m + 1)
    with pytest.raises(ConfigError, match="false alarms per million"):
        calibrate(segs, m, -1.0)


def test_cli_calibrate_writes_a_new_config_and_never_overwrites_silently(tmp_path):
    y, u = simulate_annealing(4000, sigma_e=0.2, rng=3)
    data = tmp_path / "train.csv"
    pd.DataFrame({"T2": y, "T1": u[:, 0], "T3": u[:, 1], "df1": u[:, 2], "df2": u[:, 3]}).to_csv(
        data, index=False
    )
    cfg = tmp_path / "plant.toml"
    cfg.write_text(tomli_w.dumps(annealing_config(sigma1=0.2)), encoding="utf-8")
    original = cfg.read_text(encoding="utf-8")
    runner = CliRunner()
    args = ["calibrate", str(data), "--config", str(cfg), "--false-alarms-per-million", "2000"]
    res = runner.invoke(app, args)
    assert res.exit_code == 2 and "already exists" in res.output
    new = tmp_path / "calibrated.toml"
    res = runner.invoke(app, [*args, "--out", str(new)])
    assert res.exit_code == 0, res.output
    assert cfg.read_text(encoding="utf-8") == original
    threshold = tomllib.loads(new.read_text(encoding="utf-8"))["detection"]["threshold"]
    assert f"threshold = {threshold:g}" in res.output
    assert load_config(new).detection.threshold == threshold
    # the written threshold gives at most the target on the training data
    diag = Diagnoser.from_config(new)
    run = diag.process(y, u, trace=False)
    monitored = 4000 - 2 - 100 - 2 * diag.m
    assert 1e6 * len(run.events) / monitored <= 2000
    res = runner.invoke(app, [*args, "--out", str(new)])
    assert res.exit_code == 2 and "--force" in res.output
    res = runner.invoke(app, [*args, "--out", str(new), "--force"])
    assert res.exit_code == 0
    bad = runner.invoke(app, [*args[:-1], "-5", "--out", str(tmp_path / "x.toml")])
    assert bad.exit_code == 2 and "false alarms per million" in bad.output


def test_calibrate_default_mode_runs_the_real_decision(tmp_path):
    """The default mode cannot be replayed from a trace: each threshold is a full run."""
    from arxfdi.io.timebase import load_run_data
    from arxfdi.tune.calibrate import calibrate_default_run

    y, u = simulate_annealing(6000, sigma_e=0.2, rng=8)
    data = tmp_path / "train.csv"
    pd.DataFrame({"T2": y, "T1": u[:, 0], "T3": u[:, 1], "df1": u[:, 2], "df2": u[:, 3]}).to_csv(
        data, index=False
    )
    cfg = annealing_config(sigma1=0.2)
    cfg["detection"] = {"mode": "default", "half_window": 10, "warmup": 100}
    diag = Diagnoser.from_config(cfg)
    run = load_run_data(data, diag)
    # a generous target (1000 per 1e6 = 6 alarms here) makes the threshold bite
    cal = calibrate_default_run(diag.config, run, 1000.0)
    assert cal.n_alarms <= 6 and np.isnan(cal.exceedance_per_million)
    below = cal.threshold - 0.01
    det = diag.config.detection.model_copy(update={"threshold": below})
    more = Diagnoser(diag.config.model_copy(update={"detection": det})).process_run(run).events
    assert len([e for e in more if e.revision == 0]) > 6 or below < 2.0
    # Bonferroni over the 25 statistics per sample is conservative: calibration finds less
    from arxfdi.engine.default import default_threshold

    assert cal.threshold < default_threshold(1000.0, 25)


def test_calibrate_keeps_the_derived_threshold_when_no_window_is_testable(tmp_path):
    """A missing sample every few rows leaves no complete window: nothing to count or fit, so
    the derived threshold stays (counting would have picked one below it)."""
    from arxfdi.io.timebase import load_run_data
    from arxfdi.tune.calibrate import calibrate_default_run

    y, u = simulate_annealing(3000, sigma_e=0.2, rng=9)
    df = pd.DataFrame({"T2": y, "T1": u[:, 0], "T3": u[:, 1], "df1": u[:, 2], "df2": u[:, 3]})
    df.insert(0, "time", np.floor(np.arange(len(df)) * 1.08))  # 1.08 s stamped in whole seconds
    data = tmp_path / "train.csv"
    df.to_csv(data, index=False)
    cfg = annealing_config(sigma1=0.2)
    cfg["detection"] = {"mode": "default", "half_window": 10, "warmup": 100}
    cfg["data"] = {"time": "time", "consecutive": False}  # read on the time grid
    diag = Diagnoser.from_config(cfg)
    run = load_run_data(data, diag)
    assert any("samples can be tested" in m for m in run.messages)
    cal = calibrate_default_run(diag.config, run, 1.0)
    assert cal.method == "derived" and cal.threshold >= cal.derived > 4.0
