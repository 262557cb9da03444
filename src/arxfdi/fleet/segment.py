"""One segment of a loop: data rows ``[start, stop)`` through the loop's diagnoser.

This is the numerical core of the fleet, free of files and of Dask: a segment takes the
diagnoser as the previous segment left it and a small :class:`ChainState`, and returns the
events it reported, its trace (when asked) and the next state.  Chained segments equal one
``process()`` over the loop (``tests/test_fleet_segment.py`` checks it over random split
points): the diagnosers' streaming contract says ``process(a); process(b)`` equals
``process(a + b)``, and a checkpoint continues exactly.

Without ``[data] time`` every row is a sample (event ``*_at`` fields are loop rows).  With it
the rows are placed on the regular sample grid by the policy of docs/data.md
(:func:`arxfdi.io.timebase.build_timebase`): the period is ``[data] period`` or the median step of
the loop's first :data:`PERIOD_ROWS` rows (so it does not depend on where segments start);
a segment after the first also reads the previous segment's last row, so that the step into
it, the missing samples and a gap at the boundary, and interpolation across it, are those of
one pass.  Each gap starts a new data segment (``new_segment()``) exactly where one pass over
the loop would.  Event ``*_at`` fields are then samples of the loop's grid (equal to rows when
no sample is missing) and ``*_time`` fields the grid times ``t0 + k * period``.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from itertools import pairwise

import numpy as np
import pandas as pd

from arxfdi.errors import DataError
from arxfdi.fleet.configs import LoopConfig
from arxfdi.io.timebase import _to_grid, build_timebase, consecutive_reading, time_seconds

__all__ = [
    "PERIOD_ROWS",
    "ChainState",
    "SegmentData",
    "SegmentOutput",
    "rows_are_samples",
    "run_segment",
]

#: The sampling period, when ``[data] period`` is not given, is the median step of this many
#: leading rows of the loop (docs/fleet.md).
PERIOD_ROWS = 10_001


@dataclass(frozen=True)
class ChainState:
    """What a segment needs from the ones before it besides the diagnoser's own state.

    ``rows`` data rows and ``samples`` diagnoser samples were consumed, ``events`` events
    written.  With a time column: its kind (``numeric`` or ``datetime``), the loop's first time
    ``t0`` (seconds), the sampling ``period`` and the time of the last row consumed.
    """

    config_sha: str
    rows: int = 0
    samples: int = 0
    events: int = 0
    time_kind: str = "rows"
    t0: float | None = None
    period: float | None = None
    last_time: float | None = None
    #: rows read as consecutive samples: ``[data] consecutive``, or decided by the first
    #: segment from the loop's first :data:`PERIOD_ROWS` time stamps (``None`` before that)
    consecutive: bool | None = None

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> ChainState:
        return cls(**json.loads(text))


@dataclass
class SegmentData:
    """The rows of one segment: ``values`` ``(n, k)`` in the loop's signal order and, with a
    time column, ``times`` in seconds.  ``overlap`` says whether row 0 is the previous
    segment's last row (read again for the time grid; not processed again)."""

    values: np.ndarray
    times: np.ndarray | None = None
    time_kind: str = "rows"
    overlap: bool = False
    head_times: np.ndarray | None = None  # the loop's first PERIOD_ROWS times (first segment)

    @property
    def n_new(self) -> int:
        return len(self.values) - int(self.overlap)


@dataclass
class SegmentOutput:
    events: list
    trace: pd.DataFrame | None
    state: ChainState
    n_skipped: int = 0


def _process(diag, kind: str, values: np.ndarray, trace: bool):
    if kind == "plant":
        res = diag.process(values, trace=trace)
        return res.events, res.trace, 0
    res = diag.process(values[:, 0], values[:, 1:], trace=trace)
    return res.events, res.trace, res.n_skipped


def infer_period(times: np.ndarray, source: str) -> float:
    """The median step of the first :data:`PERIOD_ROWS` times (the ``[data] period`` rule)."""
    steps = np.diff(times[:PERIOD_ROWS])
    if steps.size == 0:
        raise DataError(f"{source}: cannot infer a sampling period from one row; set [data] period")
    return float(np.median(steps))


