"""Values of several signals, arriving one by one, on the regular sample grid of one unit.

A source delivers ``(signal, ts, value)``: ``ts`` the source timestamp in seconds, ``value`` a
float (NaN for a missing or bad value).  The grid of a unit is ``t0 + k * period`` with ``t0`` the
time of its first value ever (kept in the store, so a restart continues the same grid), and a
value belongs to slot ``k = round((ts - t0) / period)``, as the file policy of docs/data.md maps
a time column onto the grid (there the rounded steps are summed; here the offset from ``t0`` is
rounded: the same grid on data whose times stay within ``jitter`` of it).

A slot is **closed**, and handed to the diagnoser, when every signal has a value in it, or when
some signal has a value ``lag`` or more slots later (``lag = ceil([live] lateness / period)``,
at least 1): a silent sensor delays the others by ``lag`` samples, never more.  Slots are
closed in order.  The counts are those of docs/data.md for files:

* ``duplicates``: a second value of a signal for one slot (the first one is kept);
* ``out_of_order``: a value older than the newest of its signal, for a slot still open (used);
* ``late``: a value for a slot already closed, or before ``t0`` (dropped);
* ``redelivered``: a value its source says it delivers again (MQTT's DUP flag: the broker
  resends what was not acknowledged, as after a restart of the monitor) for a slot already
  closed or a signal its open slot already holds: dropped, counted here instead of ``late``
  or ``duplicates``;
* ``irregular``: a time more than ``jitter`` periods from its slot (used);
* ``missing``: slots without any value at all (a missing row), reported with the next closed
  slot as ``missing_before``; the caller turns a run longer than ``[data] max_missing`` into a
  gap (a new data segment), exactly like a long time step in a file.

The closing rule depends only on the order of the values, not on the wall clock, so a replayed
stream gives the same samples however fast it is played.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Aligner", "Slot"]


@dataclass
class Slot:
    """One closed grid slot: ``values`` in the unit's signal order (NaN where missing)."""

    k: int
    time: float
    values: np.ndarray
    missing_before: int  # slots without any value between the previous closed slot and this one


