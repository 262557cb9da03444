"""Validation on real measurements (issue 6, item 4): writes ``docs/real-data.md``.

Regenerate with ``python -m arxfdi.realdata`` (from the repository root; the data are read
from ``../shared/data``, never copied into the repository).  Options: ``--data DIR``,
``--out FILE``, ``--configs DIR`` (where the identified configs are written), ``--onsets K``.

DaISy data sets (evaporator, glass furnace, dryer, winding): semi-synthetic study
-------------------------------------------------------------------------------------
Real dynamics and real noise, known truth.  For each data set (one MISO subsystem, config in
``examples/real/``):

1. **Split.**  The first half of the rows is the *estimation part*, the second half the
   *test part*.
2. **Structure.**  :func:`arxfdi.selection.select_structure` (BIC) on the estimation part
   gives ``na, nb_j, nd_j``, ``theta`` and ``sigma_e``; the diagnoser starts from that
   ``theta`` with ``sigma1 = sigma_e`` and the paper's robust identification (eqs. 12-13),
   ``m = 10``, ``warmup = 100``.
3. **Threshold**, calibrated on the untouched estimation part only: the diagnoser runs once on
   the untouched data (its identification and its ``t`` statistics do not depend on the
   threshold) and :func:`arxfdi.calibration.count_alarms` replays the decision of section
   3.3 on the recorded windows; the threshold is the smallest giving at most
   ``FA_BUDGET = 1`` alarm per 1000 evaluated windows of the estimation part (rounded up to
   1e-3; see :func:`_calibrate` for why :func:`arxfdi.calibration.calibrate` is not used).
4. **False alarms** are the events of the untouched data in the test part (not used for
   calibration), per 1000 samples; the count at the paper's threshold 6 is given too.
5. **Faults.**  ``K`` onsets evenly spread over the test part; at each, every shape (outlier,
   step, drift) at every location (output, each input) and every ``SNR in {3, 5, 10, 20}``
   is injected with :func:`arxfdi.faults.inject_fault` into the real signals.  The magnitude
   follows the benchmark (:func:`arxfdi.scenarios.magnitude_for_snr`):
   ``omega = SNR sigma_e / ||h_i(0..m)||`` with ``sigma_e`` the identified noise level and
   ``h_i`` the signature rebuilt from the diagnoser's ``theta`` at the onset (the effect the
   fault has on the residual the diagnoser tests; the on-line ``theta`` drifts away from the
   batch estimate on real data); the sign alternates.  ``P(0) = P0 I`` with ``P0 = 0.01``:
   ``theta(0)`` is the batch estimate, not unknown (the page shows ``p0 = 1e4`` as well).
   Each trial continues the diagnoser from its state just before the onset (the run is
   causal, so this equals running the faulted file from the start) for ``5m + 2`` samples.
6. **Scoring** (:mod:`arxfdi.metrics`): alarm time ``t_D + m``; detected iff an alarm falls in
   ``[d, d + 3m]``; type right iff it names the true location and shape; isolated iff also
   ``|t_M - d| <= 1``; magnitude error ``|omega_hat - omega| / |omega|`` over type-right
   detections.  *Chance* is the fraction of the same windows in which the untouched data
   already raise an alarm: detection rates near it mean nothing.

Default detection mode beside the paper mode (:func:`default_study`)
--------------------------------------------------------------------
The configuration default, ``[detection] mode = "default"`` (:mod:`arxfdi.default_engine`),
with the same structure, ``theta(0)``, ``sigma1`` and ``p0`` as above:

* **Thresholds.**  *derived*: the engine's own threshold from ``false_alarms_per_million``
  (:data:`DEFAULT_TARGETS`: 1, the configuration default, and 1000, the paper-mode budget);
  the value shown is the one in force at the end of the estimation part.  *calibrated*:
  :func:`arxfdi.calibration.calibrate_default_run` at 1000 per 1e6 on the estimation part alone
  (what ``arxfdi calibrate`` does; bisection over full runs, upper end 40).  *derived x
  factor*: the prototype of :func:`residual_inflation` (not in the engine).
* **False alarms**: first reports (revision 0) by ``detected_at`` on both halves of the
  untouched run, per 1e6 and per 1000 samples.
* **Residual analysis** (:func:`residual_inflation`) on each half, engine run with detection
  disabled.
* **Faults**: the onsets, faults and magnitudes of the paper-mode study, for the calibrated
  paper mode and the default-mode thresholds, scored as in :mod:`arxfdi.bench_default`
  (:func:`_bench_score`: detected, type right, exact, coverage, candidate-set size, magnitude
  error); each trial runs ``6m + 2`` samples from the diagnoser's state at the onset.
* **SKAB**: the same thresholds from the first half of ``anomaly-free.csv``; variants A and B
  on the labelled files; only first reports count.

SKAB (labelled real faults, irregular timestamps)
-------------------------------------------------
Output ``Volume Flow RateRMS`` (renamed ``flow``: arxfdi names cannot contain spaces), inputs
``Current``, ``Voltage``, ``Pressure``; ``[data] time = "datetime"``, period inferred (1 s),
``interpolate = 1`` (the 2-s steps, 5-10 % of all steps, are one missing sample each and are
filled; without filling, almost every 21-sample window would touch a missing residual).

The operating point differs between recording days (flow about 125 L/min anomaly-free, about
32 in valve1) and the ARX model has no constant term, so **every file is centred on the means
of its own leading normal part** (the rows before the first ``anomaly = 1``; for
``anomaly-free.csv`` its estimation half).  The structure and ``theta`` are identified on the
first half of ``anomaly-free.csv``; the threshold is calibrated on that half as above; false
alarms are also counted on its second half.  Two variants on the labelled files:

* **A**: ``theta(0)`` and ``sigma1`` from anomaly-free, robust identification adapts on-line;
* **B**: ``theta(0)`` and ``sigma1`` re-estimated by least squares on the file's leading
  normal part (same structure).

Matching to the labels: an anomaly span is a maximal run of rows with ``anomaly = 1``; a file
counts **detected** if an event's ``detected_at`` row lies in a span; **false alarms** are
events outside every span, per hour of normal data; **delay** is the time from the span start
to the first event in it, both for ``detected_at`` (the window centre, known ``m`` samples
later) and for ``reported_at`` (the event complete, after isolation).
"""

from __future__ import annotations

import argparse
import copy
import math
import sys
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd

from arxfdi.calibration import count_alarms, segments_from_trace
from arxfdi.config import config_to_toml, load_config
from arxfdi.default_engine import DefaultEngine
from arxfdi.diagnoser import Diagnoser
from arxfdi.faults import inject_fault
from arxfdi.metrics import alarms_from_events, covers, score, summarise
from arxfdi.pipeline import RunData, load_run_data
from arxfdi.scenarios import SNR_GRID, FaultTruth, Plant, magnitude_for_snr
from arxfdi.selection import SelectionResult, _common_rows, fit_arx, select_structure

__all__ = [
    "DAISY",
    "daisy_study",
    "data_root",
    "main",
    "skab_study",
]

FA_BUDGET = 1.0  # alarms per 1000 samples allowed on the calibration data
P0 = 0.01  # P(0) = P0 I: theta(0) is the batch estimate, not unknown (module docstring)
SHAPES = ("outlier", "step", "drift")


@dataclass(frozen=True)
class DaisySet:
    key: str
    title: str
    folder: str
    file: str
    config: str


DAISY = (
    DaisySet("evaporator", "DaISy evaporator", "daisy-evaporator", "evaporator.csv", "evaporator"),
    DaisySet(
        "glassfurnace",
        "DaISy glass furnace",
        "daisy-glassfurnace",
        "glassfurnace.csv",
        "glassfurnace",
    ),
    DaisySet("dryer2", "DaISy dryer (dryer2)", "daisy-dryer2", "dryer2.csv", "dryer2"),
    DaisySet("winding", "DaISy winding", "daisy-winding", "winding.csv", "winding"),
)

SKAB_RENAME = {"Volume Flow RateRMS": "flow"}


def repo_root() -> Path:
    return Path(__file__).resolve().parents[2]


def data_root(repo: Path | None = None) -> Path:
    """``<repo>/../shared/data`` (the data are not part of the repository)."""
    return (repo or repo_root()).parent / "shared" / "data"


# ----------------------------------------------------------------------------- calibration
def _segments(trace: pd.DataFrame, lo: int, hi: int) -> list:
    """The evaluated windows with centre in ``[lo, hi)``, as :mod:`arxfdi.calibration` wants."""
    c, a, _ = segments_from_trace(trace)
    keep = (c >= lo) & (c < hi)
    return [(c[keep], a[keep], False)]


def _calibrate(trace: pd.DataFrame, lo: int, hi: int, m: int) -> float:
    """Smallest threshold with at most :data:`FA_BUDGET` alarms per 1000 evaluated windows.

    Only windows with centre in ``[lo, hi)`` count.  The alarm count (replayed by
    :func:`arxfdi.calibration.count_alarms`) changes only at recorded ``max |t|`` values and
    a window counts when ``max |t| >= threshold``, so the candidates are the values *just
    above* each recorded one, scanned upwards (the count is not monotone everywhere: an
    alarm blocks the next ``2m`` centres); the result is rounded up to 1e-3.
    """
    seg = _segments(trace, lo, hi)
    allowed = FA_BUDGET * seg[0][0].size / 1000.0
    for h in np.nextafter(np.unique(seg[0][1]), np.inf):
        if count_alarms(seg, float(h), m) <= allowed:
            return float(np.ceil(h * 1000.0) / 1000.0)
    return float(np.ceil(seg[0][1].max() * 1000.0 + 1.0) / 1000.0) if seg[0][1].size else 6.0


def _config_dict(
    sel: SelectionResult, base, *, threshold: float | None = None, p0: float = P0
) -> dict:
    d = sel.to_config(base).to_dict()
    d["identification"]["method"] = "robust"
    d["identification"]["p0"] = float(p0)
    if threshold is not None:
        d["detection"]["threshold"] = float(threshold)
    return d


