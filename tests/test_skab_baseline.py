"""The PCA reference monitor of docs/skab-baseline.md: its limits and its scoring."""

from __future__ import annotations

import numpy as np
import pytest

from arxfdi.bench import skab_baseline as sb

DATA = sb.repo_root().parent / "shared" / "data"


def test_limits_hold_their_rate_on_gaussian_data():
    """T2 (exact F law) and Q (Jackson-Mudholkar) each exceed at alpha / 2 on new draws."""
    rng = np.random.default_rng(11)
    p = 8
    a = rng.normal(size=(p, p))
    cov = a @ a.T + 0.5 * np.eye(p)
    chol = np.linalg.cholesky(cov)
    model = sb.fit_pca(rng.normal(size=(3000, p)) @ chol.T + 40.0)
    assert 1 <= model.k < p
    alpha = 0.01
    t2_lim, q_lim = model.limits(alpha)
    t2, q = model.statistics(rng.normal(size=(200_000, p)) @ chol.T + 40.0)
    rate_t2, rate_q = float((t2 > t2_lim).mean()), float((q > q_lim).mean())
    assert 0.8 * alpha / 2 < rate_t2 < 1.2 * alpha / 2
    # Jackson-Mudholkar approximates a weighted chi-square; with three unequal residual
    # eigenvalues it is conservative (about 0.7 x alpha / 2 for these): never liberal
    assert 0.4 * alpha / 2 < rate_q < 1.1 * alpha / 2


def test_constant_training_signal_is_named():
    x = np.random.default_rng(2).normal(size=(50, len(sb.SIGNALS)))
    x[:, 3] = 1.0
    with pytest.raises(ValueError, match="Pressure"):
        sb.fit_pca(x)


def test_scoring_counts_runs_inside_and_outside_the_spans():
    ratio = np.zeros(100)
    ratio[[20, 21, 22]] = 2.0  # one false alarm event (a run of three rows)
    ratio[5] = 9.0  # inside the training rows: not scored
    ratio[60:70] = 3.0  # inside the span: detected, 10 rows after its start
    anomaly = np.zeros(100, bool)
    anomaly[50:80] = True
    fr = sb.FileRun("toy", ratio, anomaly, first_scored=10, step_s=1.0)
    r = sb.score([fr], 1.0, 1)
    assert (r["detected"], r["false"]) == (1, 1)
    assert r["median_delay_s"] == 10.0
    assert r["hours"] == pytest.approx(60 / 3600)
    r3 = sb.score([fr], 1.0, 3)  # the false run has exactly three rows
    assert (r3["detected"], r3["false"], r3["median_delay_s"]) == (1, 1, 12.0)
    r4 = sb.score([fr], 1.0, 4)
    assert (r4["detected"], r4["false"]) == (1, 0)
    assert sb.score([fr], 2.5, 1)["false"] == 0


@pytest.mark.skipif(not (DATA / "skab").is_dir(), reason="../shared/data (SKAB) is absent")
def test_on_skab_persistence_only_removes_alarms(tmp_path, monkeypatch):
    fr = sb.runs(DATA, "per-file")
    assert len(fr) == 22
    counts = [sb.score(fr, 1.0, r)["false"] for r in sb.PERSISTENCE]
    assert counts == sorted(counts, reverse=True)
    monkeypatch.setattr(sb, "SCALES", (1.0, 10.0, 100.0))
    text = sb.write_page(DATA, tmp_path / "page.md")
    rows = [line for line in text.splitlines() if line.startswith("| 10 |")]
    assert len(rows) == 2
