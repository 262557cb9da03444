"""From a data file to diagnosis-ready arrays: columns, time base, gaps (``[data]`` config).

Time policy (``docs/data.md``).  Without ``[data] time`` every row is one sample.  With it:

* the nominal period is ``[data] period`` or, if absent, the median time step (reported);
* a step of ``s`` seconds counts as ``k = round(s / period)`` periods; if ``|s/period - k|``
  exceeds ``jitter`` the step is irregular and is reported (and still counted as ``k``);
* ``k = 1``: consecutive samples.  ``k > 1``: ``k - 1`` samples are missing.  Up to
  ``interpolate`` missing samples are filled by linear interpolation (reported); longer runs
  up to ``max_missing`` are kept missing (the regressors that need them are incomplete, so no
  identification and no window uses them); a run longer than ``max_missing`` is a **gap**: a
  new data segment starts (regressors, warm-up and window statistics restart; the parameter
  estimates are kept);
* a time that does not increase is an error naming its row;
* a logger whose clock is as coarse as its sampling (whole-second stamps of a 1.06 s
  sampler: steps of 1 s and, evenly spread, 2 s) has its rows read as consecutive samples of
  the mean step (:func:`coarse_clock`: the test; steps up to twice the median step are one
  period, longer ones count as above), and says so; ``[data] consecutive = true`` reads them
  so without the test, ``false`` never; events then carry each row's own time.

Internally the diagnoser runs on the regular grid; events and trace are mapped back to the
data rows (0-based) and carry the timestamps.
"""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from arxfdi.errors import DataError
from arxfdi.io.data import read_table, signals_from_frame

__all__ = ["RunData", "TimeBase", "build_timebase", "load_run_data"]


@dataclass
class TimeBase:
    """Mapping between data rows and the regular sample grid used by the diagnoser."""

    grid_of_row: np.ndarray  # grid index of each data row
    n_grid: int
    segment_starts: list[int]  # grid indices where a new segment begins (first is 0)
    period: float | None = None
    t0: float | None = None
    time_kind: str = "rows"  # rows | numeric | datetime
    time_values: np.ndarray | None = None  # per data row (seconds or datetime64)
    filled: int = 0
    missing: int = 0
    irregular: int = 0
    messages: list[str] = field(default_factory=list)
    #: the time of each data row in seconds when the rows are the grid (``[data] consecutive``)
    row_seconds: np.ndarray | None = None
    #: the times carried a zone: they are UTC and events say so (``+00:00``)
    utc: bool = False

    def row_of_grid(self, k: int) -> int:
        """The data row at grid index ``k``, or the next data row after it (for missing samples)."""
        i = int(np.searchsorted(self.grid_of_row, k, side="left"))
        return min(i, len(self.grid_of_row) - 1)

    def time_of_grid(self, k: int):
        if self.time_kind == "rows":
            return None
        if self.row_seconds is not None:  # the rows' own times; a missing sample's from the next
            i = min(int(np.searchsorted(self.grid_of_row, k)), self.row_seconds.size - 1)
            value = float(self.row_seconds[i]) - (int(self.grid_of_row[i]) - k) * self.period
        else:
            value = self.t0 + k * self.period
        if self.time_kind == "datetime":
            return pd.Timestamp(round(value * 1e9), tz="UTC" if self.utc else None).isoformat()
        return float(value)


@dataclass
class RunData:
    frame: pd.DataFrame
    y: np.ndarray  # on the grid
    u: np.ndarray
    timebase: TimeBase

    @property
    def messages(self) -> list[str]:
        return self.timebase.messages


#: day-first dates as European historians write them ("17.12.2026 08:00:01")
_DOTTED_DAY_FIRST = r"^\d{1,2}\.\d{1,2}\.\d{2,4}(?:[ T]|$)"
#: a time with a zone: "...Z", "...+01:00", "...-0500"
_WITH_ZONE = r"(?:Z|[+-]\d{2}:?\d{2})$"


def time_seconds(s: pd.Series, col: str, source: str) -> tuple[np.ndarray, str, bool]:
    """A time column as ``(seconds, kind, utc)``: numbers are seconds (``kind = "numeric"``,
    e.g. epoch seconds), date-times (a date-time column, or text) seconds since 1970 in UTC
    (``"datetime"``); ``utc`` says the times carried a zone (converted to UTC; events then
    carry UTC times with ``+00:00``).  Text is read by the format of its first row, else as
    ISO 8601, else row by row; dates written ``dd.mm.yyyy`` are read day first (as every
    historian that writes dots means them).  A cell that is none of these is an error naming
    its row."""
    values, kind, utc = _parse_times(s, col, source)
    return (values / 1e9 if kind == "datetime" else values), kind, utc


