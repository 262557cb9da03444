"""The on-line diagnoser of one MISO subsystem (paper section 3.4, Assumption 4).

:class:`Diagnoser` holds the configuration, the signature bank, the events and the trace; the
per-sample numerics run in an *engine* chosen by ``[detection] mode`` and ``engine``:

* ``mode = "paper"``: the paper's procedure, :class:`~arxfdi.engine.paper.ReferenceEngine` (the
  readable specification) or the compiled :mod:`arxfdi.engine.paper_kernel`;
* ``mode = "default"``: the improved decision, :class:`~arxfdi.engine.default.DefaultEngine`
  (specification) or the compiled :mod:`arxfdi.engine.default_kernel`.

Compiled and readable engines give the same events and trace (tests say so) and share one
checkpoint format.  Per sample ``t`` (0-based row of the data) the paper mode does:

1. the regressor ``phi(t)`` from the last ``max_lag`` samples; it is *complete* when every value
   it uses is finite and belongs to the current data segment;
2. identification (eqs. 12-13, or plain RLS, or fixed ``theta``): the a-priori prediction error
   ``z(t) = Y(t) - phi(t)' theta(t-1)`` is the residual, then ``theta(t)``;
3. the window centred at ``c = t - m`` is complete: signatures ``h_i`` are rebuilt from
   ``theta(t)`` (the estimate at real time ``c + m``), and eqs. 14-16 give ``omega_i(c)``,
   ``t_i(c)``; windows are evaluated only when all ``2m + 1`` residuals exist and the window's
   first residual lies at least ``warmup`` samples after the segment's first complete regressor;
4. the decision (section 3.3, :mod:`arxfdi.engine.decision`) turns the rows into fault events.

The default mode's steps are in :mod:`arxfdi.engine.default`.  When ``[faults] shapes`` name
``variance``, ``parameter``, ``parameter_drift`` or ``stuck``, the stochastic tests of
:mod:`arxfdi.engine.monitor` run beside either engine on the same samples and events (issue 19,
docs/stochastic.md); their events share the id sequence.  The streaming contract (frozen):
``update(y, u) -> list[FaultEvent]`` for one sample, ``process(data) -> DiagnosisResult`` equal
to a loop of ``update`` calls, ``save``/``load`` checkpoint the full state.
"""

from __future__ import annotations

import io
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from itertools import pairwise
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from arxfdi.engine import paper as reference
from arxfdi.engine.decision import Detection
from arxfdi.engine.default import DefaultEngine
from arxfdi.engine.identification import init_state
from arxfdi.engine.monitor import STOCHASTIC_SHAPES, SideEvent, StochasticMonitor
from arxfdi.engine.noise import noise_law
from arxfdi.engine.paper import EngineSpec, ReferenceEngine
from arxfdi.errors import ConfigError, ShapeError
from arxfdi.io.config import Config, derived_warmup, load_config
from arxfdi.io.data import signals_from_frame
from arxfdi.io.timebase import map_event_to_rows
from arxfdi.model.faults import FaultShape, SignatureBank, resolve_shapes
from arxfdi.model.structure import ARXStructure

__all__ = ["Diagnoser", "DiagnosisResult", "FaultEvent", "StepRecord", "isolated"]

CHECKPOINT_FORMAT = 1
PAPER_THRESHOLD = 6.0  # [detection] threshold of the paper mode when none is given
#: Values beyond +-MAX_ABS_VALUE are missing samples (every engine; see arxfdi.engine.paper).
MAX_ABS_VALUE = reference.MAX_ABS_VALUE


