import numpy as np
import pandas as pd
import pytest

import arxfdi
from arxfdi import ConfigError, Diagnoser, ShapeError
from arxfdi.engine.decision import scan
from arxfdi.model.annealing import ANNEALING_STRUCTURE as S
from arxfdi.model.annealing import ANNEALING_THETA as TH
from arxfdi.model.annealing import annealing_config, simulate_annealing
from arxfdi.model.faults import inject_fault
from arxfdi.model.residuals import residuals

ENGINES = ["reference", "auto"]


def _faulty(seed=5, n=700, sigma_e=0.1):
    y, u = simulate_annealing(n, sigma_e=sigma_e, rng=seed)
    y, u = inject_fault(S, y, u, location="T2", shape="step", onset=350, omega=2.0)
    y, u = inject_fault(S, y, u, location="T1", shape="outlier", onset=520, omega=-4.0)
    return y, u


def _frame(y, u):
    return pd.DataFrame(np.column_stack([y, u]), columns=[S.output, *S.input_names])


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("method", ["robust", "rls", "fixed"])
def test_process_equals_a_loop_of_update(method, engine):
    y, u = _faulty()
    cfg = annealing_config(method=method, warmup=60)
    batch = Diagnoser.from_config(cfg, engine=engine).process(_frame(y, u))
    diag = Diagnoser.from_config(cfg, engine=engine)
    events, z, thetas, t_rows = [], [], [], {}
    for k in range(len(y)):
        events.extend(diag.update(y[k], u[k]))
        step = diag.last_step
        z.append(step.z)
        thetas.append(step.theta)
        if step.t_row is not None:
            t_rows[step.centre] = step.t_row
    assert events == batch.events
    assert len(events) >= 1
    tr = batch.trace
    np.testing.assert_array_equal(tr["sample"], np.arange(len(y)))
    np.testing.assert_array_equal(tr["z"].to_numpy(), np.array(z))
    first = S.max_lag
    np.testing.assert_array_equal(
        tr[list(S.param_names)].to_numpy()[first:], np.array(thetas)[first:]
    )
    assert tr[list(S.param_names)].iloc[:first].isna().all().all()
    tcols = [f"t:{lab}" for lab in diag.labels]
    expected = np.full((len(y), len(tcols)), np.nan)
    for c, row in t_rows.items():
        expected[c] = row
    np.testing.assert_array_equal(tr[tcols].to_numpy(), expected)
    np.testing.assert_array_equal(tr["max_abs_t"].to_numpy(), np.abs(expected).max(axis=1))


@pytest.mark.parametrize("engine", ENGINES)
def test_checkpoint_round_trip_at_several_split_points(tmp_path, engine):
    y, u = _faulty()
    cfg = annealing_config(warmup=60)
    full = Diagnoser.from_config(cfg, engine=engine).process(y, u)
    for splits in ([100], [355, 360], [1, 2, 3, 530], [365, 600]):
        diag = Diagnoser.from_config(cfg, engine=engine)
        events, traces, start = [], [], 0
        for k, stop in enumerate([*splits, len(y)]):
            res = diag.process(y[start:stop], u[start:stop])
            events += res.events
            traces.append(res.trace)
            path = tmp_path / f"ck{k}.npz"
            diag.save(path)
            diag = Diagnoser.load(path, engine=engine)
            start = stop
        assert events == full.events, splits
        joined = pd.concat(traces).drop_duplicates("sample", keep="last").reset_index(drop=True)
        pd.testing.assert_frame_equal(joined, full.trace)


