"""SKAB: what a PCA monitor reaches on the labelled files (docs/skab-baseline.md).

Run::

    .venv/bin/arxfdi bench skab-baseline [--data ../shared/data]

Issue 15 asks of arxfdi on SKAB "<= 1 false alarm per hour of normal operation while detecting
>= 15 of the 22 files", and compares its alarms with a PCA Q monitor's.  This study measures
where the standard data-driven monitor of the field stands on the same files, counted the same
way, so that target can be read against it.  It uses no part of arxfdi's diagnosis.

Monitor (Jackson 1991, *A User's Guide to Principal Components*, ch. 1-2; MacGregor and Kourti
1995): the signals ``X`` (all eight SKAB channels) standardised by the training rows' mean and
SD, ``k`` principal components explaining 85 % of the training variance, eigenvalues
``lambda_1 >= ... >= lambda_p`` of the training correlation matrix, ``P`` their loadings::

    T2(t) = sum_{i <= k} (x(t) P_i)^2 / lambda_i                 (Hotelling)
    Q(t)  = || x(t) - x(t) P P' ||^2                             (squared prediction error)

Limits at a per-sample false-alarm probability ``alpha`` split evenly between the two tests
(Bonferroni, ``alpha / 2`` each):

* ``T2_lim = k (n - 1)(n + 1) / (n (n - k)) F_{1 - alpha/2}(k, n - k)`` for a new observation
  from ``n`` training rows (Tracy, Young and Mason 1992, eq. 4);
* ``Q_lim = theta1 [c sqrt(2 theta2 h0^2) / theta1 + 1 + theta2 h0 (h0 - 1) / theta1^2]^(1/h0)``
  with ``theta_j = sum_{i > k} lambda_i^j``, ``h0 = 1 - 2 theta1 theta3 / (3 theta2^2)`` and
  ``c`` the standard normal ``1 - alpha/2`` quantile (Jackson and Mudholkar 1979; an
  approximation of the weighted chi-square law of ``Q``, conservative when few residual
  eigenvalues of unequal size remain, tests/test_skab_baseline.py).

An alarm is raised at a row where ``max(T2 / T2_lim, Q / Q_lim) > 1``; with persistence ``r``
only at the ``r``-th consecutive such row (a common industrial filter).  An **alarm event** is
the first row of a run of alarmed rows.

Protocol (SKAB's own baseline notebooks train each detector on the first 400 rows of each
file; those rows are normal in 21 of the 22 files, and in ``other/2``, whose anomaly starts at
row 104, only the rows before it are used):

* **per file**: trained on the file's leading normal rows (at most 400), run on the rest;
* **once**: trained on the first half of ``anomaly-free.csv`` (another recording day), run on
  every labelled file from its first row: what a monitor commissioned once sees on later days.

Scores, as docs/real-data.md counts arxfdi's: a file is **detected** when an alarm event
starts inside an anomaly span (a maximal run of ``anomaly = 1``); **false alarms** are alarm
events that start on a normal row after the training rows, per hour of those normal rows (the
mean step of each file's time stamps, about 1.06 s); **delay** is the time from the span's
start to its first alarm event.

Two readings: at the limits from theory for ``alpha = 1e-6`` (the project's default target, one
per million samples), and the best any common scaling of both limits reaches with hindsight (the
scale chosen on the test files' own labels: an upper bound for this monitor, not a result one
could have before seeing the faults).
"""

from __future__ import annotations

import argparse
import glob
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats

from arxfdi.bench import repo_root

SIGNALS = (
    "Accelerometer1RMS",
    "Accelerometer2RMS",
    "Current",
    "Pressure",
    "Temperature",
    "Thermocouple",
    "Voltage",
    "Volume Flow RateRMS",
)
TRAIN_ROWS = 400
VARIANCE_KEPT = 0.85
ALPHA = 1e-6
PERSISTENCE = (1, 3, 5, 10)
SCALES = tuple(float(s) for s in np.geomspace(0.05, 1e4, 1201))


