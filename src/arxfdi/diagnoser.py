"""The on-line diagnoser of one MISO subsystem (paper section 3.4, Assumption 4).

Per sample ``t`` (0-based row of the data), in this order:

1. the regressor ``phi(t)`` from the last ``max_lag`` samples; it is *complete* when every value
   it uses is finite and belongs to the current data segment;
2. identification (eqs. 12-13, or plain RLS, or fixed ``theta``): the a-priori prediction error
   ``z(t) = Y(t) - phi(t)' theta(t-1)`` is the residual, then ``theta(t)``;
3. the window centred at ``c = t - m`` is complete: signatures ``h_i`` are rebuilt from
   ``theta(t)`` (the estimate at real time ``c + m``), and eqs. 14-16 give ``omega_i(c)``,
   ``t_i(c)``; windows are evaluated only when all ``2m + 1`` residuals exist and the window's
   first residual lies at least ``warmup`` samples after the segment's first complete regressor;
4. the decision (section 3.3, :mod:`arxfdi.decision`) turns the rows into fault events.

The streaming contract (frozen): ``update(y, u) -> list[FaultEvent]`` for one sample,
``process(data) -> DiagnosisResult`` equal to a loop of ``update`` calls, ``save``/``load``
checkpoint the full state.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from itertools import pairwise
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from arxfdi.config import Config, load_config
from arxfdi.data import signals_from_frame
from arxfdi.decision import DecisionState, close_open, decide
from arxfdi.errors import ConfigError, ShapeError
from arxfdi.estimation import window_statistics
from arxfdi.faults import FaultShape, SignatureBank, resolve_shapes
from arxfdi.identification import IdentificationState, init_state, update
from arxfdi.structure import ARXStructure

__all__ = ["Diagnoser", "DiagnosisResult", "FaultEvent", "StepRecord"]

CHECKPOINT_FORMAT = 1


@dataclass(frozen=True)
class FaultEvent:
    """A diagnosed fault.

    ``detected_at`` is the window centre ``t_D`` where ``max |t_i|`` first reached the
    threshold, ``occurred_at`` the estimated onset ``t_M``, ``magnitude`` the estimate of
    ``omega`` at the fault's point of application (``location``: output, input or ``noise``),
    ``t_statistic`` the signed ``t_{i_M}(t_M)``, and ``reported_at`` the sample whose arrival
    completed the event.  ``id`` numbers the faults of one diagnoser; ``revision`` is 0 for a
    first report.  ``candidates`` lists the alternative explanations (empty in paper mode).
    """

    id: int
    output: str
    detected_at: int
    occurred_at: int
    location: str
    shape: str
    magnitude: float
    t_statistic: float
    reported_at: int
    revision: int = 0
    candidates: tuple[dict, ...] = ()
    extra: dict = field(default_factory=dict, compare=False)

    def to_dict(self) -> dict[str, Any]:
        d = {
            "id": self.id,
            "revision": self.revision,
            "output": self.output,
            "detected_at": self.detected_at,
            "occurred_at": self.occurred_at,
            "location": self.location,
            "shape": self.shape,
            "magnitude": self.magnitude,
            "t_statistic": self.t_statistic,
            "reported_at": self.reported_at,
            "candidates": list(self.candidates),
        }
        d.update(self.extra)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FaultEvent:
        known = {
            "id", "revision", "output", "detected_at", "occurred_at", "location", "shape",
            "magnitude", "t_statistic", "reported_at", "candidates",
        }  # fmt: skip
        return cls(
            id=int(d["id"]),
            revision=int(d.get("revision", 0)),
            output=d["output"],
            detected_at=int(d["detected_at"]),
            occurred_at=int(d["occurred_at"]),
            location=d["location"],
            shape=d["shape"],
            magnitude=float(d["magnitude"]),
            t_statistic=float(d["t_statistic"]),
            reported_at=int(d["reported_at"]),
            candidates=tuple(d.get("candidates", ())),
            extra={k: v for k, v in d.items() if k not in known},
        )


@dataclass(frozen=True)
class StepRecord:
    """What one ``update`` computed: ``z(t)``, ``theta(t)`` and the window centred at ``t - m``."""

    sample: int
    z: float
    theta: np.ndarray
    centre: int
    t_row: np.ndarray | None  # t_i(centre), or None when that window was not evaluated
    events: tuple[FaultEvent, ...]


@dataclass
class DiagnosisResult:
    """Events and trace of a run (``process``).  Plotting is imported only when asked for."""

    events: list[FaultEvent]
    trace: pd.DataFrame
    config: Config
    n_skipped: int = 0
    labels: tuple[str, ...] = ()

    def to_frame(self) -> pd.DataFrame:
        """Events as a DataFrame, one row per event."""
        cols = ["id", "revision", "output", "detected_at", "occurred_at", "location", "shape",
                "magnitude", "t_statistic", "reported_at"]  # fmt: skip
        return pd.DataFrame([{k: e.to_dict()[k] for k in cols} for e in self.events], columns=cols)

    def summary(self) -> str:
        lines = [f"{len(self.events)} fault event(s)"]
        if self.n_skipped:
            lines.append(f"{self.n_skipped} sample(s) with non-finite values were skipped")
        return "; ".join(lines)


class Diagnoser:
    """On-line fault diagnosis of one MISO ARX subsystem (paper section 3.4).

    Build it with :meth:`from_config`.  ``update(y, u)`` takes one sample (``u`` in the
    configured input order); ``process(data)`` takes a DataFrame with the configured column
    names, or arrays ``(y, u)``, and continues from the current state.
    """

    def __init__(self, config: Config) -> None:
        self.config = config
        mc = config.model
        self.structure = ARXStructure(mc.output, mc.na, [i.model_dump() for i in mc.inputs])
        custom = {
            name: FaultShape.rational(name, s.num, s.den)
            for name, s in config.faults.custom.items()
        }
        shapes = resolve_shapes(config.faults.shapes, custom)
        locations = config.faults.locations
        if locations is None:
            locations = [self.structure.output, *self.structure.input_names]
        self.bank = SignatureBank.build(self.structure, locations, shapes)
        ic = config.identification
        theta0 = None
        if ic.theta is not None:
            if len(ic.theta) != self.structure.n_params:
                raise ConfigError(
                    f"[identification] theta has {len(ic.theta)} values, expected "
                    f"{self.structure.n_params} for {list(self.structure.param_names)}"
                )
            theta0 = np.array(ic.theta, dtype=float)
        self._ident0 = init_state(
            self.structure.n_params, theta0=theta0, p0=ic.p0, sigma1=ic.sigma1
        )
        self.m = config.detection.half_window
        self.threshold = config.detection.threshold
        self.warmup = config.detection.warmup
        self._fixed_h = (
            self.bank.matrix(self.structure, theta0, self.m + 1) if ic.method == "fixed" else None
        )
        self.reset()

    # ------------------------------------------------------------------ building
    @classmethod
    def from_config(cls, source: str | Path | dict[str, Any] | Config) -> Diagnoser:
        """Build a diagnoser from a TOML path, a mapping or a :class:`~arxfdi.config.Config`."""
        return cls(load_config(source))

    def reset(self) -> None:
        """Forget everything learned: back to the configured initial state."""
        L, p, n = self.structure.max_lag, self.structure.p, 2 * self.m + 1
        self._t = 0
        self._hist_y = np.full(L, np.nan)
        self._hist_u = np.full((L, p), np.nan)
        self._zbuf = np.full(n, np.nan)
        self._seg_first = -1
        self._first_ever = -1  # first sample ever identified (parameters shown from there)
        self._ident = self._ident0.copy()
        self._decision = DecisionState()
        self._next_id = 0
        self._n_skipped = 0
        self._pending: list[tuple[int, float, np.ndarray]] = []  # last m (sample, z, theta)
        self.last_step: StepRecord | None = None

    def new_segment(self) -> list[FaultEvent]:
        """Break the data here (a gap): regressors restart, warm-up restarts, theta is kept.

        An open isolation is closed with what it has; its event is returned.
        """
        L, p = self.structure.max_lag, self.structure.p
        self._hist_y = np.full(L, np.nan)
        self._hist_u = np.full((L, p), np.nan)
        self._zbuf[:] = np.nan
        self._seg_first = -1
        self._decision, det = close_open(self._decision, self.m)
        return [self._event(det, self._t - 1)] if det is not None else []

    # ---------------------------------------------------------------- read-only
    @property
    def theta(self) -> np.ndarray:
        """Current parameter estimate ``theta(t)`` (a copy)."""
        return self._ident.theta.copy()

    @property
    def n_samples(self) -> int:
        """Number of samples seen."""
        return self._t

    @property
    def labels(self) -> list[str]:
        return self.bank.labels

    def __repr__(self) -> str:
        s = self.structure
        return (
            f"Diagnoser(output={s.output!r}, inputs={list(s.input_names)}, "
            f"method={self.config.identification.method!r}, m={self.m}, N={self.bank.size}, "
            f"samples={self._t})"
        )

    # ---------------------------------------------------------------- streaming
    def _event(self, det, reported_at: int) -> FaultEvent:
        loc, shape = self.bank.pair(det.index)
        ev = FaultEvent(
            id=self._next_id,
            output=self.structure.output,
            detected_at=det.detected_at,
            occurred_at=det.occurred_at,
            location=loc,
            shape=shape,
            magnitude=det.magnitude,
            t_statistic=det.t_statistic,
            reported_at=reported_at,
        )
        self._next_id += 1
        return ev

    def _signatures(self) -> np.ndarray:
        if self._fixed_h is not None:
            return self._fixed_h
        return self.bank.matrix(self.structure, self._ident.theta, self.m + 1)

    def update(self, y: float, u: Sequence[float] | np.ndarray = ()) -> list[FaultEvent]:
        """Take one sample ``(y(t), u(t))``; return the fault events completed by it."""
        u_arr = np.asarray(u, dtype=float).reshape(-1)
        if u_arr.size != self.structure.p:
            raise ShapeError(
                f"u has {u_arr.size} value(s), expected {self.structure.p} for inputs "
                f"{list(self.structure.input_names)}"
            )
        y = float(y)
        s, m, L, t = self.structure, self.m, self.structure.max_lag, self._t
        if not (np.isfinite(y) and np.all(np.isfinite(u_arr))):
            self._n_skipped += 1
        # 1. regressor phi(t) from y(t-1..t-na), u_j(t-k) for k in the input's powers
        ybuf = np.append(self._hist_y, y)
        ubuf = np.vstack((self._hist_u, u_arr[None, :]))
        phi = np.concatenate(
            [ybuf[L - s.na : L][::-1]]
            + [ubuf[L - np.arange(sp.delay, sp.delay + sp.nb), j] for j, sp in enumerate(s.inputs)]
        )
        # 2. identification; z(t) is the a-priori error with theta(t-1)
        z = np.nan
        if np.isfinite(y) and np.all(np.isfinite(phi)):
            if self._seg_first < 0:
                self._seg_first = t
                if self._first_ever < 0:
                    self._first_ever = t
            self._ident, z, _ = update(
                self._ident,
                phi,
                y,
                method=self.config.identification.method,
                forgetting=self.config.identification.forgetting,
            )
        if L:
            self._hist_y = ybuf[1:]
            self._hist_u = ubuf[1:]
        self._zbuf = np.append(self._zbuf[1:], z)
        # 3. window centred at c = t - m, signatures from theta(t)
        c = t - m
        events: list[FaultEvent] = []
        t_row = None
        if (
            self._seg_first >= 0
            and c - m >= self._seg_first + self.warmup
            and np.all(np.isfinite(self._zbuf))
        ):
            fit = window_statistics(self._zbuf, self._signatures(), m)
            t_row = fit.t
            # 4. decision
            self._decision, dets = decide(self._decision, c, fit.t, fit.omega, self.threshold, m)
            events = [self._event(d, t) for d in dets]
        self._t = t + 1
        self.last_step = StepRecord(t, z, self._ident.theta.copy(), c, t_row, tuple(events))
        return events

    # -------------------------------------------------------------------- batch
    def _as_arrays(self, data: Any, u: Any = None) -> tuple[np.ndarray, np.ndarray]:
        s = self.structure
        if isinstance(data, pd.DataFrame):
            return signals_from_frame(data, s.output, s.input_names)
        if u is not None:
            y = np.asarray(data, dtype=float).reshape(-1)
            u = np.asarray(u, dtype=float).reshape(len(y), -1) if s.p else np.empty((len(y), 0))
        else:
            arr = np.asarray(data, dtype=float)
            if arr.ndim != 2 or arr.shape[1] != 1 + s.p:
                raise ShapeError(
                    f"data has shape {arr.shape}; expected (n, {1 + s.p}) with columns "
                    f"[{s.output}, {', '.join(s.input_names)}], or pass (y, u)"
                )
            y, u = arr[:, 0], arr[:, 1:]
        if u.shape[1] != s.p:
            raise ShapeError(
                f"u has {u.shape[1]} columns, expected {s.p} for {list(s.input_names)}"
            )
        return y, u

    def process(self, data: Any, u: Any = None, *, trace: bool = True) -> DiagnosisResult:
        """Run the samples of ``data`` through :meth:`update`; returns events and trace.

        ``data`` is a DataFrame with the configured columns, an array ``(n, 1 + p)`` with
        columns ``[y, u_1..u_p]``, or ``y`` with ``u`` given separately.  The trace has one row
        per sample of this call, preceded by the last ``m`` rows of the previous call (whose
        windows only complete now); window columns are empty where no window was evaluated.
        """
        y, u = self._as_arrays(data, u)
        skipped0 = self._n_skipped
        events: list[FaultEvent] = []
        rows: list[tuple[int, float, np.ndarray]] = list(self._pending)
        windows: dict[int, np.ndarray] = {}
        for k in range(len(y)):
            events.extend(self.update(y[k], u[k]))
            rec = self.last_step
            if trace:
                rows.append((rec.sample, rec.z, rec.theta))
                if rec.t_row is not None:
                    windows[rec.centre] = rec.t_row
        self._pending = rows[-self.m :] if trace and rows else []
        table = self._trace_frame(rows, windows) if trace else pd.DataFrame()
        return DiagnosisResult(
            events=events,
            trace=table,
            config=self.config,
            n_skipped=self._n_skipped - skipped0,
            labels=tuple(self.bank.labels),
        )

    def process_run(self, run) -> DiagnosisResult:
        """Process a :class:`~arxfdi.pipeline.RunData` (data on its sample grid, with gaps).

        Each data segment after the first starts with :meth:`new_segment`.  The events and the
        trace are mapped back to data rows; with a time column they carry timestamps
        (``*_time`` event keys, ``time`` trace column).
        """
        tb = run.timebase
        bounds = [*tb.segment_starts, tb.n_grid]
        events: list[FaultEvent] = []
        traces = []
        skipped = 0
        for a, b in pairwise(bounds):
            if a > 0:
                events.extend(self.new_segment())
            res = self.process(run.y[a:b], run.u[a:b])
            events.extend(res.events)
            traces.append(res.trace)
            skipped += res.n_skipped
        trace = pd.concat(traces, ignore_index=True).drop_duplicates("sample", keep="last")
        base = self._t - tb.n_grid  # grid index 0 is this diagnoser's sample `base`
        if tb.time_kind != "rows" or base:
            trace = trace[trace["sample"].isin(tb.grid_of_row + base)].copy()
            trace["sample"] = np.searchsorted(tb.grid_of_row + base, trace["sample"].to_numpy())
            if tb.time_values is not None:
                trace.insert(1, "time", tb.time_values[trace["sample"].to_numpy()])
            events = [self._map_event(ev, tb, base) for ev in events]
        return DiagnosisResult(
            events=events,
            trace=trace.reset_index(drop=True),
            config=self.config,
            n_skipped=skipped - tb.missing,
            labels=tuple(self.bank.labels),
        )

    @staticmethod
    def _map_event(ev: FaultEvent, tb, base: int) -> FaultEvent:
        extra = dict(ev.extra)
        fields = {}
        for key in ("detected_at", "occurred_at", "reported_at"):
            k = getattr(ev, key) - base
            fields[key] = tb.row_of_grid(k)
            when = tb.time_of_grid(k)
            if when is not None:
                extra[key.replace("_at", "_time")] = when
        return replace(ev, extra=extra, **fields)

    def _trace_frame(self, rows, windows) -> pd.DataFrame:
        labels = self.bank.labels
        n = len(rows)
        samples = np.array([r[0] for r in rows], dtype=np.int64)
        z = np.array([r[1] for r in rows], dtype=float)
        thetas = np.array([r[2] for r in rows], dtype=float).reshape(n, self.structure.n_params)
        tmat = np.full((n, len(labels)), np.nan)
        for k, smp in enumerate(samples):
            row = windows.get(int(smp))
            if row is not None:
                tmat[k] = row
        if self._first_ever < 0:
            thetas[:] = np.nan
        else:
            thetas[samples < self._first_ever] = np.nan
        abs_t = np.abs(tmat)
        has = np.isfinite(abs_t).any(axis=1)
        best_idx = np.argmax(np.where(np.isfinite(abs_t), abs_t, -1.0), axis=1)
        frame = {
            "sample": samples,
            "z": z,
            "max_abs_t": np.where(
                has, np.nanmax(np.where(has[:, None], abs_t, 0.0), axis=1), np.nan
            ),
            "best": np.where(has, np.array(labels, dtype=object)[best_idx], None),
        }
        for j, name in enumerate(self.structure.param_names):
            frame[name] = thetas[:, j]
        for j, lab in enumerate(labels):
            frame[f"t:{lab}"] = tmat[:, j]
        return pd.DataFrame(frame)

    # ----------------------------------------------------------------- checkpoint
    def _state_arrays(self) -> dict[str, np.ndarray]:
        d = self._decision
        pending_s = np.array([p[0] for p in self._pending], dtype=np.int64)
        pending_z = np.array([p[1] for p in self._pending], dtype=float)
        pending_th = np.array([p[2] for p in self._pending], dtype=float).reshape(
            len(self._pending), self.structure.n_params
        )
        return {
            "format": np.array(CHECKPOINT_FORMAT),
            "config": np.array(json.dumps(self.config.to_dict())),
            "t": np.array(self._t),
            "hist_y": self._hist_y,
            "hist_u": self._hist_u,
            "zbuf": self._zbuf,
            "seg_first": np.array(self._seg_first),
            "first_ever": np.array(self._first_ever),
            "theta": self._ident.theta,
            "P": self._ident.P,
            "s1": np.array(self._ident.s1),
            "s2": np.array(self._ident.s2),
            "tau": np.array(self._ident.tau),
            "t_upd": np.array(self._ident.t),
            "n_rejected": np.array(self._ident.n_rejected),
            "dec_int": np.array(
                [int(d.open), d.t_detect, d.best_index, d.best_centre, d.resume_at], dtype=np.int64
            ),
            "dec_float": np.array([d.best_abs_t, d.best_omega, d.best_t]),
            "next_id": np.array(self._next_id),
            "n_skipped": np.array(self._n_skipped),
            "pending_s": pending_s,
            "pending_z": pending_z,
            "pending_theta": pending_th,
        }

    def save(self, path: str | Path) -> None:
        """Checkpoint the full state to ``path`` (a NumPy ``.npz`` file, no pickle)."""
        with open(path, "wb") as fh:
            np.savez(fh, **self._state_arrays())

    @classmethod
    def load(cls, path: str | Path) -> Diagnoser:
        """Restore a diagnoser saved with :meth:`save`; it continues exactly where it stopped."""
        path = Path(path)
        if not path.is_file():
            raise ConfigError(f"{path}: checkpoint file not found")
        try:
            with np.load(path, allow_pickle=False) as npz:
                st = {k: npz[k] for k in npz.files}
        except (ValueError, OSError) as exc:
            raise ConfigError(f"{path}: not an arxfdi checkpoint ({exc})") from None
        if "format" not in st or int(st["format"]) != CHECKPOINT_FORMAT:
            raise ConfigError(f"{path}: not an arxfdi checkpoint of format {CHECKPOINT_FORMAT}")
        diag = cls(load_config(json.loads(str(st["config"]))))
        diag._t = int(st["t"])
        diag._hist_y = st["hist_y"].copy()
        diag._hist_u = st["hist_u"].copy()
        diag._zbuf = st["zbuf"].copy()
        diag._seg_first = int(st["seg_first"])
        diag._first_ever = int(st["first_ever"])
        diag._ident = IdentificationState(
            st["theta"].copy(),
            st["P"].copy(),
            float(st["s1"]),
            float(st["s2"]),
            int(st["tau"]),
            int(st["t_upd"]),
            int(st["n_rejected"]),
        )
        di, df_ = st["dec_int"], st["dec_float"]
        diag._decision = DecisionState(
            open=bool(di[0]),
            t_detect=int(di[1]),
            best_index=int(di[2]),
            best_centre=int(di[3]),
            resume_at=int(di[4]),
            best_abs_t=float(df_[0]),
            best_omega=float(df_[1]),
            best_t=float(df_[2]),
        )
        diag._next_id = int(st["next_id"])
        diag._n_skipped = int(st["n_skipped"])
        diag._pending = [
            (int(s), float(z), th.copy())
            for s, z, th in zip(st["pending_s"], st["pending_z"], st["pending_theta"], strict=True)
        ]
        return diag