@dataclass
class Aligner:
    """See the module docstring.  ``last_k`` is the last slot already closed (-1: none)."""

    n_signals: int
    period: float
    lag: int = 1
    jitter: float = 0.25
    t0: float | None = None
    last_k: int = -1
    counts: dict[str, int] = field(
        default_factory=lambda: {
            "values": 0,
            "duplicates": 0,
            "out_of_order": 0,
            "late": 0,
            "redelivered": 0,
            "irregular": 0,
            "missing": 0,
        }
    )

    def __post_init__(self) -> None:
        self.lag = max(1, int(self.lag))
        # slot -> [values (NaN = not yet received), which signals delivered, how many]; plain
        # lists: a value costs a few list operations, not NumPy calls on 5-element arrays
        self._open: dict[int, list] = {}
        self._newest_ts = [-math.inf] * self.n_signals
        self._newest_k = -1  # newest slot any signal delivered
        self._order = list(range(self.n_signals))
        self.maybe_ready = False  # whether a slot may have closed since the last pop_ready

    # ------------------------------------------------------------------ input
    def add(self, i: int, ts: float, value: float, redelivered: bool = False) -> str:
        """Take a value of signal ``i``; returns ``"ok"``, ``"out_of_order"``, ``"duplicate"``,
        ``"late"`` or ``"redelivered"`` (what was counted).  ``redelivered``: the source
        delivers the value again (module docstring)."""
        if self.t0 is None:
            self.t0 = float(ts)
        x = (ts - self.t0) / self.period
        k = round(x)
        counts = self.counts
        if k <= self.last_k:
            if redelivered:
                counts["redelivered"] += 1
                return "redelivered"
            counts["late"] += 1
            return "late"
        slot = self._open.get(k)
        if slot is not None and slot[1][i]:
            if redelivered:
                counts["redelivered"] += 1
                return "redelivered"
            counts["duplicates"] += 1
            return "duplicate"
        if abs(x - k) > self.jitter:
            counts["irregular"] += 1
        status = "ok"
        if ts < self._newest_ts[i]:
            counts["out_of_order"] += 1
            status = "out_of_order"
        else:
            self._newest_ts[i] = ts
        if slot is None:
            slot = self._open[k] = [[math.nan] * self.n_signals, [False] * self.n_signals, 0]
        slot[0][i] = value
        slot[1][i] = True
        slot[2] += 1
        if k > self._newest_k:
            self._newest_k = k
            self.maybe_ready = True
        elif slot[2] == self.n_signals and k == min(self._open):
            self.maybe_ready = True
        counts["values"] += 1
        return status

    def add_row(self, idx: list[int], ts: float, values: list[float]) -> list[float] | None:
        """All signals' values of one time ``ts`` at once (``values[j]`` of signal ``idx[j]``)
        when that is the usual case: a grid anchored, no slot open, the slot after the last
        closed one or later, no signal newer than ``ts``.  Then the slot closes at once: its
        values in signal order are returned, ``last_k`` is the slot and the counts are
        exactly those of :meth:`add` called for each value followed by :meth:`pop_ready`
        (the slots skipped are counted missing; the caller knows how many from ``last_k``
        before).  Otherwise nothing changes and None is returned: call :meth:`add`."""
        n = self.n_signals
        if self._open or self.t0 is None or len(idx) != n:
            return None
        x = (ts - self.t0) / self.period
        k = round(x)
        if k <= self.last_k or ts < max(self._newest_ts):
            return None
        if idx == self._order:  # in signal order (a list comparison in C)
            row = list(values)
        elif len(set(idx)) != n:  # a signal twice: the one-by-one path counts the duplicate
            return None
        else:
            row = [math.nan] * n
            for i, v in zip(idx, values, strict=True):
                row[i] = v
        counts = self.counts
        counts["values"] += n
        if abs(x - k) > self.jitter:
            counts["irregular"] += n
        counts["missing"] += k - self.last_k - 1
        self._newest_ts = [ts] * n
        self._newest_k = self.last_k = k
        self.maybe_ready = False
        return row

    # ------------------------------------------------------------------ output
    def pop_ready(self) -> list[Slot]:
        """The slots that closed since the last call, in order."""
        out: list[Slot] = []
        if not self.maybe_ready:
            return out
        self.maybe_ready = False
        n = self.n_signals
        while self._open:
            k = min(self._open)
            slot = self._open[k]
            if not (slot[2] == n or self._newest_k >= k + self.lag):
                break
            del self._open[k]
            missing = k - self.last_k - 1
            self.counts["missing"] += missing
            out.append(Slot(k, self.time_of(k), np.array(slot[0]), missing))
            self.last_k = k
        return out

    def time_of(self, k: int) -> float:
        return float(self.t0 + k * self.period)

    # ------------------------------------------------------------------ state
    @property
    def has_open(self) -> bool:
        """Whether any slot is open (values waiting for the slot to close)."""
        return bool(self._open)

    def pending(self) -> list[list]:
        """The open slots as ``[k, values, have]`` lists (JSON-able) for the store."""
        return [
            [k, [None if v != v else float(v) for v in self._open[k][0]], list(self._open[k][1])]
            for k in sorted(self._open)
        ]

    def restore(self, pending: list[list], newest_ts: list[float | None] | None = None) -> None:
        """Reopen the slots saved by :meth:`pending` (after ``last_k``)."""
        for k, values, have in pending:
            k = int(k)
            if k <= self.last_k:
                continue
            have = [bool(h) for h in have]
            vals = [math.nan if v is None else float(v) for v in values]
            self._open[k] = [vals, have, sum(have)]
            self._newest_k = max(self._newest_k, k)
        self.maybe_ready = True
        if newest_ts:
            self._newest_ts = [-math.inf if v is None else float(v) for v in newest_ts]

    def newest_ts(self) -> list[float | None]:
        return [None if not math.isfinite(v) else float(v) for v in self._newest_ts]