# ----------------------------------------------------------------------------- DaISy
def daisy_study(
    spec: DaisySet,
    root: Path,
    examples: Path,
    *,
    onsets: int = 12,
    snrs=SNR_GRID,
    p0: float = P0,
) -> dict:
    """The semi-synthetic study of one DaISy data set (module docstring); returns a record."""
    path = root / spec.folder / spec.file
    base = load_config(examples / f"{spec.config}.toml")
    run = load_run_data(path, Diagnoser.from_config(base))
    y, u = run.y, run.u
    n = len(y)
    n_est = n // 2
    mc = base.model
    start = Diagnoser.from_config(base).structure
    sel = select_structure(
        y[:n_est], u[:n_est], output=mc.output, inputs=[i.name for i in mc.inputs], start=start
    )
    cfg = _config_dict(sel, base, p0=p0)
    m = cfg["detection"]["half_window"]
    # untouched run: t rows for calibration and false alarms
    diag = Diagnoser.from_config(cfg)
    res = diag.process(y, u, trace=True)
    thr = _calibrate(res.trace, 0, n_est, m)
    cfg = _config_dict(sel, base, threshold=thr, p0=p0)
    z_sd = float(np.nanstd(res.trace["z"].to_numpy()[n_est:]))
    test_seg = _segments(res.trace, n_est, n)
    fa_test = count_alarms(test_seg, thr, m)
    fa_test_6 = count_alarms(test_seg, 6.0, m)
    fa_est_6 = count_alarms(_segments(res.trace, 0, n_est), 6.0, m)
    n_test_windows = int(test_seg[0][0].size)
    clean = Diagnoser.from_config(cfg).process(y, u, trace=False)
    clean_alarms = alarms_from_events(clean.events, m)
    # fault trials
    s = Diagnoser.from_config(cfg).structure
    horizon = 3 * m
    H = 5 * m + 2
    lo, hi = n_est + 3 * m, n - H - 1
    ds = np.unique(np.linspace(lo, hi, onsets).astype(int))
    locations = [s.output, *s.input_names]
    outcomes = []
    chance = []
    diag = Diagnoser.from_config(cfg)
    pos = 0
    sign = 1.0
    for d in ds:
        diag.process(y[pos:d], u[pos:d], trace=False)
        pos = d
        snap = copy.deepcopy(diag)
        plant = Plant(spec.key, 0, s, snap.theta, sel.sigma_e, ())
        chance.append(any(d <= a.time <= d + horizon for a in clean_alarms))
        for loc in locations:
            for shape in SHAPES:
                for snr in snrs:
                    omega = sign * magnitude_for_snr(plant, loc, shape, float(snr), m)
                    sign = -sign
                    yf, uf = inject_fault(
                        s, y[: d + H], u[: d + H], location=loc, shape=shape, onset=int(d),
                        omega=omega,
                    )  # fmt: skip
                    trial = copy.deepcopy(snap)
                    r = trial.process(yf[d:], uf[d:], trace=False)
                    kind = "output" if loc == s.output else "input"
                    truth = FaultTruth(loc, shape, int(d), float(omega), float(snr), kind)
                    # alarms before d cannot come from this trial's samples
                    outcomes.append(
                        score(alarms_from_events(r.events, m), truth, horizon=horizon).to_dict()
                    )
    df = pd.DataFrame(outcomes)
    return {
        "spec": spec,
        "selection": sel,
        "config": cfg,
        "n": n,
        "n_est": n_est,
        "threshold": thr,
        "fa_test": fa_test,
        "fa_test_6": fa_test_6,
        "fa_est_6": fa_est_6,
        "n_test": n - n_est,
        "n_test_windows": n_test_windows,
        "z_sd": z_sd,
        "p0": p0,
        "chance": float(np.mean(chance)),
        "outcomes": df,
        "onsets": ds,
    }


# ----------------------------------------------------------------------------- default mode
#: false-alarm targets of the default mode's derived threshold (per 10^6 samples): the
#: configuration default, and the paper-mode calibration budget FA_BUDGET per 1000 samples
DEFAULT_TARGETS = (1.0, 1000.0 * FA_BUDGET)
NO_ALARM = 1e6  # an explicit threshold no statistic reaches: the engine runs without detections
SHORT_ESTIMATE = 500  # samples: the inflation estimated from a warm-up-like stretch as well
#: explicit thresholds of the false-alarm curves (figure real-default-false-alarms.png)
THRESHOLD_GRID = tuple(float(x) for x in np.round(np.geomspace(3.0, 24.0, 15), 2))
FIGURE = "real-default-false-alarms.png"


def _default_config(
    sel: SelectionResult, base, *, target: float = 1.0, threshold: float | None = None
) -> dict:
    """The default-mode configuration of the study (same model and identification as paper)."""
    d = _config_dict(sel, base)
    det = d["detection"]
    det["mode"] = "default"
    det["false_alarms_per_million"] = float(target)
    det["threshold"] = None if threshold is None else float(threshold)
    return d


def _head(run: RunData, g: int) -> RunData:
    """The first ``g`` grid samples of ``run`` (the calibration part)."""
    tb = run.timebase
    nrow = int(np.sum(tb.grid_of_row < g))
    tv = None if tb.time_values is None else tb.time_values[:nrow]
    tb2 = replace(
        tb,
        grid_of_row=tb.grid_of_row[:nrow],
        n_grid=int(g),
        segment_starts=[s for s in tb.segment_starts if s < g],
        time_values=tv,
        messages=[],
    )
    return RunData(run.frame.iloc[:nrow], run.y[:g], run.u[:g], tb2)


def _first_reports(events, lo: int, hi: int) -> int:
    """First reports (revision 0) whose ``detected_at`` lies in ``[lo, hi)``."""
    return sum(1 for e in events if e.revision == 0 and lo <= e.detected_at < hi)


def _robust_sd(x: np.ndarray) -> float:
    """``1.4826 MAD``: the SD of the bulk, unaffected by a few genuine anomalies."""
    x = x[np.isfinite(x)]
    return float(1.4826 * np.median(np.abs(x - np.median(x)))) if x.size else math.nan


def residual_inflation(diag: Diagnoser, trace: pd.DataFrame, lo: int, hi: int) -> dict:
    """How far the default mode's statistics are from the white-noise assumption.

    ``diag`` has just processed the fault-free stretch whose trace rows ``[lo, hi)`` are
    used, with detection disabled (threshold :data:`NO_ALARM`), so ``z`` is the plain on-line
    residual and ``s = diag.noise_scale`` the engine's robust scale at the end of the stretch.

    * ``acf``: the lag-1..5 autocorrelations of ``z``; ``ljung_box_p`` its Ljung-Box p-value
      (20 lags, :func:`arxfdi.selection.ljung_box`).
    * ``k_short`` / ``k_long`` per signature: the variance of the detection statistic
      ``g_i(d, L) = h_i[0:L]' Z / (s ||h_i[0:L]||)`` (default_engine docstring) under the
      residuals' own second moments,
      ``k_i(L) = h' R h / (s^2 ||h||^2)`` with ``R_jk = r(|j - k|)`` and
      ``r(k) = mean(zc(t) zc(t + k))`` of ``zc = clip(z, -3 s, 3 s)`` (clipped like the
      engine's scale, so a few genuine anomalies do not dominate; not de-meaned, as ``g`` is
      not).  ``k = 1`` under the engine's assumption (white ``z`` of variance ``s^2``);
      ``k_long`` only for signatures that persist (steps, drifts), ``NaN`` otherwise.
      ``var_ratio = r(0) / s^2`` is the part of ``k`` due to the scale alone.
    * ``g_sd``: the measured robust SD (:func:`_robust_sd`) of the short-span statistics in
      the trace (columns ``t:<loc>/<shape>``), the direct check of ``sqrt(k_short)``.
    * ``factor = sqrt(max_i max(k_short_i, k_long_i))``: the prototype threshold inflation
      (the derived threshold times ``factor`` is the threshold of statistics whose variance
      is ``k`` instead of 1; the largest ``k`` decides, since ``max_i |g_i|`` is compared).
    """
    from types import SimpleNamespace

    from arxfdi.default_engine import persistent_signatures
    from arxfdi.selection import ljung_box

    m = diag.m
    rows = trace[(trace["sample"] >= lo) & (trace["sample"] < hi)]
    z = rows["z"].to_numpy(dtype=float)
    z = z[np.isfinite(z)]
    s = float(diag.noise_scale)
    acf = [float(np.corrcoef(z[:-k], z[k:])[0, 1]) for k in range(1, 6)]
    _, _, lb_p = ljung_box(z, 20)
    zc = np.clip(z, -3.0 * s, 3.0 * s)
    L = 3 * m + 1
    r = np.array([zc[: zc.size - k] @ zc[k:] / zc.size for k in range(L)])
    R = r[np.abs(np.subtract.outer(np.arange(L), np.arange(L)))]
    H = diag.bank.matrix(diag.structure, diag.theta, L)
    pers = persistent_signatures(SimpleNamespace(m=m, bank=diag.bank))

    def k_of(h: np.ndarray) -> float:
        hh = float(h @ h)
        return float(h @ R[: h.size, : h.size] @ h / (s * s * hh)) if hh > 0 else math.nan

    k_short = np.array([k_of(h[: m + 1]) for h in H])
    k_long = np.array([k_of(h) if p else math.nan for h, p in zip(H, pers, strict=True)])
    g = rows[[f"t:{lab}" for lab in diag.bank.labels]].to_numpy(dtype=float)
    g_sd = np.array([_robust_sd(col) for col in g.T])
    return {
        "n": int(z.size),
        "scale": s,
        "sd_z": float(np.std(z)),
        "robust_sd_z": _robust_sd(z),
        "acf": acf,
        "ljung_box_p": float(lb_p),
        "var_ratio": float(r[0] / (s * s)),
        "labels": list(diag.bank.labels),
        "k_short": k_short,
        "k_long": k_long,
        "g_sd": g_sd,
        "max_abs_g": float(np.nanmax(np.abs(g))) if np.isfinite(g).any() else math.nan,
        "factor": float(np.sqrt(np.nanmax(np.concatenate((k_short, k_long))))),
    }


