"""The compiled fusion step (arxfdi.plant.fusion_kernel) against the NumPy reference scan.

Both paths run on the same subsystem engine (the compiled one), so every difference comes
from the fusion step: events, trace and checkpoints must agree to a relative 1e-9.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from arxfdi.diagnoser import isolated
from arxfdi.model.line import LineFault, line_config, simulate_line, snr_magnitude
from arxfdi.plant.diagnoser import PlantDiagnoser, _compiled_fusion
from arxfdi.plant.fusion import NoiseScale

pytest.importorskip("numba")

RTOL = 1e-9


def _plant(cfg, fusion: str) -> PlantDiagnoser:
    """``fusion = "compiled"`` (what ``engine="auto"`` runs) or ``"reference"`` (NumPy scan)."""
    diag = PlantDiagnoser.from_config(cfg, engine="auto")
    assert diag._fused is not None
    if fusion == "reference":
        diag._fused = None  # the reference scan on the same (compiled) subsystems
    return diag


def _close(a, b, where="event") -> None:
    """Equal structure and values; floats to a relative ``RTOL`` (NaN equal to NaN)."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), where
        for k in a:
            _close(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, (list, tuple)):
        assert isinstance(b, (list, tuple)) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _close(x, y, f"{where}[{i}]")
    elif isinstance(a, float) and not isinstance(a, bool):
        assert isinstance(b, float), where
        assert (math.isnan(a) and math.isnan(b)) or a == pytest.approx(b, rel=RTOL), where
    else:
        assert a == b, where


def _same_events(got, ref) -> None:
    assert len(got) == len(ref)
    for i, (e, r) in enumerate(zip(got, ref, strict=True)):
        _close(e.to_dict(), r.to_dict(), f"event {i}")


def _same_trace(got: pd.DataFrame, ref: pd.DataFrame) -> None:
    assert list(got.columns) == list(ref.columns) and len(got) == len(ref)
    for c in ref.columns:
        a, b = got[c].to_numpy(), ref[c].to_numpy()
        if b.dtype.kind == "f":
            np.testing.assert_allclose(a, b, rtol=RTOL, atol=0.0, equal_nan=True, err_msg=c)
        else:
            pd.testing.assert_series_equal(got[c], ref[c])


def _three_zones():
    faults = [LineFault("T2", "step", 900, 1.2), LineFault("df1", "drift", 1250, 0.6)]
    data = simulate_line(1600, n_zones=3, sigma_e=0.2, rng=11, faults=faults)[0]
    cfg = line_config(3, warmup=100, fusion={"warmup": 300, "noise_window": 500})
    return cfg, data


def _four_zones():
    """An outlier (removed from the stored residuals), then a step (a joint-fit component),
    and missing samples (scan spans with a missing value are skipped)."""
    faults = [
        LineFault("T3", "outlier", 1000, snr_magnitude("T3", "outlier", 10.0, n_zones=4)),
        LineFault("df2", "step", 1200, snr_magnitude("df2", "step", 6.0, n_zones=4)),
    ]
    data = simulate_line(1500, n_zones=4, sigma_e=0.2, rng=[20261217, 4], faults=faults)[0]
    data.iloc[700, data.columns.get_loc("T2")] = np.nan
    data.iloc[1400, data.columns.get_loc("df0")] = np.nan
    cfg = line_config(4, warmup=100, fusion={"warmup": 300, "noise_window": 500})
    return cfg, data


def _three_zones_noise_law():
    """Every subsystem with a fitted noise law (``[subsystems.noise] ar, dof``): whitened
    residuals and signatures and tail factors in the scan (fusion notes, *Noise law*)."""
    cfg, data = _three_zones()
    for k, sub in enumerate(cfg["subsystems"]):
        sub["noise"] = {"ar": [0.3, -0.1][: 1 + k % 2], "dof": 5.0 + k}
    return cfg, data


CASES = {
    "three_zones": _three_zones,
    "four_zones_outlier": _four_zones,
    "three_zones_noise_law": _three_zones_noise_law,
}


@pytest.fixture(scope="module", params=list(CASES))
def runs(request):
    cfg, data = CASES[request.param]()
    ref = _plant(cfg, "reference").process(data)
    got = _plant(cfg, "compiled").process(data)
    return request.param, cfg, data, ref, got


def test_compiled_fusion_gives_the_reference_events_and_trace(runs):
    name, _, _, ref, got = runs
    firsts = [(e.location, e.shape) for e in isolated(ref.events)]
    if name.startswith("three_zones"):
        assert firsts == [("T2", "step"), ("df1", "drift")]
        assert any(e.revision > 0 for e in ref.events)  # re-estimated with components active
    else:
        assert ("T3", "outlier") in firsts and ("df2", "step") in firsts
    _same_events(got.events, ref.events)
    assert got.subsystem_events == ref.subsystem_events
    _same_trace(got.trace, ref.trace)
    stat = ref.trace["stat"].to_numpy()
    assert np.isfinite(stat).sum() > 500 and np.nanmax(stat) >= ref.threshold