@dataclass(frozen=True)
class PCAModel:
    """A PCA monitor fitted on training rows: standardisation, loadings, limits' ingredients."""

    mean: np.ndarray
    sd: np.ndarray
    loadings: np.ndarray  # p x k
    eig: np.ndarray  # all p eigenvalues, descending
    n: int

    @property
    def k(self) -> int:
        return self.loadings.shape[1]

    def statistics(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(T2, Q) of each row of ``x``."""
        z = (x - self.mean) / self.sd
        t = z @ self.loadings
        t2 = (t**2 / self.eig[: self.k]).sum(axis=1)
        r = z - t @ self.loadings.T
        return t2, (r**2).sum(axis=1)

    def limits(self, alpha: float) -> tuple[float, float]:
        """(T2_lim, Q_lim) at ``alpha / 2`` each (module docstring)."""
        n, k = self.n, self.k
        a = alpha / 2.0
        t2 = k * (n - 1) * (n + 1) / (n * (n - k)) * stats.f.isf(a, k, n - k)
        rest = self.eig[k:]
        th1, th2, th3 = (float((rest**j).sum()) for j in (1, 2, 3))
        h0 = 1.0 - 2.0 * th1 * th3 / (3.0 * th2**2)
        c = stats.norm.isf(a)
        base = c * math.sqrt(2.0 * th2 * h0**2) / th1 + 1.0 + th2 * h0 * (h0 - 1.0) / th1**2
        q = th1 * base ** (1.0 / h0)
        return float(t2), float(q)


def fit_pca(x: np.ndarray, kept: float = VARIANCE_KEPT) -> PCAModel:
    """PCA of the correlation matrix of the training rows ``x`` (n x p)."""
    mean = x.mean(axis=0)
    sd = x.std(axis=0, ddof=1)
    if np.any(sd <= 0):
        bad = [SIGNALS[i] for i in np.flatnonzero(sd <= 0)]
        raise ValueError(f"constant signal(s) in the training rows: {', '.join(bad)}")
    z = (x - mean) / sd
    eig, vec = np.linalg.eigh(np.cov(z, rowvar=False))
    order = np.argsort(eig)[::-1]
    eig, vec = np.maximum(eig[order], 0.0), vec[:, order]
    k = int(np.searchsorted(np.cumsum(eig) / eig.sum(), kept) + 1)
    return PCAModel(mean, sd, vec[:, :k], eig, x.shape[0])


@dataclass(frozen=True)
class FileRun:
    """One labelled file scored by one monitor: its normalised statistic and labels."""

    name: str
    ratio: np.ndarray  # max(T2 / T2_lim, Q / Q_lim) at alpha
    anomaly: np.ndarray  # bool per row
    first_scored: int  # rows before it are training rows
    step_s: float  # mean step of the time stamps


def load_files(data: Path) -> list[tuple[str, pd.DataFrame]]:
    root = data / "skab"
    paths = sorted(glob.glob(str(root / "valve1" / "*.csv")))
    paths += sorted(glob.glob(str(root / "valve2" / "*.csv")))
    paths += sorted(glob.glob(str(root / "other" / "*.csv")), key=lambda p: int(Path(p).stem))
    if not paths:
        raise FileNotFoundError(f"no SKAB files under {root}")
    return [(str(Path(p).relative_to(root)), pd.read_csv(p)) for p in paths]


def _step(df: pd.DataFrame) -> float:
    t = pd.to_datetime(df["datetime"])
    return float((t.iloc[-1] - t.iloc[0]) / pd.Timedelta(seconds=1)) / (len(df) - 1)


def runs(data: Path, mode: str) -> list[FileRun]:
    """Every labelled file under the ``per-file`` or ``once`` protocol (module docstring)."""
    files = load_files(data)
    once = None
    if mode == "once":
        free = pd.read_csv(data / "skab" / "anomaly-free" / "anomaly-free.csv")
        once = fit_pca(free[list(SIGNALS)].to_numpy(float)[: len(free) // 2])
    out = []
    for name, df in files:
        x = df[list(SIGNALS)].to_numpy(float)
        anomaly = df["anomaly"].to_numpy() > 0.5
        first = int(np.argmax(anomaly)) if anomaly.any() else len(df)
        if once is None:
            n_train = min(TRAIN_ROWS, first)
            model = fit_pca(x[:n_train])
        else:
            n_train, model = 0, once
        t2, q = model.statistics(x)
        t2_lim, q_lim = model.limits(ALPHA)
        out.append(FileRun(name, np.maximum(t2 / t2_lim, q / q_lim), anomaly, n_train, _step(df)))
    return out


def _onsets(alarm: np.ndarray, persistence: int) -> np.ndarray:
    """Rows where a run of alarmed rows (after the persistence filter) starts."""
    if persistence > 1:
        run = np.convolve(alarm.astype(int), np.ones(persistence, dtype=int))[: alarm.size]
        alarm = run >= persistence
    return np.flatnonzero(alarm & ~np.r_[False, alarm[:-1]])


def score(file_runs: list[FileRun], scale: float, persistence: int) -> dict:
    """Detected files, false alarms per hour and delays at ``limit x scale``."""
    detected, false, hours, delays = 0, 0, 0.0, []
    for fr in file_runs:
        alarm = fr.ratio > scale
        alarm[: fr.first_scored] = False
        starts = _onsets(alarm, persistence)
        a = fr.anomaly
        scored = np.arange(a.size) >= fr.first_scored
        hours += float((~a & scored).sum()) * fr.step_s / 3600.0
        false += int((~a[starts]).sum())
        span0 = int(np.argmax(a))
        inside = starts[a[starts]]
        if inside.size:
            detected += 1
            delays.append((int(inside[0]) - span0) * fr.step_s)
    return {
        "detected": detected,
        "false": false,
        "hours": hours,
        "per_hour": false / hours if hours else math.nan,
        "median_delay_s": float(np.median(delays)) if delays else math.nan,
    }


def best_with_hindsight(file_runs: list[FileRun], persistence: int, max_per_hour: float) -> dict:
    """The most files any common scale of the limits detects at <= max_per_hour (oracle)."""
    best = None
    for s in SCALES:
        r = score(file_runs, s, persistence) | {"scale": s}
        if r["per_hour"] <= max_per_hour and (best is None or r["detected"] > best["detected"]):
            best = r
    return best or {"detected": 0, "scale": math.nan, "per_hour": math.nan}


def _fmt(v: float, nd: int = 1) -> str:
    return "-" if not np.isfinite(v) else f"{v:.{nd}f}"


def write_page(data: Path, out: Path) -> str:
    t0 = time.time()
    lines = [
        "# SKAB: what a PCA monitor reaches (a reference for issue 15's SKAB target)",
        "",
        "Generated by `arxfdi bench skab-baseline` (src/arxfdi/bench/skab_baseline.py; its",
        "docstring states the monitor, its limits and the protocol). Data: the 22 labelled files",
        "and `anomaly-free.csv` of ../shared/data/skab (SOURCE.md there). No part of arxfdi's",
        "diagnosis is used: this is the field's standard data-driven monitor, scored the way",
        "docs/real-data.md scores arxfdi (detected = an alarm event starts inside an anomaly",
        "span; false alarms = alarm events starting on normal rows after the training rows, per",
        "hour of those rows).",
        "",
    ]
    best = {}
    for mode, title in (
        ("per-file", "Trained on each file's first 400 rows (SKAB's protocol)"),
        ("once", "Trained once, on the first half of anomaly-free.csv (another day)"),
    ):
        fr = runs(data, mode)
        hours = score(fr, 1.0, 1)["hours"]
        lines += [
            f"## {title}",
            "",
            f"{len(fr)} files, {hours:.2f} hours of scored normal rows.",
            "",
            "| persistence | at the limits for 1 per 1e6: detected | false alarms per hour "
            "| median delay (s) | with hindsight, <= 1 per hour: detected | its scale "
            "| with hindsight, <= 5 per hour: detected |",
            "|---|---|---|---|---|---|---|",
        ]
        best[mode] = 0
        for r in PERSISTENCE:
            th = score(fr, 1.0, r)
            b1 = best_with_hindsight(fr, r, 1.0)
            b5 = best_with_hindsight(fr, r, 5.0)
            best[mode] = max(best[mode], b1["detected"])
            lines.append(
                f"| {r} | {th['detected']} of {len(fr)} | {_fmt(th['per_hour'])} "
                f"| {_fmt(th['median_delay_s'], 0)} | {b1['detected']} | {_fmt(b1['scale'], 2)} "
                f"| {b5['detected']} |"
            )
        lines.append("")
    lines += [
        "## Reading",
        "",
        "The hindsight columns choose the limits' scale on the test files' own labels, so they",
        "are an upper bound for this monitor, not something a user could set before the faults",
        f"(scales from {SCALES[0]:g} to {SCALES[-1]:g} times the limits, {len(SCALES)} of them,",
        "'-' where none keeps the rate). Issue 15's SKAB target is <= 1 false alarm per hour",
        "with >= 15 of 22 detected. With hindsight, at <= 1 per hour, the PCA monitor trained on",
        f"each file's own leading rows detects at most {best['per-file']} of 22, trained once",
        f"{best['once']} of 22. arxfdi's own SKAB rows are in docs/real-data.md.",
        "",
        f"Run time {time.time() - t0:.0f} s.",
        "",
    ]
    text = "\n".join(lines)
    out.write_text(text)
    return text


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="arxfdi bench skab-baseline", description=__doc__.split("\n")[0]
    )
    ap.add_argument("--data", type=Path, default=repo_root().parent / "shared" / "data")
    ap.add_argument("--out", type=Path, default=repo_root() / "docs" / "skab-baseline.md")
    args = ap.parse_args(argv)
    if not (args.data / "skab").is_dir():
        print(f"error: {args.data / 'skab'} is absent (SKAB data, see docs/real-data.md)")
        return 2
    print(write_page(args.data, args.out))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
