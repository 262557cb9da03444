"""The noise model's variance ratio over the longest window: the colour its AR model misses
(a closed loop's slow oscillation, as on the Tennessee Eastman process of docs/tep.md)."""

from __future__ import annotations

import numpy as np

from arxfdi.tune.noise import fit_noise_model, variance_ratio


def test_white_innovations_are_flagged_at_about_the_stated_rate():
    rng = np.random.default_rng(4)
    flagged = 0
    reps = 2000
    for _ in range(reps):
        vr, se = variance_ratio(rng.standard_normal(494), 31)
        flagged += vr > 1.0 + 2.33 * se
    assert flagged / reps < 0.025  # 1 % one-sided, with the small-sample skew


def test_a_slow_oscillation_is_white_to_the_ar_model_and_seen_by_the_variance_ratio():
    rng = np.random.default_rng(9)
    n = 494
    e = rng.standard_normal(n) + 0.5 * np.sin(2 * np.pi * np.arange(n) / 150.0)
    nm = fit_noise_model(e, span=31)
    # the AR model finds (almost) nothing, so its own long-run variance says white
    assert nm.long_run_ratio < 1.3
    assert nm.low_frequency_colour and nm.variance_ratio > 1.5
    (line,) = nm.variance_ratio_lines()
    assert "misses" in line and "31" in line
    white = fit_noise_model(rng.standard_normal(n), span=31)
    assert not white.low_frequency_colour
    assert "misses" not in white.variance_ratio_lines()[0]
    assert fit_noise_model(e).variance_ratio_lines() == []  # span not given: not measured


def test_identify_reports_it_over_the_configured_longest_window(tmp_path):
    from arxfdi.tune.identify import identify_file

    rng = np.random.default_rng(12)
    n = 800
    u = rng.standard_normal(n)
    y = np.zeros(n)
    for t in range(1, n):
        y[t] = 0.5 * y[t - 1] + 0.8 * u[t - 1] + 0.1 * rng.standard_normal()
    y += 0.06 * np.sin(2 * np.pi * np.arange(n) / 200.0)  # unmodelled, bounded, slow
    path = tmp_path / "d.csv"
    np.savetxt(path, np.column_stack([u, 80.0 + y]), delimiter=",", header="u,y", comments="")
    start = {"model": {"output": "y", "inputs": ["u"]}, "detection": {"half_window": 8}}
    result, _, _ = identify_file(path, start)
    assert result.noise.span == 25  # 3m + 1
    assert result.noise.low_frequency_colour
    assert any("variance ratio" in line for line in result.summary_lines())
