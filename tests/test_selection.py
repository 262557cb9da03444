"""Structure selection (arxfdi.tune.identify) and the ``arxfdi identify`` command."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from arxfdi.cli import app
from arxfdi.errors import ConfigError, DataError
from arxfdi.io.config import load_config
from arxfdi.model.simulate import random_stable_structure, simulate
from arxfdi.model.structure import ARXStructure, InputSpec
from arxfdi.tune.identify import (
    fit_arx,
    free_run,
    information_criterion,
    ljung_box,
    nrmse_fit,
    select_structure,
)


def _plant(seed: int, p: int, n: int = 2000, sigma: float = 0.1):
    s, th = random_stable_structure(seed, p=p)
    rng = np.random.default_rng(seed + 100)
    u = rng.normal(size=(n, s.p))
    y, e = simulate(s, th, u, sigma_e=sigma, rng=rng)
    return s, th, y, u, e


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_bic_recovers_true_orders_and_delays_full_grid(seed):
    s, th, y, u, _ = _plant(seed, p=2)
    r = select_structure(y, u, output="y", inputs=list(s.input_names), criterion="bic")
    assert r.search == "full"
    assert r.structure == s
    np.testing.assert_allclose(r.theta, th, atol=0.05)
    assert abs(r.sigma_e - 0.1) < 0.01
    assert r.white
    assert r.fit_one_step > 80.0


def test_coordinate_search_for_three_inputs_recovers_structure():
    s = ARXStructure("y", 2, [InputSpec("a", 2, 1), InputSpec("b", 1, 0), InputSpec("c", 3, 2)])
    th = np.array([1.2, -0.5, 1.0, 0.5, -0.8, 0.6, 0.4, 0.3])
    rng = np.random.default_rng(7)
    u = rng.normal(size=(3000, 3))
    y, _ = simulate(s, th, u, sigma_e=0.1, rng=rng)
    start = ARXStructure("y", 1, [InputSpec(n, 1, 1) for n in "abc"])
    r = select_structure(y, u, output="y", inputs=["a", "b", "c"], start=start)
    assert r.search == "coordinate"
    # bounded: fewer fits than the full grid (5 * 16^3)
    assert r.n_evaluated < r.grid["full_size"]
    assert r.structure == s


def test_candidates_share_the_common_sample():
    _s, _, y, u, _ = _plant(1, p=1, n=600)
    r = select_structure(y, u, output="y", inputs=["u1"], max_order=3, max_delay=2)
    lag = max(3, 2 + 3 - 1)
    assert r.n_rows == 600 - lag
    assert r.first_row == lag
    # every candidate's criterion is recomputable from its RSS with the same N
    for c in r.candidates[:20]:
        assert c.criterion == pytest.approx(information_criterion(c.rss, r.n_rows, c.k, "bic"))
    # the chosen model's RSS equals a direct least-squares fit on those rows
    rows = np.arange(lag, 600)
    _, e = fit_arx(r.structure, y, u, rows)
    assert float(e @ e) == pytest.approx(r.candidates[0].rss, rel=1e-8)


def test_aic_never_picks_fewer_parameters_than_bic():
    _s, _, y, u, _ = _plant(3, p=1, n=400, sigma=0.5)
    ks = {
        c: select_structure(y, u, output="y", inputs=["u1"], criterion=c).structure.n_params
        for c in ("aic", "bic", "fpe")
    }
    assert ks["aic"] >= ks["bic"]  # ln(400) > 2: BIC penalises more


def test_underfitted_model_fails_whiteness():
    s = ARXStructure("y", 2, [InputSpec("u1", 1, 1)])
    th = np.array([1.5, -0.7, 1.0])
    rng = np.random.default_rng(3)
    u = rng.normal(size=(2000, 1))
    y, e = simulate(s, th, u, sigma_e=0.1, rng=rng)
    _, _, p_true = ljung_box(e)
    assert p_true > 0.01
    r = select_structure(y, u, output="y", inputs=["u1"], max_order=1, max_delay=1)
    assert r.structure.na == 1
    assert not r.white


def test_ljung_box_matches_formula_and_rejects_ar1():
    rng = np.random.default_rng(11)
    e = rng.normal(size=500)
    q, h, p = ljung_box(e, 10)
    d = e - e.mean()
    r = [d[:-k] @ d[k:] / (d @ d) for k in range(1, 11)]
    q_ref = 500 * 502 * sum(rk**2 / (500 - k) for k, rk in enumerate(r, start=1))
    assert q == pytest.approx(q_ref)
    assert h == 10 and 0.0 < p <= 1.0
    ar = np.zeros(500)
    for t in range(1, 500):
        ar[t] = 0.6 * ar[t - 1] + e[t]
    assert ljung_box(ar, 10)[2] < 1e-6


def test_nrmse_fit_definition_and_free_run():
    y = np.array([0.0, 1.0, 2.0, 3.0])
    assert nrmse_fit(y, y) == 100.0
    assert nrmse_fit(y, np.full(4, y.mean())) == pytest.approx(0.0)
    assert nrmse_fit(y, np.array([0.0, np.inf, 2.0, 3.0])) == -math.inf
    # noise-free data: the free run reproduces the output exactly
    s = ARXStructure("y", 1, [InputSpec("u1", 1, 1)])
    th = np.array([0.8, 0.5])
    u = np.random.default_rng(0).normal(size=(200, 1))
    yy, _ = simulate(s, th, u, sigma_e=0.0)
    sim = free_run(s, th, yy, u)
    assert np.isnan(sim[0])
    np.testing.assert_allclose(sim[1:], yy[1:], atol=1e-12)


def test_missing_values_break_regressors():
    _s, _, y, u, _ = _plant(2, p=1, n=800)
    y = y.copy()
    y[400] = np.nan
    r = select_structure(y, u, output="y", inputs=["u1"], max_order=2, max_delay=1)
    lag = 2
    # rows 400..402 need y(400): excluded, as are the first `lag` rows
    assert r.n_rows == 800 - lag - (lag + 1)


def test_bad_arguments_raise_named_errors():
    _s, _, y, u, _ = _plant(0, p=1, n=300)
    with pytest.raises(ConfigError, match=r"criterion 'hqc'.*allowed"):
        select_structure(y, u, output="y", inputs=["u1"], criterion="hqc")
    with pytest.raises(ConfigError, match="max_order"):
        select_structure(y, u, output="y", inputs=["u1"], max_order=0)
    with pytest.raises(DataError, match="rows have a complete regressor"):
        select_structure(y[:20], u[:20], output="y", inputs=["u1"])


def test_mean_offset_is_reported():
    _s, _, y, u, _ = _plant(0, p=1, n=500)
    r = select_structure(y + 50.0, u, output="y", inputs=["u1"])
    assert any("no constant term" in m for m in r.messages)


def test_to_config_round_trip_keeps_other_sections():
    s, _th, y, u, _ = _plant(1, p=2)
    base = {
        "model": {
            "output": "y", "na": 1, "inputs": [{"name": "u1", "nb": 1}, {"name": "u2", "nb": 1}]
        },
        "detection": {"threshold": 7.5, "half_window": 8},
    }  # fmt: skip
    r = select_structure(y, u, output="y", inputs=["u1", "u2"])
    cfg = r.to_config(base)
    assert cfg.detection.threshold == 7.5 and cfg.detection.half_window == 8
    assert cfg.model.na == s.na
    assert cfg.identification.sigma1 == pytest.approx(r.sigma_e)
    np.testing.assert_allclose(cfg.identification.theta, r.theta)
    import tomllib

    text = r.to_toml(base)
    assert load_config(tomllib.loads(text)) == cfg


# ----------------------------------------------------------------------------- CLI
def _write_case(tmp_path, with_time: bool = False):
    s, _th, y, u, _ = _plant(0, p=2, n=1500)
    df = pd.DataFrame({"y": y, "u1": u[:, 0], "u2": u[:, 1]})
    cfg = tmp_path / "c.toml"
    text = (
        '[model]\noutput = "y"\nna = 1\n'
        'inputs = [{ name = "u1", nb = 1 }, { name = "u2", nb = 1 }]\n'
    )
    if with_time:
        t = np.arange(len(df), dtype=float) * 2.0
        t[800:] += 100.0  # a gap of 50 periods
        df.insert(0, "time", t)
        text += '[data]\ntime = "time"\n'
    cfg.write_text(text)
    data = tmp_path / "d.csv"
    df.to_csv(data, index=False)
    return s, data, cfg


def test_cli_identify_writes_config_and_refuses_overwrite(tmp_path):
    s, data, cfg = _write_case(tmp_path)
    out = tmp_path / "new.toml"
    runner = CliRunner()
    res = runner.invoke(app, ["identify", str(data), "--config", str(cfg), "--out", str(out)])
    assert res.exit_code == 0, res.output
    new = load_config(out)
    assert new.model.na == s.na
    assert [(i.nb, i.delay) for i in new.model.inputs] == [(i.nb, i.delay) for i in s.inputs]
    assert new.identification.theta is not None
    before = out.read_text()
    res = runner.invoke(app, ["identify", str(data), "--config", str(cfg), "--out", str(out)])
    assert res.exit_code == 2
    assert "already exists" in res.output and out.read_text() == before
    res = runner.invoke(
        app, ["identify", str(data), "--config", str(cfg), "--out", str(out), "--force"]
    )
    assert res.exit_code == 0


def test_cli_identify_bad_input_is_one_line_exit_2(tmp_path):
    _, data, cfg = _write_case(tmp_path)
    runner = CliRunner()
    res = runner.invoke(app, ["identify", str(data), "--config", str(cfg), "--criterion", "x"])
    assert res.exit_code == 2 and "allowed" in res.output and "Traceback" not in res.output
    cfg.write_text('[model]\noutput = "nope"\nna = 1\n')
    res = runner.invoke(app, ["identify", str(data), "--config", str(cfg)])
    assert res.exit_code == 2 and "nope" in res.output


def test_cli_identify_with_time_column_and_gap(tmp_path):
    _s, data, cfg = _write_case(tmp_path, with_time=True)
    runner = CliRunner()
    res = runner.invoke(app, ["identify", str(data), "--config", str(cfg)])
    assert res.exit_code == 0, res.output
    assert "period inferred as 2 s" in res.output
    assert "gap" in res.output
    # N excludes the rows whose largest-grid regressor crosses the gap
    lag = 4 + 3 - 1
    assert f"N = {1500 - 2 * lag} rows" in res.output.replace("\n", " ")


def test_cli_identify_start_config_names_only_the_signals(tmp_path):
    """A start config may leave the orders to the search: inputs as names, no na / nb."""
    s, data, cfg = _write_case(tmp_path)
    cfg.write_text('[model]\noutput = "y"\ninputs = ["u1", { name = "u2" }]\n')
    out = tmp_path / "new.toml"
    res = CliRunner().invoke(app, ["identify", str(data), "--config", str(cfg), "--out", str(out)])
    assert res.exit_code == 0, res.output
    new = load_config(out)
    assert new.model.na == s.na
    assert [(i.nb, i.delay) for i in new.model.inputs] == [(i.nb, i.delay) for i in s.inputs]
    # diagnose still needs the structure stated: the start config is not a model
    res = CliRunner().invoke(app, ["diagnose", str(data), "--config", str(cfg)])
    assert res.exit_code == 2 and "na" in res.output and "Traceback" not in res.output


def test_identify_plant_start_config_without_orders(tmp_path):
    from arxfdi.plant.config import load_plant_config
    from arxfdi.tune.identify import identify_plant_file

    s, data, _cfg = _write_case(tmp_path)
    raw = {"subsystems": [{"output": "y", "inputs": ["u1", "u2"]}]}
    d, results, _ = identify_plant_file(data, raw)
    plant = load_plant_config(d)
    sub = plant.subsystems[0]
    assert sub.na == s.na and results[0].structure.na == s.na
    assert [(i.nb, i.delay) for i in sub.inputs] == [(i.nb, i.delay) for i in s.inputs]
    # the noise model's variance ratio is over the subsystem's longest window, 3m + 1
    assert results[0].noise.span == 31  # m = 10 by default
    for det, m in (({"detection": {"half_window": 5}}, 5),
                   ({"subsystems": [{**raw["subsystems"][0], "detection": {"half_window": 7}}]},
                    7)):  # fmt: skip
        _, res, _ = identify_plant_file(data, {**raw, **det})
        assert res[0].noise.span == 3 * m + 1


def test_identify_takes_short_training_data_the_diagnoser_could_not_warm_up_on(tmp_path):
    """100 training rows (half of the DaISy power plant's 200): identification needs no
    detection warm-up (the start config's default 100 refused them: 'at least 122
    consecutive samples'), and the commissioned model diagnoses from its first window."""
    _s, _th, y, u, _ = _plant(0, p=2, n=100)
    df = pd.DataFrame({"y": y + 40.0, "u1": u[:, 0] - 3.0, "u2": u[:, 1]})
    data, cfg, out = tmp_path / "d.csv", tmp_path / "c.toml", tmp_path / "m.toml"
    df.to_csv(data, index=False)
    cfg.write_text('[model]\noutput = "y"\ninputs = ["u1", "u2"]\n')
    res = CliRunner().invoke(app, ["identify", str(data), "--config", str(cfg), "--out", str(out)])
    assert res.exit_code == 0, res.output
    new = load_config(out)
    assert new.model.offsets["y"] == pytest.approx(float(np.mean(y)) + 40.0)
    res = CliRunner().invoke(app, ["diagnose", str(data), "--config", str(out)])
    assert res.exit_code == 0 and "warm-up 0 (derived: commissioned model)" in res.output


def test_identify_names_a_constant_signal(tmp_path):
    """A signal held constant over the training rows cannot be identified: a one-line error
    naming the file, the signal and the remedy (it once got a coefficient of -2.6e-15, a
    collinear covariance and p0 = 1e4 written without a word)."""
    _s, _th, y, u, _ = _plant(0, p=2, n=400)
    df = pd.DataFrame({"y": y + 40.0, "u1": u[:, 0], "u2": 275.0})
    data, cfg = tmp_path / "d.csv", tmp_path / "c.toml"
    df.to_csv(data, index=False)
    cfg.write_text('[model]\noutput = "y"\ninputs = ["u1", "u2"]\n')
    res = CliRunner().invoke(app, ["identify", str(data), "--config", str(cfg)])
    assert res.exit_code == 2 and "Traceback" not in res.output
    line = " ".join(res.output.split())
    assert f"{data.name}: signal 'u2' (an input) is constant (275) on every training row" in line
    assert "remove it from the inputs" in line
    plant = tmp_path / "p.toml"
    plant.write_text('[[subsystems]]\noutput = "y"\ninputs = ["u1", "u2"]\n')
    res = CliRunner().invoke(app, ["identify", str(data), "--config", str(plant)])
    assert res.exit_code == 2 and "subsystem 'y': signal 'u2' (an input) is constant" in " ".join(
        res.output.split()
    )
