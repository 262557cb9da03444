"""Commissioning (issue 15): operating points, the covariance of theta, the noise model, warm-ups
that follow from what is known, calibration on short data, the commissioning report, the CLI."""

from __future__ import annotations

import math
import subprocess
import sys
import tomllib
import warnings

import numpy as np
import pandas as pd
import pytest
from scipy import stats
from typer.testing import CliRunner

from arxfdi import Diagnoser, PlantDiagnoser
from arxfdi.cli import app
from arxfdi.diagnoser import isolated
from arxfdi.errors import ConfigError
from arxfdi.io.config import config_to_toml, derived_warmup, load_config
from arxfdi.model.line import line_config, simulate_line
from arxfdi.plant.config import fusion_warmup
from arxfdi.tune.identify import select_structure
from arxfdi.tune.noise import fit_noise_model, level_messages, robust_scale, scale_message
from arxfdi.tune.tail import GEV, fit_gev_lmoments, fit_tail, poisson_interval

runner = CliRunner()


def _arx(n: int, seed: int, *, y0: float = 0.0, u0: float = 0.0, sigma: float = 0.1):
    """y(t) = 0.7 y(t-1) + 0.5 u(t-1) + e(t) around the operating point (y0, u0)."""
    rng = np.random.default_rng(seed)
    u = rng.standard_normal(n)
    e = sigma * rng.standard_normal(n)
    y = np.zeros(n)
    for t in range(1, n):
        y[t] = 0.7 * y[t - 1] + 0.5 * u[t - 1] + e[t]
    return y + y0, u + u0