def rows_are_samples(head: np.ndarray, dc) -> bool:
    """Whether a loop's rows are read as consecutive samples, decided as ``arxfdi diagnose``
    decides it (:func:`arxfdi.io.timebase.build_timebase`): ``[data] consecutive`` when set;
    otherwise when the period is inferred (or configured between the median step ``q`` and
    ``2 q``) and the loop's first :data:`PERIOD_ROWS` time stamps show a sampler slower than
    the clock that stamps it (:func:`arxfdi.io.timebase.coarse_clock`).  A loop of at most
    that many rows is decided on all its stamps, as ``diagnose`` decides a file."""
    if dc.consecutive is not None:
        return bool(dc.consecutive)
    times = np.asarray(head[:PERIOD_ROWS], dtype=float)
    steps = np.diff(times)
    if steps.size == 0 or np.any(~(steps > 0)):
        return False  # build_timebase names the problem
    return consecutive_reading(times, float(np.median(steps)), dc.period, None)[0]


def run_segment(
    diag,
    loop: LoopConfig,
    data: SegmentData,
    state: ChainState,
    *,
    trace: bool = False,
    source: str = "data",
) -> SegmentOutput:
    """Process one segment on ``diag`` (changed in place) and return what it produced.

    ``diag`` is the loop's :class:`arxfdi.Diagnoser` or :class:`arxfdi.PlantDiagnoser` after
    the previous segment (a fresh one for the first), ``state`` the matching chain state.
    """
    dc = loop.data
    consecutive = state.consecutive
    if data.times is not None and state.rows == 0:
        head = data.head_times if data.head_times is not None else data.times
        consecutive = rows_are_samples(head, dc)
    if data.times is None or consecutive:
        # without a time column, or with rows read as consecutive samples ([data] consecutive
        # = true, or a clock as coarse as the sampling, decided on the loop's first rows):
        # every row is the next sample (events carry data rows; the fleet maps times only onto
        # a regular grid).  The previous segment's last row, read for the time grid, is not
        # processed again.
        values = data.values[1:] if data.overlap else data.values
        events, tr, skipped = _process(diag, loop.kind, values, trace)
        new = dataclasses.replace(
            state,
            rows=state.rows + data.n_new,
            samples=diag.n_samples,
            events=state.events + len(events),
            consecutive=consecutive,
            last_time=None if data.times is None else float(data.times[-1]),
        )
        return SegmentOutput(events, tr if trace else None, new, skipped)
    t0, period = state.t0, state.period
    if state.rows == 0:
        t0 = float(data.times[0])
        period = dc.period
        if period is None:
            head = data.head_times if data.head_times is not None else data.times
            period = infer_period(head, source)
    tb = build_timebase(
        data.times,
        len(data.times),
        period=period,
        jitter=dc.jitter,
        interpolate=dc.interpolate,
        max_missing=dc.max_missing,
        source=source,
        time_kind=data.time_kind,
        consecutive=False,  # [data] consecutive = true is handled above
    )
    grid = _to_grid(data.values, tb, dc.interpolate)
    g0 = 1 if data.overlap else 0
    bounds = [g0, *(g for g in tb.segment_starts if g > g0), tb.n_grid]
    events: list = []
    traces = []
    skipped = 0
    for a, b in pairwise(bounds):
        if a > g0:
            events.extend(diag.new_segment())
        ev, tr, sk = _process(diag, loop.kind, grid[a:b], trace)
        events.extend(ev)
        skipped += sk
        if trace:
            traces.append(tr)
    new = dataclasses.replace(
        state,
        rows=state.rows + data.n_new,
        samples=diag.n_samples,
        events=state.events + len(events),
        time_kind=data.time_kind,
        t0=t0,
        period=period,
        last_time=float(data.times[-1]),
        consecutive=False,
    )
    frame = None
    if trace:
        frame = pd.concat(traces, ignore_index=True).drop_duplicates("sample", keep="last")
        frame.insert(1, "time", grid_times(new, frame["sample"].to_numpy()))
        frame = frame.reset_index(drop=True)
    return SegmentOutput(events, frame, new, skipped)