class _NormalisedEngine(DefaultEngine):
    """PROTOTYPE, not part of the engine: the default mode with ``g_i`` divided by ``sqrt(k_i)``.

    ``k_short`` / ``k_long`` are the per-signature variances of :func:`residual_inflation`
    (estimated on fault-free data before the run); every statistic of length ``m + 1``
    (``3m + 1``) is divided by the square root of its own ``k``, so each has unit variance
    under the measured residual autocovariance and the derived threshold applies to each.
    Built from the readable reference engine (:func:`normalised_diagnoser`); the isolation
    (candidate sets) is unchanged.
    """

    k_short: np.ndarray
    k_long: np.ndarray

    def _glr(self, H: np.ndarray, onset: int, length: int) -> np.ndarray:
        g = super()._glr(H, onset, length)
        return g / np.sqrt(self.k_short if length == self.m + 1 else self.k_long)


def normalised_diagnoser(cfg: dict, inflation: dict, *, floor: float = 1.0) -> Diagnoser:
    """A default-mode diagnoser running :class:`_NormalisedEngine` (prototype).

    ``k`` below ``floor`` is raised to it (default 1: a statistic is never made larger than
    the engine's own; the gain of negatively correlated residuals is not taken).
    """
    diag = Diagnoser.from_config(cfg, engine="reference")
    eng = diag._engine
    if not isinstance(eng, DefaultEngine):
        raise TypeError("normalised_diagnoser needs a default-mode configuration")
    k_s = np.maximum(np.asarray(inflation["k_short"], dtype=float), floor)
    k_l = np.asarray(inflation["k_long"], dtype=float)
    eng.__class__ = _NormalisedEngine
    eng.k_short = k_s
    eng.k_long = np.maximum(np.where(np.isfinite(k_l), k_l, k_s), floor)
    return diag


def _make_diag(c) -> Diagnoser:
    return c() if callable(c) else Diagnoser.from_config(c)


def _normalised_factory(cfg: dict, inflation: dict):
    return lambda: normalised_diagnoser(cfg, inflation)


def _n_statistics(diag: Diagnoser) -> int:
    """``N_h``: the default mode's statistics per sample (every signature, plus the long span
    of those that persist), as in the Bonferroni threshold of :mod:`arxfdi.default_engine`."""
    from types import SimpleNamespace

    from arxfdi.default_engine import persistent_signatures

    pers = persistent_signatures(SimpleNamespace(m=diag.m, bank=diag.bank))
    return int(diag.bank.size + pers.sum())


def _fa_curve(make_cfg, run: RunData, lo: int, hi: int) -> list[int]:
    """First reports with ``detected_at`` in ``[lo, hi)`` for each of :data:`THRESHOLD_GRID`."""
    return [
        _first_reports(Diagnoser.from_config(make_cfg(h)).process_run(run).events, lo, hi)
        for h in THRESHOLD_GRID
    ]


def _bench_score(events, loc: str, shape: str, d: int, omega: float, m: int) -> dict:
    """One trial scored as :mod:`arxfdi.bench_default` does, in both modes.

    The diagnosis is the first report (revision 0) whose ``detected_at`` lies in
    ``[d - m, d + 2m]`` (paper mode: the detection window contains the onset and the alarm
    ``t_D + m`` comes within ``3m`` samples, as in the paper-mode tables; default mode:
    ``detected_at`` is the onset hypothesis that crossed the threshold).  *Exact*: best location
    and shape right and ``|occurred_at - d| <= 1`` (3 for drifts); *coverage*: the true
    (location, shape) is a candidate whose ``onset_range`` reaches within that tolerance of
    ``d`` (paper mode: coverage = exact, set size 1); magnitude error of the last revision of
    the diagnosis, when its best is right.
    """
    tol = 3 if shape == "drift" else 1
    firsts = [e for e in events if e.revision == 0 and d - m <= e.detected_at <= d + 2 * m]
    if not firsts:
        return {"detected": False, "type_right": False, "exact": False, "coverage": False,
                "size": math.nan, "mag_err": math.nan, "delay": math.nan}  # fmt: skip
    e = firsts[0]
    right = e.location == loc and e.shape == shape
    exact = right and abs(e.occurred_at - d) <= tol
    if e.candidates:
        cov = covers(e.candidates, loc, shape, d, tol)
        size = len(e.candidates)
    else:
        cov, size = exact, 1
    last = [x for x in events if x.id == e.id][-1]
    return {
        "detected": True,
        "type_right": right,
        "exact": exact,
        "coverage": cov,
        "size": float(size),
        "mag_err": abs(last.magnitude - omega) / abs(omega) if right else math.nan,
        "delay": float(e.reported_at - d),
    }


def _mode_trials(
    cfgs: dict[str, dict], y, u, sel: SelectionResult, ds: np.ndarray, snrs, m: int
) -> pd.DataFrame:
    """Every fault of the paper-mode study at onsets ``ds``, for each configuration.

    ``cfgs`` maps a label to a configuration dict or to a factory returning a fresh diagnoser.

    The magnitude comes from the first configuration's on-line ``theta`` at the onset (the
    paper-mode study's rule), so all configurations see the same faulted signals.  Each trial
    continues each diagnoser from its own state just before the onset for ``6m + 2`` samples
    (the default mode reports at ``max(d* + 3m, t_D + m) <= d + 6m``).
    """
    diags = {k: _make_diag(c) for k, c in cfgs.items()}
    s = next(iter(diags.values())).structure
    H = 6 * m + 2
    locations = [s.output, *s.input_names]
    rows, pos, sign = [], 0, 1.0
    for d in ds:
        for dg in diags.values():
            dg.process(y[pos:d], u[pos:d], trace=False)
        pos = int(d)
        snaps = {k: copy.deepcopy(dg) for k, dg in diags.items()}
        theta = next(iter(snaps.values())).theta
        plant = Plant("real", 0, s, theta, sel.sigma_e, ())
        for loc in locations:
            for shape in SHAPES:
                for snr in snrs:
                    omega = sign * magnitude_for_snr(plant, loc, shape, float(snr), m)
                    sign = -sign
                    yf, uf = inject_fault(
                        s, y[: d + H], u[: d + H], location=loc, shape=shape, onset=int(d),
                        omega=omega,
                    )  # fmt: skip
                    for k, snap in snaps.items():
                        r = copy.deepcopy(snap).process(yf[d:], uf[d:], trace=False)
                        row = _bench_score(r.events, loc, shape, int(d), omega, m)
                        row.update(config=k, type=f"{loc}/{shape}", shape=shape, snr=float(snr))
                        rows.append(row)
    return pd.DataFrame(rows)


def _chance(events, ds: np.ndarray, m: int) -> float:
    """Fraction of onsets ``d`` at which the untouched data already give a first report
    with ``detected_at`` in ``[d - m, d + 2m]`` (what :func:`_bench_score` would count)."""
    det = np.array([e.detected_at for e in events if e.revision == 0])
    return float(np.mean([np.any((det >= d - m) & (det <= d + 2 * m)) for d in ds]))


def default_study(rec: dict, root: Path, examples: Path, *, snrs=SNR_GRID) -> dict:
    """The default mode beside the paper mode on one DaISy data set (module docstring).

    ``rec`` is the paper-mode record of :func:`daisy_study` (its structure, split, calibrated
    paper configuration and onsets are reused).  Returns the thresholds, the false alarms on
    both halves of the untouched data, the residual analysis and the fault trials.
    """
    from arxfdi.calibration import calibrate_default_run
    from arxfdi.errors import DataError

    spec, sel = rec["spec"], rec["selection"]
    base = load_config(examples / f"{spec.config}.toml")
    run = load_run_data(root / spec.folder / spec.file, Diagnoser.from_config(base))
    y, u = run.y, run.u
    n, n_est = rec["n"], rec["n_est"]
    m = rec["config"]["detection"]["half_window"]
    # residual analysis on the estimation part, detection disabled
    quiet = Diagnoser.from_config(_default_config(sel, base, threshold=NO_ALARM))
    q_res = quiet.process(y[:n_est], u[:n_est], trace=True)
    infl = residual_inflation(quiet, q_res.trace, 0, n_est)
    quiet_test = quiet.process(y[n_est:], u[n_est:], trace=True)
    infl_test = residual_inflation(quiet, quiet_test.trace, n_est, n)
    # the same estimate from a short stretch, as an engine would have after its warm-up
    w = min(SHORT_ESTIMATE, n_est)
    quiet_w = Diagnoser.from_config(_default_config(sel, base, threshold=NO_ALARM))
    infl_w = residual_inflation(quiet_w, quiet_w.process(y[:w], u[:w], trace=True).trace, 0, w)
    rows = []
    cfgs = {}
    for target in DEFAULT_TARGETS:
        probe = Diagnoser.from_config(_default_config(sel, base, target=target))
        probe.process(y[:n_est], u[:n_est], trace=False)
        derived = probe.detection_threshold  # what the engine uses at the end of the part
        variants = [("derived", None, derived)]
        variants.append(("derived x factor", derived * infl["factor"], derived * infl["factor"]))
        if target == 1000.0 * FA_BUDGET:
            try:
                cal = calibrate_default_run(
                    load_config(_default_config(sel, base, target=target)),
                    _head(run, n_est),
                    target,
                    high=40.0,
                )
                variants.append(("calibrated", cal.threshold, cal.threshold))
            except DataError:
                variants.append(("calibrated", None, math.nan))
        variants.append(("normalised", "normalised", derived))
        variants.append(("reference", "reference", derived))
        for name, explicit, shown in variants:
            if name in ("normalised", "reference"):
                cfg = _default_config(sel, base, target=target)
                factory = (
                    _normalised_factory(cfg, infl)
                    if name == "normalised"
                    else lambda cfg=cfg: Diagnoser.from_config(cfg, engine="reference")
                )
                ev = factory().process(y, u, trace=False).events
                rows.append({"target": target, "threshold_kind": name, "threshold": float(shown),
                             "fa_est": _first_reports(ev, 0, n_est),
                             "fa_test": _first_reports(ev, n_est, n)})  # fmt: skip
                cfgs[(target, name)] = (factory, ev)
                continue
            if name == "calibrated" and explicit is None:
                rows.append({"target": target, "threshold_kind": name, "threshold": math.nan,
                             "fa_est": -1, "fa_test": -1})  # fmt: skip
                continue
            cfg = _default_config(sel, base, target=target, threshold=explicit)
            ev = Diagnoser.from_config(cfg).process(y, u, trace=False).events
            rows.append(
                {
                    "target": target,
                    "threshold_kind": name,
                    "threshold": float(shown),
                    "fa_est": _first_reports(ev, 0, n_est),
                    "fa_test": _first_reports(ev, n_est, n),
                }
            )
            cfgs[(target, name)] = (cfg, ev)
    fa = pd.DataFrame(rows)
    trial_cfgs = {"paper, calibrated": rec["config"]}
    clean = {"paper, calibrated": Diagnoser.from_config(rec["config"]).process(y, u, trace=False)}
    for key, label in (
        ((1.0, "derived"), "default, derived (1 per 1e6)"),
        ((1.0, "derived x factor"), "default, derived x factor (1 per 1e6)"),
        ((1.0, "normalised"), "default, normalised g (1 per 1e6)"),
        ((1000.0 * FA_BUDGET, "calibrated"), "default, calibrated (1000 per 1e6)"),
    ):
        if key in cfgs:
            trial_cfgs[label] = cfgs[key][0]
            clean[label] = cfgs[key][1]
    ds = rec["onsets"]
    chance = {k: _chance(v.events if hasattr(v, "events") else v, ds, m) for k, v in clean.items()}
    trials = _mode_trials(trial_cfgs, y, u, sel, ds, snrs, m)
    cal_key = (1000.0 * FA_BUDGET, "calibrated")
    curve = _fa_curve(lambda h: _default_config(sel, base, threshold=h), run, n_est, n)
    return {
        "curve": curve,
        "n_statistics": _n_statistics(quiet),
        "calibrated_config": cfgs[cal_key][0] if cal_key in cfgs else None,
        "fa": fa,
        "inflation": infl,
        "inflation_test": infl_test,
        "inflation_short": infl_w,
        "trials": trials,
        "chance": chance,
        "n_est": n_est,
        "n_test": n - n_est,
    }


