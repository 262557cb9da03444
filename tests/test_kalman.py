"""The robust noise-adaptive Kalman identifier (arxfdi.engine.kalman), alone and in the
diagnoser's two detection modes."""

from __future__ import annotations

import numpy as np
import pytest

from arxfdi import Diagnoser
from arxfdi.engine import identification as ident
from arxfdi.engine import kalman as K
from arxfdi.errors import ConfigError


def _data(n: int, seed: int, *, sigma=0.5, outliers=0.0, theta=(0.8, 1.0)):
    rng = np.random.default_rng(seed)
    u = rng.standard_normal(n)
    e = sigma * rng.standard_normal(n)
    if outliers:
        hit = rng.random(n) < outliers
        e[hit] += 10 * sigma * rng.choice([-1.0, 1.0], hit.sum())
    y = np.zeros(n)
    for t in range(1, n):
        y[t] = theta[0] * y[t - 1] + theta[1] * u[t - 1] + e[t]
    phis = np.column_stack((y[:-1], u[:-1]))
    return phis, y[1:]


def _state(robust="student", q=(0.0,), prior=1.0, rho=1.0, sigma1=0.5, p0=100.0):
    opts = K.KalmanOptions(tuple(q), 4.0, robust, rho, prior, 5)
    return K.init_kalman(ident.init_state(2, p0=p0, sigma1=sigma1), opts)