def grid_times(state: ChainState, samples: np.ndarray) -> np.ndarray | None:
    """Times of grid samples ``k``: ``t0 + k * period`` (seconds, or ``datetime64[ns]``)."""
    if state.time_kind == "rows":
        return None
    value = state.t0 + np.asarray(samples, dtype=float) * state.period
    if state.time_kind == "datetime":
        return np.round(value * 1e9).astype(np.int64).astype("datetime64[ns]")
    return value


# ---------------------------------------------------------------------- from Arrow
def table_values(tables: list, columns: tuple[str, ...], source: str) -> np.ndarray:
    """Columns of Arrow tables (rows in order) as a float array ``(n, k)``; empty cells NaN.

    A column that is not numeric goes through :func:`arxfdi.io.data.signals_from_frame`, whose
    error names the row and the column of a cell that is not a number.
    """
    import pyarrow as pa
    import pyarrow.compute as pc

    n = sum(t.num_rows for t in tables)
    out = np.empty((n, len(columns)))
    for j, c in enumerate(columns):
        cols = [t.column(c) for t in tables]
        if all(pa.types.is_floating(x.type) or pa.types.is_integer(x.type) for x in cols):
            pos = 0
            for x in cols:
                x = pc.cast(x, pa.float64())
                out[pos : pos + len(x), j] = (x.fill_null(np.nan) if x.null_count else x).to_numpy()
                pos += len(x)
        else:
            from arxfdi.io.data import signals_from_frame

            series = pd.concat([x.to_pandas().astype(object) for x in cols], ignore_index=True)
            out[:, j] = signals_from_frame(pd.DataFrame({c: series}), c, (), source=source)[0]
    return out


def table_times(tables: list, column: str, source: str) -> tuple[np.ndarray, str]:
    """The time column in seconds (float) and its kind, as :mod:`arxfdi.io.timebase` reads it."""
    import pyarrow as pa

    cols = [t.column(column) for t in tables]
    if cols and all(pa.types.is_timestamp(x.type) or pa.types.is_date(x.type) for x in cols):
        ns = np.concatenate(
            [x.cast(pa.timestamp("ns")).to_numpy(zero_copy_only=False) for x in cols]
        ).astype("datetime64[ns]")
        if np.isnat(ns).any():
            row = int(np.flatnonzero(np.isnat(ns))[0])
            raise DataError(f"{source}: row {row}, column {column!r}: empty time")
        return ns.astype(np.int64) / 1e9, "datetime"
    s = pd.concat([x.to_pandas().astype(object) for x in cols], ignore_index=True)
    seconds, kind, _ = time_seconds(s, column, source)  # times with a zone: in UTC
    return seconds, kind


def event_columns(events: list, kind: str) -> dict[str, list]:
    """Events as the columns of the fleet's events table (docs/fleet.md, "Output").

    The fields every event has are columns; ``candidates`` and the rest (a plant event's
    ``subsystems``, ``other_signals``, ``test``, and any ``extra``) are JSON text.
    """
    plant = kind == "plant"

    def details(e) -> str:
        d = dict(e.extra)
        if plant:
            d.update(subsystems=[dict(x) for x in e.subsystems],
                     other_signals=list(e.other_signals), test=e.test)  # fmt: skip
        return json.dumps(_json_safe(d), sort_keys=True) if d else "{}"

    return {
        "id": [e.id for e in events],
        "revision": [e.revision for e in events],
        "output": [e.output for e in events],
        "detected_at": [e.detected_at for e in events],
        "occurred_at": [e.occurred_at for e in events],
        "reported_at": [e.reported_at for e in events],
        "location": [e.location for e in events],
        "shape": [e.shape for e in events],
        "kind": [e.kind if plant else None for e in events],
        "magnitude": [e.magnitude for e in events],
        "unit": [e.unit if plant else None for e in events],
        "t_statistic": [e.t_statistic for e in events],
        "isolation": [e.isolation for e in events],
        "candidates": [
            json.dumps(_json_safe([dict(c) for c in e.candidates])) if e.candidates else "[]"
            for e in events
        ],
        "details": [details(e) for e in events],
    }


def _json_safe(value):
    if isinstance(value, float) and not np.isfinite(value):
        return str(value)
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value