# ----------------------------------------------------------------------------- SKAB
SKAB_INPUTS = ("Current", "Voltage", "Pressure")


def _skab_base(examples: Path):
    return load_config(examples / "skab.toml")


def _renamed_copy(src: Path, tmp: Path) -> tuple[Path, pd.DataFrame]:
    df = pd.read_csv(src, dtype=str, keep_default_na=False)
    df = df.rename(columns=SKAB_RENAME)
    out = tmp / f"{src.parent.name}-{src.name}"
    df.to_csv(out, index=False)
    return out, df


def _centre(run: RunData, rows: np.ndarray) -> RunData:
    """Subtract the means over data ``rows`` (mapped to the grid) from ``y`` and ``u``."""
    g = run.timebase.grid_of_row[rows]
    my = np.nanmean(run.y[g])
    mu = np.nanmean(run.u[g], axis=0)
    return RunData(run.frame, run.y - my, run.u - mu, run.timebase)


def _spans(flags: np.ndarray) -> list[tuple[int, int]]:
    """Inclusive ``(first, last)`` rows of the runs where ``flags`` is true."""
    edges = np.diff(np.concatenate(([0], flags.astype(np.int8), [0])))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    return [(int(a), int(b) - 1) for a, b in zip(starts, ends, strict=True)]


