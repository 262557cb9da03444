"""Threshold calibration on fault-free data, and exact offline replay of the decision.

The paper's conclusion (section 5) proposes "adaptive thresholds which are varied according to
the level of the different t_i variables on training periods without faults".  This module
chooses the detection threshold that gives a target number of false alarms per 10^6 samples
on fault-free training data.

Replay
    A diagnoser run with ``trace=True`` records, per window centre ``c``, every ``t_i(c)``
    (columns ``t:<location>/<shape>``), ``max_abs_t``, the residual ``z`` and ``theta(t)``.
    The decision of section 3.3 (:func:`arxfdi.engine.decision.decide`) depends on the ``t`` rows
    only; the magnitude ``omega_{i_M}(t_M)`` is recomputed from ``z`` and the signatures
    rebuilt from ``theta(t_M + m)`` (eq. 14), exactly as the diagnoser did.  So the events for
    *any* threshold, or for any subset of the signatures, follow from one recorded run
    without re-running the identification (:func:`replay`).

Alarm count and the per-window exceedance rate
    Let ``q(h)`` be the fraction of evaluated window centres with ``max_i |t_i(c)| >= h``.
    An alarm at ``t_D`` starts an isolation over ``t_D .. t_D + 2m`` and the next search
    resumes at ``t_D + 2m + 1`` (:mod:`arxfdi.engine.decision`): one alarm blocks ``2m + 1``
    centres.  Neighbouring windows share ``2m`` of their ``2m + 1`` residuals, so exceedances
    come in clusters, and::

        alarms per 10^6 samples  ~=  10^6 q(h) / (mean number of exceeding centres per alarm)
                                 <=  min(10^6 q(h), 10^6 / (2m + 1)).

    :func:`calibrate` reports both rates; their ratio is the measured cluster factor.

Choosing the threshold
    The alarm count is a step function of ``h`` that changes only at recorded values of
    ``max_abs_t``; it is non-increasing in ``h`` except for rare blocking effects (a
    lower threshold can start an isolation that blocks a later alarm).  :func:`calibrate`
    bisects over the sorted recorded values for the smallest threshold whose rate is at most
    the target, rounds it up to 1e-3 and reports the rate measured at the rounded value.

Short data: what the data can show (issue 15)
    Counting is only meaningful when the target means several alarms on the training data.
    With ``E = n r`` the alarms the target rate ``r`` means on ``n`` monitored samples,
    :func:`calibrate_run` and :func:`calibrate_default_run` choose by what the data can show:

    * ``E >= MIN_EXPECTED`` (5; the count's relative SD is then at most 45 %): **count**, the
      smallest threshold whose measured rate is within the target (above);
    * ``1 <= E < MIN_EXPECTED``: **tail**, the threshold of the extreme-value fit of the
      statistic's block maxima (:mod:`arxfdi.tune.tail`) for the target rate: an
      interpolation within the range of the observed maxima, which may lie below the derived
      threshold (the data show it);
    * ``E < 1``: **extrapolated**, the largest of the Gumbel tail fit's threshold (the shape
      of the tail cannot be estimated three decades beyond the data, :mod:`arxfdi.tune.tail`)
      and the *floor*:
      in the default mode the derived threshold for the target (Bonferroni over the ``N_h``
      statistics per sample, :mod:`arxfdi.engine.default`) times ``sqrt(max(1, k))`` with
      ``k`` the measured variance inflation of the statistics (the largest robust variance,
      ``(1.4826 MAD)^2``, of a signature's statistic; 1 for white residuals of the assumed
      scale); in the paper mode the counting answer.  A threshold is never below the derived
      one unless the data show it.  In the default mode both are read against the fitted law
      (*Under the fitted law*, below).

    Every calibration reports the rate it expects at the chosen threshold with a 90 %
    interval (the tail fit's, bootstrap over blocks), the alarms counted there on the
    training data with their exact Poisson interval, and ``samples_needed``: the fault-free
    samples for which the target means ``MIN_EXPECTED`` alarms, i.e. what counting needs.

    The default mode's statistics for the tail fit are recomputed from the residuals recorded
    by a run with detection disabled (:func:`default_statistics`): ``g_i(d, L) = h_i[0:L]' Z /
    (s ||h_i[0:L]||)`` for ``L = m + 1`` (every signature) and ``3m + 1`` (those that
    persist), ``s`` the engine's noise scale and ``h_i`` the signatures at the final
    ``theta``, and ``M(t)`` the largest ``|g|`` completed at sample ``t``.  With a noise model
    (``[noise] ar``, ``dof``) they are the engine's statistics of it: residual and signatures
    whitened, each divided by its tail factor, the winsorised statistic of the persistent
    signatures beside the raw one (:func:`arxfdi.engine.default.residual_statistics`), so the
    tail fitted is that of the numbers the threshold is compared with.  Not every crossing
    becomes an alarm: the parameter-uncertainty factor can lower a statistic, and a crossing
    within a burst of outlier-like diagnoses raises no alarm of its own (an alarm whose
    isolation later withdraws it still counts: it was raised).  The *confirmed fraction*
    ``phi`` is measured: at the threshold ``h_10`` where the tail fit expects 10 crossings on
    these data, one full run counts the first reports ``a``, ``phi = clip(a / 10, 0.1, 1)``;
    the tail fit's rates are multiplied by ``phi`` (the rate expected at ``h`` is
    ``phi lambda(h)``, the threshold for the target solves ``phi lambda(h) = r``).  In the
    paper mode every crossing is an alarm: ``phi = 1``.

Under the fitted law (default mode, extrapolated regime)
    The Gumbel extrapolation and the inflation ``k`` are biased where the statistics are not
    Gaussian below the target's level: with Student-t tails every statistic is divided by a
    tail factor that makes its tail Gaussian *at the derived level* only, and the block maxima
    of a few thousand samples lie far below it.  Measured on the DaISy winding model
    (docs/real-data.md): on residuals drawn from its own fitted law (t, 3.8 degrees of freedom)
    the derived threshold 5.53 raised at most one alarm in 10^6 samples (the target), while the
    Gumbel extrapolation from 1,250 of them gave 6.2 to 8.4 (90 % of 20 records) and ``k`` was
    about 1.4.  So the same procedure is run on
    records that follow the fitted law exactly (:func:`law_reference`: :data:`LAW_REPLICATES`
    seeded records of the monitored length drawn from ``[noise] ar, dof`` and the scale, the
    statistics of the same engine): its median threshold ``h_law`` and inflation ``k_law`` are
    what the procedure gives when the derived threshold is right (a parametric-bootstrap bias
    estimate; Efron and Tibshirani, *An Introduction to the Bootstrap*, 1993, ch. 10).  The
    data's excess over them is applied to the derived threshold ``c``::

        h = max(c h_tail / h_law,  c sqrt(max(1, k / k_law)))      (never below c)

    (a scale-type excess: residuals a factor ``a`` larger than the law's scale multiply every
    statistic, its maxima and ``h_tail`` by ``a``).  The rate expected at ``h`` is the data's
    tail fit read at ``h h_law / c``, where the law's extrapolation puts the same threshold.
    Without a noise model the law is white Gaussian of the engine's scale (``h_law`` is then
    the Gumbel's known excess over the Gaussian, :mod:`arxfdi.tune.tail`).  ``law_interval``
    (5 % and 95 % of the replicates' thresholds) says whether the data's tail fit lies within
    what the law itself gives on as many samples.  A plant (:func:`calibrate_plant_run`) is
    read the same way against its subsystems' laws (:func:`plant_law_reference`: the fused
    scan statistic on residuals drawn from every subsystem's law, :func:`plant_law_statistics`),
    ``h = max(c h_tail / h_law, c)``: the plant path has no inflation term.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from arxfdi.engine.decision import DecisionState, Detection, close_open, decide
from arxfdi.engine.estimation import window_statistics
from arxfdi.errors import ArxfdiError, ConfigError, DataError
from arxfdi.model.faults import signature

__all__ = [
    "MIN_EXPECTED",
    "Calibration",
    "Recording",
    "alarm_centres",
    "assess_plant_threshold",
    "assess_threshold",
    "calibrate",
    "calibrate_config",
    "calibrate_default_run",
    "calibrate_plant_run",
    "calibrate_run",
    "choose_threshold",
    "count_alarms",
    "default_statistics",
    "replay",
    "segments_from_trace",
    "window_rows",
]


def window_rows(trace: pd.DataFrame, labels: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """``(centres, t)`` of the evaluated windows: rows whose ``t:<label>`` values exist."""
    cols = [f"t:{lab}" for lab in labels]
    missing = [c for c in cols if c not in trace.columns]
    if missing:
        raise ConfigError(f"trace has no column(s) {missing}; run the diagnoser with trace=True")
    t = trace[cols].to_numpy(dtype=float)
    ok = ~np.isnan(t).any(axis=1)
    return trace["sample"].to_numpy(dtype=np.int64)[ok], t[ok]


@dataclass(frozen=True)
class Recording:
    """The arrays of one recorded run that :func:`replay` needs (extracted once).

    ``first`` is the sample of the trace's first row; ``z`` and ``theta`` are per row;
    ``centres`` and ``t`` are the evaluated windows (all labels of the bank, bank order).
    """

    first: int
    z: np.ndarray
    theta: np.ndarray
    centres: np.ndarray
    t: np.ndarray

    @classmethod
    def from_trace(cls, diag, trace: pd.DataFrame) -> Recording:
        samples = trace["sample"].to_numpy(dtype=np.int64)
        if samples.size and np.any(np.diff(samples) != 1):
            raise ConfigError("trace samples must be consecutive (one process() call)")
        centres, t = window_rows(trace, diag.bank.labels)
        return cls(
            first=int(samples[0]) if samples.size else 0,
            z=trace["z"].to_numpy(dtype=float),
            theta=trace[list(diag.structure.param_names)].to_numpy(dtype=float),
            centres=centres,
            t=t,
        )


def replay(
    diag,
    trace: pd.DataFrame | Recording,
    threshold: float,
    *,
    labels: Sequence[str] | None = None,
    close_at_end: bool = False,
) -> list[tuple[Detection, str]]:
    """The detections the diagnoser ``diag`` would have made with ``threshold``.

    ``trace`` is the trace of one ``diag.process(..., trace=True)`` call from a fresh
    diagnoser of the same configuration (or its :class:`Recording`, to replay many
    thresholds without re-reading the frame).  ``labels`` restricts the bank to a subset of
    its ``"<location>/<shape>"`` labels (default: all), which equals a run with that smaller
    bank.  Returns ``(Detection, label)`` pairs in order; like ``process``, an isolation still
    open at the end is not reported unless ``close_at_end``.
    """
    if not (np.isfinite(threshold) and threshold > 0):
        raise ConfigError(f"threshold = {threshold!r} must be a finite number > 0")
    rec = trace if isinstance(trace, Recording) else Recording.from_trace(diag, trace)
    all_labels = list(diag.bank.labels)
    labels = all_labels if labels is None else list(labels)
    unknown = [lab for lab in labels if lab not in all_labels]
    if unknown:
        raise ConfigError(f"unknown signature label(s) {unknown}; allowed: {all_labels}")
    cols = [all_labels.index(lab) for lab in labels]
    m = diag.m
    centres = rec.centres
    t = rec.t if cols == list(range(len(all_labels))) else rec.t[:, cols]
    maxabs = np.abs(t).max(axis=1) if len(t) else np.empty(0)
    hits = np.flatnonzero(maxabs >= threshold)
    state = DecisionState()
    found: list[Detection] = []
    zero = np.zeros(len(labels))
    k, n = 0, len(centres)
    while k < n:
        if not state.open:
            # searching: jump to the next presented centre that can start a detection
            j = int(np.searchsorted(hits, k))
            while j < hits.size and centres[hits[j]] < state.resume_at:
                j += 1
            if j == hits.size:
                break
            k = int(hits[j])
        state, dets = decide(state, int(centres[k]), t[k], zero, threshold, m)
        found.extend(dets)
        k += 1
    if close_at_end:
        state, det = close_open(state, m)
        if det is not None:
            found.append(det)
    return [_with_magnitude(diag, rec, d, labels[d.index], cols[d.index]) for d in found]


def _with_magnitude(
    diag, rec: Recording, det: Detection, label: str, full_index: int
) -> tuple[Detection, str]:
    """``omega_{i_M}(t_M)`` from ``z(t_M-m .. t_M+m)`` and ``theta(t_M + m)`` (eq. 14)."""
    m = diag.m
    loc, shape_name = diag.bank.pair(full_index)
    shape = next(sh for sh in diag.bank.shapes if sh.name == shape_name)
    c = det.occurred_at - rec.first
    z = rec.z[c - m : c + m + 1]
    if diag.config.identification.method == "fixed":
        theta = np.asarray(diag.config.identification.theta, dtype=float)
    else:
        theta = rec.theta[c + m]
    h = signature(diag.structure, theta, loc, shape, m + 1)[None, :]
    omega = float(window_statistics(z, h, m).omega[0])
    return (
        Detection(det.detected_at, det.occurred_at, det.index, omega, det.t_statistic),
        label,
    )


def alarm_centres(
    centres: np.ndarray, max_abs_t: np.ndarray, threshold: float, m: int, *, close_at_end=False
) -> np.ndarray:
    """Detection centres ``t_D`` of the decision for ``threshold`` (no isolation needed).

    Equals the ``detected_at`` of :func:`replay`: a detection at ``t_D`` is reported when a
    presented centre ``>= t_D + 2m`` exists (or at the end with ``close_at_end``), and the
    search resumes at ``t_D + 2m + 1``.
    """
    centres = np.asarray(centres, dtype=np.int64)
    hits = centres[np.asarray(max_abs_t) >= threshold]
    out = []
    resume = np.iinfo(np.int64).min
    last = centres[-1] if centres.size else 0
    k = 0
    while k < hits.size:
        if hits[k] < resume:
            k = int(np.searchsorted(hits, resume, side="left"))
            continue
        c = int(hits[k])
        if c + 2 * m <= last or close_at_end:
            out.append(c)
        resume = c + 2 * m + 1
        k += 1
    return np.array(out, dtype=np.int64)


def count_alarms(
    segments: Sequence[tuple[np.ndarray, np.ndarray, bool]], threshold: float, m: int
) -> int:
    """Alarms over segments ``(centres, max_abs_t, close_at_end)`` for ``threshold``."""
    return int(sum(alarm_centres(c, a, threshold, m, close_at_end=e).size for c, a, e in segments))


#: the target must mean at least this many alarms on the training data for counting
MIN_EXPECTED = 5.0
#: alarms to report a rate on (module docstring): a 90 % interval
LEVEL = 0.9


@dataclass(frozen=True)
class Calibration:
    """Result of a calibration (rates per 10^6 monitored samples; module docstring).

    ``method`` says how the threshold was chosen: ``"count"``, ``"tail"`` or
    ``"extrapolated"``; ``derived`` is the default mode's own threshold for the target (NaN in
    the paper mode), ``floor`` the threshold an extrapolation may not go below,
    ``tail_threshold`` the tail fit's threshold for the target (with ``tail_interval``),
    ``expected_per_million`` the rate the tail fit expects at ``threshold`` (with
    ``expected_interval``), ``observed_interval`` the Poisson interval of the measured rate,
    ``inflation`` the measured variance inflation ``k`` of the statistics.
    """

    threshold: float
    target_per_million: float
    rate_per_million: float
    n_alarms: int
    n_monitored: int
    exceedance_per_million: float
    method: str = "count"
    derived: float = float("nan")
    floor: float = float("nan")
    tail_threshold: float = float("nan")
    tail_interval: tuple[float, float] = (float("nan"), float("nan"))
    expected_per_million: float = float("nan")
    expected_interval: tuple[float, float] = (float("nan"), float("nan"))
    observed_interval: tuple[float, float] = (float("nan"), float("nan"))
    inflation: float = float("nan")
    n_blocks: int = 0
    confirmed: float = 1.0  # phi: the fraction of crossings that become alarms
    law_threshold: float = float("nan")
    law_interval: tuple[float, float] = (float("nan"), float("nan"))
    law_inflation: float = float("nan")
    floor_shown_high: bool = False  # the data's tail shows the inflation floor too high

    @property
    def samples_needed(self) -> int:
        """Fault-free samples on which the target means :data:`MIN_EXPECTED` alarms."""
        if self.target_per_million <= 0:
            return 0
        return int(np.ceil(MIN_EXPECTED * 1e6 / self.target_per_million))

    def summary_lines(self) -> list[str]:
        """What ``arxfdi calibrate`` prints (module docstring)."""
        how = {
            "count": "counted: the smallest threshold within the target on these data",
            "tail": "tail fit: the extreme-value fit of the statistic's block maxima "
            "(interpolated within the data)",
            "extrapolated": (
                "extrapolated: the largest of the Gumbel tail fit's threshold "
                f"({self.tail_threshold:.3f}) and the floor ({self.floor:.3f}"
                + (
                    ", the counting answer"
                    if not np.isfinite(self.derived)
                    else f" = derived {self.derived:.3f}"
                    if not np.isfinite(self.inflation)
                    else f" = derived {self.derived:.3f} x sqrt(max(1, inflation "
                    f"{self.inflation:.2f}))"
                )
                + "); never below the derived threshold without the data to show it"
            )
            if not np.isfinite(self.law_threshold)
            else (
                f"extrapolated against the fitted noise law: derived {self.derived:.3f} x tail "
                f"fit {self.tail_threshold:.3f} / the law's own {self.law_threshold:.3f}; the "
                f"floor {self.floor:.3f} of the inflation (sqrt(max(1, {self.inflation:.2f} / "
                f"the law's {self.law_inflation:.2f}))) is not used: the tail fit of "
                f"{self.n_blocks} block maxima expects fewer false alarms there than the "
                "target, even at the top of its 90 % interval; never below the derived "
                "threshold without the data to show it"
            )
            if self.floor_shown_high
            else (
                f"extrapolated against the fitted noise law: derived {self.derived:.3f} x the "
                f"larger of tail fit {self.tail_threshold:.3f} / the law's own "
                f"{self.law_threshold:.3f} and sqrt(max(1, inflation {self.inflation:.2f} / "
                f"the law's {self.law_inflation:.2f})); never below the derived threshold "
                "without the data to show it"
            )
            if np.isfinite(self.inflation)
            # a plant's scan has no inflation term (calibrate_plant_run)
            else (
                f"extrapolated against the fitted noise laws: derived {self.derived:.3f} x "
                f"tail fit {self.tail_threshold:.3f} / the laws' own {self.law_threshold:.3f} "
                "where that exceeds 1; never below the derived threshold without the data to "
                "show it"
            ),
            "assessed": "as configured",
            "derived": "derived: the threshold the target gives by theory; too few samples "
            "for a tail fit, and no alarm on them at it",
        }[self.method]
        lo, hi = self.observed_interval
        lines = [
            f"threshold = {self.threshold:g} ({how})",
            f"measured on these data: {self.n_alarms} alarm(s) in {self.n_monitored} monitored "
            f"samples = {self.rate_per_million:.3g} per 1e6 (90 % interval "
            f"{1e6 * lo:.3g} .. {1e6 * hi:.3g}); target {self.target_per_million:g}",
        ]
        if np.isfinite(self.expected_per_million):
            elo, ehi = self.expected_interval
            phi = (
                f"; confirmed fraction of crossings {self.confirmed:.2f}"
                if self.confirmed != 1.0
                else ""
            )
            lines.append(
                f"expected at this threshold (tail fit of {self.n_blocks} block maxima{phi}): "
                f"{self.expected_per_million:.3g} false alarms per 1e6 samples (90 % interval "
                f"{elo:.3g} .. {ehi:.3g})"
            )
        if np.isfinite(self.derived):
            lines.append(
                f"derived threshold for this target: {self.derived:.3f}"
                + (
                    f"; measured variance inflation of the statistics k = {self.inflation:.2f}"
                    if np.isfinite(self.inflation)
                    else ""
                )
            )
        if np.isfinite(self.law_threshold):
            lo_l, hi_l = self.law_interval
            lines.append(
                f"the same extrapolation on {LAW_REPLICATES} records of the fitted noise law "
                f"(as long as these data): threshold {self.law_threshold:.3f} (90 % of them "
                f"{lo_l:.3f} .. {hi_l:.3f})"
                + (f", k = {self.law_inflation:.2f}" if np.isfinite(self.inflation) else "")
                + f"; these data's tail fit {self.tail_threshold:.3f}"
            )
        if self.method not in ("count", "assessed"):
            lines.append(
                f"counting this target needs {self.samples_needed} fault-free samples (where it "
                f"means {MIN_EXPECTED:g} alarms); these data have {self.n_monitored}"
            )
        return lines

    @property
    def cluster_factor(self) -> float:
        """Exceeding window centres per alarm (``q(h) / alarm rate``)."""
        if self.rate_per_million == 0:
            return float("nan")
        return self.exceedance_per_million / self.rate_per_million

    @property
    def expected_alarms(self) -> float:
        """Alarms the target rate means on these data (few: the threshold is uncertain)."""
        return self.target_per_million * self.n_monitored / 1e6


def choose_threshold(
    rate: Callable[[float], float], candidates: np.ndarray, target: float
) -> float:
    """Smallest candidate ``h`` with ``rate(h) <= target``, by bisection (rate non-increasing).

    ``candidates`` must be sorted increasingly; returns ``nextafter(max)`` when even the
    largest candidate exceeds the target.
    """
    cand = np.asarray(candidates, dtype=float)
    if cand.size == 0:
        raise DataError("no candidate thresholds: the data gave no evaluated window")
    lo, hi = 0, cand.size  # invariant: rate(cand[hi]) <= target (cand[size] = +beyond)
    while lo < hi:
        mid = (lo + hi) // 2
        if rate(float(cand[mid])) <= target:
            hi = mid
        else:
            lo = mid + 1
    if hi == cand.size:
        return float(np.nextafter(cand[-1], np.inf))
    return float(cand[hi])


def calibrate(
    segments: Sequence[tuple[np.ndarray, np.ndarray, bool]],
    m: int,
    target_per_million: float,
    *,
    minimum: float = 1e-3,
) -> Calibration:
    """Threshold for ``target_per_million`` false alarms on fault-free ``segments``.

    ``segments`` are ``(centres, max_abs_t, close_at_end)`` of evaluated windows (one per data
    segment; ``close_at_end`` is True where the diagnoser closes an open isolation, i.e. at a
    gap).  The rate's denominator is the number of evaluated window centres.
    """
    if not (np.isfinite(target_per_million) and target_per_million >= 0):
        raise ConfigError(
            f"false alarms per million = {target_per_million!r} must be a finite number >= 0"
        )
    n = int(sum(len(c) for c, _, _ in segments))
    if n == 0:
        raise DataError("the training data gave no evaluated window: nothing to calibrate on")
    values = np.unique(np.concatenate([np.asarray(a, dtype=float) for _, a, _ in segments]))
    values = values[np.isfinite(values) & (values >= minimum)]
    # The alarm count only changes at recorded values (an alarm needs max|t| >= h), so the
    # smallest threshold meeting the target is just above one of them: try those points.
    values = np.unique(np.concatenate(([minimum], np.nextafter(values, np.inf))))

    def rate(h: float) -> float:
        return 1e6 * count_alarms(segments, h, m) / n

    h = choose_threshold(rate, values, target_per_million)
    h = float(np.ceil(h * 1000.0) / 1000.0)
    n_alarms = count_alarms(segments, h, m)
    exceed = sum(int(np.sum(np.asarray(a) >= h)) for _, a, _ in segments)
    return Calibration(
        threshold=h,
        target_per_million=float(target_per_million),
        rate_per_million=1e6 * n_alarms / n,
        n_alarms=n_alarms,
        n_monitored=n,
        exceedance_per_million=1e6 * exceed / n,
    )


def segments_from_trace(
    trace: pd.DataFrame, close_at_end: bool = False
) -> tuple[np.ndarray, np.ndarray, bool]:
    """``(centres, max_abs_t, close_at_end)`` of the evaluated windows of one trace."""
    a = trace["max_abs_t"].to_numpy(dtype=float)
    ok = np.isfinite(a)
    return trace["sample"].to_numpy(dtype=np.int64)[ok], a[ok], close_at_end


def _block(m: int) -> int:
    """Block length of the tail fit: twice the longest statistic's span (arxfdi.tune.tail)."""
    return 2 * (3 * m + 1)