def test_without_contamination_and_with_a_fixed_variance_it_is_the_textbook_filter():
    phis, ys = _data(400, 0)
    q = np.array([1e-4, 4e-4])
    R = 0.25
    st = _state("none", q=tuple(q), prior=1e12, sigma1=np.sqrt(R), p0=100.0)
    theta, P = np.zeros(2), 100.0 * R * np.eye(2)  # P_tilde(0) = p0 I, so P(0) = p0 R I
    for phi, y in zip(phis, ys, strict=True):
        st, e, ok = K.update(st, phi, y)
        assert ok
        Pm = P + np.diag(q)
        gain = Pm @ phi / (phi @ Pm @ phi + R)
        assert e == pytest.approx(y - phi @ theta, abs=1e-9)
        theta = theta + gain * (y - phi @ theta)
        P = Pm - np.outer(gain, phi @ Pm)
        np.testing.assert_allclose(st.theta, theta, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(st.P * st.s2, P, rtol=1e-7, atol=1e-14)


def test_with_no_random_walk_it_is_recursive_least_squares():
    phis, ys = _data(300, 1)
    st = _state("none", prior=1e12, sigma1=1.0, p0=1e4)
    rls = ident.init_state(2, p0=1e4, sigma1=1.0)
    for phi, y in zip(phis, ys, strict=True):
        st, _, _ = K.update(st, phi, y)
        rls, _, _ = ident.update(rls, phi, y, method="rls")
    np.testing.assert_allclose(st.theta, rls.theta, rtol=1e-8)
    np.testing.assert_allclose(st.P, rls.P, rtol=1e-6)


def test_the_noise_variance_is_learnt_on_line():
    phis, ys = _data(4000, 2, sigma=0.5)
    st = _state("none", rho=1.0, prior=1.0, sigma1=3.0)
    for phi, y in zip(phis, ys, strict=True):
        st, _, _ = K.update(st, phi, y)
    assert st.s2 == pytest.approx(0.25, rel=0.08)
    assert K.alpha_at(st.t, st.options) == pytest.approx(1.0 + 0.5 * st.t)


def _rmse(robust, outliers, seed):
    phis, ys = _data(2000, seed, outliers=outliers)
    st = _state(robust, rho=0.999)
    err = []
    for k, (phi, y) in enumerate(zip(phis, ys, strict=True)):
        st, _, _ = K.update(st, phi, y)
        if k >= 500:
            err.append(st.theta - np.array([0.8, 1.0]))
    return float(np.sqrt(np.mean(np.square(err))))


def test_robust_updates_resist_ten_sigma_outliers():
    clean = np.mean([_rmse("none", 0.0, s) for s in range(2)])
    plain = np.mean([_rmse("none", 0.05, s) for s in range(2)])
    student = np.mean([_rmse("student", 0.05, s) for s in range(2)])
    huber = np.mean([_rmse("huber", 0.05, s) for s in range(2)])
    assert plain > 1.5 * clean
    assert student < 1.25 * clean
    assert huber < 0.8 * plain


def test_non_finite_samples_are_refused():
    st = _state()
    new, e, ok = K.update(st, np.array([np.nan, 1.0]), 1.0)
    assert not ok and np.isnan(e) and new.n_rejected == 1
    np.testing.assert_array_equal(new.theta, st.theta)
    assert new.options is st.options


def _cfg(mode):
    return {
        "model": {"output": "y", "na": 1, "inputs": [{"name": "u", "nb": 1, "delay": 1}]},
        "identification": {
            "method": "kalman",
            "sigma1": 0.5,
            "kalman": {"process_noise": [1e-6, 1e-6], "dof": 4.0},
        },
        "detection": {"mode": mode, "warmup": 50},
        "faults": {"locations": ["y", "u"]},
    }


@pytest.mark.parametrize("mode", ["paper", "default"])
def test_kalman_identification_in_both_detection_modes(mode, tmp_path):
    phis, ys = _data(1500, 3)
    y = np.concatenate(([0.0], ys))
    u = np.concatenate((phis[:, 1], [0.0]))
    y[1000:] += 5.0  # a bias on the output
    whole = Diagnoser.from_config(_cfg(mode))
    assert whole.engine in ("ReferenceEngine", "DefaultEngine")
    res = whole.process(y, u, trace=False)
    assert any(e.location == "y" and abs(e.occurred_at - 1000) <= 3 for e in res.events)
    if mode == "default":  # accommodated: identification never sees the bias
        np.testing.assert_allclose(whole.theta, [0.8, 1.0], atol=0.05)
    loop = Diagnoser.from_config(_cfg(mode))
    events = [e for k in range(len(y)) for e in loop.update(y[k], [u[k]])]
    assert [e.to_dict() for e in events] == [e.to_dict() for e in res.events]
    first = Diagnoser.from_config(_cfg(mode))
    part = first.process(y[:900], u[:900], trace=False).events
    first.save(tmp_path / "ck.npz")
    again = Diagnoser.load(tmp_path / "ck.npz")
    rest = again.process(y[900:], u[900:], trace=False).events
    assert [e.to_dict() for e in part + rest] == [e.to_dict() for e in res.events]
    np.testing.assert_array_equal(again.theta, whole.theta)


def test_the_compiled_engines_do_not_run_the_kalman_filter():
    with pytest.raises(ConfigError, match="does not support"):
        Diagnoser.from_config(_cfg("default"), engine="kernel")
    bad = _cfg("paper")
    bad["identification"]["forgetting"] = 0.99
    with pytest.raises(ConfigError, match="process_noise"):
        Diagnoser.from_config(bad)
    bad = _cfg("paper")
    bad["model"]["inputs"][0]["nb"] = 2  # three parameters, two random-walk variances
    with pytest.raises(ConfigError, match="process_noise has 2 values, expected 1 or 3"):
        Diagnoser.from_config(bad)


def test_kalman_identification_inside_a_plant(tmp_path):
    """``[identification] method = "kalman"`` in a plant configuration: every subsystem runs
    the filter; faults are isolated, a loop of ``update`` equals ``process`` and a checkpoint
    continues exactly."""
    from arxfdi import PlantDiagnoser
    from arxfdi.diagnoser import isolated
    from arxfdi.model.line import LineFault, line_config, simulate_line

    cfg = line_config(3, warmup=100, fusion={"warmup": 300, "noise_window": 500})
    cfg["identification"] = {**cfg.get("identification", {}), "method": "kalman"}
    cfg["identification"]["kalman"] = {"process_noise": 1e-7}
    data, _ = simulate_line(1600, n_zones=3, sigma_e=0.2, rng=11,
                            faults=[LineFault("T2", "step", 900, 1.2)])  # fmt: skip
    whole = PlantDiagnoser.from_config(cfg, engine="reference")
    assert all(d.config.identification.method == "kalman" for d in whole.subsystems)
    res = whole.process(data)
    firsts = isolated(res.events)
    assert any(e.location == "T2" and e.shape == "step" and abs(e.occurred_at - 900) <= 3
               for e in firsts)  # fmt: skip
    first = PlantDiagnoser.from_config(cfg, engine="reference")
    a = first.process(data.iloc[:950])
    first.save(tmp_path / "plant.npz")
    again = PlantDiagnoser.load(tmp_path / "plant.npz", engine="reference")
    b = again.process(data.iloc[950:])
    assert a.events + b.events == res.events


def _sensor_rmse(robust: str, seed: int, *, lags: int, where: str, n: int = 3000) -> float:
    """RMSE of theta (samples 500..n) on P1 with 5 % of 10-sigma outliers on the output sensor
    (``where = "sensor"``: the measured y, which is also the next regressor), in the equation
    noise (``"noise"``: a true output, through 1 / A(q)) or none (``"clean"``)."""
    rng = np.random.default_rng([41, seed])
    u = rng.standard_normal(n)
    e = 0.5 * rng.standard_normal(n)
    hit = rng.random(n) < 0.05
    o = np.where(hit, 5.0 * rng.choice([-1.0, 1.0], n), 0.0) if where != "clean" else 0.0 * u
    if where == "noise":
        e = e + o
    y = np.zeros(n)
    for t in range(1, n):
        y[t] = 0.8 * y[t - 1] + u[t - 1] + e[t]
    ym = y + o if where == "sensor" else y
    opts = K.KalmanOptions((1e-6,), 4.0, robust, 0.999, 1.0, 5, output_lags=lags)
    st = K.init_kalman(ident.init_state(2, p0=100.0, sigma1=0.5), opts)
    err = []
    for t in range(1, n):
        st, _, _ = K.update(st, np.array([ym[t - 1], u[t - 1]]), ym[t])
        if t >= 500:
            err.append(st.theta - [0.8, 1.0])
    return float(np.sqrt(np.mean(np.square(err))))


def test_flagged_outputs_are_kept_out_of_later_regressors():
    """A sensor outlier is also the next regressor's y(t-1): cleaned from it (replaced by its
    prediction) the robust filter is as good as on clean data; without the cleaning it is
    several times worse.  An equation-noise outlier is a true output and stays in the
    regressor (the next error tells the two apart)."""
    clean = np.mean([_sensor_rmse("none", s, lags=0, where="clean") for s in range(2)])
    cleaned = np.mean([_sensor_rmse("student", s, lags=1, where="sensor") for s in range(2)])
    kept = np.mean([_sensor_rmse("student", s, lags=0, where="sensor") for s in range(2)])
    assert cleaned < 1.3 * clean
    assert kept > 2.0 * cleaned
    innov = np.mean([_sensor_rmse("student", s, lags=1, where="noise") for s in range(2)])
    innov0 = np.mean([_sensor_rmse("student", s, lags=0, where="noise") for s in range(2)])
    assert innov < 1.2 * innov0


def _first_outliers(seed: int, n: int = 400, sigma: float = 0.5):
    """P1 with 10-sigma outliers on the output sensor at samples 1 and 2 (the diffuse start's
    exact fit) and at 5 % of the others."""
    rng = np.random.default_rng([53, seed])
    u = rng.standard_normal(n)
    e = sigma * rng.standard_normal(n)
    y = np.zeros(n)
    for t in range(1, n):
        y[t] = 0.8 * y[t - 1] + u[t - 1] + e[t]
    o = np.zeros(n)
    hit = rng.random(n) < 0.05
    o[hit] = 10 * sigma * rng.choice([-1.0, 1.0], hit.sum())
    o[1], o[2] = 10 * sigma, -10 * sigma
    return y + o, u


@pytest.mark.parametrize("robust", ["student", "huber"])
def test_the_robust_start_recovers_from_outliers_among_the_first_samples(robust):
    """From theta = 0, P0 = 100 I the filter fits its first samples exactly: with outliers
    there it is far off after 100 samples; the robust start (MM-estimate on those 100 samples)
    is not, and its noise variance is below the diffuse start's (which absorbed the misfit)."""
    far, near = 0, 0
    for seed in range(4):
        ym, u = _first_outliers(seed)
        ends = []
        for start in (0, K.start_samples(2)):
            opts = K.KalmanOptions((1e-6,), 4.0, robust, 0.999, 1.0, 5, output_lags=1,
                                   start=start)  # fmt: skip
            st = K.init_kalman(ident.init_state(2, p0=100.0, sigma1=0.5), opts)
            for t in range(1, 101):
                st, _, _ = K.update(st, np.array([ym[t - 1], u[t - 1]]), ym[t])
            ends.append(st)
        diffuse, started = ends
        assert started.block is None and diffuse.block is None
        far += np.max(np.abs(diffuse.theta - [0.8, 1.0])) > 0.3
        near += np.max(np.abs(started.theta - [0.8, 1.0])) < 0.15 and started.s2 < diffuse.s2
    assert far >= 3 and near == 4


def test_the_mm_estimate_resists_leverage_points():
    """30 % of the rows with a gross regressor and response (bad leverage points): least
    squares is pulled away, the MM-estimate stays; on clean rows the two agree (95 %
    efficiency)."""
    rng = np.random.default_rng(61)
    X = np.column_stack((rng.standard_normal(200), np.ones(200)))
    y = X @ [2.0, -1.0] + 0.3 * rng.standard_normal(200)
    theta, s = K.mm_estimate(X, y)
    ls = np.linalg.lstsq(X, y, rcond=None)[0]
    assert np.max(np.abs(theta - ls)) < 0.05 and 0.2 < s < 0.4
    bad = rng.random(200) < 0.3
    X[bad, 0] = 10.0 + rng.standard_normal(bad.sum())
    y[bad] = -20.0 + rng.standard_normal(bad.sum())
    theta, _ = K.mm_estimate(X, y)
    ls = np.linalg.lstsq(X, y, rcond=None)[0]
    assert np.max(np.abs(theta - [2.0, -1.0])) < 0.1
    assert np.max(np.abs(ls - [2.0, -1.0])) > 1.0
    assert K.mm_estimate(np.ones((50, 2)), np.ones(50)) is None  # rank 1: no start


def test_the_diagnoser_starts_robustly_unless_theta_is_commissioned(tmp_path):
    """No ``theta`` configured: the robust start on the first ``start_samples`` samples,
    checkpointed with its rows (a checkpoint inside the block continues exactly); a
    commissioned ``theta`` is an informed prior: no start."""
    phis, ys = _data(600, 5, outliers=0.05)
    y = np.concatenate(([0.0], ys))
    u = np.concatenate((phis[:, 1], [0.0]))
    cfg = _cfg("default")
    whole = Diagnoser.from_config(cfg)
    assert whole.spec.ident0.options.start == K.start_samples(2) == 100
    res = whole.process(y, u, trace=False)
    first = Diagnoser.from_config(cfg)
    part = first.process(y[:50], u[:50], trace=False).events
    first.save(tmp_path / "ck.npz")
    again = Diagnoser.load(tmp_path / "ck.npz")
    assert again._engine.ident.block is not None
    rest = again.process(y[50:], u[50:], trace=False).events
    assert [e.to_dict() for e in part + rest] == [e.to_dict() for e in res.events]
    np.testing.assert_array_equal(again.theta, whole.theta)
    np.testing.assert_allclose(whole.theta, [0.8, 1.0], atol=0.08)
    cfg["identification"]["theta"] = [0.8, 1.0]
    assert Diagnoser.from_config(cfg).spec.ident0.options.start == 0