def _key(events) -> list:
    """Events with floats rounded: an offset subtracted changes the last bits only."""

    def r(v):
        if isinstance(v, float):
            return round(v, 6)
        if isinstance(v, dict):
            return {k: r(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [r(x) for x in v]
        return v

    return [r(e.to_dict()) for e in events]


def _cfg(**extra) -> dict:
    cfg = {
        "model": {"output": "y", "na": 1, "inputs": [{"name": "u", "nb": 1, "delay": 1}]},
        "identification": {"sigma1": 0.1},
    }
    for k, v in extra.items():
        cfg.setdefault(k, {}).update(v)
    return cfg


# ----------------------------------------------------------------------------- config
def test_offsets_and_matrix_p0_are_validated_with_one_line_errors():
    with pytest.raises(ConfigError, match=r"offsets names unknown signal\(s\) \['z'\]"):
        load_config(_cfg(model={"offsets": {"z": 1.0}}))
    for p0, msg in (
        ([[1.0, 2.0], [0.0, 1.0]], "symmetric"),
        ([[1.0, 2.0], [2.0, 1.0]], "positive definite"),
        ([[1.0, 0.0]], "square"),
        (-1.0, "finite number > 0"),
    ):
        with pytest.raises(ConfigError, match=msg):
            load_config(_cfg(identification={"p0": p0}))
    with pytest.raises(ConfigError, match=r"\[identification\] p0 has shape \(3, 3\)"):
        Diagnoser.from_config(_cfg(identification={"p0": np.eye(3).tolist()}))
    with pytest.raises(ConfigError, match="samples > 0 needs scale"):
        load_config(_cfg(noise={"samples": 10}))


def test_commissioning_keys_round_trip_through_toml_compactly():
    cfg = load_config(
        _cfg(
            model={"offsets": {"y": 94.6, "u": -3.25}},
            identification={"theta": [0.7, 0.5], "p0": [[1e-4, 2e-6], [2e-6, 3e-4]]},
            noise={"scale": 0.1, "samples": 2000, "dof": 5.0, "ar": [-0.1]},
        )
    )
    text = config_to_toml(cfg)
    assert load_config(tomllib.loads(text)) == cfg
    assert "    [0.0001, 2e-06]," in text  # one matrix row per line
    assert cfg.commissioned and derived_warmup(cfg) == 0
    assert derived_warmup(load_config(_cfg())) == 100
    explicit = load_config(_cfg(detection={"warmup": 7}, noise={"scale": 0.1, "samples": 9}))
    assert derived_warmup(explicit) == 7


# ----------------------------------------------------------------------------- offsets
def test_offsets_are_subtracted_by_update_process_and_process_run():
    y, u = _arx(1500, 1)
    y[900:] += 1.0  # an output step: events to compare
    centred = _cfg(identification={"theta": [0.7, 0.5]})
    raised = _cfg(identification={"theta": [0.7, 0.5]}, model={"offsets": {"y": 94.6, "u": 3.2}})
    a = Diagnoser.from_config(centred).process(y, u)
    b = Diagnoser.from_config(raised).process(y + 94.6, u + 3.2)
    assert _key(a.events) == _key(b.events)
    assert len(a.events) > 0
    np.testing.assert_allclose(a.trace["z"], b.trace["z"], atol=1e-9, equal_nan=True)
    d = Diagnoser.from_config(raised)
    looped = [e for k in range(len(y)) for e in d.update(y[k] + 94.6, [u[k] + 3.2])]
    assert _key(looped) == _key(b.events)


def test_plant_offsets_reach_every_subsystem():
    cfg = line_config(3, warmup=50, fusion={"warmup": 100, "noise_window": 300})
    cfg["identification"]["p0"] = 100.0
    X, _ = simulate_line(1200, n_zones=3, sigma_e=0.2, rng=4)
    cols = cfg["signals"]
    off = {s: 50.0 + 10 * k for k, s in enumerate(cols)}
    raw = pd.DataFrame(X + np.array([off[s] for s in cols]), columns=cols)
    a = PlantDiagnoser.from_config(cfg).process(pd.DataFrame(X, columns=cols))
    b = PlantDiagnoser.from_config({**cfg, "offsets": off}).process(raw)
    assert _key(a.events) == _key(b.events)
    np.testing.assert_allclose(
        a.trace["stat"].to_numpy(float), b.trace["stat"].to_numpy(float), atol=1e-6, equal_nan=True
    )
    with pytest.raises(ConfigError, match="offsets given for unknown signal"):
        PlantDiagnoser.from_config({**cfg, "offsets": {"nope": 1.0}})


def test_level_messages_name_the_signal_and_the_operating_point():
    y, u = _arx(500, 2, y0=94.6, u0=10.0)
    msgs = level_messages(["y", "u"], [y, u], None, "data.csv")
    assert len(msgs) == 2 and "'y' sits at 94.5" in msgs[0] and "no [model] offsets" in msgs[0]
    assert level_messages(["y", "u"], [y, u], {"y": 94.6, "u": 10.0}, "data.csv") == []
    assert scale_message(0.1, 0.09, "d.csv") is None
    assert "2.71e+03 times the 0.09" in scale_message(244.0, 0.09, "d.csv")


def test_level_messages_read_a_sentinel_as_missing():
    """A 1e300 cell is a missing sample (docs/data.md): it moves no level, leaks no warning."""
    y, u = _arx(500, 2, y0=94.6, u0=10.0)
    y[[10, 200]] = 1e300
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert level_messages(["y", "u"], [y, u], {"y": 94.6, "u": 10.0}, "data.csv") == []
        msgs = level_messages(["y"], [y], None, "data.csv")
    assert len(msgs) == 1 and "'y' sits at 94.5" in msgs[0]


def test_level_messages_leave_a_set_point_at_its_operating_point_alone():
    """A set-point at two levels (70 % / 30 % of the time) whose mean is the offset: its MAD is
    one level's noise, so the median lies many robust SDs from the mean; not a level error
    (the DaISy winding's I3 current gave such a warning on its second half)."""
    rng = np.random.default_rng(15)
    level = np.where(np.arange(1000) % 10 < 7, 0.6, -1.4)  # mean 0
    sp = 687.4 + level + 0.05 * rng.standard_normal(1000)
    assert level_messages(["I3"], [sp], {"I3": 687.4}, "d.csv") == []
    # the same signal moved to another operating point is still named
    msgs = level_messages(["I3"], [sp + 4.0], {"I3": 687.4}, "d.csv")
    assert len(msgs) == 1 and "'I3' sits at 691.97" in msgs[0]


def test_level_messages_read_the_levels_through_the_model():
    """y(t) = 0.7 y(t-1) + 0.5 u(t-1): a move of the input by 4 and of the output by its
    steady-state answer 20 / 3 is an operating point the model describes (one note, no warning);
    the output moved alone is a residual shift of 0.3 * (20 / 3) / 0.1 = 20 noise scales (warned,
    with the shift)."""
    from arxfdi.model.structure import ARXStructure
    from arxfdi.tune.noise import steady_state_shift

    s = ARXStructure("y", 1, [{"name": "u", "nb": 1, "delay": 1}])
    theta = [0.7, 0.5]
    assert steady_state_shift(s, theta, [5.0, 3.0]) == pytest.approx(0.0, abs=1e-12)
    assert steady_state_shift(s, theta, [5.0, 0.0]) == pytest.approx(1.5)
    y, u = _arx(2000, 3, y0=94.6 + 20.0 / 3.0, u0=10.0 + 4.0)
    kw = {"structure": s, "theta": theta, "scale": 0.1}
    msgs = level_messages(["y", "u"], [y, u], {"y": 94.6, "u": 10.0}, "d.csv", **kw)
    assert len(msgs) == 1 and not msgs[0].startswith("warning")
    assert "explained by the model" in msgs[0] and "'y'" in msgs[0] and "'u'" in msgs[0]
    y, u = _arx(2000, 3, y0=94.6 + 20.0 / 3.0, u0=10.0)
    msgs = level_messages(["y", "u"], [y, u], {"y": 94.6, "u": 10.0}, "d.csv", **kw)
    assert len(msgs) == 1 and msgs[0].startswith("warning: d.csv: signal 'y'")
    shift = float(msgs[0].split("residual by ")[1].split(" noise")[0])
    assert shift == pytest.approx(20.0, rel=0.1)


# ----------------------------------------------------------------------------- identify
def test_identify_learns_operating_point_covariance_and_noise():
    y, u = _arx(4000, 3, y0=94.6, u0=3.0)
    r = select_structure(
        y, u[:, None], output="y", inputs=["u"], max_order=2, max_delay=1, centre=True
    )
    assert r.describe() == "na=1; u: nb=1 nd=1"
    assert r.offsets["y"] == pytest.approx(np.mean(y)) and r.offsets["u"] == pytest.approx(
        3.0, abs=0.1
    )
    se = np.sqrt(np.diag(r.covariance))
    assert np.all(np.abs(r.theta - [0.7, 0.5]) < 4 * se)
    # the LS covariance: sigma^2 (Phi'Phi)^-1; for this plant var(u) = 1, var(y) known
    var_y = 0.25 / (1 - 0.49) + 0.01 / (1 - 0.49)
    assert se[1] == pytest.approx(0.1 / math.sqrt(4000), rel=0.1)
    assert se[0] == pytest.approx(0.1 / math.sqrt(4000 * var_y), rel=0.1)
    assert r.noise.scale == pytest.approx(0.1, rel=0.05) and r.noise.n == r.n_rows
    cfg = r.to_config(_cfg())
    assert cfg.model.offsets == r.offsets and cfg.noise.samples == r.n_rows
    np.testing.assert_allclose(cfg.identification.p0, r.covariance)
    rls = r.to_config(_cfg(identification={"method": "rls"}))
    np.testing.assert_allclose(rls.identification.p0, r.covariance / r.sigma_e**2)
    # the commissioned diagnoser starts from that covariance, on raw data
    d = Diagnoser(cfg, engine="reference")
    np.testing.assert_allclose(d._engine.ident.P, r.covariance)
    y2, u2 = _arx(3000, 4, y0=94.6, u0=3.0)
    d.process(y2, u2, trace=False)
    assert d.noise_scale == pytest.approx(0.1, rel=0.1)
    assert np.all(np.abs(d.theta - [0.7, 0.5]) < 0.03)


def test_noise_model_tails_and_colour(rng):
    g = fit_noise_model(rng.standard_normal(4000))
    assert g.dof is None and not g.ar and abs(g.excess_kurtosis) < 0.3
    assert g.scale == pytest.approx(robust_scale(rng.standard_normal(200000)), rel=0.05)
    t = fit_noise_model(rng.standard_t(4, 4000))
    assert t.dof is not None and 2.5 < t.dof < 7 and t.excess_kurtosis > 1
    w = rng.standard_normal(4000)
    e = w.copy()
    for k in range(1, e.size):
        e[k] = -0.4 * e[k - 1] + w[k]
    c = fit_noise_model(e)
    assert len(c.ar) >= 1 and c.ar[0] == pytest.approx(-0.4, abs=0.06)
    assert c.long_run_ratio == pytest.approx((1 - 0.16) / 1.4**2, rel=0.15)


# ----------------------------------------------------------------------------- warm-ups
def test_commissioned_noise_scale_is_seeded():
    base = _cfg(identification={"theta": [0.7, 0.5], "p0": 1e-4})
    seeded = _cfg(identification={"theta": [0.7, 0.5], "p0": 1e-4},
                  noise={"scale": 0.1, "samples": 3000})  # fmt: skip
    a = Diagnoser.from_config(base)
    b = Diagnoser.from_config(seeded)
    assert a.warmup == 100 and b.warmup == 0
    assert b.noise_scale == pytest.approx(0.1)
    # the threshold's degrees of freedom come from the training residuals, not from nothing
    assert b.detection_threshold < a.detection_threshold
    y, u = _arx(400, 5)
    y[40:] += 1.0  # a step the commissioned monitor sees without a warm-up
    ev = b.process(y, u).events
    assert ev and ev[0].isolation == "pending"  # the alarm first, then its isolation
    first = isolated(ev)[0]
    assert abs(first.occurred_at - 40) <= 1 and first.shape == "step"
    late = a.process(y, u).events
    assert all(e.occurred_at > 100 for e in late)  # within its warm-up: not at the onset


def test_fusion_warmup_is_derived():
    assert [fusion_warmup(h) for h in (5.0, 5.5, 6.0, 6.5)] == [227, 332, 470, 647]
    for h in (5.0, 6.0):
        n = fusion_warmup(h)
        assert stats.t.sf(h, n) <= 2 * stats.norm.sf(h) < stats.t.sf(h, n - 1)
    assert fusion_warmup(6.0, commissioned=True) == 0
    cfg = line_config(3, warmup=50)
    plant = PlantDiagnoser.from_config(cfg)
    assert plant.fusion_warmup == fusion_warmup(plant.threshold)
    for sub in cfg["subsystems"]:
        sub["noise"] = {"scale": 0.2, "samples": 2000}
    seeded = PlantDiagnoser.from_config(cfg)
    assert seeded.fusion_warmup == 0 and seeded.scanning
    np.testing.assert_allclose(seeded.sigmas, 0.2)


# ----------------------------------------------------------------------------- tails
def test_gev_lmoments_recovers_a_gumbel_and_inverts(rng):
    x = stats.gumbel_r.rvs(loc=3.0, scale=0.5, size=4000, random_state=rng)
    g = fit_gev_lmoments(x)
    assert abs(g.k) < 0.05 and g.xi == pytest.approx(3.0, abs=0.05)
    assert g.alpha == pytest.approx(0.5, rel=0.05)
    gev = GEV(3.0, 0.5, -0.2)
    for r in (1e-1, 1e-3, 1e-6):
        assert gev.log_survival_rate(gev.quantile_for_rate(r)) == pytest.approx(r, rel=1e-9)
    fit = fit_tail(np.abs(rng.standard_normal(62 * 200)), 62)
    h = stats.norm.isf(0.5e-3)
    lo, hi = fit.rate_interval(h)
    assert lo <= 1e-3 <= hi
    assert poisson_interval(0, 1000.0)[0] == 0.0
    assert poisson_interval(0, 1000.0)[1] == pytest.approx(-math.log(0.05) / 1000.0)


def test_calibrate_on_short_data_never_goes_below_the_derived_threshold(tmp_path):
    """The issue's case: 500 fault-free rows, target 1 per 1e6 (calibrate wrote 2.9-3.1)."""
    y, u = _arx(560, 6)
    pd.DataFrame({"y": y, "u": u}).to_csv(tmp_path / "short.csv", index=False)
    cfg = tmp_path / "model.toml"
    cfg.write_text(config_to_toml(load_config(_cfg(identification={"theta": [0.7, 0.5]}))))
    res = runner.invoke(
        app,
        ["calibrate", str(tmp_path / "short.csv"), "-c", str(cfg),
         "--false-alarms-per-million", "1", "--out", str(tmp_path / "cal.toml")],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    out = load_config(tmp_path / "cal.toml")
    derived = float(res.output.split("derived threshold for this target: ")[1].split(";")[0])
    assert out.detection.threshold >= derived > 4.5
    assert "extrapolated" in res.output
    assert "counting this target needs 5000000 fault-free samples" in res.output
    assert "expected at this threshold" in res.output and "90 % interval" in res.output
    # the paper mode: never below the counting answer, the tail beyond it
    paper = tmp_path / "paper.toml"
    paper.write_text(
        config_to_toml(
            load_config(_cfg(identification={"theta": [0.7, 0.5]}, detection={"mode": "paper"}))
        )
    )
    from arxfdi.io.timebase import load_run_data
    from arxfdi.tune.calibrate import calibrate, calibrate_run, segments_from_trace

    diag = Diagnoser.from_config(paper)
    run = load_run_data(tmp_path / "short.csv", diag)
    cal = calibrate_run(diag, run, 1.0)
    tr = Diagnoser.from_config(paper).process(run.y, run.u).trace
    counted = calibrate([segments_from_trace(tr)], diag.m, 1.0)
    assert cal.method == "extrapolated" and cal.threshold >= counted.threshold
    assert cal.samples_needed == 5_000_000


# ----------------------------------------------------------------------------- CLI
def test_help_keeps_brackets_and_every_docstring_word():
    res = runner.invoke(app, ["diagnose", "--help"], terminal_width=200)
    assert "([model])" in res.output and "([[subsystems]])" in res.output
    res = runner.invoke(app, ["identify", "--help"], terminal_width=300)
    assert "[model] offsets" in res.output and "[identification] theta" in res.output
    # the options' help texts too (rich markup swallowed "[data]", "[live]", "[fusion]")

    def flat(args: list[str]) -> str:  # the help as words, without the boxes' wrapping
        out = runner.invoke(app, [*args, "--help"], terminal_width=300).output
        return " ".join(out.replace("\u2502", " ").split())

    assert "naming output, inputs and [data] time" in flat(["identify"])
    assert "plant config with [live]" in flat(["monitor"])
    assert "([detection], or [fusion] for a plant)" in flat(["calibrate"])


def test_cli_import_does_not_load_the_numerics():
    code = (
        "import sys, arxfdi.cli; "
        "print(sorted(m for m in ('numpy', 'scipy', 'pandas', 'numba', 'matplotlib') "
        "if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_identify_report_and_diagnose_on_raw_data(tmp_path):
    y, u = _arx(3000, 7, y0=94.6, u0=3.0)
    pd.DataFrame({"y": y, "u": u}).to_csv(tmp_path / "train.csv", index=False)
    start = tmp_path / "start.toml"
    start.write_text('[model]\noutput = "y"\nna = 1\ninputs = [{ name = "u", nb = 1 }]\n')
    model = tmp_path / "model.toml"
    args = ["identify", str(tmp_path / "train.csv"), "-c", str(start), "--out", str(model),
            "--max-order", "2", "--max-delay", "1", "--report", str(tmp_path / "rep")]  # fmt: skip
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    page = (tmp_path / "rep" / "commissioning.html").read_text()
    for section in ("Fit", "Residual: whiteness and distribution", "False alarms",
                    "Which faults can be detected", "Which faults can be told apart"):  # fmt: skip
        assert section in page
    assert "expected false alarms per 1e6 samples" in page
    assert len(list((tmp_path / "rep" / "figures").glob("commission-*.png"))) == 3
    again = runner.invoke(app, [*args[:-2], "--report", str(tmp_path / "rep")])
    assert again.exit_code == 2 and "already exists" in again.output
    cfg = load_config(model)
    assert cfg.model.offsets["y"] == pytest.approx(94.6, abs=0.5) and cfg.commissioned
    # diagnose the raw test data: no warning with the learned offsets; one without them
    y2, u2 = _arx(1500, 8, y0=94.6, u0=3.0)
    pd.DataFrame({"y": y2, "u": u2}).to_csv(tmp_path / "test.csv", index=False)
    res = runner.invoke(
        app,
        ["diagnose", str(tmp_path / "test.csv"), "-c", str(model), "--report",
         str(tmp_path / "diag")],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "warning" not in res.output and "warm-up 0 (derived: commissioned model)" in res.output
    html = (tmp_path / "diag" / "report.html").read_text()
    assert "matrix (covariance of theta; standard errors" in html and "warm-up 0 samples" in html
    raw = tomllib.loads(model.read_text())
    del raw["model"]["offsets"]
    import tomli_w

    bare = tmp_path / "bare.toml"
    bare.write_text(tomli_w.dumps(raw))
    res = runner.invoke(app, ["diagnose", str(tmp_path / "test.csv"), "-c", str(bare)])
    assert "SDs from the config's operating point (no [model] offsets)" in res.output


def test_identify_a_plant_config_commissions_every_subsystem(tmp_path):
    cfg = line_config(3, warmup=50)
    cols = cfg["signals"]
    X, _ = simulate_line(3000, n_zones=3, sigma_e=0.2, rng=11)
    off = np.array([100.0 + 5 * k for k in range(len(cols))])
    pd.DataFrame(X.to_numpy() + off, columns=cols).to_csv(tmp_path / "train.csv", index=False)
    import tomli_w

    start = {k: v for k, v in cfg.items() if k != "detection"}  # no explicit warm-ups
    (tmp_path / "start.toml").write_text(tomli_w.dumps(start))
    out = tmp_path / "plant.toml"
    res = runner.invoke(
        app,
        ["identify", str(tmp_path / "train.csv"), "-c", str(tmp_path / "start.toml"),
         "--out", str(out), "--max-order", "2", "--max-delay", "1"],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    plant = PlantDiagnoser.from_config(out)
    np.testing.assert_allclose(
        [plant.config.offsets[s] for s in cols], X.mean().to_numpy() + off, rtol=1e-9
    )
    for sub in plant.config.subsystems:
        assert isinstance(sub.identification.p0, list) and sub.noise.samples > 2000
    assert plant.fusion_warmup == 0 and plant.scanning
    # the raw test data with a tension-sensor step: found without a warm-up
    Y, _ = simulate_line(600, n_zones=3, sigma_e=0.2, rng=12)
    Y = Y.to_numpy() + off
    Y[300:, 0] += 1.5
    ev = plant.process(pd.DataFrame(Y, columns=cols)).events
    assert ev and ev[0].location == cols[0] and abs(ev[0].occurred_at - 300) <= 2