def _regime(expected: float) -> str:
    """The method for ``expected`` alarms of the target on the data (module docstring)."""
    if expected >= MIN_EXPECTED:
        return "count"
    return "tail" if expected >= 1.0 else "extrapolated"


def _tail_fields(
    values: np.ndarray, m: int, target: float, phi: float = 1.0, block: int | None = None
) -> dict:
    """The tail fit of ``values`` (per-sample statistics) and its threshold for ``target``
    (crossings confirmed with probability ``phi``), with a 90 % interval.  The shape is free
    when the target lies within the data (``E >= 1``), Gumbel beyond (:mod:`arxfdi.tune.tail`).
    Blocks of ``block`` samples (default :func:`_block` of ``m``).
    """
    from arxfdi.tune.tail import fit_tail

    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    B = _block(m) if block is None else int(block)
    if values.size < 3 * B:
        return {}
    shape = "gumbel" if _regime(target * values.size / 1e6) == "extrapolated" else "free"
    fit = fit_tail(values, B, shape=shape)
    return _tail_threshold(fit, target, phi)


def _tail_threshold(fit, target: float, phi: float) -> dict:
    r = target * 1e-6 / phi
    return {
        "tail_threshold": fit.threshold(r),
        "tail_interval": fit.threshold_interval(r, LEVEL),
        "n_blocks": fit.n_blocks,
        "confirmed": float(phi),
        "_fit": fit,
    }


