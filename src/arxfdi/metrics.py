"""Detection-quality metrics for fault-injection scenarios (benchmark, issue 5).

In the manner of ruptures' ``metrics``: a method's output on one stream is a list of
:class:`Alarm` records, scored against the stream's :class:`~arxfdi.scenarios.FaultTruth`.

Alarm time
    ``Alarm.time`` is the sample whose arrival made the detection known.  For the paper's
    window procedure a detection at window centre ``t_D`` uses data up to ``t_D + m``
    (section 3.3: "introducing a detection delay of m points"), so ``time = t_D + m``
    (:func:`alarms_from_events`); for a sequential detector (CUSUM, GLR, Page-Hinkley, ADWIN)
    it is the sample at which its statistic crossed the threshold.

Matching an alarm to the truth (one fault per stream, onset ``d``)
    * the **matched alarm** is the first alarm with ``d <= time <= d + horizon``; the fault is
      *detected* iff it exists, and the **delay** is ``time - d`` (>= 0);
    * alarms with ``time < d`` are **false alarms before the fault** (the window procedure
      can only see the fault from ``t_D >= d - m``, i.e. ``time >= d``);
    * alarms after the matched one are **repeat alarms** (a persistent fault keeps the
      residual offset); they are counted, but false-alarm *rates* are measured on fault-free
      streams only (:func:`false_alarms_per_million`).

Isolation (window procedure only: detection-only methods have no diagnosis)
    * **type right**: the matched alarm names the true location and shape;
    * **isolated**: type right and ``|t_M - d| <= 1`` (the estimated onset within one
      sample);
    * **onset error** ``t_M - d`` and **relative magnitude error** ``|omega_hat - omega| /
      |omega|`` are taken over the matched alarms whose type is right (the magnitude of
      another signature is not comparable).

Rates are per fault type and overall: detection rate and isolation accuracy are fractions of
*all* scenarios of the group (a missed fault counts as not isolated).
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd

from arxfdi.errors import ConfigError

__all__ = [
    "MISSED",
    "Alarm",
    "Outcome",
    "alarms_from_events",
    "confusion_matrix",
    "false_alarms_per_million",
    "score",
    "summarise",
]

MISSED = "missed"


@dataclass(frozen=True)
class Alarm:
    """One alarm of a method; the diagnosis fields are ``None`` for detection-only methods."""

    time: int
    location: str | None = None
    shape: str | None = None
    onset: int | None = None
    magnitude: float = float("nan")

    @property
    def label(self) -> str | None:
        if self.location is None or self.shape is None:
            return None
        return f"{self.location}/{self.shape}"


def alarms_from_events(events: Iterable, m: int) -> list[Alarm]:
    """Alarms from :class:`~arxfdi.FaultEvent` records: ``time = detected_at + m``."""
    return [
        Alarm(
            time=int(ev.detected_at) + m,
            location=ev.location,
            shape=ev.shape,
            onset=int(ev.occurred_at),
            magnitude=float(ev.magnitude),
        )
        for ev in events
    ]


@dataclass(frozen=True)
class Outcome:
    """The score of one fault scenario (see the module docstring for the definitions)."""

    type: str
    kind: str
    snr: float
    detected: bool
    delay: float
    diagnosed: str
    type_right: bool
    isolated: bool
    onset_error: float
    magnitude_error: float
    false_before: int
    repeats: int

    def to_dict(self) -> dict:
        return asdict(self)


def score(alarms: Sequence[Alarm], truth, *, horizon: int) -> Outcome:
    """Score ``alarms`` (in time order) against ``truth`` (a :class:`FaultTruth`)."""
    if horizon < 0:
        raise ConfigError(f"horizon = {horizon} must be >= 0")
    d = int(truth.onset)
    times = [a.time for a in alarms]
    if any(b < a for a, b in itertools.pairwise(times)):
        raise ConfigError("alarms must be in time order")
    before = sum(1 for t in times if t < d)
    match = next((a for a in alarms if d <= a.time <= d + horizon), None)
    nan = float("nan")
    if match is None:
        return Outcome(
            truth.label, truth.kind_label, float(truth.snr), False, nan, MISSED, False, False,
            nan, nan, before, 0,
        )  # fmt: skip
    repeats = sum(1 for a in alarms if a.time > match.time)
    label = match.label
    type_right = label == truth.label
    onset_err = float(match.onset - d) if (type_right and match.onset is not None) else nan
    mag_err = (
        abs(match.magnitude - truth.omega) / abs(truth.omega)
        if type_right and np.isfinite(match.magnitude)
        else nan
    )
    return Outcome(
        type=truth.label,
        kind=truth.kind_label,
        snr=float(truth.snr),
        detected=True,
        delay=float(match.time - d),
        diagnosed=label if label is not None else "detected",
        type_right=type_right,
        isolated=bool(type_right and abs(onset_err) <= 1),
        onset_error=onset_err,
        magnitude_error=float(mag_err),
        false_before=before,
        repeats=repeats,
    )


def false_alarms_per_million(n_alarms: int, n_monitored: int) -> float:
    """``1e6 n_alarms / n_monitored``: alarms per 10^6 monitored fault-free samples."""
    if n_monitored <= 0:
        raise ConfigError(f"n_monitored = {n_monitored} must be > 0")
    return 1e6 * n_alarms / n_monitored


def _agg(g: pd.DataFrame) -> pd.Series:
    det = g["delay"].dropna()
    right = g[g["type_right"]]
    return pd.Series(
        {
            "n": len(g),
            "detection_rate": g["detected"].mean(),
            "delay_mean": det.mean() if len(det) else np.nan,
            "delay_p95": det.quantile(0.95) if len(det) else np.nan,
            "type_accuracy": g["type_right"].mean(),
            "isolation_accuracy": g["isolated"].mean(),
            "onset_error_mean_abs": right["onset_error"].abs().mean() if len(right) else np.nan,
            "magnitude_error_median": right["magnitude_error"].median() if len(right) else np.nan,
        }
    )


def summarise(outcomes: pd.DataFrame | Sequence[Outcome], by: Sequence[str] = ()) -> pd.DataFrame:
    """Metrics per group of ``by`` columns (e.g. ``["type"]``, ``["kind", "snr"]``).

    Columns: ``n, detection_rate, delay_mean, delay_p95, type_accuracy, isolation_accuracy,
    onset_error_mean_abs`` (over type-right detections) and ``magnitude_error_median``
    (median relative error over type-right detections).  With ``by = ()`` one row, "all".
    """
    df = _frame(outcomes)
    if df.empty:
        raise ConfigError("no outcomes to summarise")
    if not by:
        return _agg(df).to_frame("all").T
    rows = {key: _agg(g) for key, g in df.groupby(list(by), sort=True)}
    out = pd.DataFrame.from_dict(rows, orient="index")
    out.index = pd.MultiIndex.from_tuples(
        [k if isinstance(k, tuple) else (k,) for k in out.index], names=list(by)
    )
    if len(by) == 1:
        out.index = out.index.get_level_values(0)
    return out


def confusion_matrix(
    outcomes: pd.DataFrame | Sequence[Outcome], labels: Sequence[str] | None = None
) -> pd.DataFrame:
    """Isolation confusion matrix: rows true type, columns diagnosed type or ``missed``.

    Entries are fractions of the row's scenarios (rows sum to 1).  ``labels`` fixes the order
    of the types (default: sorted).
    """
    df = _frame(outcomes)
    if df.empty:
        raise ConfigError("no outcomes for a confusion matrix")
    labels = sorted(df["type"].unique()) if labels is None else list(labels)
    cols = [*labels, MISSED]
    extra = sorted(set(df["diagnosed"]) - set(cols))
    table = pd.crosstab(df["type"], df["diagnosed"])
    table = table.reindex(index=labels, columns=cols + extra, fill_value=0)
    totals = table.sum(axis=1).replace(0, np.nan)
    return table.div(totals, axis=0)


def _frame(outcomes) -> pd.DataFrame:
    if isinstance(outcomes, pd.DataFrame):
        return outcomes
    return pd.DataFrame([o.to_dict() for o in outcomes])