def _parse_times(s: pd.Series, col: str, source: str) -> tuple[np.ndarray, str, bool]:
    """:func:`time_seconds` with date-times as int64 nanoseconds (exact steps)."""
    if pd.api.types.is_datetime64_any_dtype(s):
        aware = getattr(s.dt, "tz", None) is not None
        if aware:
            s = s.dt.tz_convert("UTC").dt.tz_localize(None)
        if s.isna().any():
            row = int(np.flatnonzero(s.isna().to_numpy())[0])
            raise DataError(f"{source}: row {row}, column {col!r}: empty time")
        return s.astype("datetime64[ns]").astype("int64").to_numpy(), "datetime", aware
    num = pd.to_numeric(s, errors="coerce")
    if num.notna().all():
        return num.to_numpy(dtype=float), "numeric", False
    text = s.astype("string").str.strip()
    # a decimal comma in the seconds ("08:00:01,123", allowed by ISO 8601) as a point
    text = text.str.replace(r"(\d:\d\d),(\d)", r"\1.\2", regex=True)
    dayfirst = bool(text.str.match(_DOTTED_DAY_FIRST).fillna(False).all())
    parsed = None
    for fmt in (None, "ISO8601", "mixed"):
        try:
            with warnings.catch_warnings():  # "could not infer format": the next try says more
                warnings.simplefilter("ignore", UserWarning)
                parsed = pd.to_datetime(
                    text, errors="coerce", utc=True, dayfirst=dayfirst, format=fmt
                )
        except (ValueError, TypeError, OverflowError):
            continue
        if parsed.notna().all():
            break
    bad = parsed.isna() if parsed is not None else pd.Series(True, index=s.index)
    if bad.any():
        row = int(np.flatnonzero(bad.to_numpy())[0])
        what = (
            "empty time"
            if pd.isna(text.iloc[row]) or text.iloc[row] in ("", "nan", "NaN")
            else (f"{s.iloc[row]!r} is not a time")
        )
        raise DataError(f"{source}: row {row}, column {col!r}: {what}")
    aware = bool(text.str.contains(_WITH_ZONE, regex=True).fillna(False).any())
    ns = parsed.dt.tz_localize(None).astype("datetime64[ns]").astype("int64").to_numpy()
    return ns, "datetime", aware


def _time_seconds(
    df: pd.DataFrame, col: str, source: str
) -> tuple[np.ndarray, str, bool, float | None]:
    """``(seconds, kind, utc, median step)``; for date-times the median step is taken on the
    exact nanoseconds: seconds since 1970 as floats resolve 2.4e-7 s only, and a 0.1 s
    sampler's median step came out as 0.0999999 s (its grid times drifting by one sample
    every 10^6 samples)."""
    if col not in df.columns:
        raise DataError(
            f"{source}: time column {col!r} not found; the table has {list(df.columns)}"
        )
    values, kind, utc = _parse_times(df[col], col, source)
    if kind != "datetime":
        return values, kind, utc, None
    steps = np.diff(values)
    step = float(np.median(steps)) / 1e9 if steps.size and np.all(steps > 0) else None
    return values / 1e9, kind, utc, step


def consecutive_reading(
    times: np.ndarray, q: float, period: float | None, consecutive: bool | None
) -> tuple[bool, str | None]:
    """Whether rows with increasing ``times`` (median step ``q``) are read as consecutive
    samples, and the stamps' evidence when they decided it: ``[data] consecutive`` when set;
    otherwise when the period is inferred (or configured between one and two clock steps, the
    same question) and the stamps show a clock as coarse as the sampling (:func:`coarse_clock`).
    """
    maybe = period is None or q < period < 2 * q
    evidence = coarse_clock(times, q) if consecutive is None and maybe else None
    return bool(consecutive) or evidence is not None, evidence