def _expected(fit, h: float, phi: float = 1.0) -> dict:
    lo, hi = fit.rate_interval(h, LEVEL)
    return {
        "expected_per_million": 1e6 * phi * fit.rate(h),
        "expected_interval": (1e6 * phi * lo, 1e6 * phi * hi),
    }


def _choose(
    expected: float, count_h: float, tail: dict, floor: float, derived: float = math.nan
) -> tuple[str, float]:
    """The regime of the module docstring: ``(method, threshold)`` (before rounding).

    Where the target lies beyond the data and they are too few for a tail fit (missing
    samples can leave almost no window evaluated), a finite ``derived`` threshold is kept:
    counting would pick a threshold just above the largest statistic seen, below the derived
    one without the data to show it.
    """
    method = _regime(expected)
    if method != "count" and "tail_threshold" not in tail and np.isfinite(derived):
        return "derived", float(derived)
    if method == "count" or "tail_threshold" not in tail:
        return "count", count_h
    if method == "tail":
        return "tail", float(tail["tail_threshold"])
    return "extrapolated", float(max(tail["tail_threshold"], floor))


def _finish(base: Calibration, tail: dict, **fields) -> Calibration:
    from dataclasses import replace

    from arxfdi.tune.tail import poisson_interval

    fit = tail.pop("_fit", None)
    fields.update({k: v for k, v in tail.items() if not k.startswith("_")})
    cal = replace(base, **fields)
    if fit is not None and not np.isfinite(cal.expected_per_million):
        # under the law correction the data's fit is read where the law's extrapolation
        # would put the threshold (module docstring, *Under the fitted law*)
        bias = cal.derived / cal.law_threshold if np.isfinite(cal.law_threshold) else 1.0
        cal = replace(cal, **_expected(fit, cal.threshold / bias, cal.confirmed))
    return replace(cal, observed_interval=poisson_interval(cal.n_alarms, cal.n_monitored, LEVEL))