@dataclass(frozen=True)
class FaultEvent:
    """A diagnosed fault (the schema is documented in ``docs/events.md``).

    ``detected_at`` is the window centre ``t_D`` where ``max |t_i|`` first reached the
    threshold (default mode: the onset hypothesis that crossed it), ``occurred_at`` the
    estimated onset, ``magnitude`` the estimate of ``omega`` at the fault's point of application
    (``location``: output, input or ``noise``), ``t_statistic`` the signed test statistic of the
    best fit, and ``reported_at`` the sample whose arrival completed the event.  ``id`` numbers
    the faults of one diagnoser; ``revision`` is 0 for a first report and counts later estimates
    of the same fault.  ``candidates`` lists the explanations not significantly worse than the
    best (default mode; empty in paper mode).  ``isolation`` is ``"pending"`` for the alarm the
    default mode raises at the detection (revision 0: the candidates so far), ``"final"`` once
    the isolation is done (every paper-mode event, and the default mode's later revisions),
    ``"withdrawn"`` when the isolation did not confirm the alarm.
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
    isolation: str = "final"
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
            "isolation": self.isolation,
        }
        d.update(self.extra)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FaultEvent:
        known = {
            "id", "revision", "output", "detected_at", "occurred_at", "location", "shape",
            "magnitude", "t_statistic", "reported_at", "candidates", "isolation",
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
            isolation=str(d.get("isolation", "final")),
            extra={k: v for k, v in d.items() if k not in known},
        )


def isolated(events) -> list:
    """The first report of every fault whose isolation is done, in the order of the events.

    The default mode raises an alarm at the detection (revision 0, ``isolation = "pending"``)
    and reports its isolation as a later revision of the same id (``"final"``, or
    ``"withdrawn"`` when the common span did not confirm it); a paper-mode event is final at
    once.  Works for :class:`FaultEvent` and :class:`~arxfdi.plant.fusion.FusedEvent` lists.
    """
    seen: set[int] = set()
    out = []
    for ev in events:
        if ev.id not in seen and getattr(ev, "isolation", "final") != "pending":
            seen.add(ev.id)
            out.append(ev)
    return out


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
    threshold: float | None = None  # the detection threshold in force at the end of the run

    def to_frame(self) -> pd.DataFrame:
        """Events as a DataFrame, one row per event."""
        cols = ["id", "revision", "output", "detected_at", "occurred_at", "location", "shape",
                "magnitude", "t_statistic", "reported_at"]  # fmt: skip
        return pd.DataFrame([{k: e.to_dict()[k] for k in cols} for e in self.events], columns=cols)

    def summary(self) -> str:
        lines = [f"{len(self.events)} fault event(s)"]
        if self.n_skipped:
            lines.append(
                f"{self.n_skipped} sample(s) with missing, non-finite or out-of-range "
                "(|x| > 1e150) values were skipped"
            )
        return "; ".join(lines)


class Diagnoser:
    """On-line fault diagnosis of one MISO ARX subsystem (paper section 3.4).

    Build it with :meth:`from_config`.  ``update(y, u)`` takes one sample (``u`` in the
    configured input order); ``process(data)`` takes a DataFrame with the configured column
    names, or arrays ``(y, u)``, and continues from the current state.  Samples are given as
    measured: the operating point ``[model] offsets`` (learned by ``arxfdi identify``) is
    subtracted at the input of ``update``, ``process`` and ``process_run``, so residuals,
    magnitudes and the trace's ``z`` are deviations from it.

    ``engine`` selects the implementation of the per-sample numerics: ``"reference"`` (the
    readable NumPy specification, :mod:`arxfdi.engine.paper`), ``"kernel"`` (compiled,
    :mod:`arxfdi.engine.paper_kernel`) or ``"auto"`` (the kernel when it supports the
    configuration).  All give the same events and trace.
    """

    def __init__(
        self, config: Config | dict[str, Any] | str | Path, *, engine: str = "auto"
    ) -> None:
        if not isinstance(config, Config):  # a mapping or a TOML path, as from_config takes
            config = load_config(config)
        self.config = config
        mc = config.model
        self.structure = ARXStructure(mc.output, mc.na, [i.model_dump() for i in mc.inputs])
        custom = {
            name: FaultShape.rational(name, s.num, s.den)
            for name, s in config.faults.custom.items()
        }
        shapes = resolve_shapes(_additive_shapes(config, custom), custom, others=STOCHASTIC_SHAPES)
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
        dc = config.detection
        self.m = dc.half_window
        self.mode = dc.mode
        self.threshold = dc.threshold if dc.threshold is not None else PAPER_THRESHOLD
        self.warmup = derived_warmup(config)
        # operating point: subtracted from every sample at the input of update / process
        y0, u0 = mc.offset_vector()
        self.offsets = (y0, np.array(u0, dtype=float))
        # update's shortcut: with no operating point, subtracting it changes no value
        self._no_offsets = self.offsets if y0 == 0.0 and not np.any(self.offsets[1]) else None
        nc = config.noise
        try:
            ident0 = init_state(
                self.structure.n_params,
                theta0=theta0,
                p0=np.asarray(ic.p0, dtype=float),
                sigma1=ic.sigma1,
            )
        except ConfigError as exc:
            raise ConfigError(f"[identification] {exc}") from None
        self.spec = EngineSpec(
            structure=self.structure,
            bank=self.bank,
            m=self.m,
            threshold=self.threshold,
            warmup=self.warmup,
            method=ic.method,
            forgetting=ic.forgetting,
            ident0=_with_kalman(ic, ident0, self.structure.na),
            fixed_h=(
                self.bank.matrix(self.structure, theta0, self.m + 1)
                if ic.method == "fixed"
                else None
            ),
            scale_prior=nc.samples if nc.scale is not None else 0,
        )
        scale0 = nc.scale if (nc.scale is not None and nc.samples > 0) else ic.sigma1
        # the residual's noise model of the default mode (arxfdi.engine.noise): the
        # configuration's [noise] ar and dof, as `arxfdi identify` measures and writes them
        self.noise_law = noise_law(nc)
        if self.mode == "default":
            self._engine = _make_default_engine(self.spec, engine, dc, scale0, self.noise_law)
        else:
            self._engine = _make_engine(self.spec, engine)
        self.engine = type(self._engine).__name__
        self._side = _make_monitor(config, self.structure, shapes, theta0)  # issue 19
        self.reset()

    # ------------------------------------------------------------------ building
    @classmethod
    def from_config(
        cls, source: str | Path | dict[str, Any] | Config, *, engine: str = "auto"
    ) -> Diagnoser:
        """Build a diagnoser from a TOML path, a mapping or a :class:`~arxfdi.io.config.Config`."""
        config = load_config(source)
        try:
            return cls(config, engine=engine)
        except ConfigError as exc:
            if isinstance(source, (str, Path)):
                raise ConfigError(f"{source}: {exc}") from None
            raise

    def reset(self) -> None:
        """Forget everything learned: back to the configured initial state."""
        self._engine.reset()
        self._side_reset()
        self._next_id = 0
        # The last m trace rows of the previous `process` call, whose windows were incomplete:
        # (samples, z, theta).  They are re-emitted, completed, by the next call.
        self._pending = (
            np.empty(0, np.int64),
            np.empty(0),
            np.empty((0, self.structure.n_params)),
        )

    def new_segment(self) -> list[FaultEvent]:
        """Break the data here (a gap): regressors restart, warm-up restarts, theta is kept.

        An open isolation is closed with what it has; its event is returned.
        """
        events = [self._event(d, r) for d, r in self._engine.new_segment()]
        if self._side is not None:
            self._side_note(events)
            self._side.new_segment()
        return events

    # ---------------------------------------------------------------- read-only
    @property
    def theta(self) -> np.ndarray:
        """Current parameter estimate ``theta(t)`` (a copy)."""
        return np.array(self._engine.theta, copy=True)

    @property
    def detection_threshold(self) -> float:
        """The detection threshold in force: configured, or derived from the false-alarm target."""
        eng = self._engine
        return (
            float(eng.threshold()) if callable(getattr(eng, "threshold", None)) else self.threshold
        )

    @property
    def noise_scale(self) -> float | None:
        """The robust long-run noise scale ``s`` of the default mode (``None`` in paper mode)."""
        return getattr(self._engine, "scale", None)

    @property
    def n_samples(self) -> int:
        """Number of samples seen."""
        return self._engine.t

    @property
    def labels(self) -> list[str]:
        return self.bank.labels

    @property
    def last_step(self) -> StepRecord | None:
        """What the last :meth:`update` computed (``None`` before the first sample)."""
        e = self._engine
        if e.t == 0:
            return None
        t_row = None if e.last_t_row is None else np.array(e.last_t_row, copy=True)
        return StepRecord(e.t - 1, float(e.last_z), self.theta, e.t - 1 - self.m, t_row, ())

    def __repr__(self) -> str:
        s = self.structure
        return (
            f"Diagnoser(output={s.output!r}, inputs={list(s.input_names)}, "
            f"method={self.config.identification.method!r}, m={self.m}, N={self.bank.size}, "
            f"samples={self.n_samples}, engine={self.engine!r})"
        )

    # ---------------------------------------------------------------- streaming
    def _event(self, det: Detection, reported_at: int) -> FaultEvent:
        loc, shape = self.bank.pair(det.index)
        event_id = det.event_id if det.event_id >= 0 else self._next_id
        if self._side is not None:  # one id sequence with the monitor's events
            event_id = self._public_id(self._engine_ids, det.event_id)
        ev = FaultEvent(
            id=event_id,
            output=self.structure.output,
            detected_at=det.detected_at,
            occurred_at=det.occurred_at,
            location=loc,
            shape=shape,
            magnitude=det.magnitude,
            t_statistic=det.t_statistic,
            reported_at=reported_at,
            revision=det.revision,
            candidates=det.candidates,
            isolation=det.isolation,
        )
        self._next_id = max(self._next_id, event_id + 1)
        return ev

    def update(self, y: float, u: Sequence[float] | np.ndarray = ()) -> list[FaultEvent]:
        """Take one sample ``(y(t), u(t))``; return the fault events completed by it."""
        u_arr = np.asarray(u, dtype=float).reshape(-1)
        if u_arr.size != self.structure.p:
            raise ShapeError(
                f"u has {u_arr.size} value(s), expected {self.structure.p} for inputs "
                f"{list(self.structure.input_names)}"
            )
        if self.offsets is self._no_offsets and type(u) is list:  # u_arr is a new array
            y_dev, u_dev = float(y), u_arr  # (x - 0.0 == x for every float, -0.0 and NaN too)
        else:
            y_dev, u_dev = float(y) - self.offsets[0], u_arr - self.offsets[1]
        dets = self._engine.step(y_dev, u_dev)
        events = [self._event(d, r) for d, r in dets] if dets else []
        if self._side is not None:
            events.extend(self._side_step(y_dev, u_dev, events))
        return events

    # -------------------------------------------------------------------- batch
    def _as_arrays(self, data: Any, u: Any = None) -> tuple[np.ndarray, np.ndarray]:
        """``(y, u)`` of ``data`` as measured, minus the operating point (``[model] offsets``)."""
        y, u = self._measured_arrays(data, u)
        y0, u0 = self.offsets
        if y0 != 0.0 or np.any(u0 != 0.0):
            y, u = y - y0, u - u0
        return y, u

    def _measured_arrays(self, data: Any, u: Any = None) -> tuple[np.ndarray, np.ndarray]:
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
        return np.ascontiguousarray(y, dtype=float), np.ascontiguousarray(u, dtype=float)

    def process(self, data: Any, u: Any = None, *, trace: bool = True) -> DiagnosisResult:
        """Run the samples of ``data`` as a loop of :meth:`update` would; events and trace.

        ``data`` is a DataFrame with the configured columns, an array ``(n, 1 + p)`` with
        columns ``[y, u_1..u_p]``, or ``y`` with ``u`` given separately.  The trace has one row
        per sample of this call, preceded by the last ``m`` rows of the previous call (whose
        windows only complete now); window columns are empty where no window was evaluated.
        With ``trace=False`` memory does not grow with the length of the data.
        """
        y, u = self._as_arrays(data, u)
        skipped0 = self._engine.n_skipped
        t0 = self._engine.t
        out = self._engine.run(y, u, trace)
        if self._side is None:
            events = [self._event(d, r) for d, r in out.detections]
        else:
            events = self._side_run(t0, y, u, out.detections)
        table = self._trace_frame(t0, out) if trace else pd.DataFrame()
        if not trace:
            self._pending = (self._pending[0][:0], self._pending[1][:0], self._pending[2][:0])
        return DiagnosisResult(
            events=events,
            trace=table,
            config=self.config,
            n_skipped=self._engine.n_skipped - skipped0,
            labels=tuple(self.bank.labels),
            threshold=self.detection_threshold,
        )

    def _trace_frame(self, t0: int, out) -> pd.DataFrame:
        labels = self.bank.labels
        ps, pz, pth = self._pending
        n_new = len(out.z)
        samples = np.concatenate((ps, np.arange(t0, t0 + n_new, dtype=np.int64)))
        z = np.concatenate((pz, out.z))
        thetas = np.concatenate((pth, out.theta))
        first = samples[0] if len(samples) else t0
        tmat = np.full((len(samples), len(labels)), np.nan)
        # out.t_rows[k] belongs to the window centred at sample t0 + k - m
        centre_rows = np.arange(n_new) + t0 - self.m - first
        ok = (centre_rows >= 0) & np.isfinite(out.t_rows).any(axis=1)
        tmat[centre_rows[ok]] = out.t_rows[ok]
        self._pending = (samples[-self.m :], z[-self.m :], thetas[-self.m :])
        first_ever = self._engine.first_ever
        thetas = thetas.copy()
        if first_ever < 0:
            thetas[:] = np.nan
        else:
            thetas[samples < first_ever] = np.nan
        abs_t = np.abs(tmat)
        has = np.isfinite(abs_t).any(axis=1)
        best_idx = np.argmax(np.where(np.isfinite(abs_t), abs_t, -1.0), axis=1)
        frame = {
            "sample": samples,
            "z": z,
            "max_abs_t": np.where(has, np.max(np.where(has[:, None], abs_t, 0.0), axis=1), np.nan),
            "best": pd.Series(
                np.where(has, np.array(labels, dtype=object)[best_idx], None), dtype=object
            ),
        }
        for j, name in enumerate(self.structure.param_names):
            frame[name] = thetas[:, j]
        for j, lab in enumerate(labels):
            frame[f"t:{lab}"] = tmat[:, j]
        return pd.DataFrame(frame)

    def process_run(self, run) -> DiagnosisResult:
        """Process a :class:`~arxfdi.io.timebase.RunData` (data on its sample grid, with gaps).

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
        base = self.n_samples - tb.n_grid  # grid index 0 is this diagnoser's sample `base`
        if tb.time_kind != "rows" or base:
            trace = trace[trace["sample"].isin(tb.grid_of_row + base)].copy()
            trace["sample"] = np.searchsorted(tb.grid_of_row + base, trace["sample"].to_numpy())
            if tb.time_values is not None:
                trace.insert(1, "time", tb.time_values[trace["sample"].to_numpy()])
            events = [map_event_to_rows(ev, tb, base) for ev in events]
        return DiagnosisResult(
            events=events,
            trace=trace.reset_index(drop=True),
            config=self.config,
            n_skipped=skipped - (tb.n_grid - len(tb.grid_of_row) - tb.filled),  # grid-only samples
            labels=tuple(self.bank.labels),
            threshold=self.detection_threshold,
        )

    # ------------------------------------------------ stochastic monitor (issue 19)
    # The variance, parameter and stuck tests of arxfdi.engine.monitor run beside the engine;
    # their events and the engine's share one id sequence (``_public_id``).  Nothing here runs
    # when no stochastic shape is configured.
    def _side_reset(self) -> None:
        self._engine_ids: dict[int, int] = {}  # engine's event number -> public id
        self._side_ids: dict[int, int] = {}  # monitor's event number -> public id
        if self._side is not None:
            self._side.reset()

    def _public_id(self, table: dict[int, int], key: int) -> int:
        if key < 0:  # paper mode: the engine does not number its events
            key = -1 - self._next_id
        if key not in table:
            table[key] = self._next_id
        return table[key]

    def _side_note(self, events: list[FaultEvent]) -> None:
        for ev in events:
            self._side.note_additive(ev)

    def _side_event(self, ev: SideEvent) -> FaultEvent:
        event_id = self._public_id(self._side_ids, ev.key)
        self._next_id = max(self._next_id, event_id + 1)
        magnitude = ev.magnitude
        if ev.shape == "stuck":  # the frozen value as measured: the operating point added back
            s = self.structure
            y0, u0 = self.offsets
            magnitude += y0 if ev.location == s.output else float(u0[s.input_index(ev.location)])
        return FaultEvent(
            id=event_id,
            output=self.structure.output,
            detected_at=ev.detected_at,
            occurred_at=ev.occurred_at,
            location=ev.location,
            shape=ev.shape,
            magnitude=magnitude,
            t_statistic=ev.t_statistic,
            reported_at=ev.reported_at,
            revision=ev.revision,
            candidates=ev.candidates,
            extra=dict(ev.extra),
        )

    def _side_step(self, y: float, u: np.ndarray, events: list[FaultEvent]) -> list[FaultEvent]:
        side = self._side.step(y, u, events)
        return [self._side_event(ev) for ev in side]

    def _side_run(self, t0: int, y: np.ndarray, u: np.ndarray, detections) -> list[FaultEvent]:
        """The monitor over the rows of a ``process`` call, as a loop of ``update`` gives it:
        at each sample the engine's events (numbered now, in time order), then the monitor's."""
        by_time: dict[int, list] = {}
        for det, r in detections:
            by_time.setdefault(r, []).append((det, r))
        out: list[FaultEvent] = []
        for k in range(len(y)):
            now = [self._event(d, r) for d, r in by_time.pop(t0 + k, [])]
            out.extend(now)
            out.extend(self._side_event(ev) for ev in self._side.step(float(y[k]), u[k], now))
        for pairs in by_time.values():  # none expected: every detection has a sample of the call
            out.extend(self._event(d, r) for d, r in pairs)
        return out

    def _side_state(self) -> dict[str, np.ndarray]:
        st = {f"side_{k}": v for k, v in self._side.state_dict().items()}
        st["side_ids"] = np.array(
            [[0, k, v] for k, v in self._engine_ids.items()]
            + [[1, k, v] for k, v in self._side_ids.items()],
            dtype=np.int64,
        ).reshape(-1, 3)
        return st

    def _side_load(self, st: dict[str, np.ndarray]) -> None:
        ident = getattr(self._engine, "ident", None)
        if self.config.identification.method == "kalman" and ident is not None:
            from arxfdi.engine.kalman import KalmanState

            self._engine.ident = KalmanState.wrap(
                ident, self.spec.ident0.options, st.get("kalman_recent"), st.get("kalman_block")
            )
        if self._side is None or "side_ints" not in st:
            return  # no monitor, or a checkpoint written before it existed
        self._side.load_state_dict({k[5:]: v for k, v in st.items() if k.startswith("side_")})
        for kind, k, v in st["side_ids"]:
            (self._engine_ids if kind == 0 else self._side_ids)[int(k)] = int(v)

    # ----------------------------------------------------------------- checkpoint
    def save(self, path: str | Path) -> None:
        """Checkpoint the full state to ``path`` (a NumPy ``.npz`` file, no pickle)."""
        with open(path, "wb") as fh:
            np.savez(fh, **self._checkpoint_arrays())

    def to_bytes(self) -> bytes:
        """The checkpoint of :meth:`save` as bytes (the same ``.npz`` content, no file)."""
        buf = io.BytesIO()
        np.savez(buf, **self._checkpoint_arrays())
        return buf.getvalue()

    def _checkpoint_arrays(self) -> dict[str, np.ndarray]:
        state = self._engine.state_dict()
        ps, pz, pth = self._pending
        state.update(
            format=np.array(CHECKPOINT_FORMAT),
            config=np.array(json.dumps(self.config.to_dict())),
            next_id=np.array(self._next_id),
            pending_s=ps,
            pending_z=pz,
            pending_theta=pth,
        )
        if self._side is not None:
            state.update(self._side_state())
        recent = getattr(getattr(self._engine, "ident", None), "recent", None)
        if recent is not None:  # method = "kalman": the regressor cleaning's last outputs
            state["kalman_recent"] = np.asarray(recent, float)
        block = getattr(getattr(self._engine, "ident", None), "block", None)
        if block is not None:  # method = "kalman": the robust start's rows so far
            state["kalman_block"] = np.asarray(block, float)
        return state

    @classmethod
    def load(cls, path: str | Path, *, engine: str = "auto") -> Diagnoser:
        """Restore a diagnoser saved with :meth:`save`; it continues exactly where it stopped."""
        return cls._from_arrays(read_checkpoint(path), str(path), engine)

    @classmethod
    def from_bytes(cls, data: bytes, *, engine: str = "auto") -> Diagnoser:
        """Restore a diagnoser from :meth:`to_bytes` (or a :meth:`save` file's content)."""
        try:
            with np.load(io.BytesIO(data), allow_pickle=False) as npz:
                st = {k: npz[k] for k in npz.files}
        except (ValueError, OSError) as exc:
            raise ConfigError(f"checkpoint bytes: not an arxfdi checkpoint ({exc})") from None
        return cls._from_arrays(st, "checkpoint bytes", engine)

    @classmethod
    def _from_arrays(cls, st: dict[str, np.ndarray], source: str, engine: str) -> Diagnoser:
        if "format" not in st or int(st["format"]) != CHECKPOINT_FORMAT:
            raise ConfigError(f"{source}: not an arxfdi checkpoint of format {CHECKPOINT_FORMAT}")
        diag = cls(load_config(json.loads(str(st["config"]))), engine=engine)
        diag._engine.load_state_dict(st)
        diag._next_id = int(st["next_id"])
        diag._pending = (
            st["pending_s"].astype(np.int64),
            st["pending_z"].astype(float),
            st["pending_theta"].astype(float).reshape(-1, diag.structure.n_params),
        )
        diag._side_load(st)
        return diag


