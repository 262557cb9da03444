"""The default mode's noise model (arxfdi.engine.noise): Student-t tails, AR colour, bursts."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scipy import signal

from arxfdi import Diagnoser
from arxfdi.diagnoser import isolated
from arxfdi.engine.noise import (
    NoiseLaw,
    clip_level,
    noise_law,
    robust_tail_probability,
    student_robust_scale,
    tail_factors,
    tail_probability,
)
from arxfdi.errors import ConfigError
from arxfdi.model.faults import inject_fault
from arxfdi.model.structure import ARXStructure

S = ARXStructure("y", 1, [{"name": "u", "nb": 2, "delay": 1}])
THETA = np.array([0.7, 0.5, 0.3])
AR, DOF = (0.4,), 3.5


def _plant(n: int, seed: int, *, dof: float | None = DOF, ar=AR, scale: float = 0.1):
    """``y = 0.7 y(t-1) + 0.5 u(t-1) + 0.3 u(t-2) + v``, ``C(q) v = w``, ``w`` Student-t."""
    rng = np.random.default_rng(seed)
    u = rng.standard_normal((n, 1))
    w = rng.standard_t(dof, n) if dof is not None else rng.standard_normal(n)
    v = signal.lfilter([1.0], [1.0, *(-c for c in ar)], scale * w)
    y = np.zeros(n)
    for t in range(2, n):
        y[t] = THETA[0] * y[t - 1] + THETA[1] * u[t - 1, 0] + THETA[2] * u[t - 2, 0] + v[t]
    return y, u


def _cfg(noise: dict | None = None, **detection):
    """The plant's config; ``noise`` its ``[noise]`` section (``ar``, ``dof``), as identify
    writes it."""
    cfg = {
        "model": S.to_dict(),
        "identification": {"theta": THETA.tolist(), "p0": 1e-4, "sigma1": 0.1},
        "detection": {"half_window": 5, **detection},
    }
    if noise is not None:
        cfg["noise"] = {k: v for k, v in noise.items() if v is not None}
    return cfg


@pytest.mark.parametrize(
    ("weights", "levels"),
    [([1.0], [3.0, 6.0, 10.0]), ([0.9, 0.3, 0.2, 0.1], [3.0, 6.0]), ([1.0] * 11, [3.0, 6.0])],
)
def test_tail_probability_matches_monte_carlo(weights, levels):
    """The single-big-jump formula against 10^6 seeded draws of sum a_k rho T_k."""
    model = NoiseLaw((), 3.8)
    a = np.array(weights) / np.linalg.norm(weights)
    rng = np.random.default_rng(11)
    g = (rng.standard_t(3.8, size=(1_000_000, a.size)) * model.rho) @ a
    for c in levels:
        mc = np.mean(np.abs(g) > c)
        se = np.sqrt(mc * (1 - mc) / g.size)
        got = float(tail_probability(c, a * a, model)[0])
        assert abs(got - mc) <= 4 * se + 0.05 * mc, (c, got, mc)


@pytest.mark.parametrize("L", [4, 16])
def test_saddlepoint_tail_of_the_winsorised_statistic_matches_monte_carlo(L):
    model = NoiseLaw((), 3.8)
    b = clip_level(model)
    a = np.ones(L) / np.sqrt(L)
    rng = np.random.default_rng(12)
    g = np.clip(rng.standard_t(3.8, size=(1_000_000, L)) * model.rho, -b, b) @ a
    for c in (2.0, 3.0, 4.0):
        mc = np.mean(np.abs(g) >= c)
        se = np.sqrt(mc * (1 - mc) / g.size)
        got = robust_tail_probability(c, a, model)
        assert abs(got - mc) <= 4 * se + 0.12 * mc, (c, got, mc)
    assert robust_tail_probability(b * np.sqrt(L) * 1.01, a, model) == 0.0  # beyond its bound


def test_robust_scale_of_a_student_t_and_the_factors():
    # the engine's clipped scale of t_nu tends to 1 (Gaussian) and grows with the tails
    assert student_robust_scale(200.0) == pytest.approx(1.0, abs=0.01)
    assert student_robust_scale(3.0) > student_robust_scale(5.0) > 1.0
    H = np.zeros((3, 16))
    H[0, 0] = 1.0  # an outlier: one tap
    H[1, :] = 1.0  # a step over 16 samples
    f = tail_factors(H, 5.5, NoiseLaw((), 4.0))
    assert f[0] > f[1] > 1.0 and f[2] == pytest.approx(NoiseLaw((), 4.0).rho)  # zeros: rho
    # Gaussian tails: the whitened residual's scale only, the same for every signature
    white = NoiseLaw((0.5,), None)
    assert white.rho == pytest.approx(np.sqrt(1 - 0.25))  # var(w) / var(z) = 1 - c^2
    np.testing.assert_allclose(tail_factors(H, 5.5, white), white.rho)
    np.testing.assert_array_equal(tail_factors(H, 5.5, None), 1.0)


def test_noise_model_validation():
    assert noise_law(None) is None and noise_law({"ar": [], "dof": None}) is None
    assert noise_law({"ar": [0.2], "scale": 0.1, "samples": 10}) == NoiseLaw((0.2,), None)
    with pytest.raises(ConfigError, match="not a stable AR model"):
        NoiseLaw((1.2,), None)
    with pytest.raises(ConfigError, match=r"dof = 2\.0 must be a number > 2"):
        NoiseLaw((), 2.0)


def test_the_noise_model_keeps_the_false_alarm_promise_on_heavy_tailed_coloured_noise():
    """Student-t(3.5) innovations through an AR(0.4) filter, 300,000 fault-free samples: the
    white-Gaussian statistics cry wolf, the statistics of the noise model do not (target 1 per
    10^6; alarms are first reports)."""
    y, u = _plant(300_000, seed=3)
    runs = {}
    # the white-Gaussian statistics on the first 30,000 samples only (each of their many alarms
    # costs an isolation: the whole record would take minutes)
    for name, noise, n in (("gaussian", None, 30_000), ("model", {"ar": list(AR), "dof": DOF},
                                                           y.size)):  # fmt: skip
        diag = Diagnoser.from_config(_cfg(noise))
        events = diag.process(y[:n], u[:n], trace=False).events
        runs[name] = [e for e in events if e.revision == 0]
    assert len(runs["gaussian"]) >= 20
    assert len(runs["model"]) <= 2


@pytest.mark.parametrize("omega", [0.8, 3.0])
def test_a_fault_is_still_found_with_the_noise_model(omega):
    """Student-t(3.5) innovations: a step is still found at once.  Its raw statistic (about 10
    and 50 for these sizes) is divided by a tail factor of about 11 -- single spikes of a
    hundred scales are expected at the target rate -- but its winsorised statistic pays
    almost nothing (before it existed both steps were missed)."""
    y, u = _plant(3000, seed=5)
    Y, U = inject_fault(S, y, u, location="u", shape="step", onset=2000, omega=omega)
    diag = Diagnoser.from_config(_cfg({"ar": list(AR), "dof": DOF}))
    fr = diag._engine.fr_long
    assert diag._engine.f_long.min() > 5.0 and fr[np.isfinite(fr)].max() < 1.5
    events = diag.process(Y, U, trace=False).events
    found = [e for e in isolated(events) if e.reported_at >= 2000]
    assert found and (found[0].location, found[0].shape) == ("u", "step")
    assert abs(found[0].occurred_at - 2000) <= 1
    assert events[0].revision == 0 and events[0].reported_at <= 2000 + 5 + 2


@pytest.mark.parametrize("engine", ["kernel", "reference"])
def test_the_noise_model_in_both_engines_and_checkpoints(engine, tmp_path):
    y, u = _plant(2500, seed=7, dof=6.0)
    Y, U = inject_fault(S, y, u, location="y", shape="step", onset=1500, omega=3.0)
    noise = {"ar": list(AR), "dof": 6.0}
    whole = Diagnoser.from_config(_cfg(noise), engine=engine)
    full = whole.process(Y, U)
    assert whole.noise_law == NoiseLaw(AR, 6.0) and full.events
    diag = Diagnoser.from_config(_cfg(noise), engine=engine)
    first = diag.process(Y[:1505], U[:1505], trace=False).events
    diag.save(tmp_path / "c.npz")
    back = Diagnoser.load(tmp_path / "c.npz", engine=engine)
    assert back.noise_law == NoiseLaw(AR, 6.0)
    rest = back.process(Y[1505:], U[1505:], trace=False).events
    assert first + rest == full.events


def test_kernel_and_reference_agree_with_a_noise_model():
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from test_kernel_default import assert_same_events, assert_same_trace

    y, u = _plant(2500, seed=9, dof=6.0)
    Y, U = inject_fault(S, y, u, location="u", shape="drift", onset=1200, omega=0.05)
    Y, U = inject_fault(S, Y, U, location="y", shape="outlier", onset=2100, omega=8.0)
    out = []
    for engine in ("kernel", "reference"):
        diag = Diagnoser.from_config(_cfg({"ar": [0.4, -0.2], "dof": 6}), engine=engine)
        out.append(diag.process(Y, U))
    assert out[0].events
    assert_same_events(out[0].events, out[1].events)
    assert_same_trace(out[0].trace, out[1].trace)


def test_a_burst_of_outliers_is_one_event():
    """Five spikes within 200 samples (a burst of raised noise): one id, its alarm first,
    every spike a revision naming its own onset; a spike long after it is a new fault."""
    y, u = _plant(4000, seed=13, dof=None, ar=())
    Y, U = y.copy(), u.copy()
    onsets = [1000, 1040, 1075, 1130, 1180, 3000]
    for k, d in enumerate(onsets):
        Y, U = inject_fault(S, Y, U, location="y", shape="outlier", onset=d, omega=(-1) ** k)
    events = Diagnoser.from_config(_cfg()).process(Y, U, trace=False).events
    burst = [e for e in events if e.id == 0]
    assert [e.revision for e in burst] == list(range(len(burst)))
    assert burst[0].isolation == "pending"
    assert [(e.location, e.shape, e.occurred_at) for e in burst[1:]] == [
        ("y", "outlier", d) for d in onsets[:5]
    ]
    later = [e for e in events if e.id != 0]
    assert {e.id for e in later} == {1} and isolated(later)[0].occurred_at == 3000


def test_calibrate_fits_the_tail_of_the_engines_own_statistics():
    """``arxfdi calibrate`` follows the engine (issue 15): on Student-t(3.5) AR(0.4) noise the
    statistics it fits are the engine's whitened, tail-factored ones, so the threshold it
    extrapolates for 1 per 10^6 stays near the derived one; the raw statistics of the same
    residuals (the noise model left out) ask for far more."""
    from arxfdi.engine.default import residual_statistics
    from arxfdi.io.config import load_config
    from arxfdi.io.timebase import RunData, TimeBase
    from arxfdi.tune.calibrate import calibrate_default_run, default_statistics

    y, u = _plant(20_000, seed=21)
    noise = {"ar": list(AR), "dof": DOF}
    cfg = load_config(_cfg(noise))
    diag = Diagnoser(cfg)
    tr = diag.process(y, u).trace
    # default_statistics is the engine's statistic: the trace's short-span maximum at the end
    _, M, _ = default_statistics(diag, tr)
    stats_ = residual_statistics(diag.spec, diag.noise_law, diag.theta,
                                 tr["z"].to_numpy(), float(diag.noise_scale), 1.0)  # fmt: skip
    short = np.max(np.abs([g for _, L, g in stats_ if L == diag.m + 1]), axis=0)
    # the last complete window (onset n - 1 - m; the trace's last m rows are not complete),
    # formed by the engine with the final theta and noise scale, as default_statistics does
    last = tr["max_abs_t"].to_numpy()[-1 - diag.m]
    assert short[-1] == pytest.approx(last, rel=1e-9)
    assert np.nanmax(M) < 2.0 * diag.detection_threshold
    raw = residual_statistics(diag.spec, None, diag.theta, tr["z"].to_numpy(),
                              float(diag.noise_scale), 1.0)  # fmt: skip
    assert np.nanmax(np.abs([g for _, _, g in raw])) > 1.5 * np.nanmax(M)
    tb = TimeBase(grid_of_row=np.arange(y.size), n_grid=y.size, segment_starts=[0])
    run = RunData(frame=pd.DataFrame({"y": y, "u": u[:, 0]}), y=y, u=u, timebase=tb)
    cal = calibrate_default_run(cfg, run, 1.0)
    assert cal.method == "extrapolated"
    assert cal.derived <= cal.threshold < 1.3 * cal.derived, cal


def _short_run(y, u):
    from arxfdi.io.timebase import RunData, TimeBase

    tb = TimeBase(grid_of_row=np.arange(y.size), n_grid=y.size, segment_starts=[0])
    return RunData(frame=pd.DataFrame({"y": y, "u": u[:, 0]}), y=y, u=u, timebase=tb)


def test_calibrate_reads_its_extrapolation_against_the_fitted_law():
    """``arxfdi calibrate`` on 1,500 samples (target 1 per 10^6: extrapolated).  Data that
    follow the config's law (t 3.5, AR 0.4): the Gumbel fit and the inflation alone ask for
    more than the derived threshold, their excess over the law's own records does not, so the
    threshold stays near the derived one.  Data with heavier tails than the config says (t 2.5
    against a claimed 30 degrees of freedom): the threshold stays well above it."""
    from arxfdi.io.config import load_config
    from arxfdi.tune.calibrate import calibrate_default_run

    y, u = _plant(1500, seed=33)
    cal = calibrate_default_run(load_config(_cfg({"ar": list(AR), "dof": DOF})), _short_run(y, u),
                                1.0)  # fmt: skip
    assert cal.method == "extrapolated"
    uncorrected = max(cal.tail_threshold, cal.derived * np.sqrt(max(1.0, cal.inflation)))
    assert cal.law_interval[0] <= cal.tail_threshold <= cal.law_interval[1], cal
    assert cal.derived <= cal.threshold < 1.15 * cal.derived < uncorrected, cal
    assert any("records of the fitted noise law" in line for line in cal.summary_lines())
    y, u = _plant(1500, seed=33, dof=2.5)
    light = calibrate_default_run(load_config(_cfg({"ar": list(AR), "dof": 30.0})),
                                  _short_run(y, u), 1.0)  # fmt: skip
    assert light.tail_threshold > light.law_interval[1], light
    assert light.threshold > 1.3 * light.derived, light


@pytest.mark.parametrize("model", [NoiseLaw(AR, DOF), NoiseLaw((), 6.0), NoiseLaw(AR, None)])
def test_law_residuals_follow_the_law_the_engine_assumes(model):
    """``calibrate``'s records of the fitted law (:func:`law_residuals`): the whitened
    innovation ``w = C(q) z`` is ``rho s T`` (``T`` Student-t with ``dof``, or normal), as
    :mod:`arxfdi.engine.noise` assumes; for a white law the robust scale of ``z`` (the engine's
    fixed point ``s^2 = E[min(z^2, 9 s^2)] / E[min(Z^2, 9)]``) is ``s``."""
    from scipy import stats as st

    from arxfdi.tune.calibrate import law_residuals

    z = law_residuals(model, 0.1, 400_000, np.random.default_rng(4))
    T = signal.lfilter(model.whitening, [1.0], z)[10:] / (model.rho * 0.1)
    law = st.t(model.dof) if model.dof is not None else st.norm()
    for q in (0.75, 0.99, 0.999):
        assert np.quantile(np.abs(T), q) == pytest.approx(law.ppf(0.5 + q / 2), rel=0.03)
    kappa = float(st.chi2.cdf(9.0, 3) + 9.0 * 2.0 * st.norm.sf(3.0))
    zw = law_residuals(NoiseLaw((), model.dof), 0.1, 400_000, np.random.default_rng(5))
    s2 = float(np.mean(zw**2))
    for _ in range(100):
        s2 = float(np.mean(np.minimum(zw**2, 9.0 * s2))) / kappa
    assert np.sqrt(s2) == pytest.approx(0.1, rel=0.01)


def test_the_commissioning_assessment_reads_against_the_fitted_law_too():
    """The commissioning report's assessment (:func:`assess_threshold`) reads the data's tail
    the way ``calibrate`` does: on data that follow the config's law, the rate it expects at
    the derived threshold is the target's order, and the heavier data of the calibrate test
    expect more."""
    from arxfdi.io.config import load_config
    from arxfdi.tune.calibrate import assess_threshold, calibrate_default_run

    y, u = _plant(1500, seed=33)
    cfg = load_config(_cfg({"ar": list(AR), "dof": DOF}))
    a = assess_threshold(cfg, _short_run(y, u))
    assert np.isfinite(a.law_threshold) and a.law_inflation > 0
    lo, hi = a.expected_interval
    assert lo <= 1.0 <= hi, a
    cal = calibrate_default_run(cfg, _short_run(y, u), 1.0)
    assert a.law_threshold == pytest.approx(cal.law_threshold)  # the same seeded records
    y, u = _plant(1500, seed=33, dof=2.5)
    heavy = assess_threshold(load_config(_cfg({"ar": list(AR), "dof": 30.0})), _short_run(y, u))
    assert heavy.expected_per_million > 3.0 * a.expected_per_million, (heavy, a)
