"""`arxfdi calibrate`'s inflation floor is a guard the data can overrule: a bounded slow
oscillation left in the residual (a closed loop's, as on the Tennessee Eastman process of
docs/tep.md) inflates the statistics' variance far more than their maxima."""

from __future__ import annotations

import numpy as np
import pandas as pd

from arxfdi import Diagnoser
from arxfdi.io.config import load_config
from arxfdi.io.timebase import RunData, TimeBase
from arxfdi.model.structure import ARXStructure
from arxfdi.tune.calibrate import MIN_BLOCKS_SHOWN, calibrate_default_run

S = ARXStructure("y", 1, [{"name": "u", "nb": 2, "delay": 1}])
THETA = np.array([0.7, 0.5, 0.3])
AMPLITUDE, PERIOD = 0.12, 600.0  # of the oscillation, against white noise of SD 0.1


def _record(n: int, seed: int, phase: float) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    u = rng.standard_normal((n, 1))
    v = 0.1 * rng.standard_normal(n)
    y = np.zeros(n)
    for t in range(2, n):
        y[t] = THETA[0] * y[t - 1] + THETA[1] * u[t - 1, 0] + THETA[2] * u[t - 2, 0] + v[t]
    y += AMPLITUDE * np.sin(2 * np.pi * np.arange(n) / PERIOD + phase)  # not in the model
    return y, u


def _cfg(**detection) -> dict:
    return {
        "model": S.to_dict(),
        "identification": {"theta": THETA.tolist(), "p0": 1e-4, "sigma1": 0.1},
        "detection": {"half_window": 5, **detection},
    }


def _run(y, u) -> RunData:
    tb = TimeBase(grid_of_row=np.arange(y.size), n_grid=y.size, segment_starts=[0])
    return RunData(frame=pd.DataFrame({"y": y, "u": u[:, 0]}), y=y, u=u, timebase=tb)


def test_a_long_record_whose_tail_is_light_overrules_the_inflation_floor():
    y, u = _record(20_000, seed=5, phase=0.0)
    cal = calibrate_default_run(load_config(_cfg()), _run(y, u), 1.0)
    assert cal.method == "extrapolated" and cal.n_blocks >= MIN_BLOCKS_SHOWN
    # the bulk is inflated (k well above the law's), the floor c sqrt(k / k_law) with it ...
    assert cal.inflation > 1.8 * cal.law_inflation
    assert cal.floor > 1.3 * cal.derived
    # ... but the tail fit of hundreds of maxima expects the target far below the floor
    assert cal.floor_shown_high
    assert cal.derived <= cal.threshold < 0.85 * cal.floor, cal
    lo, hi = cal.expected_interval
    assert lo <= cal.target_per_million <= hi
    assert any("is not used" in line for line in cal.summary_lines())
    # and the threshold keeps its promise on new data of the process: at most 1 alarm on
    # 10^5 samples (the target means 0.1)
    y2, u2 = _record(100_000, seed=6, phase=1.0)
    res = Diagnoser(load_config(_cfg(threshold=cal.threshold))).process(y2, u2)
    assert sum(1 for e in res.events if e.revision == 0) <= 1


def test_a_short_record_keeps_the_floor():
    """800 samples: fewer than MIN_BLOCKS_SHOWN block maxima, the floor stays the guard."""
    y, u = _record(800, seed=7, phase=0.0)
    cal = calibrate_default_run(load_config(_cfg()), _run(y, u), 1.0)
    assert cal.n_blocks < MIN_BLOCKS_SHOWN
    assert not cal.floor_shown_high
    assert cal.threshold >= cal.floor - 1e-3