def build_timebase(
    times: np.ndarray | None,
    n_rows: int,
    *,
    period: float | None,
    jitter: float,
    interpolate: int,
    max_missing: int,
    source: str = "data",
    time_kind: str = "numeric",
    consecutive: bool | None = None,
    median_step: float | None = None,
) -> TimeBase:
    """Place data rows on a regular grid following the documented time policy.

    ``consecutive``: ``True`` reads the rows as consecutive samples (steps up to twice the
    median step are one period), ``None`` decides it from the time stamps (a clock as coarse
    as the sampling, :func:`coarse_clock`), ``False`` never.  ``median_step``: the median
    step computed exactly (date-times in nanoseconds), used instead of the float one.
    """
    if times is None:
        return TimeBase(np.arange(n_rows), n_rows, [0])
    steps = np.diff(times)
    if np.any(~(steps > 0)):
        row = int(np.flatnonzero(~(steps > 0))[0]) + 1
        raise DataError(
            f"{source}: row {row}: time does not increase ({times[row - 1]} -> {times[row]})"
        )
    msgs = []
    inferred = period is None
    if steps.size == 0 and period is None:
        raise DataError(f"{source}: cannot infer a sampling period from one row; set [data] period")
    q = float(np.median(steps)) if steps.size else float(period)
    if median_step is not None and steps.size:
        q = float(median_step)
    short = steps <= 2 * q * (1 + 1e-9)  # a coarse clock's steps: one period each
    rows_are_samples, evidence = consecutive_reading(times, q, period, consecutive)
    if rows_are_samples:
        if period is None:
            period = float(steps[short].mean())
        if evidence is not None:
            msgs.append(f"{source}: {evidence}; read as consecutive samples of period "
                        f"{period:.4g} s (the mean step; [data] consecutive = false reads "
                        "them on the time grid)")  # fmt: skip
        else:
            msgs.append(f"{source}: every row is the next sample ([data] consecutive); period "
                        f"{period:.4g} s" + (" (mean step)" if inferred else ""))  # fmt: skip
        ratio = np.where(short, 1.0, steps / period)
    else:
        if period is None:
            period = q
            msgs.append(f"{source}: sampling period inferred as {period:g} s (median step)")
        ratio = steps / period
    k = np.maximum(np.rint(ratio).astype(np.int64), 1)
    irregular = 0 if rows_are_samples else int(np.sum(np.abs(ratio - k) > jitter))
    grid = np.concatenate(([0], np.cumsum(k)))
    seg = [0]
    missing = k - 1
    for i in np.flatnonzero(missing > max_missing):
        seg.append(int(grid[i + 1]))
    n_missing = int(missing[missing <= max_missing].sum())
    n_filled = int(missing[(missing > 0) & (missing <= interpolate)].sum())
    n_gaps = len(seg) - 1
    if irregular:
        msgs.append(
            f"{source}: {irregular} time step(s) deviate from whole periods by more "
            f"than jitter = {jitter:g}"
        )
    if n_filled:
        msgs.append(f"{source}: {n_filled} missing sample(s) filled by linear interpolation")
    if n_missing - n_filled:
        msgs.append(f"{source}: {n_missing - n_filled} missing sample(s) left missing (short gaps)")
    if n_missing and inferred and not rows_are_samples and consecutive is not False:
        coarse = _coarse_remedy(times, steps, period)
        if coarse:
            msgs.append(f"{source}: {coarse}")
    if n_gaps:
        msgs.append(
            f"{source}: {n_gaps} gap(s) of more than {max_missing} missing samples: "
            "new data segment(s) start"
        )
    return TimeBase(
        grid_of_row=grid,
        n_grid=int(grid[-1]) + 1,
        segment_starts=seg,
        period=period,
        t0=float(times[0]),
        time_kind=time_kind,
        filled=n_filled,
        missing=n_missing - n_filled,
        irregular=irregular,
        messages=msgs,
        row_seconds=np.asarray(times, dtype=float) if rows_are_samples else None,
    )


#: the evidence :func:`coarse_clock` asks for (derivation in its docstring)
COARSE_MIN_DOUBLE, COARSE_MIN_WINDOWS, COARSE_MAX_DISPERSION = 20, 10, 0.3


def _on_clock(times: np.ndarray, q: float) -> bool:
    """Every time a whole multiple of ``q`` (to the float precision of the times)."""
    x = times / q
    tol = 1e-6 + 8 * np.finfo(float).eps * float(np.abs(x).max())
    return bool(np.all(np.abs(x - np.rint(x)) <= tol))


