"""`arxfdi bench quality --quick`: the CI-sized benchmark, checked against figures measured
beforehand.

Reference figures (measured with `arxfdi bench quality --quick` on 2026-12-12, settings
`arxfdi.benchmark.QUICK`, root seed 2026; the run is seeded, so they are reproduced exactly
unless the numerics change):

* paper's procedure, output steps (T2/step) at SNR 20: isolation accuracy 1.0 (8 of 8; the
  full run on docs/benchmarks.md gives 0.92 over 100);
* every diagnoser at SNR 20: detection rate 1.0 (144 scenarios each);
* isolation accuracy at SNR 20 (144 scenarios): paper 0.576 (83), rls 0.486 (70), known
  theta 0.569 (82);
* paper's procedure at threshold 6 on 10^6 fault-free samples (the same 20 seeded streams as
  the full run): 54 alarms in 997,560 monitored samples, 54.1 per 10^6 (an independent
  implementation found about 50).

Margins: T2/step isolation may lose two of its 8 scenarios (>= 6/8: with the full run's
0.92 that fails with probability < 3%); the pooled isolation accuracies may move by 0.08
(two binomial standard deviations over 144 scenarios); the false-alarm count must stay in
the Poisson 99% range of 54 counts (37 .. 74 alarms, i.e. 37 .. 75 per 10^6).
"""

from __future__ import annotations

import json
import re
from dataclasses import replace
from pathlib import Path

import pandas as pd
from typer.testing import CliRunner

from arxfdi.benchmark import FULL, QUICK, run_quality
from arxfdi.cli import app

REPO = Path(__file__).resolve().parents[1]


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
    assert h["paper:T2/step:isolation@max_snr"] >= 6 / 8
    for name in ("paper", "rls", "known-theta"):
        assert h[f"{name}:detection@max_snr"] >= 0.95
    assert abs(h["paper:isolation@max_snr"] - 0.576) <= 0.08
    assert abs(h["rls:isolation@max_snr"] - 0.486) <= 0.08
    assert abs(h["known-theta:isolation@max_snr"] - 0.569) <= 0.08
    assert 37.0 <= h["paper:fa_per_million"] <= 75.0
    # the page shows the program's figure, not a typed one
    assert f"| paper | {h['paper:fa_per_million']:.1f} |" in page
    # the quick run's fault-free streams are the full run's: the committed page agrees
    same = (QUICK.root_seed, QUICK.ff_total, QUICK.ff_stream, QUICK.sigma_e) == (
        FULL.root_seed,
        FULL.ff_total,
        FULL.ff_stream,
        FULL.sigma_e,
    )
    docs = REPO / "docs" / "benchmarks.md"
    if same and docs.is_file() and "(settings `full`)" in docs.read_text(encoding="utf-8"):
        sentence = re.search(r"Fault-free: the paper's procedure gives .*?samples\)", page)
        assert sentence is not None
        assert sentence.group(0) in docs.read_text(encoding="utf-8")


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