def read_checkpoint(path: str | Path) -> dict[str, np.ndarray]:
    """The arrays of a checkpoint file (NumPy ``.npz``, no pickle), or a one-line error."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: checkpoint file not found")
    try:
        with np.load(path, allow_pickle=False) as npz:
            return {k: npz[k] for k in npz.files}
    except (ValueError, OSError) as exc:
        raise ConfigError(f"{path}: not an arxfdi checkpoint ({exc})") from None


def _make_default_engine(spec: EngineSpec, engine: str, dc, sigma1: float, noise=None):
    """The default mode's engine: compiled (:mod:`arxfdi.engine.default_kernel`) or readable;
    ``noise`` the residual's noise model (:mod:`arxfdi.engine.noise`)."""
    if engine not in ("auto", "reference", "kernel"):
        raise ConfigError(f"engine {engine!r} is unknown; allowed: ['auto', 'kernel', 'reference']")
    kwargs = {
        "rate_per_million": dc.false_alarms_per_million,
        "candidate_level": dc.candidate_level,
        "scale_memory": dc.scale_memory,
        "threshold": dc.threshold,
        "sigma1": sigma1,
        "noise": noise,
    }
    if engine in ("auto", "kernel"):
        try:
            from arxfdi.engine.default_kernel import DefaultKernelEngine, supports_default
        except ImportError:
            if engine == "kernel":
                raise ConfigError(
                    "the compiled kernel does not support [detection] mode = 'default' yet"
                ) from None
        else:
            if supports_default(spec):
                return DefaultKernelEngine(spec, **kwargs)
            if engine == "kernel":
                raise ConfigError(_kernel_refusal(spec))
    return DefaultEngine(spec, **kwargs)