def coarse_clock(times: np.ndarray, q: float) -> str | None:
    """What shows that the rows are consecutive samples of a sampler slower than the clock
    ``q`` that stamps them (``None``: not shown).

    A sampler of period ``T`` between ``q`` and ``2 q`` stamped in whole ``q`` writes steps of
    ``q`` and ``2 q``, the long ones in a fraction ``f = T / q - 1`` of the steps and *evenly*:
    a window of ``W`` steps holds ``W f`` of them, give or take one.  A sampler of period ``q``
    that drops samples independently with probability ``f`` writes the same steps, but a
    window holds a binomial number of long ones, variance ``W f (1 - f)``.  The test: every
    time a whole multiple of ``q``, at least :data:`COARSE_MIN_DOUBLE` steps of ``2 q``, and
    in at least :data:`COARSE_MIN_WINDOWS` windows of ``W = ceil(3 / f)`` steps (windows with
    a longer step, a real gap, are left out) a variance of the counts below
    :data:`COARSE_MAX_DISPERSION` times the binomial one.  Simulated dropouts (1,200 rows,
    ``f`` = 0.05 and 0.2, 200 seeded records each,
    ``tests/test_pipeline.py::test_random_dropouts_are_rarely_taken_for_a_coarse_clock``)
    are taken for a slower sampler in at most 1 % of records; the 23 SKAB pump records
    (whole-second stamps, mean step 1.05-1.07 s) gave ratios of 0.00 to 0.25.  Steps longer
    than ``2 q`` stay missing samples or gaps.
    """
    steps = np.diff(times)
    double = np.abs(steps - 2 * q) <= 1e-6 * q
    short = steps <= 2 * q * (1 + 1e-9)
    n2 = int(double.sum())
    if n2 < COARSE_MIN_DOUBLE or not _on_clock(times, q):
        return None
    f = n2 / int(short.sum())
    if not 0.0 < f < 0.5:
        return None
    W = int(np.ceil(3.0 / f))
    counts = [
        int(double[a : a + W].sum())
        for a in range(0, steps.size - W + 1, W)
        if short[a : a + W].all()
    ]
    if len(counts) < COARSE_MIN_WINDOWS:
        return None
    dispersion = float(np.var(counts, ddof=1)) / (W * f * (1 - f))
    if dispersion >= COARSE_MAX_DISPERSION:
        return None
    return (
        f"the time stamps are whole multiples of {q:g} s and {n2} step(s) are {2 * q:g} s, "
        f"evenly spread (variance of their count per {W} steps {dispersion:.2f} x that of "
        "random dropouts): a sampler slower than the clock that stamps it"
    )


def _coarse_remedy(times: np.ndarray, steps: np.ndarray, period: float) -> str:
    """The remedy when the time stamps cannot tell missing samples from a period between one
    and two of their steps: every stamp a whole multiple of ``period`` (the median step) and
    some steps of exactly twice it; ``""`` otherwise."""
    q = period
    double = int(np.sum(np.abs(steps - 2 * q) <= 1e-6 * q))
    if not (double and _on_clock(times, q)):
        return ""
    mean = float((times[-1] - times[0]) / steps.size)
    return (
        f"the time stamps are whole multiples of the {q:g} s step (a clock as coarse as the "
        f"sampling) and {double} step(s) are {2 * q:g} s: read as missing samples; the mean "
        f"step is {mean:.4g} s. If every row is the next sample of a sampler the clock cannot "
        "resolve, set [data] consecutive = true (docs/data.md)"
    )


def _to_grid(values: np.ndarray, tb: TimeBase, interpolate: int) -> np.ndarray:
    out = np.full((tb.n_grid, *values.shape[1:]), np.nan)
    out[tb.grid_of_row] = values
    if interpolate > 0 and tb.filled:
        steps = np.diff(tb.grid_of_row)
        for i in np.flatnonzero((steps > 1) & (steps - 1 <= interpolate)):
            a, b = tb.grid_of_row[i], tb.grid_of_row[i + 1]
            w = (np.arange(a + 1, b) - a) / (b - a)
            out[a + 1 : b] = (
                (1 - w)[:, None] * out[a] + w[:, None] * out[b]
                if out.ndim > 1
                else ((1 - w) * out[a] + w * out[b])
            )
    return out


def frame_timebase(frame: pd.DataFrame, dc, source: str) -> TimeBase:
    """The sample grid of ``frame`` under the ``[data]`` settings ``dc`` (docs/data.md)."""
    times, kind, utc, step = (None, "rows", False, None)
    if dc.time is not None:
        times, kind, utc, step = _time_seconds(frame, dc.time, source)
    tb = build_timebase(
        times,
        len(frame),
        period=dc.period,
        jitter=dc.jitter,
        interpolate=dc.interpolate,
        max_missing=dc.max_missing,
        source=source,
        time_kind=kind,
        consecutive=dc.consecutive,
        median_step=step,
    )
    if times is not None:
        tb.time_values = frame[dc.time].to_numpy()
        tb.utc = utc
    tb.messages[:0] = frame.attrs.get("messages", [])  # what reading the file skipped
    return tb