def calibrate_run(diag, run, target_per_million: float) -> Calibration:
    """Run ``diag`` (paper mode) on a :class:`~arxfdi.io.timebase.RunData` segment by segment
    and calibrate: counting, or the tail fit when the data are short (module docstring)."""
    tb = run.timebase
    bounds = [*tb.segment_starts, tb.n_grid]
    segs = []
    for k, (a, b) in enumerate(itertools.pairwise(bounds)):
        if a > 0:
            diag.new_segment()
        res = diag.process(run.y[a:b], run.u[a:b], trace=True)
        tr = res.trace[res.trace["sample"] >= diag.n_samples - (b - a)]
        segs.append(segments_from_trace(tr, close_at_end=k < len(bounds) - 2))
    counted = calibrate(segs, diag.m, target_per_million)
    values = np.concatenate([a for _, a, _ in segs]) if segs else np.empty(0)
    tail = _tail_fields(values, diag.m, target_per_million)
    expected = target_per_million * counted.n_monitored / 1e6
    method, h = _choose(expected, counted.threshold, tail, counted.threshold)
    if method == "count":
        return _finish(counted, tail)
    h = float(np.ceil(h * 1000.0) / 1000.0)
    n_alarms = count_alarms(segs, h, diag.m)
    exceed = sum(int(np.sum(np.asarray(a) >= h)) for _, a, _ in segs)
    n = counted.n_monitored
    base = Calibration(h, float(target_per_million), 1e6 * n_alarms / n, n_alarms, n,
                       1e6 * exceed / n)  # fmt: skip
    return _finish(base, tail, method=method, floor=counted.threshold)