def test_fixed_mode_reproduces_the_core_assumption_3_scan():
    y, u = _faulty(seed=9)
    cfg = annealing_config(method="fixed", warmup=40)
    diag = Diagnoser.from_config(cfg)
    events = diag.process(y, u, trace=False).events
    z = residuals(S, TH, y, u)
    h = diag.bank.matrix(S, TH, diag.m + 1)
    dets = scan(z, h, diag.m, diag.threshold, start=S.max_lag + 40 + diag.m)
    assert [(e.detected_at, e.occurred_at) for e in events] == [
        (d.detected_at, d.occurred_at) for d in dets
    ]
    for e, d in zip(events, dets, strict=True):  # batched vs single-window sums: 1e-12
        assert e.magnitude == pytest.approx(d.magnitude, rel=1e-12)
        assert e.t_statistic == pytest.approx(d.t_statistic, rel=1e-12)
    assert [diag.bank.pair(d.index) for d in dets] == [(e.location, e.shape) for e in events]
    first = events[0]
    assert (first.location, first.shape, first.occurred_at) == ("T2", "step", 350)


@pytest.mark.parametrize("engine", ENGINES)
def test_non_finite_samples_are_skipped_and_reported(engine):
    y, u = _faulty()
    y = y.copy()
    u = u.copy()
    y[200] = np.nan
    u[300, 2] = np.inf  # df1 enters with delay 1 and 2: phi(301), phi(302) use it
    diag = Diagnoser.from_config(annealing_config(warmup=60), engine=engine)
    res = diag.process(y, u)
    assert res.n_skipped == 2
    z = res.trace["z"].to_numpy()
    assert np.isnan(z[[200, 201, 202, 301, 302]]).all()
    assert np.isfinite(z[[199, 203, 300, 303]]).all()
    assert np.all(np.isfinite(diag.theta))
    assert any(
        e.location == "T2" and e.shape == "step" and e.occurred_at == 350 for e in res.events
    )


@pytest.mark.parametrize("mode", ["paper", "default"])
@pytest.mark.parametrize("engine", ENGINES)
def test_values_that_would_overflow_are_missing_not_nan_statistics(engine, mode):
    """|y| ~ 1e200 squared overflows the window sums: such a sample is missing, like NaN."""
    y, u = _faulty()
    cfg = annealing_config(warmup=60)
    if mode == "default":
        cfg["detection"].pop("threshold")
        cfg["detection"]["mode"] = "default"
    huge, nan = y.copy(), y.copy()
    huge[200], nan[200] = -1e200, np.nan
    u_huge = u.copy()
    u_huge[300, 1] = 3e160
    u_nan = u.copy()
    u_nan[300, 1] = np.nan
    res = Diagnoser.from_config(cfg, engine=engine).process(huge, u_huge)
    ref = Diagnoser.from_config(cfg, engine=engine).process(nan, u_nan)
    assert huge[200] == -1e200 and u_huge[300, 1] == 3e160  # the caller's data is kept
    assert res.n_skipped == 2
    t_cols = res.trace.filter(like="t:").to_numpy()
    assert not np.isnan(t_cols[np.isfinite(res.trace["max_abs_t"].to_numpy())]).any()
    pd.testing.assert_frame_equal(res.trace, ref.trace)
    assert [(e.location, e.shape, e.occurred_at) for e in res.events] == [
        (e.location, e.shape, e.occurred_at) for e in ref.events
    ]
    step = Diagnoser.from_config(cfg, engine=engine)
    looped = [ev for k in range(len(y)) for ev in step.update(huge[k], u_huge[k])]
    assert [(e.location, e.occurred_at) for e in looped] == [
        (e.location, e.occurred_at) for e in res.events
    ]
    assert np.all(np.isfinite(step.theta))


def test_new_segment_restarts_regressors_and_warmup():
    y, u = _faulty()
    diag = Diagnoser.from_config(annealing_config(warmup=30))
    diag.process(y[:200], u[:200])
    theta = diag.theta
    diag.new_segment()
    np.testing.assert_array_equal(diag.theta, theta)  # the parameter estimates are kept
    res = diag.process(y[200:], u[200:])
    tr = res.trace.set_index("sample")
    assert tr.loc[200:201, "z"].isna().all() and np.isfinite(tr.loc[202, "z"])
    # first window centre: segment's first regressor 202 + warm-up 30 + m
    assert tr.loc[: 202 + 30 + 10 - 1, "max_abs_t"].isna().all()
    assert np.isfinite(tr.loc[202 + 30 + 10, "max_abs_t"])


