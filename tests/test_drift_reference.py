"""The sequential reference of the a1 drift (arxfdi.bench.stochastic.drift_sequential_reference):
its Shiryaev-Roberts threshold ``A = ARL0 / g`` is exact from theory, so on fault-free data the
mean time to a false alarm is at least ``g A``."""

from __future__ import annotations

import numpy as np
import pytest

from arxfdi.bench import stochastic as st


@pytest.mark.parametrize("known", [0.002, 0.0])
def test_the_shiryaev_roberts_threshold_keeps_its_false_alarm_rate(known):
    g, a_thr = 5, 40.0  # E[T] >= g A = 200 without a change
    rng = np.random.default_rng([41, int(known > 0)])
    w_a = 2.0 / (1.0 - 0.64)
    D = np.diag(np.sqrt(w_a / np.array([w_a, 1.0])))
    s2 = 2.0 * np.log(a_thr) * 3.0 / (w_a * np.array([100.0, 300.0]) ** 3)
    wts = np.full(2, 0.5)
    times = []
    for _ in range(150):
        y, u = st.p1(3000, rng)
        t = st._sr_drift_run(y, u, np.array([0.8, 1.0]), D, s2, wts, known, np.log(a_thr),
                             g, 3000, 1)  # fmt: skip
        times.append(t if t >= 0 else 3000)  # censored at the record's end (lowers the mean)
    mean = float(np.mean(times))
    assert mean >= g * a_thr
    # and the bound is not empty: with a threshold 20 times lower the alarms come sooner
    y, u = st.p1(3000, rng)
    assert 0 < st._sr_drift_run(y, u, np.array([0.8, 1.0]), D, s2, wts, known,
                                np.log(a_thr / 20.0), g, 3000, 1) < mean  # fmt: skip


def test_the_estimated_reference_delay_agrees_with_the_bank_alone_and_costs_with_error():
    """``robust_reference``'s simulator (a reference off by a draw of its estimation error)
    with a reference from ~infinitely many samples equals ``parameter_parts``' bank alone on the
    true theta (two independent simulators of one quantity), and a reference from 100 samples
    with the same thresholds detects an a1 +0.1 change later on average (the error in the
    wrong direction costs more than the right one gains)."""
    from arxfdi import Diagnoser

    cfg = st.p1_config(("parameter",), method="fixed")
    structure = Diagnoser.from_config(cfg).structure
    Sigma = np.diag([2.0 / (1 - 0.64), 1.0])
    bank = st.par.designs(structure, np.array([0.8, 1.0]), ["a1", "b_u_1"], Sigma, 1.0,
                          rate=1e-4, n_ref=np.inf, n_scale=np.inf)  # fmt: skip
    delta = np.array([0.1, 0.0])
    a, sa = st._estimated_reference_delay(bank.delta, bank.h, delta, 10**12, 1500, 1)
    b, sb = st._bank_delay(bank, delta, 1500, 2, 0)
    assert abs(a - b) < 4.0 * np.hypot(sa, sb)
    c, sc = st._estimated_reference_delay(bank.delta, bank.h, delta, 100, 1500, 3)
    assert c - a > 4.0 * np.hypot(sa, sc)