def default_statistics(diag, trace: pd.DataFrame) -> tuple[np.ndarray, np.ndarray, float]:
    """``(samples, M, k)``: the default mode's largest statistic per sample and the variance
    inflation, recomputed from a trace of a run with detection disabled (module docstring).

    The statistics are the engine's own (:func:`arxfdi.engine.default.residual_statistics`):
    with a noise model (``[noise] ar``, ``dof``) on the whitened residual, divided by their
    tail factors, the persistent signatures' winsorised statistic beside the raw one.
    ``M[j]`` belongs to ``samples[j]`` (NaN where a statistic is missing or the engine did not
    evaluate windows yet); ``k`` is the largest robust variance of one signature's statistic.
    """
    samples = trace["sample"].to_numpy(dtype=np.int64)
    z = trace["z"].to_numpy(dtype=float)
    evaluated = np.isfinite(trace["max_abs_t"].to_numpy(dtype=float))
    M, k_max = _largest_statistic(diag, z, evaluated)
    return samples, M, k_max[0]


def _largest_statistic(
    diag, z: np.ndarray, evaluated: np.ndarray, pieces: int = 1
) -> tuple[np.ndarray, list[float]]:
    """``(M, k)`` of :func:`default_statistics` for residuals ``z`` (``evaluated``: where the
    engine evaluated windows); ``k`` is given for each of ``pieces`` equal consecutive parts of
    the record (one statistic evaluation for several records, :func:`law_reference`)."""
    from arxfdi.engine.default import residual_statistics

    rate = float(diag.config.detection.false_alarms_per_million)
    stats_ = residual_statistics(
        diag.spec, diag.noise_law, diag.theta, z, float(diag.noise_scale), rate
    )
    n = z.size
    M = np.full(n, -np.inf)
    step = n // pieces
    k_max = [0.0] * pieces
    for _, _, g in stats_:
        g = np.where(evaluated, g, np.nan)
        ok = np.isfinite(g)
        for r in range(pieces):
            gr, okr = g[r * step : (r + 1) * step], ok[r * step : (r + 1) * step]
            if okr.sum() > 10:
                med = np.median(gr[okr])
                k = float((1.4826 * np.median(np.abs(gr[okr] - med))) ** 2)
                k_max[r] = max(k_max[r], k)
        M = np.where(ok, np.maximum(M, np.abs(np.where(ok, g, 0.0))), M)
    M = np.where(np.isfinite(M), M, np.nan)
    return M, k_max


