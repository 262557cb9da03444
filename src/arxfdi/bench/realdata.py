"""Validation on real measurements (issue 6, item 4): writes ``docs/real-data.md``.

Regenerate with ``arxfdi bench real-data`` (from the repository root; the data are read
from ``../shared/data``, never copied into the repository).  Options: ``--data DIR``,
``--out FILE``, ``--configs DIR`` (where the identified configs are written), ``--onsets K``.

DaISy data sets (evaporator, glass furnace, dryer, winding): semi-synthetic study
-------------------------------------------------------------------------------------
Real dynamics and real noise, known truth.  For each data set (one MISO subsystem, config in
``examples/real/``):

1. **Split.**  The first half of the rows is the *estimation part*, the second half the
   *test part*.
2. **Structure.**  :func:`arxfdi.tune.identify.select_structure` (BIC) on the estimation part
   gives ``na, nb_j, nd_j``, ``theta`` and ``sigma_e``; the diagnoser starts from that
   ``theta`` with ``sigma1 = sigma_e`` and the paper's robust identification (eqs. 12-13),
   ``m = 10``, ``warmup = 100``.
3. **Threshold**, calibrated on the untouched estimation part only: the diagnoser runs once on
   the untouched data (its identification and its ``t`` statistics do not depend on the
   threshold) and :func:`arxfdi.tune.calibrate.count_alarms` replays the decision of section
   3.3 on the recorded windows; the threshold is the smallest giving at most
   ``FA_BUDGET = 1`` alarm per 1000 evaluated windows of the estimation part (rounded up to
   1e-3; see :func:`_calibrate` for why :func:`arxfdi.tune.calibrate.calibrate` is not used).
4. **False alarms** are the events of the untouched data in the test part (not used for
   calibration), per 1000 samples; the count at the paper's threshold 6 is given too.
5. **Faults.**  ``K`` onsets evenly spread over the test part; at each, every shape (outlier,
   step, drift) at every location (output, each input) and every ``SNR in {3, 5, 10, 20}``
   is injected with :func:`arxfdi.model.faults.inject_fault` into the real signals.  The magnitude
   follows the benchmark (:func:`arxfdi.bench.scenarios.magnitude_for_snr`):
   ``omega = SNR sigma_e / ||h_i(0..m)||`` with ``sigma_e`` the identified noise level and
   ``h_i`` the signature rebuilt from the diagnoser's ``theta`` at the onset (the effect the
   fault has on the residual the diagnoser tests; the on-line ``theta`` drifts away from the
   batch estimate on real data); the sign alternates.  ``P(0) = P0 I`` with ``P0 = 0.01``:
   ``theta(0)`` is the batch estimate, not unknown (the page shows ``p0 = 1e4`` as well).
   Each trial continues the diagnoser from its state just before the onset (the run is
   causal, so this equals running the faulted file from the start) for ``5m + 2`` samples.
6. **Scoring** (:mod:`arxfdi.bench.metrics`): alarm time ``t_D + m``; detected iff an alarm falls in
   ``[d, d + 3m]``; type right iff it names the true location and shape; isolated iff also
   ``|t_M - d| <= 1``; magnitude error ``|omega_hat - omega| / |omega|`` over type-right
   detections.  *Chance* is the fraction of the same windows in which the untouched data
   already raise an alarm: detection rates near it mean nothing.

Default detection mode beside the paper mode (:func:`default_study`)
--------------------------------------------------------------------
The configuration default, ``[detection] mode = "default"`` (:mod:`arxfdi.engine.default`),
with the same structure, ``theta(0)``, ``sigma1`` and ``p0`` as above:

* **Thresholds.**  *derived*: the engine's own threshold from ``false_alarms_per_million``
  (:data:`DEFAULT_TARGETS`: 1, the configuration default, and 1000, the paper-mode budget);
  the value shown is the one in force at the end of the estimation part.  *calibrated*:
  :func:`arxfdi.tune.calibrate.calibrate_default_run` at 1000 per 1e6 on the estimation part alone
  (what ``arxfdi calibrate`` does; bisection over full runs, upper end 40).  *derived x
  factor*: the prototype of :func:`residual_inflation` (not in the engine).
* **False alarms**: first reports (revision 0) by ``detected_at`` on both halves of the
  untouched run, per 1e6 and per 1000 samples.
* **Residual analysis** (:func:`residual_inflation`) on each half, engine run with detection
  disabled.
* **Faults**: the onsets, faults and magnitudes of the paper-mode study, for the calibrated
  paper mode and the default-mode thresholds, scored as in :mod:`arxfdi.bench.default_mode`
  (:func:`_bench_score`: detected, type right, exact, coverage, candidate-set size, magnitude
  error); each trial runs ``6m + 2`` samples from the diagnoser's state at the onset.
* **SKAB**: the same thresholds from the first half of ``anomaly-free.csv``; variants A and B
  on the labelled files; only first reports count.

SKAB (labelled real faults, irregular timestamps)
-------------------------------------------------
Output ``Volume Flow RateRMS`` (renamed ``flow``), inputs ``Current``, ``Voltage``,
``Pressure``; ``[data] time = "datetime"``: whole-second stamps of a 1.05-1.07 s sampler, whose
2-s steps (5-10 % of all steps) are spread evenly, so the rows are read as consecutive samples
of the mean step (:func:`arxfdi.io.timebase.coarse_clock`, docs/data.md); read on the 1-s grid
each would be a missing sample and almost every 21-sample window would touch one.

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

from arxfdi.bench import repo_root as _repo_root
from arxfdi.bench.metrics import alarms_from_events, covers, score
from arxfdi.bench.scenarios import SNR_GRID, FaultTruth, Plant, magnitude_for_snr
from arxfdi.diagnoser import Diagnoser, isolated
from arxfdi.engine.default import DefaultEngine
from arxfdi.io.config import config_to_toml, load_config
from arxfdi.io.timebase import RunData, load_run_data
from arxfdi.model.faults import inject_fault
from arxfdi.tune.calibrate import count_alarms, segments_from_trace
from arxfdi.tune.identify import SelectionResult, _common_rows, fit_arx, select_structure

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
    return _repo_root()


def data_root(repo: Path | None = None) -> Path:
    """``<repo>/../shared/data`` (the data are not part of the repository)."""
    return (repo or repo_root()).parent / "shared" / "data"


# ----------------------------------------------------------------------------- calibration
def _segments(trace: pd.DataFrame, lo: int, hi: int) -> list:
    """The evaluated windows with centre in ``[lo, hi)``, as :mod:`arxfdi.tune.calibrate` wants."""
    c, a, _ = segments_from_trace(trace)
    keep = (c >= lo) & (c < hi)
    return [(c[keep], a[keep], False)]


def _calibrate(trace: pd.DataFrame, lo: int, hi: int, m: int) -> float:
    """Smallest threshold with at most :data:`FA_BUDGET` alarms per 1000 evaluated windows.

    Only windows with centre in ``[lo, hi)`` count.  The alarm count (replayed by
    :func:`arxfdi.tune.calibrate.count_alarms`) changes only at recorded ``max |t|`` values and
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
    # the study's own commissioning (module docstring): theta(0), sigma1 and P(0) = p0 I; the
    # new user's path (covariance, noise model, offsets) is arxfdi.bench.realdata_newuser
    d.pop("noise", None)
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
      (20 lags, :func:`arxfdi.tune.identify.ljung_box`).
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

    from arxfdi.engine.default import persistent_signatures
    from arxfdi.tune.identify import ljung_box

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
    of those that persist), as in the Bonferroni threshold of :mod:`arxfdi.engine.default`."""
    from types import SimpleNamespace

    from arxfdi.engine.default import persistent_signatures

    pers = persistent_signatures(SimpleNamespace(m=diag.m, bank=diag.bank))
    return int(diag.bank.size + pers.sum())


def _fa_curve(make_cfg, run: RunData, lo: int, hi: int) -> list[int]:
    """First reports with ``detected_at`` in ``[lo, hi)`` for each of :data:`THRESHOLD_GRID`."""
    return [
        _first_reports(Diagnoser.from_config(make_cfg(h)).process_run(run).events, lo, hi)
        for h in THRESHOLD_GRID
    ]


def _bench_score(events, loc: str, shape: str, d: int, omega: float, m: int) -> dict:
    """One trial scored as :mod:`arxfdi.bench.default_mode` does, in both modes.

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
    # the alarm's isolation (issue 15: the alarm comes first, its diagnosis as a revision)
    e = next((x for x in isolated(events) if x.id == firsts[0].id), firsts[0])
    right = e.location == loc and e.shape == shape
    right = right and getattr(e, "isolation", "final") != "withdrawn"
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
    from arxfdi.errors import DataError
    from arxfdi.tune.calibrate import calibrate_default_run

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
    :func:`arxfdi.tune.calibrate.calibrate_default_run` at 1000 per 1e6 on the first half; false
    alarms counted on the second half.
    """
    from arxfdi.errors import DataError
    from arxfdi.tune.calibrate import calibrate_default_run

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


def main(argv: list[str] | None = None) -> int:
    from arxfdi.bench.realdata_newuser import (
        newuser_daisy,
        newuser_skab,
        newuser_skab_plant,
        write_configs,
    )

    ap = argparse.ArgumentParser(prog="arxfdi bench real-data", description=__doc__.split("\n")[0])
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
        rec["newuser"] = newuser_daisy(spec, root, args.examples, rec["onsets"])
        write_configs(rec["newuser"], configs, spec.config)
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
        skab["newuser"] = newuser_skab(root, args.examples)
        skab["newuser"]["plant"] = newuser_skab_plant(root, args.examples)
        write_configs(skab["newuser"], configs, "skab")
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
    from arxfdi.bench.realdata_page import write_page

    write_page(daisy, skab, args.out, time.perf_counter() - t0)
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


def _write_config(
    path: Path, cfg: dict, sel: SelectionResult, source: str, *, mode: str = "paper"
) -> None:
    header = [f"# identified by `arxfdi bench real-data` from the first half of {source}"]
    if mode == "default":
        header += [
            "# default detection mode; [detection] threshold calibrated on the same half by "
            "arxfdi.tune.calibrate.calibrate_default_run (1000 false alarms per 1e6 samples)"
        ]
    # the study keeps P(0) = p0 I and no [noise] (_config_dict): not the covariance's line
    header += [f"# {line}" for line in sel.summary_lines() if not line.startswith("covariance")]
    header += [f"# note: {line}" for line in sel.messages]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(header) + "\n" + config_to_toml(load_config(cfg)), encoding="utf-8")


if __name__ == "__main__":
    raise SystemExit(main())
