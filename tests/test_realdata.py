"""Real measurements (../shared/data): time base and gaps, identification, the validation study.

The data live outside the repository; tests that need them skip when the folder is absent.
The calibration helpers are tested on simulated data (no skip).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from arxfdi import Diagnoser
from arxfdi.bench.realdata import (
    DAISY,
    FA_BUDGET,
    NO_ALARM,
    SKAB_RENAME,
    THRESHOLD_GRID,
    _bench_score,
    _calibrate,
    _head,
    _segments,
    daisy_study,
    default_study,
    normalised_diagnoser,
    residual_inflation,
    skab_study,
)
from arxfdi.cli import app
from arxfdi.io.timebase import load_run_data
from arxfdi.model.annealing import annealing_config, simulate_annealing
from arxfdi.tune.calibrate import count_alarms

REPO = Path(__file__).resolve().parents[1]
DATA = REPO.parent / "shared" / "data"
EXAMPLES = REPO / "examples" / "real"
needs_data = pytest.mark.skipif(not DATA.is_dir(), reason="../shared/data is absent")


# ----------------------------------------------------------------------------- no data needed


def test_outlier_levels_put_an_outlier_against_its_level(tmp_path):
    """The winding analysis of the new user's path: an outlier at SNR 10 makes the noiseless
    statistic ``SNR sigma_e / s``; without a noise law its level is the threshold (factor 1),
    with Student-t tails it is the threshold times a factor > 1."""
    from arxfdi.bench.realdata_newuser import outlier_levels
    from arxfdi.io.config import load_config

    rng = np.random.default_rng(8)
    n = 1500
    u = rng.standard_normal(n)
    e = 0.1 * rng.standard_normal(n)
    y = np.zeros(n)
    for t in range(1, n):
        y[t] = 0.6 * y[t - 1] + 0.8 * u[t - 1] + e[t]
    pd.DataFrame({"y": y, "u": u}).to_csv(tmp_path / "train.csv", index=False)
    base = {
        "model": {"output": "y", "na": 1, "inputs": [{"name": "u", "nb": 1, "delay": 1}]},
        "identification": {"theta": [0.6, 0.8], "p0": 1e-6, "sigma1": 0.1},
        "detection": {"half_window": 5},
        "noise": {"scale": 0.1, "samples": n},
    }
    gauss = load_config(base)
    rows = outlier_levels({"derived": gauss, "calibrated": gauss}, tmp_path / "train.csv", 0.1)
    thr = Diagnoser(gauss).detection_threshold
    assert [r["location"] for r in rows] == ["y", "u"]
    for r in rows:
        assert r["factor"] == pytest.approx(1.0)
        assert r["level:derived"] == pytest.approx(thr)
        assert r["injected"] == pytest.approx(10.0 * 0.1 / Diagnoser(gauss).noise_scale, rel=0.2)
        assert 2.0 < r["normal"] < r["level:derived"]  # Gaussian noise: below its level
    heavy = load_config({**base, "noise": {**base["noise"], "dof": 4.0}})
    rows_t = outlier_levels({"derived": heavy, "calibrated": heavy}, tmp_path / "train.csv", 0.1)
    for r in rows_t:
        assert r["factor"] > 1.5 and r["level:derived"] > 1.5 * thr


def test_calibration_segments_split_the_trace_by_centre():
    cfg = annealing_config(sigma1=0.2, threshold=3.0)
    y, u = simulate_annealing(1500, sigma_e=0.2, rng=5)
    res = Diagnoser.from_config(cfg).process(y, u)
    ((c1, a1, _),) = _segments(res.trace, 0, 800)
    ((c2, _a2, _),) = _segments(res.trace, 800, 1500)
    assert c1.max() < 800 <= c2.min()
    assert c1.size + c2.size == int(res.trace["max_abs_t"].notna().sum())
    thr = _calibrate(res.trace, 0, 800, 10)
    assert count_alarms([(c1, a1, False)], thr, 10) <= FA_BUDGET * c1.size / 1000
    # a threshold just below gives more alarms: it is the smallest within the budget
    assert count_alarms([(c1, a1, False)], thr - 0.01, 10) > FA_BUDGET * c1.size / 1000


def _quiet_annealing(n: int = 4000, seed: int = 11):
    cfg = annealing_config(sigma1=0.2)
    cfg["detection"].update(mode="default", threshold=NO_ALARM)
    y, u = simulate_annealing(n, sigma_e=0.2, rng=seed)
    diag = Diagnoser.from_config(cfg)
    res = diag.process(y, u, trace=True)
    return diag, res.trace


def test_residual_inflation_is_one_on_white_residuals_and_grows_with_correlation():
    diag, trace = _quiet_annealing()
    white = residual_inflation(diag, trace, 500, 4000)
    assert abs(white["var_ratio"] - 1.0) < 0.1
    assert np.all(np.abs(white["k_short"] - 1.0) < 0.25)
    assert np.nanmax(np.abs(white["k_long"] - 1.0)) < 0.35
    assert 0.9 < white["factor"] < 1.2
    # the measured SD of the statistics agrees with the white-noise prediction
    assert np.all(np.abs(white["g_sd"] - 1.0) < 0.15)
    # positively correlated residuals of the same variance: steps and drifts inflate most
    rng = np.random.default_rng(3)
    e = rng.standard_normal(len(trace))
    ar = np.empty_like(e)
    ar[0] = e[0]
    for k in range(1, e.size):
        ar[k] = 0.5 * ar[k - 1] + e[k]
    corr = trace.copy()
    corr["z"] = ar * diag.noise_scale / np.std(ar)
    k = residual_inflation(diag, corr, 500, 4000)
    assert k["acf"][0] > 0.4
    steps = [i for i, lab in enumerate(k["labels"]) if lab.endswith("/step")]
    assert np.nanmax(k["k_long"][steps]) > 1.8  # (1 + 0.5) / (1 - 0.5) = 3 in the limit
    assert k["factor"] > 1.3


def test_normalised_prototype_divides_each_statistic_by_its_own_sqrt_k():
    from arxfdi.model.faults import inject_fault

    cfg = annealing_config(sigma1=0.2)
    cfg["detection"].update(mode="default", threshold=None)
    y, u = simulate_annealing(1500, sigma_e=0.2, rng=4)
    ref = Diagnoser.from_config(cfg, engine="reference")
    yf, uf = inject_fault(ref.structure, y, u, location="T3", shape="step", onset=900, omega=1.5)
    base = ref.process(yf, uf, trace=True)
    n_sig = ref.bank.size
    one = {"k_short": np.ones(n_sig), "k_long": np.full(n_sig, np.nan)}
    same = normalised_diagnoser(cfg, one).process(yf, uf, trace=True)
    assert [e.to_dict() for e in same.events] == [e.to_dict() for e in base.events]
    k = np.linspace(1.0, 4.0, n_sig)
    four = normalised_diagnoser(cfg, {"k_short": k, "k_long": k}).process(yf, uf, trace=True)
    cols = [f"t:{lab}" for lab in ref.bank.labels]
    a, b = base.trace[cols].to_numpy()[:850], four.trace[cols].to_numpy()[:850]
    ok = np.isfinite(a)
    assert ok.any() and np.allclose(b[ok], (a / np.sqrt(k))[ok])
    # k below 1 is floored at 1: the statistics are never enlarged
    small = normalised_diagnoser(
        cfg, {"k_short": np.full(n_sig, 0.25), "k_long": np.full(n_sig, 0.25)}
    )
    c = small.process(yf, uf, trace=True).trace[cols].to_numpy()[:850]
    assert np.allclose(c[ok], a[ok])


class _Ev:
    def __init__(self, **kw):
        self.__dict__.update(dict(revision=0, candidates=(), id=0), **kw)


def test_bench_score_exact_coverage_and_window():
    cands = (
        {"location": "T3", "shape": "step", "onset_range": [498, 503]},
        {"location": "T2", "shape": "step", "onset_range": [500, 500]},
    )
    ev = _Ev(detected_at=505, occurred_at=503, location="T3", shape="step", magnitude=2.2,
             reported_at=540, candidates=cands)  # fmt: skip
    r = _bench_score([ev], "T2", "step", 500, 2.0, 10)
    assert r["detected"] and not r["type_right"] and not r["exact"]
    assert r["coverage"] and r["size"] == 2.0 and np.isnan(r["mag_err"])
    r = _bench_score([ev], "T3", "step", 500, 2.0, 10)
    assert r["type_right"] and not r["exact"]  # onset 3 samples off, tolerance 1 for steps
    assert r["mag_err"] == pytest.approx(0.1)
    # a report detected before d - m is not this fault's diagnosis
    early = _Ev(detected_at=480, occurred_at=480, location="T3", shape="step", magnitude=1.0,
                reported_at=520)  # fmt: skip
    assert not _bench_score([early], "T3", "step", 500, 2.0, 10)["detected"]
    # alarm first: the pending alarm's first guess is not scored, its isolation is
    alarm = _Ev(detected_at=505, occurred_at=505, location="T2", shape="drift", magnitude=0.1,
                reported_at=515, isolation="pending")  # fmt: skip
    final = _Ev(detected_at=505, occurred_at=500, location="T3", shape="step", magnitude=2.0,
                reported_at=540, revision=1, isolation="final")  # fmt: skip
    r = _bench_score([alarm, final], "T3", "step", 500, 2.0, 10)
    assert r["type_right"] and r["exact"]


def test_head_cuts_a_run_with_segments():
    from arxfdi.io.timebase import RunData, TimeBase

    tb = TimeBase(grid_of_row=np.array([0, 1, 2, 5, 6, 7]), n_grid=8, segment_starts=[0, 5])
    run = RunData(pd.DataFrame({"a": range(6)}), np.arange(8.0), np.zeros((8, 1)), tb)
    h = _head(run, 6)
    assert h.timebase.n_grid == 6 and h.y.size == 6
    assert list(h.timebase.grid_of_row) == [0, 1, 2, 5] and len(h.frame) == 4
    assert h.timebase.segment_starts == [0, 5]
    assert _head(run, 4).timebase.segment_starts == [0]


# ----------------------------------------------------------------------------- SKAB time base
def _skab_copy(tmp_path: Path, name: str) -> tuple[Path, pd.DataFrame]:
    df = pd.read_csv(DATA / "skab" / name, dtype=str, keep_default_na=False)
    df = df.rename(columns=SKAB_RENAME)
    out = tmp_path / name.replace("/", "-")
    df.to_csv(out, index=False)
    return out, df


def _skab_config(**data) -> dict:
    return {
        "model": {
            "output": "flow",
            "na": 2,
            "inputs": [
                {"name": n, "nb": 2, "delay": 1} for n in ("Current", "Voltage", "Pressure")
            ],
        },
        "identification": {"sigma1": 1.0},
        "data": {"time": "datetime", **data},
    }


@needs_data
def test_skab_time_base_jitter_and_gap(tmp_path):
    path, df = _skab_copy(tmp_path, "valve1/2.csv")
    times = pd.to_datetime(df["datetime"])
    steps = times.diff().dt.total_seconds().to_numpy()[1:]
    n_two = int(np.sum(steps == 2.0))
    gap_row = int(np.flatnonzero(steps > 11)[0]) + 1  # SOURCE.md: one 76-s gap
    assert steps[gap_row - 1] == 76.0
    # read on the time grid (consecutive = false): the 2-s steps are missing samples
    diag = Diagnoser.from_config(_skab_config(interpolate=1, consecutive=False))
    run = load_run_data(path, diag)
    tb = run.timebase
    assert tb.period == 1.0
    assert any("inferred as 1 s" in m for m in run.messages)
    assert tb.filled == n_two
    assert tb.segment_starts == [0, int(tb.grid_of_row[gap_row])]
    assert tb.grid_of_row[gap_row] - tb.grid_of_row[gap_row - 1] == 76
    res = diag.process_run(run)
    # one trace row per data row, with the file's timestamps
    assert len(res.trace) == len(df)
    assert list(pd.to_datetime(res.trace["time"])) == list(times)
    # no window straddles the gap: warm-up and the window restart after it
    after = res.trace["max_abs_t"].to_numpy()[gap_row : gap_row + diag.warmup]
    assert np.all(np.isnan(after))
    assert np.isfinite(res.trace["max_abs_t"].to_numpy()[gap_row + diag.warmup + 40 :]).any()
    # events carry both the data row and the time
    for ev in res.events:
        when = pd.Timestamp(ev.extra["detected_time"])
        assert 0.0 <= (times[ev.detected_at] - when).total_seconds() <= 2.0


@needs_data
def test_skab_filling_single_missing_samples_keeps_most_windows(tmp_path):
    path, _ = _skab_copy(tmp_path, "anomaly-free/anomaly-free.csv")
    counts = {}
    for interp in (0, 1):
        diag = Diagnoser.from_config(_skab_config(interpolate=interp, consecutive=False))
        res = diag.process_run(load_run_data(path, diag))
        counts[interp] = int(res.trace["max_abs_t"].notna().sum())
    # 556 two-second steps: unfilled, most 21-sample windows touch a missing residual
    assert counts[0] < 0.5 * counts[1]
    assert counts[1] > 0.9 * 9405
    # as the stamps show (docs/data.md), the rows are consecutive samples: every window counts
    diag = Diagnoser.from_config(_skab_config())
    run = load_run_data(path, diag)
    assert run.timebase.missing == 0 and run.timebase.n_grid == 9405
    assert run.timebase.period == pytest.approx(1.059, abs=0.001)
    assert int(diag.process_run(run).trace["max_abs_t"].notna().sum()) > 0.98 * 9405


@needs_data
def test_skab_rows_are_consecutive_and_the_long_gap_stays_a_gap(tmp_path):
    path, df = _skab_copy(tmp_path, "valve1/2.csv")
    steps = pd.to_datetime(df["datetime"]).diff().dt.total_seconds().to_numpy()[1:]
    gap_row = int(np.flatnonzero(steps > 11)[0]) + 1  # SOURCE.md: one 76-s gap
    run = load_run_data(path, Diagnoser.from_config(_skab_config()))
    tb = run.timebase
    assert any("evenly spread" in m for m in run.messages) and tb.filled == 0
    assert tb.segment_starts == [0, int(tb.grid_of_row[gap_row])]
    assert np.all(np.diff(tb.grid_of_row[:gap_row]) == 1)  # before the gap: row = sample
    assert tb.grid_of_row[gap_row] - tb.grid_of_row[gap_row - 1] == round(76 / tb.period)


# ----------------------------------------------------------------------------- identification
@needs_data
def test_identify_dryer_and_diagnose_with_the_result(tmp_path):
    out = tmp_path / "dryer.toml"
    runner = CliRunner()
    data = DATA / "daisy-dryer2" / "dryer2.csv"
    res = runner.invoke(
        app, ["identify", str(data), "--config", str(EXAMPLES / "dryer2.toml"), "--out", str(out)]
    )
    assert res.exit_code == 0, res.output
    text = out.read_text()
    assert "NRMSE" in text and "Ljung-Box" in text
    res = runner.invoke(app, ["diagnose", str(data), "--config", str(out)])
    assert res.exit_code == 0, res.output


@needs_data
def test_identified_winding_model_predicts_well():
    from arxfdi.tune.identify import identify_file

    r, _, _ = identify_file(DATA / "daisy-winding" / "winding.csv", EXAMPLES / "winding.toml")
    assert r.stable
    # SOURCE.md: ARX(2,2) one-step R^2 0.979, i.e. NRMSE fit about 85 %
    assert r.fit_one_step > 85.0
    assert r.fit_free_run > 60.0
    assert 0.0 < r.sigma_e < 0.2


# ----------------------------------------------------------------------------- the study
@needs_data
def test_glass_furnace_semi_synthetic_faults_are_detected():
    spec = next(s for s in DAISY if s.key == "glassfurnace")
    rec = daisy_study(spec, DATA, EXAMPLES, onsets=2, snrs=(20.0,))
    df = rec["outcomes"]
    assert len(df) == 2 * 4 * 3
    assert 0.0 < rec["threshold"] < 100.0
    assert df["detected"].mean() >= 0.8
    assert df["type_right"].mean() >= 0.4
    assert rec["chance"] <= 0.5


@needs_data
def test_skab_study_matches_the_labels():
    rec = skab_study(DATA, EXAMPLES)
    files = rec["files"]
    assert len(files) == 22
    for f in files:
        df = pd.read_csv(DATA / "skab" / f["file"])
        labels = df["anomaly"].to_numpy() > 0.5
        assert sum(b - a + 1 for a, b in f["spans"]) == labels.sum()
        for v in ("A", "B"):
            rec_v = f[v]
            assert rec_v["detected"] == (rec_v["n_inside"] > 0)
            if rec_v["detected"]:
                assert rec_v["delay_detect"] >= 0.0
                assert rec_v["delay_report"] >= rec_v["delay_detect"]


@needs_data
def test_glass_furnace_default_mode_beside_paper_mode():
    spec = next(s for s in DAISY if s.key == "glassfurnace")
    rec = daisy_study(spec, DATA, EXAMPLES, onsets=2, snrs=(20.0,))
    dr = default_study(rec, DATA, EXAMPLES, snrs=(20.0,))
    fa = dr["fa"]
    assert set(fa["threshold_kind"]) == {
        "derived",
        "derived x factor",
        "calibrated",
        "normalised",
        "reference",
    }
    cal = fa[fa["threshold_kind"] == "calibrated"].iloc[0]
    # calibrated on the estimation part within the budget of 1 per 1000 samples
    assert 0 <= cal.fa_est <= FA_BUDGET * dr["n_est"] / 1000
    derived = fa[(fa["threshold_kind"] == "derived") & (fa["target"] == 1.0)].iloc[0]
    assert 4.0 < derived.threshold < 7.0
    t = dr["trials"]
    assert set(t["config"]) == set(dr["chance"])
    assert len(t) == len(dr["chance"]) * 2 * 4 * 3
    d = t[t["config"] == "default, derived (1 per 1e6)"]
    assert d["detected"].mean() >= 0.8
    assert (d["coverage"] >= d["exact"]).all()  # the exact diagnosis is always a candidate
    p = t[t["config"] == "paper, calibrated"]
    assert (p["coverage"] == p["exact"]).all() and (p.loc[p["detected"], "size"] == 1).all()
    assert 0.8 < dr["inflation"]["factor"] < 2.0
    # false alarms against the threshold: many at 3, none far above the derived threshold
    assert len(dr["curve"]) == len(THRESHOLD_GRID)
    assert dr["curve"][0] > dr["curve"][-1] == 0