def law_residuals(law, scale: float, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` raw residuals drawn from the fitted noise law (:mod:`arxfdi.engine.noise`):
    ``z = w / C(q)`` with ``w = rho s T``, ``T`` Student-t with ``[noise] dof`` degrees of
    freedom (standard normal without tails), so that ``s`` is the engine's robust scale of
    ``z``; ``z = s Z`` (white Gaussian) without a noise law.  The filter starts from rest after
    a burn-in of 200 samples."""
    from scipy import signal

    if law is None:
        return scale * rng.standard_normal(n)
    burn = 200
    T = rng.standard_t(law.dof, n + burn) if law.dof is not None else rng.standard_normal(n + burn)
    w = law.rho * scale * T
    return signal.lfilter([1.0], law.whitening, w)[burn:]


#: Replicates of the fitted law's own extrapolation (module docstring, *Under the fitted law*)
#: and the seed of their draws (calibration is deterministic).
LAW_REPLICATES = 20
LAW_SEED = 15


def law_reference(diag, n: int, target: float, phi: float) -> dict:
    """The extrapolation of :func:`calibrate_default_run` applied to data that follow the
    fitted noise law exactly (module docstring, *Under the fitted law*): for
    :data:`LAW_REPLICATES` records of ``n`` residuals drawn by :func:`law_residuals` (seeded),
    the Gumbel tail fit's threshold for ``target`` (crossings confirmed with probability
    ``phi``) and the variance inflation ``k``.  Returns ``law_threshold`` and ``law_inflation``
    (their medians) and ``law_interval`` (the 5 % and 95 % quantiles of the threshold)."""

    rng = np.random.default_rng(LAW_SEED)
    B = _block(diag.m)
    R = LAW_REPLICATES
    # one record of R n residuals (one evaluation of the statistics), cut into R records
    z = law_residuals(diag.noise_law, float(diag.noise_scale), R * n, rng)
    M_all, ks = _largest_statistic(diag, z, np.ones(R * n, dtype=bool), pieces=R)
    records = (M_all[r * n : (r + 1) * n] for r in range(R))
    return _law_fields(records, B, target * 1e-6 / phi, float(np.median(ks)))


def _law_fields(records, B: int, rate: float, inflation: float) -> dict:
    """The Gumbel tail fit's threshold for ``rate`` on each record of the fitted law (blocks
    of ``B``): their median and 5 % / 95 % quantiles, with ``inflation``; ``{}`` when a
    record has fewer than ``3 B`` finite statistics."""
    from arxfdi.tune.tail import fit_tail

    hs = []
    for M in records:
        M = M[np.isfinite(M)]
        if M.size < 3 * B:
            return {}
        hs.append(fit_tail(M, B, shape="gumbel").threshold(rate))
    return {
        "law_threshold": float(np.median(hs)),
        "law_interval": (float(np.quantile(hs, 0.05)), float(np.quantile(hs, 0.95))),
        "law_inflation": inflation,
    }


#: an explicit threshold no statistic reaches: the engine runs without detections
NO_ALARM = 1e6


def _with_detection(config, **update):
    det = config.detection.model_copy(update=update)
    return config.model_copy(update={"detection": det})


def quiet_statistics(config, run):
    """``(diagnoser, M, k)`` of a default-mode run on ``run`` with detection disabled: the
    diagnoser after the run, the largest statistic per sample and the variance inflation
    (:func:`default_statistics`, segment by segment)."""
    from arxfdi.diagnoser import Diagnoser

    quiet = Diagnoser(_with_detection(config, threshold=NO_ALARM))
    tb = run.timebase
    values = []
    k_infl = 0.0
    for a, b in itertools.pairwise([*tb.segment_starts, tb.n_grid]):
        if a > 0:
            quiet.new_segment()
        res = quiet.process(run.y[a:b], run.u[a:b], trace=True)
        tr = res.trace[res.trace["sample"] >= quiet.n_samples - (b - a)]
        _, M, k = default_statistics(quiet, tr)
        values.append(M)
        k_infl = max(k_infl, k)
    return quiet, (np.concatenate(values) if values else np.empty(0)), k_infl


def derived_threshold(config, quiet, target_per_million: float) -> float:
    """The default mode's own threshold for ``target_per_million`` in the state of ``quiet``
    (a diagnoser of ``config`` after a run: the threshold's degrees of freedom grow with the
    noise scale's updates)."""
    from arxfdi.diagnoser import Diagnoser

    probe = Diagnoser(
        _with_detection(config, threshold=None, false_alarms_per_million=float(target_per_million))
    )
    probe._engine.load_state_dict(quiet._engine.state_dict())
    return float(probe.detection_threshold)


def calibrate_default_run(
    config, run, target_per_million: float, *, low: float = 2.0, high: float = 12.0
) -> Calibration:
    """Calibrate the default mode's threshold on a :class:`~arxfdi.io.timebase.RunData`.

    One run with detection disabled records the residuals; the statistics recomputed from
    them (:func:`default_statistics`) give the tail fit, the variance inflation and the number
    of monitored samples, and the regime of the module docstring decides.  *Counting*: the
    default mode's decision (common-span isolation, accommodation) cannot be replayed from a
    trace, so each candidate threshold is a full run: bisection on ``[low, high]`` to 0.001 for
    the smallest threshold whose first reports (revision 0) stay within the target; the count
    is taken as non-increasing in the threshold (it is, up to the rare case where an
    accommodated false alarm changes what follows).  ``exceedance_per_million`` is ``NaN``: the
    default mode's statistics are not one number per window.
    """
    from arxfdi.diagnoser import Diagnoser

    if not (np.isfinite(target_per_million) and target_per_million >= 0):
        raise ConfigError(
            f"false alarms per million = {target_per_million!r} must be a finite number >= 0"
        )
    n = int(run.timebase.n_grid)

    def alarms(h: float) -> int:
        res = Diagnoser(_with_detection(config, threshold=float(h))).process_run(run)
        return sum(1 for e in res.events if e.revision == 0)

    quiet, values, k_infl = quiet_statistics(config, run)
    derived = derived_threshold(config, quiet, target_per_million)
    n_mon = int(np.isfinite(values).sum())
    tail = _tail_fields(values, quiet.m, target_per_million)
    floor = derived * float(np.sqrt(max(1.0, k_infl)))
    expected = target_per_million * n_mon / 1e6
    if "_fit" in tail:
        # the confirmed fraction of crossings, at the threshold of 10 expected crossings
        fit = tail["_fit"]
        a = alarms(fit.threshold(10.0 / n_mon))
        tail = _tail_threshold(fit, target_per_million, float(np.clip(a / 10.0, 0.1, 1.0)))
    method, h = _choose(expected, math.nan, tail, floor, derived=floor)
    law: dict = {}
    if method == "extrapolated":
        law = law_reference(quiet, n_mon, target_per_million, float(tail["confirmed"]))
    floor_shown_high = False
    if law:
        # the data's excess over the law's own extrapolation, on the law's threshold
        floor = derived * float(np.sqrt(max(1.0, k_infl / law["law_inflation"])))
        by_tail = max(derived * float(tail["tail_threshold"]) / law["law_threshold"], derived)
        h = max(by_tail, floor)
        floor_shown_high = _floor_shown_high(tail, floor, by_tail, derived, law, target_per_million)
        if floor_shown_high:
            h = by_tail
    if method == "count":
        h = _bisect_count(
            alarms, target_per_million * n / 1e6, low, high,
            lambda n_hi: f"even threshold {high:g} gives {n_hi} alarm(s) on {n} samples, more "
            f"than the target {target_per_million:g} per 1e6: the training data are not "
            "fault-free, or the model does not fit them",
        )  # fmt: skip
        n_rate = n
    else:
        n_rate = max(n_mon, 1)
    h = float(np.ceil(h * 1000.0) / 1000.0)
    k = alarms(h)
    base = Calibration(
        threshold=h,
        target_per_million=float(target_per_million),
        rate_per_million=1e6 * k / n_rate,
        n_alarms=k,
        n_monitored=n_rate,
        exceedance_per_million=float("nan"),
    )
    return _finish(
        base, tail, method=method, derived=float(derived), floor=float(floor),
        inflation=float(k_infl), floor_shown_high=floor_shown_high, **law,
    )  # fmt: skip


#: Block maxima a tail fit needs before its interval may overrule the inflation floor
#: (:func:`_floor_shown_high`).  A choice, not a derivation: a percentile bootstrap over a
#: handful of blocks understates the fit's uncertainty; on the 476 training samples of
#: docs/tep.md (7 blocks) it put the rate at the floor below 2e-9 per 1e6, where 20,000
#: samples of the same process (322 blocks) put it near 0.05.
MIN_BLOCKS_SHOWN = 30


def _floor_shown_high(
    tail: dict, floor: float, by_tail: float, derived: float, law: dict, target: float
) -> bool:
    """Whether the data show the inflation floor too high (module docstring, *Under the
    fitted law*): it decides (``floor > by_tail``) and the tail fit's 90 % interval of the
    rate at it lies wholly below the target.

    The floor ``c sqrt(k / k_law)`` is a scale-type guard for tails the data cannot show: a
    variance inflation ``k`` of the statistics raises their far tail as much only when it is a
    scale (every statistic ``sqrt(k)`` times larger).  An inflation of the bulk by a bounded
    slow component (a closed loop's slow oscillation left in the residual, the Tennessee
    Eastman process of docs/tep.md) raises the maxima far less; a tail fit of enough block
    maxima shows that, and the target the user asked for is then met at ``by_tail`` (the
    data's own tail, read against the law), not at the floor.  It takes
    :data:`MIN_BLOCKS_SHOWN` block maxima: with fewer, the bootstrap over blocks understates
    the fit's uncertainty and the floor stays the guard.
    """
    fit = tail.get("_fit")
    if fit is None or not floor > by_tail or fit.n_blocks < MIN_BLOCKS_SHOWN:
        return False
    bias = derived / law["law_threshold"]  # the data's fit is read at h / bias (_finish)
    _, hi = _expected(fit, floor / bias, float(tail["confirmed"]))["expected_interval"]
    return bool(hi < target)


def assess_threshold(config, run, threshold: float | None = None) -> Calibration:
    """What a default-mode ``config`` can promise on fault-free ``run`` (the commissioning
    report, docs/commissioning.md): at ``threshold`` (default: the one ``config`` would use,
    explicit or derived from its ``false_alarms_per_million``), the rate the tail fit expects
    with its interval (crossings confirmed as measured, module docstring), and the alarms a
    run counts.  ``method = "assessed"``; ``tail_threshold`` is the tail fit's threshold for the
    configured target.  Where the target lies beyond the data, the tail fit is read against the
    fitted noise law as in :func:`calibrate_default_run` (*Under the fitted law*)."""
    from arxfdi.diagnoser import Diagnoser

    target = float(config.detection.false_alarms_per_million)
    quiet, values, k_infl = quiet_statistics(config, run)
    derived = derived_threshold(config, quiet, target)
    if threshold is None:
        threshold = config.detection.threshold if config.detection.threshold else derived

    def alarms(h: float) -> int:
        res = Diagnoser(_with_detection(config, threshold=float(h))).process_run(run)
        return sum(1 for e in res.events if e.revision == 0)

    n_mon = max(int(np.isfinite(values).sum()), 1)
    tail = _tail_fields(values, quiet.m, target)
    if "_fit" in tail:
        fit = tail["_fit"]
        a = alarms(fit.threshold(10.0 / n_mon))
        tail = _tail_threshold(fit, target, float(np.clip(a / 10.0, 0.1, 1.0)))
    k = alarms(float(threshold))
    base = Calibration(
        threshold=float(threshold),
        target_per_million=target,
        rate_per_million=1e6 * k / n_mon,
        n_alarms=k,
        n_monitored=n_mon,
        exceedance_per_million=float("nan"),
    )
    floor = derived * float(np.sqrt(max(1.0, k_infl)))
    law: dict = {}
    if "_fit" in tail and _regime(target * n_mon / 1e6) == "extrapolated":
        # read against the fitted law as calibrate does (module docstring)
        law = law_reference(quiet, n_mon, target, float(tail["confirmed"]))
        if law:
            floor = derived * float(np.sqrt(max(1.0, k_infl / law["law_inflation"])))
    return _finish(
        base, tail, method="assessed", derived=derived, floor=floor, inflation=float(k_infl),
        **law,
    )  # fmt: skip


def calibrate_config(
    data: str | Path,
    config: str | Path,
    target_per_million: float,
    *,
    out: str | Path | None = None,
    force: bool = False,
    messages: list[str] | None = None,
) -> tuple[Calibration, Path]:
    """``arxfdi calibrate``: calibrate on fault-free ``data`` and write the threshold.

    What reading ``data`` found (time base, missing samples, testable windows) is appended
    to ``messages`` when given.

    The configuration ``config`` is copied with ``[detection] threshold`` replaced (a plant
    config: ``[fusion] threshold``, :func:`calibrate_plant_run`; other keys as the user wrote
    them) into ``out``, or into ``config`` itself; an existing file is only replaced with
    ``force`` (checked once the config is known to be valid).  Returns the calibration and the
    path written.
    """
    import tomli_w

    from arxfdi.diagnoser import Diagnoser
    from arxfdi.io.config import load_config, read_toml
    from arxfdi.io.timebase import load_run_data

    config = Path(config)
    raw = read_toml(config)
    plant = diag = None
    if "subsystems" in raw:  # a plant: the fusion's scan threshold
        from arxfdi.plant.config import load_plant_config
        from arxfdi.plant.data import load_plant_data
        from arxfdi.plant.diagnoser import PlantDiagnoser

        plant = PlantDiagnoser(load_plant_config(config))
    else:
        diag = Diagnoser.from_config(config)
    target = Path(out) if out is not None else config  # checked once the config is valid
    if target.exists() and not force:
        hint = "" if out is not None else " (or write a new file with --out NEW.toml)"
        raise ArxfdiError(f"{target}: already exists; pass --force to overwrite it{hint}")
    if plant is not None:
        prun = load_plant_data(data, plant)
        if messages is not None:
            messages.extend(prun.messages)
        cal = calibrate_plant_run(plant.config, prun, target_per_million)
        fus = raw.setdefault("fusion", {})
        fus["threshold"] = cal.threshold
        fus["false_alarms_per_million"] = float(target_per_million)
        load_plant_config(raw)  # still valid
        section = "[fusion]"
    else:
        run = load_run_data(data, diag)
        if messages is not None:
            messages.extend(run.messages)
        if diag.mode == "default":
            cal = calibrate_default_run(diag.config, run, target_per_million)
        else:
            cal = calibrate_run(diag, run, target_per_million)
        det = raw.setdefault("detection", {})
        det["threshold"] = cal.threshold
        if diag.mode == "default":  # the target the threshold was chosen for, for the reader
            det["false_alarms_per_million"] = float(target_per_million)
        load_config(raw)  # still valid
        section = "[detection]"
    header = (
        f"# {section} threshold = {cal.threshold:g} calibrated by `arxfdi calibrate` on "
        f"{Path(data).name}, target {target_per_million:g} false alarms per 1e6 samples:\n"
        + "".join(f"# {line}\n" for line in cal.summary_lines()[1:])
    )
    from arxfdi.io.config import compact_arrays

    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_text(header + compact_arrays(tomli_w.dumps(raw)), encoding="utf-8")
    return cal, target


def _bisect_count(
    alarms: Callable[[float], int],
    budget: float,
    low: float,
    high: float,
    too_many: Callable[[int], str],
) -> float:
    """The counting regime: the smallest threshold on ``[low, high]`` (to 0.001) whose full
    run raises at most ``budget`` first reports, taking the count as non-increasing in the
    threshold; ``too_many(n)`` is the error when even ``high`` raises ``n > budget``."""
    lo, hi = low, high
    n_hi = alarms(hi)
    if n_hi > budget:
        raise DataError(too_many(n_hi))
    while hi - lo > 1e-3:
        mid = 0.5 * (lo + hi)
        if alarms(mid) <= budget:
            hi = mid
        else:
            lo = mid
    return hi


def _per_subsystem(cal: Calibration, fit, K: int) -> Calibration:
    """A plant's tail fit counts per plant sample; its expected rates per subsystem sample."""
    from dataclasses import replace

    if fit is None:
        return cal
    h = cal.threshold
    if np.isfinite(cal.law_threshold):
        # read where the laws' own extrapolation puts the threshold (as in _finish)
        h = cal.threshold * cal.law_threshold / cal.derived
    exp = _expected(fit, h, cal.confirmed)
    lo, hi = exp["expected_interval"]
    return replace(
        cal,
        expected_per_million=exp["expected_per_million"] / K,
        expected_interval=(lo / K, hi / K),
    )


def _with_fusion(config, **update):
    fus = config.fusion.model_copy(update=update)
    return config.model_copy(update={"fusion": fus})


def calibrate_plant_run(
    config, run, target_per_million: float, *, low: float = 2.0, high: float = 12.0
) -> Calibration:
    """Calibrate a plant's fusion threshold (``[fusion] threshold``) on fault-free ``run``.

    The procedure of :func:`calibrate_default_run` applied to the fusion's scan
    (:mod:`arxfdi.plant.fusion`, *Detection*): one run with the scan unable to alarm records
    its statistic ``max |chi|`` per sample (trace column ``stat``, NaN while not scanning); the
    tail fit of those values (blocks of twice the longest scan span), the regime of the module
    docstring (count / tail / extrapolated) and the confirmed fraction ``phi`` follow, counting
    fused first reports (revision 0) of full runs.  The floor of an extrapolation is the
    fusion's derived (Bonferroni) threshold for the target.

    Rates follow ``[fusion] false_alarms_per_million``: per 10^6 samples **per subsystem**, so
    a plant of ``K`` subsystems may raise ``K`` times the target per 10^6 plant samples;
    ``n_monitored`` counts subsystem samples (``K`` per scanned plant sample) and every rate
    reported is per 10^6 of them.
    """

    from arxfdi.plant.diagnoser import PlantDiagnoser

    if not (np.isfinite(target_per_million) and target_per_million > 0):
        raise ConfigError(
            f"false alarms per million = {target_per_million!r} must be a finite number > 0"
        )

    def alarms(h: float) -> int:
        diag = PlantDiagnoser(_with_fusion(config, threshold=float(h)))
        return sum(1 for e in diag.process_run(run, trace=False).events if e.revision == 0)

    quiet, values = _plant_quiet(config, run)
    K = len(quiet.subsystems)
    derived = float(
        PlantDiagnoser(
            _with_fusion(config, threshold=None, false_alarms_per_million=float(target_per_million))
        ).threshold
    )
    n_scan = int(np.isfinite(values).sum())
    plant_target = K * float(target_per_million)  # per 10^6 plant samples
    block = 2 * max(quiet.spans)
    tail = _tail_fields(values, quiet.m, plant_target, block=block)
    expected = plant_target * n_scan / 1e6
    if "_fit" in tail:
        fit = tail["_fit"]
        a = alarms(fit.threshold(10.0 / max(n_scan, 1)))
        tail = _tail_threshold(fit, plant_target, float(np.clip(a / 10.0, 0.1, 1.0)))
    method, h = _choose(expected, math.nan, tail, derived)
    law: dict = {}
    if method == "extrapolated":
        law = plant_law_reference(quiet, n_scan, plant_target, float(tail["confirmed"]))
    if law:
        # the data's excess over the law's own extrapolation (module docstring, *Under the
        # fitted law*; a plant has no inflation term: its scan is the statistic itself)
        h = max(derived * float(tail["tail_threshold"]) / law["law_threshold"], derived)
    if method == "count":
        h = _bisect_count(
            alarms, plant_target * n_scan / 1e6, low, high,
            lambda n_hi: f"even fusion threshold {high:g} gives {n_hi} alarm(s) on {n_scan} "
            f"scanned samples, more than the target {target_per_million:g} per 1e6 per "
            "subsystem: the training data are not fault-free, or the models do not fit them",
        )  # fmt: skip
        if expected < MIN_EXPECTED and h < derived:
            # too few scanned samples for a tail fit: they cannot show a lower threshold
            method, h = "derived", derived
    h = float(np.ceil(h * 1000.0) / 1000.0)
    k = alarms(h)
    n_mon = max(K * n_scan, 1)
    base = Calibration(
        threshold=h,
        target_per_million=float(target_per_million),
        rate_per_million=1e6 * k / n_mon,
        n_alarms=k,
        n_monitored=n_mon,
        exceedance_per_million=float("nan"),
    )
    fit = tail.get("_fit")
    cal = _finish(base, tail, method=method, derived=derived, floor=derived, **law)
    return _per_subsystem(cal, fit, K)


def plant_law_statistics(diag, n: int, rng: np.random.Generator) -> np.ndarray:
    """The fused scan statistic ``max |chi_c| / f_c`` (:mod:`arxfdi.plant.fusion`,
    *Detection* and *Noise law*) per sample on ``n`` samples of whitened residuals drawn from
    every subsystem's fitted law: ``w_k = s_k T_k / kappa(nu_k)`` (``T`` Student-t with
    ``[subsystems.noise] dof``; ``s_k Z`` without tails), ``s_k`` the plant's noise scales,
    the signatures of the configured ``theta`` (as the tail factors).  NaN for the first
    ``max(spans) - 1`` samples."""
    from arxfdi.engine.noise import student_robust_scale
    from arxfdi.plant.fusion import local_signatures

    K = len(diag.subsystems)
    sig = np.asarray(diag.sigmas, float)
    W = np.empty((K, n))
    for k, law in enumerate(diag._laws):
        if law is not None and law.dof is not None:
            W[k] = sig[k] * rng.standard_t(law.dof, n) / student_robust_scale(law.dof)
        else:
            W[k] = sig[k] * rng.standard_normal(n)
    lmax = max(diag.spans)
    S = diag._S[:, :, :lmax]
    G = [
        local_signatures(d.structure, np.asarray(d.spec.ident0.theta, float),
                         diag.cmap.local_locations[k], S, diag._whiten[k])
        for k, d in enumerate(diag.subsystems)
    ]  # fmt: skip
    out = np.full(n, np.nan)
    best = np.zeros(n - lmax + 1)
    for si, ell in enumerate(diag.spans):
        for li, cand in enumerate(diag.cmap.locations):
            for d in range(diag.cmap.n_shapes):
                if not diag._span_mask[si, d]:
                    continue
                num = np.zeros(n - lmax + 1)
                den = 0.0
                for k, _local in cand.entries:
                    j = int(np.flatnonzero(diag.cmap.local_index[k] == li)[0])
                    g = G[k][j, d, :ell]
                    # sum_n g(n) w(t - ell + 1 + n) for t = lmax - 1 .. n - 1
                    num += np.correlate(W[k, lmax - ell :], g, mode="valid") / sig[k] ** 2
                    den += float(g @ g) / sig[k] ** 2
                if den > 0:
                    chi = np.abs(num) / math.sqrt(den) / diag._factors[si, li, d]
                    best = np.maximum(best, chi)
    out[lmax - 1 :] = best
    return out


def plant_law_reference(diag, n: int, target: float, phi: float) -> dict:
    """:func:`law_reference` for a plant's fusion: the Gumbel extrapolation of
    :func:`calibrate_plant_run` (blocks of twice the longest scan span) on
    :data:`LAW_REPLICATES` seeded records of ``n`` samples of :func:`plant_law_statistics`;
    ``target`` per 10^6 plant samples.  Returns ``law_threshold`` (median), ``law_interval``
    (5 % and 95 %) and ``law_inflation`` (1: the plant path has no inflation term)."""

    rng = np.random.default_rng(LAW_SEED)
    B = 2 * max(diag.spans)
    records = (plant_law_statistics(diag, n, rng) for _ in range(LAW_REPLICATES))
    return _law_fields(records, B, target * 1e-6 / phi, 1.0)


def _plant_quiet(config, run):
    """``(quiet diagnoser, max |chi| per sample)`` of a plant run whose scan cannot alarm."""
    from arxfdi.plant.diagnoser import PlantDiagnoser

    quiet = PlantDiagnoser(_with_fusion(config, threshold=NO_ALARM))
    return quiet, quiet.process_run(run).trace["stat"].to_numpy(dtype=float)


def assess_plant_threshold(config, run, threshold: float | None = None) -> Calibration:
    """What a plant ``config`` can promise on fault-free ``run`` (the plant commissioning
    report, :mod:`arxfdi.tune.plant_commission`): at ``threshold`` (default: the fusion's own,
    explicit or derived), the rate the tail fit of the scan statistic expects with its
    interval and the fused first reports a run counts; rates per 10^6 subsystem samples as in
    :func:`calibrate_plant_run`, and, where the target lies beyond the data, read against the
    subsystems' fitted laws as there (:func:`plant_law_reference`).  ``method = "assessed"``."""

    from arxfdi.plant.diagnoser import PlantDiagnoser

    quiet, values = _plant_quiet(config, run)
    K = len(quiet.subsystems)
    target = float(config.fusion.false_alarms_per_million)
    derived = float(PlantDiagnoser(_with_fusion(config, threshold=None)).threshold)
    if threshold is None:
        threshold = config.fusion.threshold if config.fusion.threshold else derived

    def alarms(h: float) -> int:
        diag = PlantDiagnoser(_with_fusion(config, threshold=float(h)))
        return sum(1 for e in diag.process_run(run, trace=False).events if e.revision == 0)

    n_scan = max(int(np.isfinite(values).sum()), 1)
    tail = _tail_fields(values, quiet.m, K * target, block=2 * max(quiet.spans))
    if "_fit" in tail:
        fit = tail["_fit"]
        a = alarms(fit.threshold(10.0 / n_scan))
        tail = _tail_threshold(fit, K * target, float(np.clip(a / 10.0, 0.1, 1.0)))
    fit = tail.get("_fit")
    k = alarms(float(threshold))
    base = Calibration(
        threshold=float(threshold),
        target_per_million=target,
        rate_per_million=1e6 * k / (K * n_scan),
        n_alarms=k,
        n_monitored=K * n_scan,
        exceedance_per_million=float("nan"),
    )
    law: dict = {}
    if fit is not None and _regime(K * target * n_scan / 1e6) == "extrapolated":
        # read against the subsystems' fitted laws as calibrate_plant_run does
        law = plant_law_reference(quiet, n_scan, K * target, float(tail["confirmed"]))
    cal = _finish(base, tail, method="assessed", derived=derived, floor=derived, **law)
    return _per_subsystem(cal, fit, K)