def _make_engine(spec: EngineSpec, engine: str):
    """The per-sample engine: ``reference``, ``kernel`` or ``auto``."""
    if engine not in ("auto", "reference", "kernel"):
        raise ConfigError(f"engine {engine!r} is unknown; allowed: ['auto', 'kernel', 'reference']")
    if engine in ("auto", "kernel"):
        try:
            from arxfdi.engine.paper_kernel import KernelEngine, supports
        except ImportError:
            if engine == "kernel":
                raise ConfigError(
                    "the compiled kernel is not available (arxfdi.engine.paper_kernel)"
                ) from None
        else:
            if supports(spec):
                return KernelEngine(spec)
            if engine == "kernel":
                raise ConfigError(_kernel_refusal(spec))
    return ReferenceEngine(spec)


def _kernel_refusal(spec: EngineSpec) -> str:
    """Why ``engine = "kernel"`` cannot run ``spec`` (the compiled engines' ``supports``)."""
    if spec.method not in ("robust", "rls", "fixed"):
        why = (
            f"[identification] method = {spec.method!r} (the kernels run 'robust', 'rls' "
            "and 'fixed')"
        )
    elif not 0.0 < spec.forgetting <= 1.0:
        why = f"[identification] forgetting = {spec.forgetting!r} (the kernels need 0 < it <= 1)"
    elif spec.m < 1:
        why = f"a window of m = {spec.m} (the kernels need m >= 1)"
    else:
        why = "a fault bank without signatures"
    return f"the compiled kernel does not support {why}; use engine='auto' or 'reference'"


