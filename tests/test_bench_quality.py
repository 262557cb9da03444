"""`arxfdi bench quality --quick`: the CI-sized benchmark, checked against figures measured
beforehand.

Reference figures (measured with `arxfdi bench quality --quick` on 2026-12-12, settings
`arxfdi.benchmark.QUICK`, root seed 2026; the run is seeded, so they are reproduced exactly
unless the numerics change):

* paper's procedure, output steps (T2/step) at SNR 20: isolation accuracy 1.0 (3 of 3);
* every diagnoser at SNR 20: detection rate 1.0 (54 scenarios each);
* paper's procedure at SNR 20: isolation accuracy 0.519 (28 of 54), rls 0.481, known theta
  0.556;
* paper's procedure at threshold 6 on 200,000 fault-free samples: 40.1 false alarms per 10^6
  (8 alarms).

Margins: the isolation accuracy on T2 steps may lose one scenario (>= 2/3); the pooled
isolation accuracy may move by 0.12 (about two binomial standard deviations over 54
scenarios); the false-alarm rate must stay within the Poisson 99% range of 8 counts
(2.6 .. 17.6 alarms, i.e. 13 .. 88 per 10^6).
"""

from __future__ import annotations

import json
from dataclasses import replace

import pandas as pd
from typer.testing import CliRunner

from arxfdi.benchmark import QUICK, run_quality
from arxfdi.cli import app


def test_quick_benchmark_regenerates_the_page_with_the_measured_figures(tmp_path):
    res = CliRunner().invoke(app, ["bench", "quality", "--quick", "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    page = (tmp_path / "benchmarks.md").read_text(encoding="utf-8")
    for heading in (
        "## 1. Annealing plant",
        "## 2. At equal false-alarm rates",
        "## 3. Per fault type",
        "## 4. Isolability",
        "## 5. Random stable MISO plants",
        "## 6. Threshold calibration",
    ):
        assert heading in page
    assert "arxfdi bench quality --quick" in page and "root seed | 2026" in page
    figs = sorted(p.name for p in (tmp_path / "figures").glob("benchmarks-*.png"))
    assert len(figs) == 4
    h = json.loads((tmp_path / "figures" / "benchmarks-headline.json").read_text())
    assert h["paper:T2/step:isolation@max_snr"] >= 2 / 3
    for name in ("paper", "rls", "known-theta"):
        assert h[f"{name}:detection@max_snr"] >= 0.95
    assert abs(h["paper:isolation@max_snr"] - 0.519) <= 0.12
    assert abs(h["rls:isolation@max_snr"] - 0.481) <= 0.12
    assert abs(h["known-theta:isolation@max_snr"] - 0.556) <= 0.12
    assert 13.0 <= h["paper:fa_per_million"] <= 88.0
    # the page shows the program's figure, not a typed one
    assert f"| paper | {h['paper:fa_per_million']:.1f} |" in page


def test_results_do_not_depend_on_the_number_of_workers():
    tiny = replace(
        QUICK, snrs=(20.0,), per_cell=1, ff_total=20_000, ff_stream=10_000, n_random=1,
        sweep=(5.0,), cusum_sweep=(8.0,), glr_sweep=(9.0,), river=False,
    )  # fmt: skip
    one = run_quality(replace(tiny, workers=1))
    two = run_quality(replace(tiny, workers=2))
    pd.testing.assert_frame_equal(one.outcomes, two.outcomes)
    pd.testing.assert_frame_equal(one.false_alarms, two.false_alarms)
    assert set(one.outcomes["method"]) == {"paper", "rls", "known-theta", "CUSUM", "GLR"}