@pytest.mark.parametrize(
    ("patch", "match"),
    [
        ({"detection": {"threshold": -1}}, r"detection.threshold"),
        ({"detection": {"window": 3}}, r"unknown key \[detection\] 'window'; allowed"),
        ({"identification": {"method": "fixed"}}, "needs theta"),
        ({"identification": {"method": "lms"}}, "identification.method"),
        ({"identification": {"theta": [0.0] * 3}}, "theta has 3 values, expected 11"),
        ({"faults": {"locations": ["T9"]}}, r"unknown fault location 'T9'; allowed"),
        ({"faults": {"shapes": ["ramp"]}}, r"unknown fault shape 'ramp'; allowed"),
        # every shape the diagnoser accepts is listed, the stochastic ones too
        ({"faults": {"shapes": ["ramp"]}}, r"allowed: \[.*'parameter_drift'.*'variance'\]"),
        ({"bogus": {}}, r"unknown key 'bogus'; allowed"),
    ],
)
def test_config_errors_name_the_key(patch, match):
    cfg = annealing_config()
    for section, values in patch.items():
        cfg.setdefault(section, {}).update(values)
    with pytest.raises(ConfigError, match=match):
        Diagnoser.from_config(cfg)


def test_a_misspelt_section_is_named_not_reported_missing():
    cfg = annealing_config()
    cfg["modl"] = cfg.pop("model")
    with pytest.raises(ConfigError, match=r"unknown key 'modl'; allowed: \[.*'model'"):
        Diagnoser.from_config(cfg)


@pytest.mark.parametrize("mode", ["default", "paper"])
def test_kernel_refusal_names_the_key(mode):
    cfg = annealing_config()
    cfg["identification"] = {**cfg.get("identification", {}), "method": "kalman"}
    cfg["detection"] = {**cfg.get("detection", {}), "mode": mode}
    with pytest.raises(ConfigError, match=r"\[identification\] method = 'kalman'"):
        Diagnoser.from_config(cfg, engine="kernel")
    assert Diagnoser.from_config(cfg, engine="auto") is not None


def test_update_checks_input_length_and_engine_name():
    diag = Diagnoser.from_config(annealing_config())
    with pytest.raises(ShapeError, match="u has 3 value"):
        diag.update(1.0, [1.0, 2.0, 3.0])
    with pytest.raises(ConfigError, match="engine 'gpu'"):
        Diagnoser.from_config(annealing_config(), engine="gpu")


def test_a_mapping_or_a_path_builds_a_diagnoser_as_from_config_does(tmp_path):
    """`Diagnoser(dict)` / `Diagnoser(path)` (and the plant's) are `from_config`'s diagnoser,
    not an AttributeError deep inside the constructor."""
    import tomli_w

    from arxfdi.bench.scenarios import fault_scenario, random_plant
    from arxfdi.model.line import line_config

    plant = random_plant(3)
    cfg = plant.config("robust")
    sc = fault_scenario(plant, plant.locations[0], "step", 10.0, 3)
    path = tmp_path / "c.toml"
    path.write_text(tomli_w.dumps(cfg), encoding="utf-8")
    want = [e.to_dict() for e in arxfdi.Diagnoser.from_config(cfg).process(sc.y, sc.u).events]
    assert want
    for source in (cfg, path, str(path)):
        got = [e.to_dict() for e in arxfdi.Diagnoser(source).process(sc.y, sc.u).events]
        assert got == want
    with pytest.raises(arxfdi.ConfigError, match="unknown key 'modl'"):
        arxfdi.Diagnoser({"modl": {}})
    pc = line_config(2)
    assert arxfdi.PlantDiagnoser(pc).config == arxfdi.PlantDiagnoser.from_config(pc).config