# ------------------------------------------------------------ issue 19: stochastic faults
def _additive_shapes(config: Config, custom: dict) -> list[str]:
    """The shapes of ``[faults] shapes`` the additive engine tests (the others are the
    monitor's); a custom shape may not take a stochastic shape's name."""
    clash = sorted(set(custom) & set(STOCHASTIC_SHAPES))
    if clash:
        raise ConfigError(f"custom shape name(s) {clash} clash with stochastic shapes")
    names = [n for n in config.faults.shapes if n not in STOCHASTIC_SHAPES]
    if not names and len(names) != len(config.faults.shapes):
        raise ConfigError(
            "[faults] shapes needs at least one additive shape (outlier, step, drift or custom) "
            f"beside {sorted(set(config.faults.shapes))}"
        )
    return names


def _with_kalman(ic, state, na: int):
    """The identification's initial state: ``state``, or for ``method = "kalman"`` the Kalman
    state built from it (:func:`arxfdi.engine.kalman.init_kalman`; ``na`` output lags lead the
    regressor, cleaned of flagged outputs)."""
    if ic.method != "kalman":
        return state
    from arxfdi.engine.kalman import KalmanOptions, init_kalman, start_samples

    kc = ic.kalman
    if ic.forgetting != 1.0:
        raise ConfigError(
            "[identification] forgetting applies to robust and rls; method = 'kalman' follows "
            "changes through [identification.kalman] process_noise"
        )
    if kc is None:
        from arxfdi.io.config import KalmanConfig

        kc = KalmanConfig()
    q = kc.process_noise if isinstance(kc.process_noise, list) else [kc.process_noise]
    # no commissioned theta: the robust start on the first samples (arxfdi.engine.kalman)
    start = start_samples(state.theta.size) if ic.theta is None else 0
    opts = KalmanOptions(tuple(float(x) for x in q), kc.dof, kc.robust, kc.noise_forgetting,
                         kc.prior_strength, kc.iterations, int(na), start)  # fmt: skip
    return init_kalman(state, opts)