def test_direct_signature_fallback_gives_the_reference(runs):
    """With the Gram-form guard forced off, every sum is taken on the built signature."""
    _, cfg, data, ref, _ = runs
    diag = _plant(cfg, "compiled")
    diag._fused.gmax[:] = np.inf
    got = diag.process(data)
    _same_events(got.events, ref.events)
    _same_trace(got.trace, ref.trace)


def test_compiled_checkpoint_continues_exactly_and_in_the_reference(runs, tmp_path):
    """A compiled run split at a checkpoint equals the uninterrupted compiled run exactly, and
    the checkpoint continued by the reference scan agrees to RTOL (same checkpoint format)."""
    name, cfg, data, ref, got = runs
    # after accommodation / during isolation
    split = 1330 if name.startswith("three_zones") else 1210
    diag = _plant(cfg, "compiled")
    a = diag.process(data.iloc[:split])
    path = tmp_path / "ckpt.npz"
    diag.save(path)
    b = PlantDiagnoser.load(path, engine="auto")
    assert b._fused is not None
    rest = b.process(data.iloc[split:])
    assert a.events + rest.events == got.events
    pd.testing.assert_frame_equal(
        pd.concat([a.trace, rest.trace], ignore_index=True), got.trace, check_exact=True
    )
    again = PlantDiagnoser.load(path, engine="auto")
    again._fused = None
    rest_ref = again.process(data.iloc[split:])
    _same_events(a.events + rest_ref.events, ref.events)


def test_compiled_fusion_on_reference_subsystems_equals_the_reference_plant():
    """Subsystems on another engine than the compiled one: their values are read through
    ``Diagnoser.last_step``; the plant equals ``engine="reference"`` (both fusion paths)."""
    cfg, data = _three_zones()
    data = data.iloc[:1000]
    ref = PlantDiagnoser.from_config(cfg, engine="reference")
    assert ref._fused is None
    res_ref = ref.process(data)
    mixed = PlantDiagnoser.from_config(cfg, engine="reference")
    mixed._fused = _compiled_fusion(mixed, "auto")
    res = mixed.process(data)
    assert [(e.location, e.shape) for e in isolated(res_ref.events)] == [("T2", "step")]
    _same_events(res.events, res_ref.events)
    _same_trace(res.trace, res_ref.trace)


def test_engine_selects_the_fusion_path():
    cfg = line_config(2)
    assert PlantDiagnoser.from_config(cfg, engine="reference")._fused is None
    assert PlantDiagnoser.from_config(cfg, engine="kernel")._fused is not None


def test_noise_scale_update_is_the_same_for_numpy_and_python_floats():
    rng = np.random.default_rng(20261217)
    zs = rng.normal(scale=0.3, size=400)
    zs[[5, 50]] = np.nan
    zs[60] = np.inf
    zs[[0, 70]] = 0.0
    zs[[100, 101]] = 40.0  # winsorised
    zs[200:230] = 1e-160  # variance near underflow
    for window in (10, 2000):
        ref, fast = NoiseScale(window), NoiseScale(window)
        for z in zs:
            ref.update(z)
            fast.update(float(z))
            assert (fast.var == ref.var or (np.isnan(ref.var) and np.isnan(fast.var))) and (
                fast.count == ref.count
            )
        assert ref.count == zs.size - 3  # NaN, NaN, inf skipped


def test_kernel_engine_last_values_equal_last_step():
    cfg = line_config(3, warmup=30)
    data = simulate_line(200, n_zones=3, sigma_e=0.2, rng=5)[0].to_numpy()
    diag = PlantDiagnoser.from_config(cfg, engine="kernel")
    seen = 0
    for row in data:
        for k, d in enumerate(diag.subsystems):
            oi, ii = diag._cols[k]
            d.update(row[oi], row[ii])
            rec = d.last_step
            theta = np.empty(d.structure.n_params)
            z, tmax = d._engine.last_values(theta)
            assert (z == rec.z or (np.isnan(z) and np.isnan(rec.z))) and np.array_equal(
                theta, rec.theta
            )
            if rec.t_row is None:
                assert np.isnan(tmax)
            else:
                seen += 1
                assert tmax == float(np.max(np.abs(rec.t_row)))
    assert seen > 100


def test_a_compiled_plant_diagnoser_can_be_forked_by_deepcopy():
    """``copy.deepcopy`` forks a run (the winding study does); the copy continues identically."""
    import copy

    meas, _ = simulate_line(1500, n_zones=2, rng=3, faults=[LineFault("T1", "step", 900, 1.0)])
    diag = PlantDiagnoser.from_config(line_config(2, warmup=100))
    if diag._fused is None:
        pytest.skip("numba not available: no compiled fusion to copy")
    diag.process(meas.iloc[:800], trace=False)
    fork = copy.deepcopy(diag)
    a = diag.process(meas.iloc[800:], trace=False).events
    b = fork.process(meas.iloc[800:], trace=False).events
    assert a, "the step at 900 is reported"
    assert [e.to_dict() for e in a] == [e.to_dict() for e in b]
