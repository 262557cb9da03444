"""The plant's fusion under the subsystems' fitted noise laws (``[subsystems.noise] ar, dof``;
:mod:`arxfdi.plant.fusion`, *Noise law*): whitened residuals and signatures, tail factors of
the fused statistics, and calibrate's reading of the scan's tail against those laws."""

from __future__ import annotations

import copy

import numpy as np
import pytest
from scipy import signal, stats

from arxfdi.engine.noise import (
    NoiseLaw,
    mixed_tail_factor,
    mixed_tail_probability,
    student_robust_scale,
    tail_probability,
)
from arxfdi.io.timebase import RunData, frame_timebase
from arxfdi.model.line import line_config, simulate_line
from arxfdi.plant.config import load_plant_config
from arxfdi.plant.diagnoser import PlantDiagnoser
from arxfdi.tune.calibrate import (
    assess_plant_threshold,
    calibrate_plant_run,
    plant_law_statistics,
)


def _with_noise(cfg: dict, noise: list[dict]) -> dict:
    cfg = copy.deepcopy(cfg)
    for sub, nz in zip(cfg["subsystems"], noise, strict=True):
        sub["noise"] = nz
    return cfg


def test_mixed_tail_probability_reduces_to_the_single_law():
    h = np.array([1.0, 0.6, 0.3, 0.2, 0.1])
    a2 = h * h / (h @ h)
    law = NoiseLaw((), 4.5)
    c = np.array([3.0, 5.0, 8.0])
    np.testing.assert_allclose(
        mixed_tail_probability(c, [(a2, law.rho, 4.5)]), tail_probability(c, a2, law), rtol=1e-12
    )
    gauss = mixed_tail_probability(c, [(0.5 * a2, 1.0, None), (0.5 * a2, 1.0, None)])
    np.testing.assert_allclose(gauss, 2 * stats.norm.sf(c), rtol=1e-12)
    assert mixed_tail_factor([(a2, 1.0, None)], 5.0) == 1.0


@pytest.mark.parametrize("taps", [2, 12])
def test_mixed_tail_probability_matches_monte_carlo(taps):
    """Two residuals with their own laws (t 3.5 and 8 dof) in one statistic, against 10^6
    seeded draws; the factor puts the statistic's tail at the Gaussian level."""
    rng = np.random.default_rng(20261217)
    nus = (3.5, 8.0)
    rhos = tuple(1.0 / student_robust_scale(nu) for nu in nus)
    w = [np.linspace(1.0, 0.3, taps), 0.7 * np.ones(taps)]
    tot = sum(float(x @ x) for x in w)
    parts = [(x * x / tot, r, nu) for x, r, nu in zip(w, rhos, nus, strict=True)]
    n = 1_000_000
    g = sum(
        (rng.standard_t(nu, size=(n, taps)) * r) @ (x / np.sqrt(tot))
        for x, r, nu in zip(w, rhos, nus, strict=True)
    )
    for c in (2.5, 4.0):
        mc = float(np.mean(np.abs(g) > c))
        se = np.sqrt(mc * (1 - mc) / n)
        got = float(mixed_tail_probability(c, parts)[0])
        assert abs(got - mc) <= 4 * se + 0.08 * mc, (c, got, mc)
    c = 2.5
    f = mixed_tail_factor(parts, c)
    assert f > 1.0
    mc = float(np.mean(np.abs(g) > f * c))
    assert mc == pytest.approx(2 * stats.norm.sf(c), rel=0.1)


def test_the_fusion_runs_on_whitened_residuals():
    """``[subsystems.noise] ar`` whitens every subsystem's residual: the trace's ``z`` is the
    plain plant's residual filtered by ``C(q)`` (fault-free data, no event in either run), and
    without tails every factor is 1."""
    base = line_config(3, warmup=100, fusion={"warmup": 300, "noise_window": 500})
    ar = [[0.4], [0.2, -0.1], []]
    white = _with_noise(base, [{"ar": a} for a in ar])
    X, _ = simulate_line(1200, n_zones=3, sigma_e=0.2, rng=8)
    plain = PlantDiagnoser.from_config(base).process(X)
    diag = PlantDiagnoser.from_config(white)
    wres = diag.process(X)
    assert not plain.events and not wres.events
    assert np.all(diag._factors == 1.0)
    for name, a in zip(diag.names, ar, strict=True):
        z = plain.trace[f"z:{name}"].to_numpy(dtype=float)
        ok = np.flatnonzero(np.isfinite(z))
        first = ok[0] + len(a)
        want = signal.lfilter([1.0, *(-c for c in a)], [1.0], z[ok[0] :])[len(a) :]
        got = wres.trace[f"z:{name}"].to_numpy(dtype=float)[first:]
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-14)
        assert np.all(np.isnan(wres.trace[f"z:{name}"].to_numpy(dtype=float)[:first]))


def test_tail_factors_keep_the_bonferroni_promise_under_heavy_tails():
    """Residuals drawn from the configured laws (t 3.5 dof): the scan's rate of
    ``max |chi| / f >= h`` stays within the Bonferroni target of the threshold; the same scan
    without the factors (the Gaussian statistic) exceeds it several times."""
    base = line_config(3, method="fixed", warmup=50, fusion={"false_alarms_per_million": 3000.0})
    cfg = _with_noise(base, [{"dof": 3.5}] * 3)
    diag = PlantDiagnoser.from_config(cfg)
    K = len(diag.subsystems)
    used = np.broadcast_to(diag._span_mask[:, None, :], diag._factors.shape)
    assert np.all(diag._factors[used] > 1.0)
    for s in diag._scales:  # the law's records need scales: unit ones
        s.var, s.count = 1.0, 1
    target = K * 3000.0 / 1e6  # alarms per plant sample
    M = plant_law_statistics(diag, 400_000, np.random.default_rng(5))
    rate = float(np.mean(M[np.isfinite(M)] >= diag.threshold))
    assert rate <= 1.2 * target
    plain = copy.copy(diag)
    plain._factors = np.ones_like(diag._factors)
    M0 = plant_law_statistics(plain, 400_000, np.random.default_rng(5))
    assert float(np.mean(M0[np.isfinite(M0)] >= diag.threshold)) > 2.0 * target


def test_calibrate_reads_the_plant_scan_against_the_fitted_laws():
    """Short fault-free data (an extrapolated calibration): the law's own extrapolation is
    measured and reported, and the threshold never goes below the derived one."""
    cfg = load_plant_config(_with_noise(line_config(3, warmup=50), [{"dof": 6.0}] * 3))
    X, _ = simulate_line(1500, n_zones=3, sigma_e=0.2, rng=5)
    tb = frame_timebase(X, cfg.data, "short")
    run = RunData(X, X.to_numpy(), np.empty((len(X), 0)), tb)
    cal = calibrate_plant_run(cfg, run, 1.0)
    assert cal.method == "extrapolated"
    assert np.isfinite(cal.law_threshold) and cal.law_interval[0] <= cal.law_threshold
    assert cal.threshold >= cal.derived - 1e-9
    # what calibrate prints names no inflation (the plant path has none), and no NaN
    text = " ".join(cal.summary_lines())
    assert "nan" not in text and "inflation" not in text and "the laws' own" in text
    # the commissioning report's assessment reads the same tail against the same laws
    assessed = assess_plant_threshold(cfg, run, cal.threshold)
    assert assessed.law_threshold == pytest.approx(cal.law_threshold, rel=1e-12)
    assert assessed.expected_per_million == pytest.approx(cal.expected_per_million, rel=1e-9)