def map_event_to_rows(ev, tb: TimeBase, base: int):
    """``ev`` (a dataclass event with ``detected_at``, ``occurred_at``, ``reported_at`` and
    ``extra``) with its sample indices mapped to data rows of ``tb`` and ``*_time`` fields.

    The onsets of its ``candidates`` (``onset`` of a fused event's, ``occurred_at`` and
    ``onset_range`` of a subsystem event's) are mapped to data rows too.
    """
    extra = dict(ev.extra)
    fields: dict[str, Any] = {}
    for key in ("detected_at", "occurred_at", "reported_at"):
        k = getattr(ev, key) - base
        fields[key] = tb.row_of_grid(k)
        when = tb.time_of_grid(k)
        if when is not None:
            extra[key.replace("_at", "_time")] = when
    if "ended_at" in extra:  # a stuck signal's release (arxfdi.engine.stuck)
        k = int(extra["ended_at"]) - base
        extra["ended_at"] = tb.row_of_grid(k)
        when = tb.time_of_grid(k)
        if when is not None:
            extra["ended_time"] = when
    cands = getattr(ev, "candidates", ())
    if cands:
        mapped = []
        for c in cands:
            c = dict(c)
            for key in ("onset", "occurred_at"):
                if key in c:
                    c[key] = tb.row_of_grid(int(c[key]) - base)
            if "onset_range" in c:
                c["onset_range"] = [tb.row_of_grid(int(v) - base) for v in c["onset_range"]]
            mapped.append(c)
        fields["candidates"] = type(cands)(mapped)
    return dataclasses.replace(ev, extra=extra, **fields)


def load_run_data(path: str | Path, diag) -> RunData:
    """Read ``path`` and map it onto the diagnoser's sample grid (see the module docstring)."""
    frame = read_table(path)
    source = str(path)
    s = diag.structure
    y, u = signals_from_frame(frame, s.output, s.input_names, source=source)
    dc = diag.config.data
    tb = frame_timebase(frame, dc, source)
    need = s.max_lag + diag.warmup + 2 * diag.m + 1
    longest = np.diff([*tb.segment_starts, tb.n_grid]).max()
    if longest < need:
        raise DataError(
            f"{source}: {len(frame)} rows (longest segment {longest} samples); at least {need} "
            f"consecutive samples are needed for one window (max lag {s.max_lag} + warm-up "
            f"{diag.warmup} + window {2 * diag.m + 1})"
        )
    yg = _to_grid(y, tb, dc.interpolate)
    ug = _to_grid(u, tb, dc.interpolate)
    blind = testable_message(s.complete(yg, ug), diag.m, source)
    if blind:
        tb.messages.append(blind)
    return RunData(frame, yg, ug, tb)


#: below this share of testable samples the commands say why the monitor sees little
TESTABLE_WARNING = 0.5


def testable_message(complete: np.ndarray, m: int, source: str) -> str:
    """A warning when fewer than :data:`TESTABLE_WARNING` of the samples that could carry a
    window do: a window needs ``2m + 1`` consecutive residuals (``complete``: where the
    residual exists, :meth:`arxfdi.model.structure.ARXStructure.complete`), so a missing
    sample every few rows leaves the monitor blind; ``""`` otherwise."""
    w = 2 * m + 1
    ok = np.asarray(complete, dtype=bool)
    first = int(np.argmax(ok)) if ok.any() else ok.size
    possible = ok.size - first - w + 1
    if possible <= 0:
        return ""
    runs = np.convolve(ok.astype(np.int64), np.ones(w, dtype=np.int64), mode="valid")
    testable = int(np.sum(runs == w))
    if testable >= TESTABLE_WARNING * possible:
        return ""
    holes = int(np.sum(~ok[first:]))
    share = 100 * testable / possible
    return (
        f"{source}: only {testable} of {possible} samples can be tested ({share:.1f} %): "
        f"a window needs {w} consecutive residuals and {holes} residual(s) are missing (a "
        "missing value leaves every residual whose regressor uses it incomplete)"
    )
