"""``arxfdi calibrate`` on a plant configuration: the fusion's scan threshold (issue 15: plant
configs commissioned like single subsystems), and the target a config states as the default."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import tomli_w
from typer.testing import CliRunner

from arxfdi.cli import app
from arxfdi.io.config import config_to_toml, load_config
from arxfdi.model.line import line_config, simulate_line
from arxfdi.plant.config import load_plant_config
from arxfdi.plant.diagnoser import PlantDiagnoser
from arxfdi.tune.calibrate import MIN_EXPECTED, calibrate_plant_run

runner = CliRunner()


def _first_reports(config, X: np.ndarray, h: float) -> int:
    fus = config.fusion.model_copy(update={"threshold": float(h)})
    diag = PlantDiagnoser(config.model_copy(update={"fusion": fus}))
    return sum(1 for e in diag.process(X, trace=False).events if e.revision == 0)


@pytest.fixture(scope="module")
def plant():
    cfg = load_plant_config(line_config(3, warmup=50))
    X, _ = simulate_line(6000, n_zones=3, sigma_e=0.2, rng=5)
    return cfg, X


def test_counted_plant_threshold_is_the_smallest_within_the_target(plant, tmp_path):
    cfg, X = plant
    K = len(cfg.subsystems)
    pd.DataFrame(X.to_numpy(), columns=X.columns).to_csv(tmp_path / "train.csv", index=False)
    start = tmp_path / "plant.toml"
    start.write_text(tomli_w.dumps(line_config(3, warmup=50)))
    out = tmp_path / "cal.toml"
    res = runner.invoke(
        app,
        ["calibrate", str(tmp_path / "train.csv"), "-c", str(start),
         "--false-alarms-per-million", "400", "--out", str(out)],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    cal_cfg = load_plant_config(out)
    h = cal_cfg.fusion.threshold
    assert cal_cfg.fusion.false_alarms_per_million == 400.0
    assert "[fusion] threshold" in out.read_text().splitlines()[0]
    assert "counted" in res.output
    # within the target per subsystem: K * 400 per 1e6 plant samples on what was scanned
    quiet = PlantDiagnoser(
        cfg.model_copy(update={"fusion": cfg.fusion.model_copy(update={"threshold": 1e6})})
    )
    n_scan = int(np.isfinite(quiet.process(X.to_numpy()).trace["stat"]).sum())
    budget = K * 400.0 * n_scan / 1e6
    assert budget >= MIN_EXPECTED  # the counting regime, as the output says
    data = X.to_numpy()
    assert _first_reports(cfg, data, h) <= budget
    assert _first_reports(cfg, data, h - 0.01) > budget  # the smallest (to the bisection's step)


def test_short_plant_data_never_go_below_the_derived_threshold(plant):
    cfg, X = plant
    from arxfdi.io.timebase import RunData, frame_timebase

    short = X.iloc[:800].reset_index(drop=True)
    tb = frame_timebase(short, cfg.data, "short")
    run = RunData(short, short.to_numpy(), np.empty((len(short), 0)), tb)
    cal = calibrate_plant_run(cfg, run, 1.0)
    derived = PlantDiagnoser(cfg).threshold  # the config's target is 1 per 1e6 too
    assert cal.derived == pytest.approx(derived)
    assert cal.threshold >= derived - 1e-3
    assert cal.method in ("extrapolated", "derived", "count")
    assert cal.n_monitored % len(cfg.subsystems) == 0  # subsystem samples
    assert any("derived threshold for this target" in line for line in cal.summary_lines())


def test_calibrate_defaults_to_the_configs_target(tmp_path):
    rng = np.random.default_rng(3)
    n = 3000
    u = rng.standard_normal(n)
    y = np.zeros(n)
    e = 0.1 * rng.standard_normal(n)
    for t in range(1, n):
        y[t] = 0.7 * y[t - 1] + 0.5 * u[t - 1] + e[t]
    pd.DataFrame({"y": y, "u": u}).to_csv(tmp_path / "train.csv", index=False)
    cfg = tmp_path / "model.toml"
    raw = {
        "model": {"output": "y", "na": 1, "inputs": [{"name": "u", "nb": 1, "delay": 1}]},
        "identification": {"sigma1": 0.1, "theta": [0.7, 0.5]},
        "detection": {"false_alarms_per_million": 2000.0},
    }
    cfg.write_text(config_to_toml(load_config(raw)))
    res = runner.invoke(
        app, ["calibrate", str(tmp_path / "train.csv"), "-c", str(cfg), "--out",
              str(tmp_path / "cal.toml")],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "target: 2000 false alarms per 1e6 samples (the config's)" in res.output
    out = load_config(tmp_path / "cal.toml")
    assert out.detection.false_alarms_per_million == 2000.0
    assert "target 2000" in (tmp_path / "cal.toml").read_text().splitlines()[0]


def test_an_invalid_config_is_named_before_the_output_file(tmp_path):
    cfg = tmp_path / "model.toml"
    cfg.write_text(
        '[model]\noutput = "y"\nna = 1\ninputs = [{ name = "u", nb = 1 }]\n'
        '[detection]\nthreshold = "high"\n'
    )
    pd.DataFrame({"y": np.zeros(50), "u": np.zeros(50)}).to_csv(tmp_path / "d.csv", index=False)
    res = runner.invoke(app, ["calibrate", str(tmp_path / "d.csv"), "-c", str(cfg)])
    assert res.exit_code != 0
    assert "detection.threshold" in res.output and "already exists" not in res.output
    assert "Traceback" not in res.output