def _make_monitor(config: Config, structure: ARXStructure, shapes, theta0):
    """The :class:`~arxfdi.engine.monitor.StochasticMonitor` of the configuration, or None."""
    wanted = tuple(n for n in STOCHASTIC_SHAPES if n in config.faults.shapes)
    sc = config.stochastic
    if not wanted:
        if sc is not None:
            raise ConfigError(
                "[stochastic] is configured but [faults] shapes has none of "
                f"{list(STOCHASTIC_SHAPES)}"
            )
        return None  # nothing of the stochastic tests is imported or built
    from arxfdi.engine import parameter as par
    from arxfdi.engine import variance as var
    from arxfdi.engine.monitor import MonitorSpec
    from arxfdi.io.config import StochasticConfig
    from arxfdi.model.faults import NOISE

    sc = sc or StochasticConfig()
    signals = [structure.output, *structure.input_names]
    vl = sc.variance.locations if sc.variance.locations is not None else [NOISE, *signals]
    bad = [x for x in vl if x not in [NOISE, *signals]]
    if bad:
        raise ConfigError(
            f"unknown [stochastic.variance] location(s) {bad}; allowed: {[NOISE, *signals]}"
        )
    pl = sc.parameter.locations
    pl = par.default_locations(structure) if pl is None else pl
    if any(x in config.faults.shapes for x in ("parameter", "parameter_drift")):
        par.check_locations(structure, list(pl))
        unknown = sorted(set(sc.parameter.changes) - set(pl))
        if unknown:
            raise ConfigError(
                f"[stochastic.parameter] changes names {unknown}, not among the locations {pl}"
            )
    sl = sc.stuck.locations if sc.stuck.locations is not None else signals
    bad = [x for x in sl if x not in signals]
    if bad:
        raise ConfigError(f"unknown [stochastic.stuck] location(s) {bad}; allowed: {signals}")
    dc, ic = config.detection, config.identification
    rate = sc.false_alarms_per_million or dc.false_alarms_per_million
    spec = MonitorSpec(
        structure=structure,
        shapes=wanted,
        m=dc.half_window,
        commission=sc.commission,
        recommission=sc.recommission or max(20, sc.commission // 5),
        rate=rate * 1e-6,
        memory=sc.memory,
        candidate_level=dc.candidate_level,
        theta_fixed=theta0 if ic.method == "fixed" else None,
        scale=sc.scale,
        variance_locations=tuple(vl),
        ratios=tuple(sc.variance.ratios) if sc.variance.ratios else var.default_ratios(),
        clip=sc.variance.clip,
        parameter_locations=tuple(pl),
        information=tuple(sc.parameter.information),
        changes=tuple(sorted(sc.parameter.changes.items())),
        stuck_locations=tuple(sl),
        additive_shapes=tuple(shapes),
    )
    return StochasticMonitor(spec)