def skab_study(root: Path, examples: Path) -> dict:
    """The SKAB study (module docstring); returns a record."""
    base = _skab_base(examples)
    skab = root / "skab"
    with tempfile.TemporaryDirectory() as tmpd:
        tmp = Path(tmpd)
        free_path, free_df = _renamed_copy(skab / "anomaly-free" / "anomaly-free.csv", tmp)
        run = load_run_data(free_path, Diagnoser.from_config(base))
        n_rows = len(free_df)
        est_rows = np.arange(n_rows // 2)
        run = _centre(run, est_rows)
        g_est = int(run.timebase.grid_of_row[est_rows[-1]]) + 1
        mc = base.model
        sel = select_structure(
            run.y[:g_est],
            run.u[:g_est],
            output=mc.output,
            inputs=[i.name for i in mc.inputs],
            start=Diagnoser.from_config(base).structure,
        )
        cfg = _config_dict(sel, base)
        m = cfg["detection"]["half_window"]
        res = Diagnoser.from_config(cfg).process_run(run)
        # trace samples are data rows here (process_run maps them back)
        thr = _calibrate(res.trace, 0, len(est_rows), m)
        cfg = _config_dict(sel, base, threshold=thr)
        free_seg = _segments(res.trace, len(est_rows), n_rows)
        free_fa = count_alarms(free_seg, thr, m)
        free_fa_6 = count_alarms(free_seg, 6.0, m)
        period = run.timebase.period
        free_hours = (n_rows - len(est_rows)) * period / 3600.0
        default = _skab_default(sel, base, run, g_est, n_rows, len(est_rows))
        configs = {"paper": cfg, **{k: v["config"] for k, v in default.items()}}
        files = []
        for folder in ("valve1", "valve2", "other"):
            for src in sorted((skab / folder).glob("*.csv"), key=lambda p: int(p.stem)):
                path, df = _renamed_copy(src, tmp)
                flags = pd.to_numeric(df["anomaly"]).to_numpy() > 0.5
                spans = _spans(flags)
                rec = {"file": f"{folder}/{src.name}", "rows": len(df), "spans": spans}
                rec["modes"] = {}
                for label, c in configs.items():
                    rec["modes"][label] = {
                        v: _skab_file(path, df, flags, spans, c, v, period) for v in ("A", "B")
                    }
                rec.update(rec["modes"]["paper"])  # rec["A"], rec["B"]: the paper mode
                files.append(rec)
    return {
        "selection": sel,
        "config": cfg,
        "threshold": thr,
        "free_fa": free_fa,
        "free_fa_6": free_fa_6,
        "free_hours": free_hours,
        "free_rows_test": n_rows - len(est_rows),
        "messages": [line.replace(str(free_path), "anomaly-free.csv") for line in run.messages],
        "files": files,
        "default": default,
    }


def _skab_default(sel, base, run: RunData, g_est: int, n_rows: int, n_est_rows: int) -> dict:
    """The default mode's thresholds on SKAB anomaly-free (first half: estimation part).

    As for DaISy (:func:`default_study`): the derived threshold (1 per 1e6), the same times the
    inflation factor of :func:`residual_inflation` estimated on the first half, and
    :func:`arxfdi.calibration.calibrate_default_run` at 1000 per 1e6 on the first half; false
    alarms counted on the second half.
    """
    from arxfdi.calibration import calibrate_default_run
    from arxfdi.errors import DataError

    head = _head(run, g_est)
    quiet = Diagnoser.from_config(_default_config(sel, base, threshold=NO_ALARM))
    q_res = quiet.process_run(head)
    infl = residual_inflation(quiet, q_res.trace, 0, n_est_rows)
    probe = Diagnoser.from_config(_default_config(sel, base))
    probe.process_run(head)
    derived = probe.detection_threshold
    out = {}
    curve = _fa_curve(lambda h: _default_config(sel, base, threshold=h), run, n_est_rows, n_rows)
    for label, thr in (
        ("default, derived (1 per 1e6)", None),
        ("default, derived x factor (1 per 1e6)", derived * infl["factor"]),
        ("default, calibrated (1000 per 1e6)", "cal"),
    ):
        if thr == "cal":
            target = 1000.0 * FA_BUDGET
            try:
                cal = calibrate_default_run(
                    load_config(_default_config(sel, base, target=target)), head, target,
                    high=40.0,
                )  # fmt: skip
            except DataError:
                continue
            thr = cal.threshold
        cfg = _default_config(sel, base, threshold=thr)
        ev = Diagnoser.from_config(cfg).process_run(run).events
        out[label] = {
            "config": cfg,
            "threshold": derived if thr is None else float(thr),
            "fa_est": _first_reports(ev, 0, n_est_rows),
            "fa_test": _first_reports(ev, n_est_rows, n_rows),
            "inflation": infl,
            "curve": curve,
            "n_statistics": _n_statistics(quiet),
            "n_test": n_rows - n_est_rows,
        }
    return out


def _skab_file(path: Path, df: pd.DataFrame, flags, spans, cfg: dict, variant: str, period):
    """One labelled SKAB file with configuration ``cfg`` (variant A or B, module docstring)."""
    m = cfg["detection"]["half_window"]
    first = spans[0][0] if spans else len(df)
    times = pd.to_datetime(df["datetime"]).to_numpy()
    normal_h = (~flags).sum() * period / 3600.0
    c = cfg
    raw = load_run_data(path, Diagnoser.from_config(c))
    run_f = _centre(raw, np.arange(max(first, 2)))
    s = Diagnoser.from_config(c).structure
    if variant == "B":
        g_first = int(run_f.timebase.grid_of_row[max(first, 2) - 1]) + 1
        rows = _common_rows(run_f.y[:g_first], run_f.u[:g_first], s.max_lag)
        if rows.size > 3 * s.n_params:
            th, e = fit_arx(s, run_f.y, run_f.u, rows)
            c = copy.deepcopy(cfg)
            c["identification"]["theta"] = [float(v) for v in th]
            sig = float(np.sqrt(e @ e / max(rows.size - s.n_params, 1)))
            c["identification"]["sigma1"] = max(sig, 1e-9)
    r = Diagnoser.from_config(c).process_run(run_f)
    # rows before the first statistic can raise no alarm: not monitored (the default mode's
    # identification runs 5m + 1 samples behind, and its warm-up counts identification updates)
    lag = 0 if c["detection"]["mode"] == "paper" else 5 * m + 1 - m
    raw_start = s.max_lag + c["detection"]["warmup"] + 2 * m + lag
    inside, outside, before = [], [], 0
    for ev in r.events:
        if ev.revision != 0:
            continue
        hit = any(a <= ev.detected_at <= b for a, b in spans)
        (inside if hit else outside).append(ev)
        before += int(ev.detected_at < first)
    delay_d = delay_r = math.nan
    if spans and inside:
        t0 = times[spans[0][0]]
        ev = min(inside, key=lambda e: e.detected_at)
        delay_d = float((times[ev.detected_at] - t0) / np.timedelta64(1, "s"))
        delay_r = float((times[min(ev.reported_at, len(df) - 1)] - t0) / np.timedelta64(1, "s"))
    return {
        "detected": bool(inside),
        "n_inside": len(inside),
        "false": len(outside),
        "false_before": before,
        "before_hours": max(first - raw_start, 0) * period / 3600.0,
        "span_hours": sum(b - a + 1 for a, b in spans) * period / 3600.0,
        "normal_hours": normal_h,
        "delay_detect": delay_d,
        "delay_report": delay_r,
        "first": (inside[0].location, inside[0].shape) if inside else None,
    }


# ----------------------------------------------------------------------------- report
def _pct(x: float) -> str:
    return "–" if not np.isfinite(x) else f"{100 * x:.0f} %"


def _num(x: float, fmt: str = ".2f") -> str:
    return "–" if x is None or not np.isfinite(x) else format(x, fmt)


def _selection_block(sel: SelectionResult) -> list[str]:
    return [
        "| | |",
        "|---|---|",
        f"| structure (BIC, {sel.search} search, {sel.n_evaluated} candidates) | "
        f"{sel.describe()} ({sel.structure.n_params} parameters) |",
        f"| common estimation sample | N = {sel.n_rows} |",
        f"| noise level sigma_e | {sel.sigma_e:.4g} |",
        f"| fit one-step / free-run (NRMSE %, estimation part) | "
        f"{sel.fit_one_step:.1f} / {sel.fit_free_run:.1f} |",
        f"| hold-out fit one-step / free-run (last 30 % of it) | "
        f"{sel.holdout_fit_one_step:.1f} / {sel.holdout_fit_free_run:.1f} |",
        f"| Ljung-Box ({sel.ljung_box_lags} lags) | Q = {sel.ljung_box_q:.1f}, "
        f"p = {sel.ljung_box_p:.2g} ({'white' if sel.white else 'not white'}) |",
        *[f"| note | {line} |" for line in sel.messages],
    ]


def _daisy_section(rec: dict) -> list[str]:
    spec, sel, df = rec["spec"], rec["selection"], rec["outcomes"]
    out = [f"### {spec.title}", ""]
    out += [
        f"`{spec.folder}/{spec.file}`, {rec['n']} rows; output `{sel.structure.output}`; "
        f"config `examples/real/{spec.config}.toml`, identified config "
        f"`examples/real/identified/{spec.config}.toml`.",
        "",
    ]
    out += _selection_block(sel)
    per_k = 1000.0 / max(rec["n_test"], 1)
    out += [
        f"| SD of the on-line residual z, untouched test part | {rec['z_sd']:.4g} "
        f"({rec['z_sd'] / sel.sigma_e:.2f} sigma_e) |",
        f"| threshold (calibrated on the estimation part) | {rec['threshold']:.2f} |",
        f"| false alarms, untouched test part ({rec['n_test']} samples) | "
        f"{rec['fa_test']} ({rec['fa_test'] * per_k:.2f} per 1000 samples); at threshold 6: "
        f"{rec['fa_test_6']} |",
        f"| chance of an alarm in a scoring window of the untouched data | {_pct(rec['chance'])} |",
        f"| trials | {len(df)} ({len(rec['onsets'])} onsets x {df['type'].nunique()} fault "
        f"types x {df['snr'].nunique()} SNR) |",
        "",
    ]
    by_snr = summarise(df, ["snr"])
    out += ["By SNR (all fault types):", ""]
    out += [
        "| SNR | detected | type right | isolated (onset ±1) | median magnitude error |",
        "|---|---|---|---|---|",
    ]
    for snr, row in by_snr.iterrows():
        out.append(
            f"| {snr:g} | {_pct(row.detection_rate)} | {_pct(row.type_accuracy)} | "
            f"{_pct(row.isolation_accuracy)} | {_pct(row.magnitude_error_median)} |"
        )
    out += ["", "By fault type at SNR 10:", ""]
    sub = df[df["snr"] == 10.0]
    by_type = summarise(sub, ["type"])
    out += [
        "| fault (location/shape) | detected | type right | isolated | median magnitude error |",
        "|---|---|---|---|---|",
    ]
    for typ, row in by_type.iterrows():
        out.append(
            f"| {typ} | {_pct(row.detection_rate)} | {_pct(row.type_accuracy)} | "
            f"{_pct(row.isolation_accuracy)} | {_pct(row.magnitude_error_median)} |"
        )
    out.append("")
    return out


def _skab_section(rec: dict) -> list[str]:
    sel = rec["selection"]
    out = ["## SKAB pump testbed (labelled real faults)", ""]
    out += [f"- {line}" for line in rec["messages"]]
    out += [""]
    out += _selection_block(sel)
    rate = rec["free_fa"] / rec["free_hours"] if rec["free_hours"] else math.nan
    out += [
        f"| threshold (calibrated on the first half of anomaly-free) | {rec['threshold']:.2f} |",
        f"| false alarms, second half of anomaly-free ({rec['free_rows_test']} rows, "
        f"{rec['free_hours']:.2f} h) | {rec['free_fa']} ({rate:.1f} per hour); at threshold 6: "
        f"{rec['free_fa_6']} |",
        "",
    ]
    for variant, text in (
        ("A", "theta(0) from anomaly-free, adapted on-line"),
        ("B", "theta(0) re-estimated on each file's leading normal part"),
    ):
        files = rec["files"]
        det = [f for f in files if f[variant]["detected"]]
        n_false = sum(f[variant]["false"] for f in files)
        hours = sum(f[variant]["normal_hours"] for f in files)
        n_before = sum(f[variant]["false_before"] for f in files)
        h_before = sum(f[variant]["before_hours"] for f in files)
        rate_before = n_before / h_before if h_before else math.nan
        n_inside = sum(f[variant]["n_inside"] for f in files)
        h_inside = sum(f[variant]["span_hours"] for f in files)
        chance = [1.0 - math.exp(-rate_before * f[variant]["span_hours"]) for f in files]
        delays = [f[variant]["delay_detect"] for f in det]
        delays_r = [f[variant]["delay_report"] for f in det]
        out += [f"### Variant {variant}: {text}", ""]
        out += [
            f"Detected {len(det)} of {len(files)} files; {n_false} false alarms in "
            f"{hours:.2f} h of normal data ({n_false / hours:.1f} per hour); median delay "
            f"{_num(float(np.median(delays)) if delays else math.nan, '.0f')} s to the "
            f"detection (window centre), "
            f"{_num(float(np.median(delays_r)) if delays_r else math.nan, '.0f')} s to the "
            "complete event.",
            f"Before the anomalies (monitored rows only) there are {n_before} alarms in "
            f"{h_before:.2f} h ({rate_before:.1f} per hour): at that rate an alarm would fall "
            f"into a labelled span by chance in {100 * float(np.mean(chance)):.0f} % of the "
            "files (mean over files of 1 - exp(-rate x span length)). Detection rates near "
            "that figure mean little. Inside the labelled spans the alarm rate is "
            f"{n_inside / h_inside:.1f} per hour ({n_inside} events in {h_inside:.2f} h).",
            "",
            "| file | rows | anomaly rows | detected | events in span | false alarms | delay "
            "(detect / report, s) | first diagnosis in span |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for f in files:
            v = f[variant]
            span = ", ".join(f"{a}-{b}" for a, b in f["spans"])
            first = "/".join(v["first"]) if v["first"] else "–"
            out.append(
                f"| {f['file']} | {f['rows']} | {span} | {'yes' if v['detected'] else 'no'} | "
                f"{v['n_inside']} | {v['false']} | {_num(v['delay_detect'], '.0f')} / "
                f"{_num(v['delay_report'], '.0f')} | {first} |"
            )
        out.append("")
    return out


def _rates(count: int, n: int) -> str:
    if count < 0:
        return "–"
    return f"{count} ({1e6 * count / n:,.0f} per 1e6; {1000 * count / n:.2f} per 1000)"


KIND_TEXT = {
    "derived": "derived (out of the box)",
    "derived x factor": "derived x inflation factor (prototype)",
    "calibrated": "calibrated on the estimation part (`calibrate_default_run`)",
    "normalised": "each g_i divided by sqrt(max(k_i, 1)) (prototype, reference engine)",
    "reference": "derived, reference engine (control for the prototype above)",
}


def _default_section(rec: dict, dr: dict) -> list[str]:
    """The default-mode subsection of one DaISy data set."""
    n_est, n_test = dr["n_est"], dr["n_test"]
    out = [
        "#### Default mode beside the paper mode",
        "",
        f"False alarms (first reports, by `detected_at`) on the untouched data: estimation part "
        f"({n_est} samples) and test part ({n_test} samples, not used for any choice).",
        "",
        "| mode | target (per 1e6) | threshold | false alarms, estimation part | "
        "false alarms, test part |",
        "|---|---|---|---|---|",
        f"| paper, calibrated on the estimation part | {1000 * FA_BUDGET:g} | "
        f"{rec['threshold']:.2f} | – | {_rates(rec['fa_test'], n_test)} |",
    ]
    for _, r in dr["fa"].iterrows():
        thr = "not calibratable" if not np.isfinite(r.threshold) else f"{r.threshold:.2f}"
        out.append(
            f"| default, {KIND_TEXT[r.threshold_kind]} | {r.target:g} | {thr} | "
            f"{_rates(int(r.fa_est), n_est)} | {_rates(int(r.fa_test), n_test)} |"
        )
    out += ["", *_inflation_table(dr), ""]
    out += [
        "Semi-synthetic faults (same onsets, faults and magnitudes as above, scored as in "
        "`arxfdi bench default-mode`: *exact* = best location and shape right and onset within "
        "±1 sample, ±3 for drifts; *coverage* = the true fault among the candidates with its "
        "onset range; *set size* = mean number of candidates of the detections; paper mode: one "
        "candidate, coverage = exact). *Chance* = onsets at which the untouched data already "
        "give a report in the scoring window.",
        "",
        "| configuration | chance | SNR | detected | type right | exact | coverage | set size | "
        "median magnitude error |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    t = dr["trials"]
    for cfg_name in t["config"].unique():
        sub = t[t["config"] == cfg_name]
        for snr in sorted(sub["snr"].unique()):
            x = sub[sub["snr"] == snr]
            det = x[x["detected"]]
            out.append(
                f"| {cfg_name} | {_pct(dr['chance'][cfg_name])} | {snr:g} | "
                f"{_pct(x['detected'].mean())} | {_pct(x['type_right'].mean())} | "
                f"{_pct(x['exact'].mean())} | {_pct(x['coverage'].mean())} | "
                f"{_num(det['size'].mean() if len(det) else math.nan, '.1f')} | "
                f"{_pct(x['mag_err'].median())} |"
            )
    out.append("")
    return out


def _inflation_table(dr: dict) -> list[str]:
    out = [
        "Residual analysis (default-mode engine with detection disabled; "
        "`residual_inflation` in `src/arxfdi/realdata.py`): `s` the engine's noise scale at the "
        "end of the part, `k` the variance of the detection statistic implied by the residuals' "
        "clipped autocovariance (1 for white residuals of variance `s^2`), `measured` the robust "
        "variance of the short-span statistics `g_i(d, m + 1)` of the trace (the largest over the "
        "signatures), `max abs g` the largest of those statistics.",
        "",
        "| part | s | SD z (robust) | r(0) / s^2 | autocorrelation lags 1..5 | Ljung-Box p | "
        "max k, m + 1 samples | measured | max k, 3m + 1 samples | factor sqrt(max k) | "
        "max abs g |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, i in (("estimation", dr["inflation"]), ("test", dr["inflation_test"])):
        out.append(_inflation_row(name, i))
    return out


def _inflation_row(name: str, i: dict) -> str:
    acf = " ".join(f"{a:+.2f}" for a in i["acf"])
    return (
        f"| {name} | {i['scale']:.4g} | {i['sd_z']:.4g} ({i['robust_sd_z']:.4g}) | "
        f"{i['var_ratio']:.2f} | {acf} | {i['ljung_box_p']:.2g} | {np.nanmax(i['k_short']):.2f} "
        f"| {np.nanmax(i['g_sd'] ** 2):.2f} | {np.nanmax(i['k_long']):.2f} | {i['factor']:.2f} | "
        f"{i['max_abs_g']:.1f} |"
    )


def _skab_default_section(rec: dict) -> list[str]:
    files = rec["files"]
    out = [
        "### Default mode beside the paper mode (SKAB)",
        "",
        "Thresholds from the first half of anomaly-free (as for DaISy); false alarms on its "
        "second half; then both variants on the 22 labelled files. *Inside / before*: first "
        "reports per hour inside the labelled spans and in the monitored rows before them (the "
        "faults raise alarms when the first is well above the second). The default mode's "
        "`detected_at` is the onset hypothesis, so only the delay to the complete report is "
        "given.",
        "",
        "| configuration | threshold | false alarms, 2nd half of anomaly-free | variant | files "
        "detected | false alarms per hour (normal rows) | inside / before (per hour) | median "
        "delay to the report (s) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    labels = list(files[0]["modes"])
    for label in labels:
        if label == "paper":
            thr, fa = rec["threshold"], rec["free_fa"]
            name = "paper, calibrated (1000 per 1e6)"
        else:
            d = rec["default"][label]
            thr, fa = d["threshold"], d["fa_test"]
            name = label
        for v in ("A", "B"):
            fs = [f["modes"][label][v] for f in files]
            det = [f for f in fs if f["detected"]]
            n_false = sum(f["false"] for f in fs)
            hours = sum(f["normal_hours"] for f in fs)
            n_in = sum(f["n_inside"] for f in fs)
            h_in = sum(f["span_hours"] for f in fs)
            n_bf = sum(f["false_before"] for f in fs)
            h_bf = sum(f["before_hours"] for f in fs)
            delays = [f["delay_report"] for f in det]
            med = float(np.median(delays)) if delays else math.nan
            out.append(
                f"| {name} | {thr:.2f} | {fa} | {v} | {len(det)} of {len(fs)} | "
                f"{n_false / hours:.1f} | {n_in / h_in:.1f} / {n_bf / h_bf:.1f} | "
                f"{_num(med, '.0f')} |"
            )
    infl = next(iter(rec["default"].values()))["inflation"]
    out += [
        "",
        "Residual analysis on the first half of anomaly-free (as for DaISy):",
        "",
        "| part | s | SD z (robust) | r(0) / s^2 | autocorrelation lags 1..5 | Ljung-Box p | "
        "max k, m + 1 samples | measured | max k, 3m + 1 samples | factor sqrt(max k) | "
        "max abs g |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
        _inflation_row("anomaly-free, first half", infl),
        "",
    ]
    return out


CAVEATS = [
    "## Caveats (read before quoting a number)",
    "",
    "- The DaISy signals are real, the faults are not: they are added to the measured "
    "signals at known onsets. The real plants are not exactly ARX (see the free-run fits and "
    "Ljung-Box p-values), so the residual is neither white nor of SD `sigma_e`; the injected "
    "SNR refers to the identified `sigma_e` and the row *SD of the on-line residual* gives "
    "the factor by which the effective SNR differs.",
    "- The signature used for the magnitude is rebuilt from the diagnoser's on-line `theta` "
    "at the onset (the effect the fault really has on its residual), not from the batch "
    "estimate.",
    "- All trials of a data set share one untouched record: 12 onsets give a resolution of "
    "about 8 % per fault type, and the noise at each onset is the same for every fault type.",
    "- The thresholds are calibrated on a few hundred to 3000 samples, and the false-alarm "
    "counts of the test parts are small numbers: treat them as orders of magnitude.",
    "- Drifts are slow by construction (`omega` is a slope); within `3m` samples they are "
    "often taken for a step on another location, as on simulated data (PAPER-NOTES).",
    "- SKAB: the testbed runs at a constant set point, so the inputs barely excite the flow "
    "(free-run fit near zero); the centring on each file's leading normal part is needed "
    "because the ARX model has no constant and the operating point changes between days. "
    "The valve faults change the operating point; the robust identification partly absorbs "
    "that change. The labelled files' normal parts raise many more alarms than the second "
    "half of the anomaly-free file on which the threshold was calibrated.",
    "- Default mode: each trial continues the diagnoser from its state at the onset, so a "
    "false alarm just before it may still be open or accommodated; *chance* gives how often "
    "the untouched data already report in the scoring window. Detection rates near it mean "
    "little (winding with the derived threshold).",
    "- The inflation prototypes use `k` estimated on the estimation part (a few hundred to "
    "3000 samples); from its first 500 samples the factor differs (summary table), so an engine "
    "would need a running estimate over a long warm-up. The *normalised g* prototype runs on "
    "the readable reference engine, the other default-mode rows on the compiled kernel.",
    "",
]


def _revision() -> str:
    """``git describe --always --dirty`` of the repository (engines change; the page says which)."""
    import subprocess

    try:
        out = subprocess.run(
            ["git", "describe", "--always", "--dirty"],
            cwd=repo_root(),
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return f"`{out.stdout.strip()}`" if out.returncode == 0 and out.stdout.strip() else "unknown"


def write_page(daisy: list[dict], skab: dict | None, out: Path, elapsed: float) -> None:
    lines = [
        "# Validation on real measurements",
        "",
        "<!-- generated by `python -m arxfdi.realdata`; do not edit by hand -->",
        "",
        "Regenerate with `python -m arxfdi.realdata` (reads `../shared/data/`; "
        f"this run took {elapsed:.0f} s, source revision {_revision()}). The method, "
        "definitions and choices are in the docstring of `src/arxfdi/realdata.py`; the short "
        "version:",
        "",
        "- **DaISy (semi-synthetic):** structure by BIC on the first half of the file, "
        "threshold calibrated on the untouched first half (at most 1 alarm per 1000 samples), "
        "faults of every shape at every location injected into the real second half at known "
        "onsets, with `omega = SNR sigma_e / ||h_i(0..m)||` (identified `theta` and `sigma_e`). "
        "Detected = an alarm (`t_D + m`) within `3m` samples of the onset; type right = true "
        "location and shape; isolated = type right and onset within one sample.",
        "- **SKAB (real labelled faults):** flow from current, voltage and pressure; every file "
        "centred on the means of its leading normal part; detection and false alarms against "
        "the `anomaly` labels.",
        '- **Both detection modes.** The tables first give the paper mode (`mode = "paper"`, '
        "threshold calibrated by replaying its statistic); each data set then has a *Default "
        'mode beside the paper mode* part for the configuration default (`mode = "default"`): '
        "its derived threshold out of the box, the same after `arxfdi calibrate`'s procedure on "
        "the first half, false alarms on the held-out half, a residual analysis, and the fault "
        "trials with candidate sets. The summary is [below](#the-default-mode-on-real-data-why-"
        "the-derived-threshold-misses-what-to-do).",
        "",
        "## On your own data",
        "",
        "```sh",
        "arxfdi identify normal.csv --config start.toml --out model.toml   # na, nb, nd by BIC",
        "arxfdi calibrate normal.csv --config model.toml --false-alarms-per-million 1000 \\",
        "    --out tuned.toml                                              # both modes",
        "arxfdi diagnose new.csv --config tuned.toml --events events.jsonl",
        "```",
        "",
        "`start.toml` names the output and inputs (and `[data] time` if there is a time "
        "column); its orders are only the starting point of the search. `identify` prints the "
        "fits, the Ljung-Box test and the noise level, and writes them as comments into the "
        "new config. The configs used below are in `examples/real/` (starting points) and "
        "`examples/real/identified/` (results; `*-default.toml` in the default detection mode "
        "with its calibrated threshold). `identify` keeps the start config's "
        "`[identification] p0`; since `theta(0)` is then the batch estimate, a small `p0` "
        "(the study uses 0.01) keeps the on-line estimate from jumping away from it in the "
        "first samples (see *Sensitivity to P(0)* below).",
        "",
        "## DaISy data sets",
        "",
    ]
    for rec in daisy:
        lines += _daisy_section(rec)
        if "default" in rec:
            lines += _default_section(rec, rec["default"])
    if daisy:
        lines += [
            "### DaISy power plant: not studied",
            "",
            "`daisy-powerplant/powerplant.csv` has 200 samples: its first half (100 samples) is "
            "shorter than the warm-up (100 identification updates) plus the default mode's "
            "identification lag (`5m + 1` = 51) plus one window, so nothing could be calibrated "
            "or tested on it (its SOURCE.md also finds ARX worse than persistence for two of "
            "the three outputs).",
            "",
        ]
    if skab is not None:
        lines += _skab_section(skab)
        if skab.get("default"):
            lines += _skab_default_section(skab)
    if daisy and all("sensitivity" in r for r in daisy):
        lines += _sensitivity(daisy)
    lines += _verdict(daisy, skab)
    if any("default" in r for r in daisy):
        lines += _default_verdict(daisy, skab)
        _draw_curves(daisy, skab, out.parent / "figures" / FIGURE)
    lines += CAVEATS
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines) + "\n", encoding="utf-8")


def _sensitivity(daisy: list[dict]) -> list[str]:
    out = [
        "## Sensitivity to P(0)",
        "",
        f"The study starts the robust identification from the batch estimate with "
        f"`P(0) = {P0:g} I`. With the default `p0 = 1e4` (meant for an unknown `theta(0)`) the "
        "first samples pull the estimate away from the batch fit. The first row of each data set "
        "is the main study above; the second the same study with `p0 = 1e4` and half the onsets:",
        "",
        "| data set | p0 | threshold | false alarms (test part) | detected at SNR 10 | "
        "type right at SNR 10 |",
        "|---|---|---|---|---|---|",
    ]
    for rec in daisy:
        for r in (rec, rec["sensitivity"]):
            s10 = r["outcomes"][r["outcomes"]["snr"] == 10.0]
            out.append(
                f"| {rec['spec'].title} | {r['p0']:g} ({len(r['onsets'])} onsets) | "
                f"{r['threshold']:.2f} | {r['fa_test']} | "
                f"{_pct(s10['detected'].mean())} | {_pct(s10['type_right'].mean())} |"
            )
    out.append("")
    return out


def _verdict(daisy: list[dict], skab: dict | None) -> list[str]:
    out = ["## What works and what does not", ""]
    for rec in daisy:
        df = rec["outcomes"]
        s10 = df[df["snr"] == 10.0]
        s20 = df[df["snr"] == 20.0]
        out.append(
            f"- {rec['spec'].title}: threshold {rec['threshold']:.1f} (paper: 6); at SNR 10 "
            f"{_pct(s10['detected'].mean())} detected, {_pct(s10['type_right'].mean())} type "
            f"right; at SNR 20 {_pct(s20['detected'].mean())} / "
            f"{_pct(s20['type_right'].mean())}; residuals "
            f"{'white' if rec['selection'].white else 'not white'} (Ljung-Box p = "
            f"{rec['selection'].ljung_box_p:.2g})."
        )
        by_type = summarise(s20, ["type"])
        good = [t for t, r in by_type.iterrows() if r.type_accuracy >= 0.75]
        bad = [t for t, r in by_type.iterrows() if r.type_accuracy < 0.25]
        out.append(f"  - isolated right in >= 75 % at SNR 20: {', '.join(good) or 'none'}")
        out.append(f"  - isolated right in < 25 % at SNR 20: {', '.join(bad) or 'none'}")
    if skab is not None:
        a = skab["files"]
        out.append(
            f"- SKAB: variant A detects {sum(f['A']['detected'] for f in a)} of {len(a)} "
            f"files, variant B {sum(f['B']['detected'] for f in a)}; false alarms: "
            f"{sum(f['A']['false'] for f in a)} (A) and {sum(f['B']['false'] for f in a)} (B) "
            "outside the labelled spans."
        )
        for v in ("A", "B"):
            n_in = sum(f[v]["n_inside"] for f in a)
            h_in = sum(f[v]["span_hours"] for f in a)
            n_bf = sum(f[v]["false_before"] for f in a)
            h_bf = sum(f[v]["before_hours"] for f in a)
            r_in, r_bf = n_in / h_in, n_bf / h_bf
            verdict = (
                "clearly above" if r_in > 2 * r_bf else "not clearly above"
            )  # a factor 2 is the bar we set for "the faults raise alarms"
            out.append(
                f"  - variant {v}: alarm rate inside the labelled spans {r_in:.1f} per hour, "
                f"before them {r_bf:.1f} per hour: {verdict} the background; most "
                "'detections' are then the background alarm rate, not the faults."
                if verdict.startswith("not")
                else f"  - variant {v}: alarm rate inside the labelled spans {r_in:.1f} per "
                f"hour, before them {r_bf:.1f} per hour: {verdict} the background."
            )
    out.append("")
    return out


def _draw_curves(daisy: list[dict], skab: dict | None, path: Path) -> None:
    """False alarms per 1e6 samples of the held-out parts against the threshold (default mode)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from scipy import stats

    panels = []
    for rec in daisy:
        dr = rec["default"]
        cal = _fa_row(dr, 1000.0 * FA_BUDGET, "calibrated")
        panels.append(
            (rec["spec"].title, dr["curve"], dr["n_test"], dr["n_statistics"],
             _fa_row(dr, 1.0, "derived").threshold, None if cal is None else cal.threshold)
        )  # fmt: skip
    if skab is not None and skab.get("default"):
        sd = skab["default"]
        d0 = sd["default, derived (1 per 1e6)"]
        cal = sd.get("default, calibrated (1000 per 1e6)")
        panels.append(
            ("SKAB anomaly-free", d0["curve"], d0["n_test"], d0["n_statistics"], d0["threshold"],
             None if cal is None else cal["threshold"])
        )  # fmt: skip
    if not panels:
        return
    ncol = 3
    nrow = -(-(len(panels) + 1) // ncol)  # one cell for the legend
    fig = Figure(figsize=(3.6 * ncol, 3.0 * nrow), layout="constrained")
    FigureCanvasAgg(fig)
    grid = fig.subplots(nrow, ncol, sharey=True, squeeze=False).ravel()
    axes, spare = grid[: len(panels)], grid[len(panels) :]
    h = np.asarray(THRESHOLD_GRID)
    fine = np.linspace(h.min(), h.max(), 200)
    for ax, (title, curve, n, n_h, derived, cal) in zip(axes, panels, strict=True):
        rate = 1e6 * np.asarray(curve, dtype=float) / n
        floor = 1e6 / n / 3.0
        pos = rate > 0
        ax.semilogy(h[pos], rate[pos], "o-", color="C0", label="measured (test part)")
        ax.semilogy(h[~pos], np.full((~pos).sum(), floor), "o", mfc="none", color="C0",
                    label="none in the test part")  # fmt: skip
        ax.semilogy(fine, 1e6 * 2 * n_h * stats.norm.sf(fine), "--", color="0.4",
                    label="white Gaussian (Bonferroni bound)")  # fmt: skip
        ax.axhline(1e6 / n, color="0.6", lw=0.8, ls=":", label="one alarm in the test part")
        ax.axvline(derived, color="C1", lw=1.2, label="derived (target 1 per 1e6)")
        if cal is not None and np.isfinite(cal):
            ax.axvline(cal, color="C2", lw=1.2, ls="-.", label="calibrated (1000 per 1e6)")
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("threshold")
        ax.set_ylim(floor / 2.0, 1e6 / 5.0)
        ax.grid(True, alpha=0.3)
    for ax in grid[::ncol]:
        ax.set_ylabel("false alarms per 1e6 samples")
    handles, labels = axes[0].get_legend_handles_labels()
    for ax in spare:
        ax.axis("off")
    (spare[0] if len(spare) else axes[-1]).legend(handles, labels, fontsize=9, loc="center")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)


def _fa_row(dr: dict, target: float, kind: str) -> pd.Series | None:
    fa = dr["fa"]
    x = fa[(fa["target"] == target) & (fa["threshold_kind"] == kind)]
    return None if x.empty else x.iloc[0]


def _default_verdict(daisy: list[dict], skab: dict | None) -> list[str]:
    """Summary of the default mode on real data, the analysis and the advice (numbers: this run)."""
    big = 1000.0 * FA_BUDGET
    n_lo = min(r["default"]["n_test"] for r in daisy if "default" in r)
    n_hi = max(r["default"]["n_test"] for r in daisy if "default" in r)
    out = [
        "## The default mode on real data: why the derived threshold misses, what to do",
        "",
        "The default mode derives its threshold from `false_alarms_per_million` assuming that "
        "the residual is white and Gaussian with the variance `s^2` of its robust long-run "
        "scale (Bonferroni over the statistics: conservative on white data, see "
        "[default-mode.md](default-mode.md)). Measured on the held-out test parts (false "
        f"alarms per 1e6 samples; the test parts hold {n_lo} to {n_hi} samples, so one alarm is "
        f"{1e6 / n_hi:,.0f} to {1e6 / n_lo:,.0f} per 1e6):",
        "",
        "| data set | derived, target 1 | derived, target 1000 | calibrated at 1000 | "
        f"inflation factor (estimation part; first {SHORT_ESTIMATE} samples) | "
        "derived x factor, target 1 / 1000 | normalised g, target 1 / 1000 |",
        "|---|---|---|---|---|---|---|",
    ]

    def cell(r, n):
        if r is None or r.fa_test < 0:
            return "–"
        return f"{1e6 * r.fa_test / n:,.0f} (threshold {r.threshold:.2f})"

    for rec in daisy:
        dr = rec["default"]
        n = dr["n_test"]
        a, b = _fa_row(dr, 1.0, "derived"), _fa_row(dr, big, "derived")
        c = _fa_row(dr, big, "calibrated")
        f1, f2 = _fa_row(dr, 1.0, "derived x factor"), _fa_row(dr, big, "derived x factor")
        g1, g2 = _fa_row(dr, 1.0, "normalised"), _fa_row(dr, big, "normalised")
        out.append(
            f"| {rec['spec'].title} | {cell(a, n)} | {cell(b, n)} | {cell(c, n)} | "
            f"{dr['inflation']['factor']:.2f}; {dr['inflation_short']['factor']:.2f} | "
            f"{1e6 * f1.fa_test / n:,.0f} / {1e6 * f2.fa_test / n:,.0f} | "
            f"{1e6 * g1.fa_test / n:,.0f} / {1e6 * g2.fa_test / n:,.0f} |"
        )
    outl = [
        float(k)
        for r in daisy
        for lab, k in zip(r["default"]["inflation"]["labels"], r["default"]["inflation"]["k_short"],
                          strict=True)
        if lab.endswith("/outlier")
    ]  # fmt: skip
    k_out = (min(outl), max(outl))
    k_pers = max(float(np.nanmax(r["default"]["inflation"]["k_long"])) for r in daisy)
    out += [
        "",
        f"![false alarms against the threshold](figures/{FIGURE})",
        "",
        "*False alarms per 1e6 samples of the held-out half against an explicit threshold "
        "(default mode; hollow circles: none in the held-out half, drawn below the one-alarm "
        "line), with the white-Gaussian Bonferroni bound `2 N_h Q(c)` the derivation assumes, "
        "the derived and the calibrated thresholds.*",
        "",
        "**Why.** The statistic `g_i = h_i' Z / (s ||h_i||)` has variance "
        "`k_i = h_i' R h_i / (s^2 ||h_i||^2)` when the residuals have autocovariance `R` (the "
        "tables *Residual analysis* above); the derived threshold assumes `k_i = 1`. What moves "
        "`k_i` or the tail on these data:",
        "",
    ]
    for rec in daisy:
        dr = rec["default"]
        e, t = dr["inflation"], dr["inflation_test"]
        a = _fa_row(dr, 1.0, "derived")
        why = []
        if abs(t["var_ratio"] - 1.0) > 0.1:
            why.append(
                f"the scale `s` = {t['scale']:.3g} is {'above' if t['var_ratio'] < 1 else 'below'}"
                f" the level of the test part's residuals (`r(0) / s^2` = {t['var_ratio']:.2f}; "
                f"estimation part {e['var_ratio']:.2f})"
            )
        if t["ljung_box_p"] < 0.05 or e["ljung_box_p"] < 0.05:
            why.append(
                f"the residuals are correlated (Ljung-Box p = {e['ljung_box_p']:.2g} / "
                f"{t['ljung_box_p']:.2g}, estimation / test), so `k` of the persistent signatures "
                f"reaches {np.nanmax(e['k_long']):.2f} / {np.nanmax(t['k_long']):.2f} over "
                "`3m + 1` samples"
            )
        if np.isfinite(t["max_abs_g"]) and t["max_abs_g"] > 2.0 * a.threshold:
            why.append(
                f"the 'fault-free' test part holds an event with `|g|` = {t['max_abs_g']:.0f}, "
                "more than twice the derived threshold: a real disturbance, counted as a "
                "false alarm"
            )
        outcome = (
            "no false alarm on the test part" if a.fa_test == 0 else f"{a.fa_test} false alarm(s)"
        )
        out.append(
            f"- {rec['spec'].title}: derived threshold {a.threshold:.2f} (target 1 per 1e6), "
            f"{outcome}; " + ("; ".join(why) if why else "residuals close to the assumption") + "."
        )
    out += [
        "",
        "So the derived threshold under-shoots (too many alarms) where residuals are correlated "
        "or heavier-tailed than Gaussian, and over-shoots where the scale was learnt on noisier "
        "data than those monitored; correlation enters through `k`, which for steps and drifts "
        "sums the autocorrelations over many lags (`k` over `3m + 1` samples up to "
        f"{k_pers:.2f} on the estimation parts), while `k` of the outlier signatures stays "
        f"between {k_out[0]:.2f} and {k_out[1]:.2f}.",
        "",
        "**What to do on your own data.** (1) `arxfdi identify` on normal data for the orders "
        "(its Ljung-Box line: *not white* means the derived threshold will be too low for steps "
        "and drifts); (2) `arxfdi calibrate` on normal data (in the default mode it bisects over "
        "full runs of the real decision) with a target the data can check: with `n` samples the "
        "smallest meaningful target is about `1e6 / n` per 1e6 (a few alarms must be allowed), "
        "for example 1000 per 1e6 on a few thousand samples; (3) count the false alarms on a "
        "second normal record that calibration did not see, as above, since a threshold "
        "calibrated on a few thousand samples is uncertain.",
        "",
        "**Prototypes of an engine fix (not in the engine).** Estimate `k_i` on fault-free "
        "data before monitoring (here the estimation part; the column also gives the estimate "
        f"from its first {SHORT_ESTIMATE} samples, about what an engine would have after a "
        "longer warm-up) from the clipped residual autocovariance, then either (a) multiply the "
        "derived threshold by `sqrt(max_i k_i)` (*derived x factor*), or (b) divide each `g_i` by "
        "its own `sqrt(max(k_i, 1))` and keep the derived threshold (*normalised g*, "
        "`normalised_diagnoser`: a subclass of the reference engine in `realdata.py`). Both "
        "address correlation only, not a scale that changes after the estimation or genuine "
        "events in the data; (a) raises the threshold of every signature, outliers included, "
        "which also suppresses heavy-tailed events, (b) keeps the outlier signatures' power. "
        "Their effect on the faults at SNR 10 (from the trial tables; chance = onsets whose "
        "scoring window already holds a report of the untouched data):",
        "",
        "| data set | configuration | chance | detected | exact | coverage | set size |",
        "|---|---|---|---|---|---|---|",
    ]
    for rec in daisy:
        dr = rec["default"]
        t = dr["trials"]
        t10 = t[t["snr"] == 10.0]
        for cfg_name in t10["config"].unique():
            x = t10[t10["config"] == cfg_name]
            det = x[x["detected"]]
            out.append(
                f"| {rec['spec'].title} | {cfg_name} | {_pct(dr['chance'][cfg_name])} | "
                f"{_pct(x['detected'].mean())} | {_pct(x['exact'].mean())} | "
                f"{_pct(x['coverage'].mean())} | "
                f"{_num(det['size'].mean() if len(det) else math.nan, '.1f')} |"
            )
    out += [""]
    if skab is not None and skab.get("default"):
        sd = skab["default"]
        files = skab["files"]

        def rates(label: str, v: str) -> tuple[float, float, float]:
            fs = [f["modes"][label][v] for f in files]
            hours = sum(f["normal_hours"] for f in fs)
            r_in = sum(f["n_inside"] for f in fs) / sum(f["span_hours"] for f in fs)
            r_bf = sum(f["false_before"] for f in fs) / sum(f["before_hours"] for f in fs)
            return sum(f["false"] for f in fs) / hours, r_in, r_bf

        lab = "default, derived (1 per 1e6)"
        if lab in sd:
            fa_p, in_p, bf_p = rates("paper", "A")
            fa_d, in_d, bf_d = rates(lab, "A")
            infl = sd[lab]["inflation"]
            out += [
                f"- SKAB (variant A): the derived threshold {sd[lab]['threshold']:.2f} gives "
                f"{fa_d:.1f} false alarms per hour in the labelled files' normal rows against "
                f"{fa_p:.1f} for the calibrated paper mode; inside the labelled spans "
                f"{in_d:.1f} reports per hour against {bf_d:.1f} before them (paper mode: "
                f"{in_p:.1f} against {bf_p:.1f}). Inflation factor {infl['factor']:.2f} "
                f"(lag-1..5 autocorrelations {' '.join(f'{x:+.2f}' for x in infl['acf'])}).",
                "",
            ]
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m arxfdi.realdata", description=__doc__.split("\n")[0]
    )
    ap.add_argument("--data", type=Path, default=None, help="default: <repo>/../shared/data")
    ap.add_argument("--out", type=Path, default=repo_root() / "docs" / "real-data.md")
    ap.add_argument("--examples", type=Path, default=repo_root() / "examples" / "real")
    ap.add_argument("--configs", type=Path, default=None, help="default: EXAMPLES/identified")
    ap.add_argument("--onsets", type=int, default=12)
    ap.add_argument("--only", default=None, help="comma-separated data set keys (and/or skab)")
    args = ap.parse_args(argv)
    root = args.data or data_root()
    if not root.is_dir():
        print(f"error: data folder {root} not found", file=sys.stderr)
        return 2
    configs = args.configs or args.examples / "identified"
    only = set(args.only.split(",")) if args.only else None
    t0 = time.perf_counter()
    daisy = []
    for spec in DAISY:
        if only and spec.key not in only:
            continue
        rec = daisy_study(spec, root, args.examples, onsets=args.onsets)
        rec["default"] = default_study(rec, root, args.examples)
        alt = daisy_study(spec, root, args.examples, onsets=max(args.onsets // 2, 2), p0=1e4)
        rec["sensitivity"] = alt
        daisy.append(rec)
        _write_config(configs / f"{spec.config}.toml", rec["config"], rec["selection"], spec.file)
        if rec["default"]["calibrated_config"] is not None:
            _write_config(
                configs / f"{spec.config}-default.toml",
                rec["default"]["calibrated_config"],
                rec["selection"],
                spec.file,
                mode="default",
            )
        print(f"{spec.key}: done ({time.perf_counter() - t0:.0f} s)", file=sys.stderr)
    skab = None
    if not only or "skab" in only:
        skab = skab_study(root, args.examples)
        _write_config(configs / "skab.toml", skab["config"], skab["selection"], "anomaly-free.csv")
        cal = skab["default"].get("default, calibrated (1000 per 1e6)")
        if cal is not None:
            _write_config(
                configs / "skab-default.toml",
                cal["config"],
                skab["selection"],
                "anomaly-free.csv",
                mode="default",
            )
        print(f"skab: done ({time.perf_counter() - t0:.0f} s)", file=sys.stderr)
    write_page(daisy, skab, args.out, time.perf_counter() - t0)
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


def _write_config(
    path: Path, cfg: dict, sel: SelectionResult, source: str, *, mode: str = "paper"
) -> None:
    header = [f"# identified by `python -m arxfdi.realdata` from the first half of {source}"]
    if mode == "default":
        header += [
            "# default detection mode; [detection] threshold calibrated on the same half by "
            "arxfdi.calibration.calibrate_default_run (1000 false alarms per 1e6 samples)"
        ]
    header += [f"# {line}" for line in sel.summary_lines()]
    header += [f"# note: {line}" for line in sel.messages]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(header) + "\n" + config_to_toml(load_config(cfg)), encoding="utf-8")


if __name__ == "__main__":
    raise SystemExit(main())
