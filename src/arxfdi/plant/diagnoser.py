"""The plant diagnoser: one MISO diagnoser per subsystem and the fused per-sample scan.

Configuration: :mod:`arxfdi.plant.config`; data files: :mod:`arxfdi.plant.data`.

:class:`PlantDiagnoser` runs one :class:`arxfdi.Diagnoser` per subsystem on the shared samples and
the fusion step of :mod:`arxfdi.plant.fusion` on their residuals.  Its streaming contract is that of
the single diagnoser: ``update(sample) -> list[FusedEvent]``, ``process(data) -> PlantResult`` equal
to a loop of ``update``, ``save``/``load`` checkpoints that continue exactly.  Without ``[data]
time`` rows are samples; with it :func:`load_plant_data` places the rows on the regular sample grid
by the policy of docs/data.md (:func:`arxfdi.io.timebase.build_timebase`: period, missing samples,
interpolation, gaps that start a new segment) and :meth:`PlantDiagnoser.process_run` runs it,
mapping events and trace back to data rows with ``*_time`` keys.  Non-finite values are skipped as
the single diagnoser skips them.
"""

from __future__ import annotations

import json
import math
import tempfile
import types
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from itertools import pairwise
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from arxfdi.diagnoser import Diagnoser, FaultEvent, read_checkpoint
from arxfdi.engine.monitor import STOCHASTIC_SHAPES
from arxfdi.engine.noise import noise_law
from arxfdi.errors import ConfigError, ShapeError
from arxfdi.io.data import signals_from_frame
from arxfdi.io.timebase import RunData, map_event_to_rows
from arxfdi.model.faults import (
    BUILTIN_SHAPES,
    NOISE,
    FaultShape,
    location_polynomial,
    resolve_shapes,
)
from arxfdi.plant.config import PlantConfig, fusion_warmup, load_plant_config
from arxfdi.plant.fusion import (
    CandidateMap,
    FusedEvent,
    NoiseScale,
    PolyMap,
    candidate_set,
    fusion_threshold,
    joint_fit,
    local_signatures,
    shape_matrix,
    whitened_polynomial,
)

__all__ = ["PlantDiagnoser", "PlantResult"]

CHECKPOINT_FORMAT = 2


# ---------------------------------------------------------------------- results
@dataclass
class PlantResult:
    """Fused events, the per-sample trace and the per-subsystem (paper procedure) events."""

    events: list[FusedEvent]
    trace: pd.DataFrame
    subsystem_events: list[FaultEvent]
    config: PlantConfig
    threshold: float
    n_samples: int = 0

    def to_frame(self) -> pd.DataFrame:
        cols = ["id", "revision", "location", "kind", "shape", "detected_at", "occurred_at",
                "magnitude", "unit", "t_statistic", "reported_at", "other_signals"]  # fmt: skip
        rows = []
        for e in self.events:
            d = e.to_dict()
            d["other_signals"] = ", ".join(d["other_signals"])
            rows.append({k: d[k] for k in cols})
        return pd.DataFrame(rows, columns=cols)


# ---------------------------------------------------------------------- accommodation
def _shape_value(shape: FaultShape, j: int, cache: dict[str, np.ndarray]) -> float:
    """``r(j)``: the impulse response of ``P_D`` at lag ``j`` (0 for ``j < 0``)."""
    if j < 0:
        return 0.0
    if shape.name in BUILTIN_SHAPES and BUILTIN_SHAPES[shape.name] == shape:
        if shape.name == "outlier":
            return 1.0 if j == 0 else 0.0
        if shape.name == "step":
            return 1.0
        return float(j + 1)  # drift
    r = cache.get(shape.name)
    if r is None or r.size <= j:
        r = shape.response(max(2 * (j + 1), 64))
        cache[shape.name] = r
    return float(r[j])


@dataclass
class _Component:
    """An accommodated persistent fault ``f(t) = omega r(t - tau)`` on candidate ``loc``.

    Its magnitude is not stored here: every active component is one column of the **joint**
    least-squares fit of the plant diagnoser (``_M``, ``_N``; module notes of
    :mod:`arxfdi.plant.fusion`, "Accommodation").  ``polys[k]`` are the coefficients of ``P_L`` in
    subsystem ``k`` (frozen at the isolation), ``app`` the magnitudes removed from the data at
    the last ``n_taps`` samples (newest last; 0 before ``t_r`` and after a withdrawal), needed to
    add the applied correction back to the fed residuals.  ``fault_id`` links the components of
    one reported fault (a later detection of the same signal and shape adds a component at its
    own onset).
    """

    fault_id: int
    loc: int
    shape: int
    tau: int
    t_r: int  # first sample fed with corrected data
    omega_reported: float
    polys: dict[int, list[float]] = field(default_factory=dict)  # k -> P_L coefficients
    app: list[float] = field(default_factory=list)  # omega_app(t - n + 1 .. t), newest last
    active: bool = True

    def to_json(self) -> dict[str, Any]:
        d = dict(self.__dict__)
        d["polys"] = {str(k): v for k, v in self.polys.items()}
        return d

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> _Component:
        d = dict(d)
        d["polys"] = {int(k): [float(x) for x in v] for k, v in d["polys"].items()}
        return cls(**d)


# ---------------------------------------------------------------------- compiled fusion
class _CompiledFusion:
    """The per-sample fusion of a plant through :mod:`arxfdi.plant.fusion_kernel`.

    Holds the stacked constants of the compiled scan (rows = local locations of every
    subsystem, module notes of :mod:`arxfdi.plant.fusion_kernel`) and its work arrays; the
    state stays in the :class:`PlantDiagnoser` (checkpoints are those of the reference path).
    A copy (``copy.deepcopy`` of a plant diagnoser, to fork a run) shares the kernel module.
    """

    def __init__(self, diag: PlantDiagnoser, kernel: types.ModuleType):
        self._kernel = kernel
        off = [sl.start for sl in diag._theta_slices]
        n_taps = diag._S.shape[1]
        P0, pos, idx, sign, row_sub, row_loc = [], [], [], [], [], []
        row = 0
        for k, pm in enumerate(diag._pmaps):
            P0.append(pm.P0)
            pos.append(pm.pos + row * n_taps)
            idx.append(pm.idx + off[k])
            sign.append(pm.sign)
            n_rows = pm.P0.shape[0]
            row_sub += [k] * n_rows
            row_loc += [int(v) for v in diag.cmap.local_index[k]]
            row += n_rows
        lmax = max(diag.spans)
        self.P0 = np.ascontiguousarray(np.concatenate(P0).reshape(row, n_taps))
        self.pos = np.concatenate(pos).astype(np.int64)
        self.idx = np.concatenate(idx).astype(np.int64)
        self.sign = np.concatenate(sign).astype(float)
        self.row_sub = np.array(row_sub, dtype=np.int64)
        self.row_loc = np.array(row_loc, dtype=np.int64)
        self.n_loc = diag.cmap.n_locations
        self.S = np.ascontiguousarray(diag._S[:, :, :lmax])
        self.spans = np.array(diag.spans, dtype=np.int64)
        self.span_mask = np.ascontiguousarray(diag._span_mask)
        self.P = np.empty_like(self.P0)
        self.gram, self.gmax = kernel.gram_matrices(self.S, self.spans)

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_kernel"] = self._kernel.__name__  # a module cannot be copied or pickled
        return state

    def __setstate__(self, state: dict) -> None:
        import importlib

        self.__dict__.update(state)
        self._kernel = importlib.import_module(state["_kernel"])

    def scan(
        self, diag: PlantDiagnoser, t: int, sig: np.ndarray, theta_all: np.ndarray
    ) -> tuple[float, int, int]:
        """:meth:`PlantDiagnoser._scan` with the signatures of the latest parameters
        (``theta_all``: every subsystem's ``theta(t)``, concatenated in subsystem order)."""
        best, c, tau = self._kernel.fusion_scan(
            theta_all, self.P0, self.pos, self.idx, self.sign, self.P, self.S, self.gram,
            self.gmax, self.row_sub, self.row_loc, self.n_loc, diag._zu, diag._C, diag._omega,
            diag._Minv, sig * sig, self.spans, self.span_mask, diag._factors, t,
        )  # fmt: skip
        return float(best), int(c), int(tau)


def _compiled_fusion(diag: PlantDiagnoser, engine: str) -> _CompiledFusion | None:
    """The compiled fusion for ``engine`` ``"auto"`` (when numba is there) or ``"kernel"``;
    ``None`` (the NumPy reference, :meth:`PlantDiagnoser._scan`) for ``"reference"``."""
    if engine == "reference":
        return None
    try:
        from arxfdi.plant import fusion_kernel as kernel_fusion
    except ImportError:
        if engine == "kernel":
            raise ConfigError(
                "the compiled fusion is not available (arxfdi.plant.fusion_kernel needs numba)"
            ) from None
        return None
    return _CompiledFusion(diag, kernel_fusion)


# ---------------------------------------------------------------------- diagnoser
class PlantDiagnoser:
    """On-line diagnosis of a MIMO plant: one :class:`arxfdi.Diagnoser` per subsystem + fusion.

    ``update(sample)`` takes one sample: a mapping ``{signal: value}`` with every signal, or a
    vector in the order :attr:`signals` (the config's ``signals``, or first appearance); it
    returns the fused events completed by that sample.  ``process(data)`` takes a DataFrame with
    the signal columns (or an array ``(n, n_signals)``) and equals a loop of ``update``.
    """

    def __init__(
        self, config: PlantConfig | Mapping[str, Any] | str | Path, *, engine: str = "auto"
    ) -> None:
        if not isinstance(config, PlantConfig):  # a mapping or a TOML path, as from_config
            config = load_plant_config(config)
        self.config = config
        self.engine = engine
        self.signals: tuple[str, ...] = tuple(config.signal_order)
        self.units = dict(config.units)
        sub_cfgs = config.subsystem_configs()
        self.names = tuple(s.label for s in config.subsystems)
        self._sub_configs = sub_cfgs
        self.subsystems = []
        for name, c in zip(self.names, sub_cfgs, strict=True):
            sto = sorted(set(c.faults.shapes) & set(STOCHASTIC_SHAPES))
            if sto or c.stochastic is not None:
                raise ConfigError(
                    f"subsystem {name!r}: the stochastic shapes {sto or list(STOCHASTIC_SHAPES)} "
                    "and [stochastic] are tested per subsystem (arxfdi.Diagnoser), not in a "
                    "plant's fused scan (docs/stochastic.md)"
                )
            try:
                self.subsystems.append(Diagnoser(c, engine=engine))
            except ConfigError as exc:
                raise ConfigError(f"subsystem {name!r}: {exc}") from None
        pos = {s: i for i, s in enumerate(self.signals)}
        self._cols = [
            (pos[d.structure.output], np.array([pos[n] for n in d.structure.input_names], int))
            for d in self.subsystems
        ]
        fc = config.fusion
        self.m = config.detection.half_window
        m = self.m
        self.spans = tuple(sorted(set(fc.spans))) if fc.spans else (m + 1, 2 * m + 1, 4 * m + 1)
        self.isolation_span = fc.isolation_span or max(1, max(self.spans) - m)
        if m + self.isolation_span < max(self.spans):
            raise ConfigError(
                f"[fusion] isolation_span = {self.isolation_span} is too short: the common span "
                f"must reach the longest scan span, isolation_span >= {max(self.spans) - m}"
            )
        self.max_isolation_span = fc.max_isolation_span or self.isolation_span + max(self.spans)
        if self.max_isolation_span < self.isolation_span:
            raise ConfigError(
                f"[fusion] max_isolation_span = {self.max_isolation_span} is shorter than "
                f"isolation_span = {self.isolation_span}"
            )
        self._span_len = 2 * m + self.max_isolation_span
        self._buf_len = max(self._span_len, max(self.spans))
        # candidate locations and shapes
        shapes: list[FaultShape] = []
        custom: dict[str, FaultShape] = {}
        for c in sub_cfgs:
            for nm, s in c.faults.custom.items():
                shp = FaultShape.rational(nm, s.num, s.den)
                if nm in custom and custom[nm] != shp:
                    raise ConfigError(
                        f"custom shape {nm!r} is defined differently in two subsystems"
                    )
                custom[nm] = shp
            for shp in resolve_shapes(c.faults.shapes, custom):
                if shp.name not in [x.name for x in shapes]:
                    shapes.append(shp)
        signal_locs: list[str] = []
        noise_subs: list[int] = []
        for k, d in enumerate(self.subsystems):
            if NOISE in d.bank.locations:
                noise_subs.append(k)
            for loc in d.bank.locations:
                if loc != NOISE and loc not in signal_locs:
                    signal_locs.append(loc)
        signal_locs.sort(key=lambda s: pos[s])
        self.cmap = CandidateMap.build(
            [d.structure for d in self.subsystems], self.names, signal_locs, noise_subs, shapes
        )
        # the noise law of every subsystem ([subsystems.noise] ar, dof; fusion notes, *Noise
        # law*): the fusion runs on whitened residuals w_k = C_k(q) z_k and C_k P_L signatures
        self._laws = [noise_law(c.noise) for c in sub_cfgs]
        self._whiten = [law.whitening if law is not None and law.ar else None for law in self._laws]
        self._n_white = max((w.size - 1 for w in self._whiten if w is not None), default=0)
        n_taps = self._n_white + max(
            max([d.structure.na + 1, *(sp.max_lag + 1 for sp in d.structure.inputs)])
            for d in self.subsystems
        )
        self._S = shape_matrix(shapes, n_taps, self._buf_len)
        self._pmaps = [
            PolyMap.build(d.structure, self.cmap.local_locations[k], n_taps, self._whiten[k])
            for k, d in enumerate(self.subsystems)
        ]
        self._agg = []  # (n_locations, n_local_k): sums local fits into candidate locations
        for k in range(len(self.subsystems)):
            M = np.zeros((self.cmap.n_locations, self.cmap.local_index[k].size))
            M[self.cmap.local_index[k], np.arange(self.cmap.local_index[k].size)] = 1.0
            self._agg.append(M)
        # A shape with a finite impulse response whose signatures fit in the shortest span
        # (the outlier) gives the same chi for an onset at every span: scan it once.
        self._shape_spans = []
        for shp in shapes:
            support = len(shp.num) + n_taps - 1 if len(shp.den) == 1 else None
            if support is not None and support <= min(self.spans):
                self._shape_spans.append(np.array([ell == min(self.spans) for ell in self.spans]))
            else:
                self._shape_spans.append(np.ones(len(self.spans), dtype=bool))
        self._span_mask = np.array(self._shape_spans).T  # (n_spans, n_shapes)
        n_tests = self.cmap.n_locations * int(self._span_mask.sum())
        derived = fusion_threshold(fc.false_alarms_per_million, len(self.subsystems), n_tests)
        self.threshold = float(fc.threshold) if fc.threshold is not None else derived
        self.level = fc.level
        #: commissioned subsystems ([noise] samples > 0) start their fusion noise scale from the
        #: training data; the warm-up follows from what is known (plant.config.fusion_warmup)
        #: (of the whitened residual: var(w) = var(z) / sum psi_j^2)
        self._scale_seed = [
            (c.noise.scale**2 / (law.psi2() if law is not None else 1.0), c.noise.samples)
            if c.noise.samples > 0
            else None
            for c, law in zip(sub_cfgs, self._laws, strict=True)
        ]
        self.fusion_warmup = (
            int(fc.warmup)
            if fc.warmup is not None
            else fusion_warmup(
                self.threshold, commissioned=all(x is not None for x in self._scale_seed)
            )
        )
        #: a fault is withdrawn when its prequential evidence falls to -h^2
        self._withdraw_crit = self.threshold**2
        self._scale_start = [d.structure.max_lag + d.warmup for d in self.subsystems]
        self._shape_cache: dict[str, np.ndarray] = {}
        self._labels = self.cmap.labels
        off = np.cumsum([0] + [d.structure.n_params for d in self.subsystems])
        self._theta_slices = [slice(int(a), int(b)) for a, b in pairwise(off)]
        self._factors = self._tail_factors(derived)
        self._fused = _compiled_fusion(self, engine)
        self.reset()

    def _tail_factors(self, c: float) -> np.ndarray:
        """``f[span, loc, d]``: the fused statistic's tail factors under the subsystems' noise
        laws (fusion notes, *Noise law*), from the configured ``theta`` at the Gaussian
        threshold ``c`` of the false-alarm target; all ones when no subsystem has tails."""
        n_loc, n_d = self.cmap.n_locations, self.cmap.n_shapes
        out = np.ones((len(self.spans), n_loc, n_d))
        if all(law is None or law.dof is None for law in self._laws):
            return out
        from arxfdi.engine.noise import mixed_tail_factor, student_robust_scale

        lmax = max(self.spans)
        S = self._S[:, :, :lmax]
        G = []
        for k, d in enumerate(self.subsystems):
            theta = np.asarray(d.spec.ident0.theta, float)
            G.append(local_signatures(d.structure, theta, self.cmap.local_locations[k], S,
                                      self._whiten[k]))  # fmt: skip
        scale = [math.sqrt(seed[0]) if seed is not None else 1.0 for seed in self._scale_seed]
        rho = [
            1.0 if law is None or law.dof is None else 1.0 / student_robust_scale(law.dof)
            for law in self._laws
        ]
        nu = [None if law is None else law.dof for law in self._laws]
        for si, ell in enumerate(self.spans):
            for li, cand in enumerate(self.cmap.locations):
                for d in range(n_d):
                    if not self._span_mask[si, d]:
                        continue
                    parts, tot = [], 0.0
                    for k, _local in cand.entries:
                        j = int(np.flatnonzero(self.cmap.local_index[k] == li)[0])
                        a2 = (G[k][j, d, :ell] / scale[k]) ** 2
                        parts.append((a2, rho[k], nu[k]))
                        tot += float(a2.sum())
                    if tot > 0:
                        parts = [(a2 / tot, r, n) for a2, r, n in parts]
                        out[si, li, d] = mixed_tail_factor(parts, c)
        return out

    # ------------------------------------------------------------------ building
    @classmethod
    def from_config(
        cls, source: str | Path | Mapping[str, Any] | PlantConfig, *, engine: str = "auto"
    ) -> PlantDiagnoser:
        """Build from a TOML path, a mapping or a :class:`PlantConfig`.

        ``engine`` is passed to every :class:`arxfdi.Diagnoser` (same results for all) and
        selects the fusion step's per-sample scan: compiled (:mod:`arxfdi.plant.fusion_kernel`) for
        ``"auto"`` (when numba is installed) and ``"kernel"``, the NumPy reference
        (:meth:`_scan`) for ``"reference"``; the same results to rounding
        (``tests/test_kernel_fusion.py``).
        """
        return cls(load_plant_config(source), engine=engine)

    def reset(self) -> None:
        """Back to the configured initial state (every subsystem too)."""
        for d in self.subsystems:
            d.reset()
        K = len(self.subsystems)
        self._t = 0
        self._z = np.full((K, self._buf_len), np.nan)
        #: the last raw residuals of every subsystem, oldest first (the whitening's memory)
        self._zraw = np.full((K, self._n_white), np.nan)
        self._excl = np.zeros(self._buf_len, dtype=bool)
        W = self.config.fusion.noise_window
        self._scales = [
            NoiseScale(W) if seed is None else NoiseScale(W, var=seed[0], count=seed[1])
            for seed in self._scale_seed
        ]
        self._open = False
        self._alarmed = True  # the open detection's alarm was raised (revision 0, pending)
        self._tau_d = -1
        self._t_d = -1
        self._close_at = -1
        self._close_max = -1
        self._next_id = 0
        self._components: list[_Component] = []  # active, in the order of the joint fit
        self._retired: list[_Component] = []  # withdrawn, until their corrections leave
        self._faults: dict[int, dict[str, Any]] = {}  # fault id -> first event, revision
        self._M = np.zeros((0, 0))  # joint normal equations of the active components
        self._N = np.zeros(0)
        self._omega = np.zeros(0)
        self._omega_var = np.zeros(0)
        self._zu = np.full((K, self._buf_len), np.nan)  # residuals, corrections added back
        self._C = np.zeros((0, K, self._buf_len))  # g_ck(t) of the active components
        self._Minv = np.zeros((0, 0))
        self.last_row: dict[str, Any] | None = None
        self.last_subsystem_events: list[FaultEvent] = []

    # ------------------------------------------------------------------ read-only
    @property
    def n_samples(self) -> int:
        return self._t

    @property
    def sigmas(self) -> np.ndarray:
        """Current noise-scale estimates ``sigma_k`` (NaN before the first update)."""
        return np.sqrt(np.array([s.var if s.count else math.nan for s in self._scales]))

    @property
    def scanning(self) -> bool:
        """True once every subsystem's noise scale has had :attr:`fusion_warmup` updates."""
        return all(s.count >= self.fusion_warmup for s in self._scales)

    def __repr__(self) -> str:
        return (
            f"PlantDiagnoser(name={self.config.name!r}, subsystems={list(self.names)}, "
            f"signals={len(self.signals)}, candidates={self.cmap.size}, "
            f"threshold={self.threshold:.3f}, samples={self._t})"
        )

    # ------------------------------------------------------------------ samples
    def _vector(self, sample: Mapping[str, float] | Sequence[float] | np.ndarray) -> np.ndarray:
        if isinstance(sample, Mapping):
            missing = [s for s in self.signals if s not in sample]
            if missing:
                raise ShapeError(f"sample lacks signal(s) {missing}; signals: {list(self.signals)}")
            extra = sorted(set(sample) - set(self.signals))
            if extra:
                raise ShapeError(
                    f"sample has unknown signal(s) {extra}; signals: {list(self.signals)}"
                )
            return np.array([float(sample[s]) for s in self.signals])
        x = np.asarray(sample, dtype=float).reshape(-1)
        if x.size != len(self.signals):
            raise ShapeError(
                f"sample has {x.size} value(s), expected {len(self.signals)} in the order "
                f"{list(self.signals)}"
            )
        return x

    def _signal_correction(self, t: int) -> np.ndarray:
        """Magnitudes removed from the data at ``t``; records ``omega_app(t)`` per component."""
        corr = np.zeros(len(self.signals))
        pos = {s: i for i, s in enumerate(self.signals)}
        n_keep = self._S.shape[1]
        for j, c in enumerate(self._components):
            cand = self.cmap.locations[c.loc]
            w = float(self._omega[j]) if (cand.kind != "equation" and t >= c.t_r) else 0.0
            c.app = [*c.app, w][-n_keep:]
            if w:
                r = _shape_value(self.cmap.shapes[c.shape], t - c.tau, self._shape_cache)
                corr[pos[cand.label]] += w * r
        for c in self._retired:
            c.app = [*c.app, 0.0][-n_keep:]
        self._retired = [c for c in self._retired if any(c.app)]
        return corr

    def _component_terms(self, c: _Component, t: int) -> tuple[dict[int, float], dict[int, float]]:
        """``g_k(t) = sum_l p_l r(t - l - tau)`` and the applied correction's share in ``z_k(t)``,
        ``back_k(t) = sum_l p_l omega_app(t - l) r(t - l - tau)``, for every subsystem ``k``."""
        shape = self.cmap.shapes[c.shape]
        n_app = len(c.app)
        g: dict[int, float] = {}
        back: dict[int, float] = {}
        for k, p in c.polys.items():
            gk = bk = 0.0
            for lag, coef in enumerate(p):
                if coef == 0.0:
                    continue
                r = _shape_value(shape, t - lag - c.tau, self._shape_cache)
                gk += coef * r
                if lag < n_app:
                    bk += coef * c.app[n_app - 1 - lag] * r
            g[k] = gk
            back[k] = bk
        return g, back

    def _component_span(self, c: _Component, t0: int, t1: int) -> np.ndarray:
        """``g_k(t)`` of component ``c`` for ``t = t0 .. t1``, shape ``(K, t1 - t0 + 1)``."""
        out = np.zeros((len(self.subsystems), t1 - t0 + 1))
        for i, tp in enumerate(range(t0, t1 + 1)):
            if tp < c.tau:
                continue
            g, _ = self._component_terms(c, tp)
            for k, v in g.items():
                out[k, i] = v
        return out

    def _solve(self) -> None:
        """``omega = M^-1 N`` and ``var(omega_c) = (M^-1)_cc`` of the joint fit."""
        n = self._N.size
        if n == 0:
            self._omega = np.zeros(0)
            self._omega_var = np.zeros(0)
            self._Minv = np.zeros((0, 0))
            return
        try:
            Minv = np.linalg.inv(self._M)
        except np.linalg.LinAlgError:
            Minv = np.linalg.pinv(self._M)
        self._Minv = Minv
        self._omega = Minv @ self._N
        self._omega_var = np.diag(Minv).copy()

    def _fault_magnitude(self, fault_id: int) -> float:
        """The summed magnitude of the fault's components of its first shape."""
        shape = self._faults[fault_id]["event"]["shape"]
        return float(
            sum(
                self._omega[j]
                for j, c in enumerate(self._components)
                if c.fault_id == fault_id and self.cmap.shapes[c.shape].name == shape
            )
        )

    def _fault_components(self, fault_id: int) -> list[dict[str, Any]]:
        return [
            {
                "shape": self.cmap.shapes[c.shape].name,
                "onset": c.tau,
                "magnitude": float(self._omega[j]),
                "std": float(np.sqrt(self._omega_var[j])),
            }
            for j, c in enumerate(self._components)
            if c.fault_id == fault_id
        ]

    def _fault_event(self, fault_id: int, t: int, **changes: Any) -> FusedEvent:
        """The next revision of fault ``fault_id`` (same id, ``revision + 1``)."""
        f = self._faults[fault_id]
        f["revision"] += 1
        ev = dict(f["event"])
        ev.update(revision=f["revision"], magnitude=self._fault_magnitude(fault_id), reported_at=t)
        ev["components"] = self._fault_components(fault_id)
        ev["evidence"] = float(f["evidence"])
        ev.update(changes)
        return FusedEvent.from_dict(ev)

    def _withdraw(self, j: int) -> None:
        c = self._components.pop(j)
        c.active = False
        keep = np.arange(self._N.size) != j
        self._M = self._M[np.ix_(keep, keep)]
        self._N = self._N[keep]
        self._C = self._C[keep]
        self._retired.append(c)
        self._solve()

    def _reestimate(self, z: np.ndarray, t: int) -> tuple[list[FusedEvent], np.ndarray]:
        """Joint recursive re-estimation with ``z_fed(t)``; ``z`` becomes ``z_acc``.

        Returns the revision / withdrawal events and ``z_u(t)``, the residual with every applied
        correction added back (module notes of :mod:`arxfdi.plant.fusion`, "Accommodation").
        """
        K = z.size
        n = len(self._components)
        G = np.zeros((n, K))
        back = np.zeros(K)
        for c in [*self._components, *self._retired]:
            g, b = self._component_terms(c, t)
            for k, v in b.items():
                back[k] += v
            if c.active:
                j = self._components.index(c)
                for k, v in g.items():
                    G[j, k] = v
        rows = {id(c): G[j] for j, c in enumerate(self._components)}
        zu = z + back
        sig2 = self.sigmas**2
        ok = np.isfinite(zu) & np.isfinite(sig2) & (sig2 > 0)
        w = np.where(ok, 1.0 / np.where(ok, sig2, 1.0), 0.0)
        if n:
            # prequential evidence of every fault: its correction predicted with the
            # magnitudes of t - 1, against no correction, on the samples after its isolation
            u = {}
            for j, c in enumerate(self._components):
                if t >= c.t_r:
                    u[c.fault_id] = u.get(c.fault_id, 0.0) + self._omega[j] * G[j]
            if u:
                pred = sum(u.values())
                zz = np.where(ok, zu, 0.0)
                for fid, uf in u.items():
                    zo = zz - (pred - uf)
                    self._faults[fid]["evidence"] += float(np.sum(w * (2.0 * zo * uf - uf * uf)))
            Gw = G * w
            self._M = self._M + Gw @ G.T
            self._N = self._N + Gw @ np.where(ok, zu, 0.0)
            self._solve()
        out: list[FusedEvent] = []
        if n:
            # withdrawal: a fault whose accommodation has made the residuals worse than no
            # accommodation, out of sample, by as much evidence as a detection needs (h^2)
            for fid in dict.fromkeys(c.fault_id for c in self._components):
                if self._faults[fid]["evidence"] <= -self._withdraw_crit:
                    comps = self._fault_components(fid)
                    for j in reversed(range(len(self._components))):
                        if self._components[j].fault_id == fid:
                            self._withdraw(j)
                    out.append(
                        self._fault_event(
                            fid, t, status="withdrawn", magnitude=0.0, components=comps
                        )
                    )
            for j, c in enumerate(self._components):
                if self._open:  # revisions wait for the open isolation
                    break
                sd = np.sqrt(self._omega_var[j])
                if abs(self._omega[j] - c.omega_reported) >= self.threshold * sd:
                    c.omega_reported = float(self._omega[j])
                    out.append(self._fault_event(c.fault_id, t))
        acc = np.zeros(K)
        for j, c in enumerate(self._components):
            acc += self._omega[j] * rows[id(c)]
        z[:] = zu - acc
        self._g_now = np.array([rows[id(c)] for c in self._components]).reshape(-1, K)
        return out, zu

    def update(
        self, sample: Mapping[str, float] | Sequence[float] | np.ndarray
    ) -> list[FusedEvent]:
        """Take one sample of every signal; return the fused events completed by it."""
        x = self._vector(sample)
        t = self._t
        if self._components or self._retired:
            x = x - self._signal_correction(t)
            x[~np.isfinite(x)] = np.nan
        K = len(self.subsystems)
        sub_events: list[FaultEvent] = []
        z, theta_all, paper_t = self._step_subsystems(x, sub_events)
        if self._n_white:
            z = self._whitened(z)
        thetas = [theta_all[sl] for sl in self._theta_slices]
        self.last_subsystem_events = sub_events
        events: list[FusedEvent] = []
        zu = z.copy()
        if self._components or self._retired:
            events, zu = self._reestimate(z, t)
        # noise scales: the residual leaving the buffer (sample t - buf_len), unless excluded
        old_t = t - self._buf_len
        if not self._excl[0]:
            for k in range(K):
                if old_t >= self._scale_start[k]:
                    self._scales[k].update(self._z[k, 0])
        self._z[:, :-1] = self._z[:, 1:]
        self._z[:, -1] = z
        self._zu[:, :-1] = self._zu[:, 1:]
        self._zu[:, -1] = zu
        if self._C.shape[0]:
            self._C[:, :, :-1] = self._C[:, :, 1:]
            self._C[:, :, -1] = self._g_now
        self._excl[:-1] = self._excl[1:]
        self._excl[-1] = self._open
        stat, best_label = np.nan, None
        sig = self.sigmas
        alarm = False
        if self.scanning:
            if not self._open:
                if self._fused is None:
                    S = self._S[:, :, : max(self.spans)]
                    G = [
                        np.einsum("lj,djn->ldn", pm.matrix(th), S)
                        for pm, th in zip(self._pmaps, thetas, strict=True)
                    ]
                    stat, c_best, tau_best = self._scan(G, t)
                else:
                    stat, c_best, tau_best = self._fused.scan(self, t, sig, theta_all)
                if np.isfinite(stat):
                    best_label = self._labels[c_best]
                    if stat >= self.threshold:
                        self._open = True
                        self._tau_d = tau_best
                        self._t_d = t
                        self._close_at = tau_best + self.m + self.isolation_span - 1
                        self._close_max = tau_best + self.m + self.max_isolation_span - 1
                        first = self._tau_d - self.m  # exclude the span from noise scales
                        self._excl[max(0, self._buf_len - 1 - (t - first)) :] = True
                        # alarm first (below), unless the scan's best explanation is a
                        # persistent fault on a signal that already has one: its isolation is
                        # then reported as a revision of that fault (or as a new fault)
                        loc_b, d_b = divmod(c_best, self.cmap.n_shapes)
                        self._alarmed = False
                        alarm = not (
                            self.config.fusion.accommodate
                            and self.cmap.shapes[d_b].name != "outlier"
                            and any(c.loc == loc_b for c in self._components)
                        )
            if self._open and t >= self._close_at:
                ev = self._isolate(t, final=t >= self._close_max)
                if ev is not None:
                    events.append(ev)
                    self._open = False
            if self._open and alarm and not self._alarmed:
                # the alarm of a detection whose isolation is not complete at once (a detection
                # through the longest span may already have its whole common span)
                events.append(self._isolate(t, pending=True))
                self._alarmed = True
        self._t = t + 1
        self.last_row = {
            "sample": t,
            "z": z,
            "sigma": sig,
            "theta": thetas,
            "paper_t": paper_t,
            "stat": stat,
            "best": best_label,
            "open": self._open or bool(events),
        }
        return events

    # ------------------------------------------------------------------ fusion
    def _whitened(self, z: np.ndarray) -> np.ndarray:
        """``w_k(t) = sum_j C_kj z_k(t - j)`` (fusion notes, *Noise law*); NaN while a needed
        past residual is missing.  Shifts the raw residuals' memory."""
        r = self._n_white
        w = z.copy()
        for k, taps in enumerate(self._whiten):
            if taps is None:
                continue
            past = self._zraw[k, r - (taps.size - 1) :][::-1]  # z(t-1), z(t-2), ...
            w[k] = z[k] + float(taps[1:] @ past)
        self._zraw[:, :-1] = self._zraw[:, 1:]
        self._zraw[:, -1] = z
        return w

    def _step_subsystems(
        self, x: np.ndarray, sub_events: list[FaultEvent]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Every subsystem takes its sample (its events appended to ``sub_events``); returns
        ``z(t)``, every ``theta(t)`` concatenated in subsystem order and each subsystem's own
        ``max_i |t_i|`` (NaN when it evaluated no window), the values of
        :attr:`arxfdi.Diagnoser.last_step`, read without building it from a compiled engine."""
        K = len(self.subsystems)
        z = np.empty(K)
        paper_t = np.empty(K)
        theta = np.empty(self._theta_slices[-1].stop)
        for k, d in enumerate(self.subsystems):
            oi, ii = self._cols[k]
            sub_events.extend(d.update(x[oi], x[ii]))
            sl = self._theta_slices[k]
            fast = getattr(
                d._engine, "last_values", None
            )  # arxfdi.engine.paper_kernel.KernelEngine
            if fast is not None:
                z[k], paper_t[k] = fast(theta[sl])
                continue
            rec = d.last_step
            z[k] = rec.z
            theta[sl] = rec.theta
            has_t = rec.t_row is not None and rec.t_row.size
            paper_t[k] = float(np.max(np.abs(rec.t_row))) if has_t else np.nan
        return z, theta, paper_t

    def _scan(self, G: list[np.ndarray], t: int) -> tuple[float, int, int]:
        """max |chi| over candidates and scan spans for onsets ``t - l + 1`` "
        "(arxfdi.plant.fusion)."""
        n_loc, n_d = self.cmap.n_locations, self.cmap.n_shapes
        best, best_c, best_tau = np.nan, -1, -1
        sig2 = self.sigmas**2
        G2 = [np.cumsum(g * g, axis=2) for g in G]
        zc = self._current_residuals()
        C = self._C
        n_c = C.shape[0]
        for si, ell in enumerate(self.spans):
            win = zc[:, -ell:]
            if not np.all(np.isfinite(win)):
                continue
            num = np.zeros((n_loc, n_d))
            den = np.zeros((n_loc, n_d))
            b = np.zeros((n_c, n_loc, n_d))
            for k, g in enumerate(G):
                if g.shape[0] == 0:
                    continue
                num += self._agg[k] @ ((g[:, :, :ell] @ win[k]) / sig2[k])
                den += self._agg[k] @ (G2[k][:, :, ell - 1] / sig2[k])
                if n_c:
                    lb = np.tensordot(C[:, k, -ell:], g[:, :, :ell], axes=([1], [2]))
                    b += np.einsum("ln,jnd->jld", self._agg[k], lb) / sig2[k]
            if n_c:  # partial statistic given the accommodated components (joint fit)
                den = np.maximum(den - np.einsum("jld,jm,mld->ld", b, self._Minv, b), 0.0)
            with np.errstate(divide="ignore", invalid="ignore"):
                chi = np.where(den > 0, np.abs(num) / np.sqrt(np.where(den > 0, den, 1.0)), 0.0)
            chi = np.where(self._span_mask[si][None, :], chi / self._factors[si], 0.0)
            c = int(np.argmax(chi))
            v = float(chi.flat[c])
            if not np.isfinite(best) or v > best:
                best, best_c, best_tau = v, c, t - ell + 1
        return best, best_c, best_tau

    def _isolate(self, t: int, final: bool = True, pending: bool = False) -> FusedEvent | None:
        """Fit every candidate on the span ``tau_D - m .. t``; the event, or ``None`` while the
        candidate set holds more than one (signal, shape) and the span may still grow.

        Alarm first (issue 15): at the detection (``pending``) the same fit on the residuals so
        far gives the alarm, revision 0 of the id the detection reserves, with
        ``isolation = "pending"``; nothing else changes.  The isolation is revision 1 of that
        id, ``isolation = "final"``, and accommodates the fault.
        """
        m, L = self.m, self._span_len
        a = self._tau_d - m
        L = min(L, t - a + 1, self._buf_len)
        a = t - L + 1
        # candidate onsets: tau_D - m .. max(tau_D + m, t_D).  A long scan span can cross the
        # threshold with an onset far before the fault's (a ramp fitted across a step), and a
        # fault detected at t_D began at or before t_D: every such onset stays a candidate.
        n_on = min(max(self._tau_d + m, self._t_d) - a + 1, L)
        zc = self._current_residuals()
        Zs = [zc[k, -L:] for k in range(len(self.subsystems))]
        thetas = [d.last_step.theta for d in self.subsystems]
        S = (
            self._S
            if self._S.shape[2] >= L
            else shape_matrix(self.cmap.shapes, self._S.shape[1], L)
        )
        Gs = [
            local_signatures(
                d.structure, th, self.cmap.local_locations[k], S[:, :, :L], self._whiten[k]
            )
            for k, (d, th) in enumerate(zip(self.subsystems, thetas, strict=True))
        ]
        sig = self.sigmas
        fit = joint_fit(
            self.cmap, Zs, Gs, sig, n_on, start=a, known=self._C[:, :, -L:], known_cov=self._Minv
        )
        keep, crit = candidate_set(fit, self.level)
        if not final and not pending and len(keep) > 1:
            return None
        chi2 = fit.chi2
        c_best, o_best = keep[0]
        n_d = self.cmap.n_shapes
        loc_i, d_i = divmod(c_best, n_d)
        cand = self.cmap.locations[loc_i]
        shape = self.cmap.shapes[d_i]
        tau = a + o_best
        omega = float(fit.omega[c_best, o_best])
        chi = float(fit.num[c_best, o_best] / np.sqrt(fit.den[c_best, o_best]))
        subs = []
        for k, local in cand.entries:
            j = int(np.flatnonzero(self.cmap.local_index[k] == loc_i)[0])
            ln = fit.local_num[k][j, d_i, o_best]
            ld = fit.local_den[k][j, d_i, o_best]
            chi_k = float(ln / (sig[k] * np.sqrt(ld))) if ld > 0 else 0.0
            role = (
                "output"
                if local == self.subsystems[k].structure.output
                else ("noise" if local == NOISE else "input")
            )
            subs.append(
                {
                    "name": self.names[k],
                    "role": role,
                    "statistic": chi_k,
                    "saw": bool(abs(chi_k) >= self.threshold),
                }
            )
        top = float(chi2[c_best, o_best])
        cands = []
        for c, o in keep:
            li, di = divmod(c, n_d)
            cands.append(
                {
                    "location": self.cmap.locations[li].label,
                    "shape": self.cmap.shapes[di].name,
                    "onset": a + o,
                    "magnitude": float(fit.omega[c, o]),
                    "chi2": float(chi2[c, o]),
                    "delta": top - float(chi2[c, o]),
                }
            )
        others = []
        for cd in cands[1:]:
            if cd["location"] != cand.label and cd["location"] not in others:
                others.append(cd["location"])
        accommodate = self.config.fusion.accommodate
        same = (
            [c.fault_id for c in self._components if c.loc == loc_i]
            if shape.name != "outlier" and accommodate and not (pending or self._alarmed)
            else []
        )
        if same:
            # a persistent fault on a signal that already has one (no alarm was raised for
            # the detection): one more component (its own shape and onset) of that fault in
            # the joint fit, reported as a revision of it
            fault_id = same[0]
            self._add_component(fault_id, loc_i, d_i, tau, t)
            return self._fault_event(
                fault_id, t, detected_at=self._t_d, candidates=cands, other_signals=others
            )
        # the id reserved by the detection: its alarm was revision 0 (if one was raised)
        fault_id = self._next_id
        if not pending:
            self._next_id += 1
        revision = 1 if (self._alarmed and not pending) else 0
        event = FusedEvent(
            id=fault_id,
            revision=revision,
            location=cand.label,
            kind=cand.kind,
            shape=shape.name,
            detected_at=self._t_d,
            occurred_at=tau,
            magnitude=omega,
            unit=self.units.get(cand.label, ""),
            t_statistic=chi,
            reported_at=t,
            subsystems=tuple(subs),
            candidates=tuple(cands),
            other_signals=tuple(others),
            test=f"2 log LR < chi2_1({1 - self.level:g}) = {crit:.3f}",
            isolation="pending" if pending else "final",
        )
        if accommodate and not pending:
            if shape.name == "outlier":
                self._remove_known(cand, d_i, tau, omega, t, Gs)
            else:
                self._faults[fault_id] = {
                    "event": event.to_dict(),
                    "revision": revision,
                    "evidence": 0.0,
                }
                self._add_component(fault_id, loc_i, d_i, tau, t)
        return event

    def _add_component(self, fault_id: int, loc_i: int, d_i: int, tau: int, t: int) -> None:
        """Add a persistent fault to the joint fit, with its sums over the residuals ``tau..t``.

        ``N_new = sum_k sum_t g_new z_u / sigma_k^2`` and the new row of ``M`` (``g_new g_c``
        over the overlap with every active component) over the stored residuals with the applied
        corrections added back; the older components' sums already hold these samples.
        """
        cand = self.cmap.locations[loc_i]
        comp = _Component(fault_id=fault_id, loc=loc_i, shape=d_i, tau=tau, t_r=t + 1,
                          omega_reported=0.0)  # fmt: skip
        for k, local in cand.entries:
            poly = whitened_polynomial(
                location_polynomial(
                    self.subsystems[k].structure, self.subsystems[k].last_step.theta, local
                ),
                self._whiten[k],
            )
            comp.polys[k] = [float(v) for v in poly]
        L = self._buf_len
        t0 = max(tau, t - L + 1)
        n = t - t0 + 1
        zu = self._zu[:, L - n :]
        sig2 = self.sigmas**2
        ok = np.isfinite(zu)
        w = np.where(ok, 1.0 / sig2[:, None], 0.0)
        g_new = self._component_span(comp, t0, t)
        row = np.array([float(np.sum(g_new * self._component_span(c, t0, t) * w))
                        for c in self._components])  # fmt: skip
        m = self._N.size
        M = np.zeros((m + 1, m + 1))
        M[:m, :m] = self._M
        M[m, :m] = M[:m, m] = row
        M[m, m] = float(np.sum(g_new * g_new * w))
        self._M = M
        self._N = np.append(self._N, float(np.sum(g_new * np.where(ok, zu, 0.0) * w)))
        self._components.append(comp)
        self._C = np.concatenate((self._C, self._component_span(comp, t - L + 1, t)[None]))
        self._solve()
        comp.omega_reported = float(self._omega[-1])
        self._refresh_residuals(t)

    def _refresh_residuals(self, t: int) -> None:
        """Stored residuals ``z_acc = z_u - sum_c omega_c g_c`` with the current joint fit."""
        self._z = self._current_residuals()

    def _current_residuals(self) -> np.ndarray:
        """The buffer's residuals of the current joint fit, ``z_u - sum_c omega_c g_c``."""
        if not self._C.shape[0]:
            return self._zu
        return self._zu - np.einsum("j,jkn->kn", self._omega, self._C)

    def _remove_known(self, cand, d_i: int, tau: int, omega: float, t: int, Gs) -> None:
        """Remove a diagnosed outlier ``omega g(. - tau)`` from the stored residuals ``tau..t``
        and its share from the joint fit's sums (``N_c -= sum g_c omega g / sigma_k^2``)."""
        L = self._buf_len
        loc_i = self.cmap.locations.index(cand)
        n = min(t - tau + 1, L)
        if n <= 0:
            return
        sig2 = self.sigmas**2
        f = np.zeros((len(self.subsystems), n))
        for k, _ in cand.entries:
            j = int(np.flatnonzero(self.cmap.local_index[k] == loc_i)[0])
            g = Gs[k][j, d_i]
            f[k] = omega * g[t - tau + 1 - n : t - tau + 1]
        self._z[:, L - n :] -= f
        self._zu[:, L - n :] -= f
        if self._components:
            t0 = t - n + 1
            w = 1.0 / sig2[:, None]
            for j, c in enumerate(self._components):
                self._N[j] -= float(np.sum(self._component_span(c, t0, t) * f * w))
            self._solve()

    # ------------------------------------------------------------------ batch
    def _as_matrix(self, data: Any) -> np.ndarray:
        if isinstance(data, pd.DataFrame):
            y, u = signals_from_frame(data, self.signals[0], self.signals[1:])
            return np.column_stack((y, u))
        arr = np.asarray(data, dtype=float)
        if arr.ndim != 2 or arr.shape[1] != len(self.signals):
            raise ShapeError(
                f"data has shape {arr.shape}; expected (n, {len(self.signals)}) with columns "
                f"{list(self.signals)}"
            )
        return arr

    def process(self, data: Any, *, trace: bool = True) -> PlantResult:
        """Run the rows of ``data`` through :meth:`update`; returns events and trace.

        The trace has one row per sample: ``z:<sub>`` (residual after accommodation),
        ``sigma:<sub>``, ``paper_t:<sub>`` (the subsystem's own max ``|t_i|``), ``<sub>:<param>``,
        ``stat`` (the scan's max ``|chi|``; empty while not scanning or during an isolation),
        ``best`` and ``open``.
        """
        X = self._as_matrix(data)
        events: list[FusedEvent] = []
        sub_events: list[FaultEvent] = []
        rows = []
        for k in range(X.shape[0]):
            events.extend(self.update(X[k]))
            sub_events.extend(self.last_subsystem_events)
            if trace:
                rows.append(self.last_row)
        return PlantResult(
            events=events,
            trace=self._trace_frame(rows) if trace else pd.DataFrame(),
            subsystem_events=sub_events,
            config=self.config,
            threshold=self.threshold,
            n_samples=X.shape[0],
        )

    def new_segment(self) -> list[FusedEvent]:
        """Break the stream at a gap (docs/data.md): an open isolation is closed with the span
        it has, every subsystem starts a new segment, the stored residuals are forgotten."""
        events: list[FusedEvent] = []
        sub_events: list[FaultEvent] = []
        if self._open and self._t > 0:
            ev = self._isolate(self._t - 1, final=True)
            self._open = False
            if ev is not None:
                events.append(ev)
        for d in self.subsystems:
            sub_events.extend(d.new_segment())
        self.last_subsystem_events = sub_events
        self._z[:] = np.nan
        self._zu[:] = np.nan
        return events

    def process_run(self, run: RunData, *, trace: bool = True) -> PlantResult:
        """Process a :class:`~arxfdi.io.timebase.RunData` from :func:`load_plant_data`.

        Each data segment after the first starts with :meth:`new_segment`; events and trace are
        mapped back to data rows, and with a time column the events carry ``detected_time``,
        ``occurred_time``, ``reported_time`` and the trace a ``time`` column.
        """
        tb = run.timebase
        bounds = [*tb.segment_starts, tb.n_grid]
        events: list[FusedEvent] = []
        sub_events: list[FaultEvent] = []
        traces = []
        base = self._t
        for a, b in pairwise(bounds):
            if a > 0:
                events.extend(self.new_segment())
                sub_events.extend(self.last_subsystem_events)
            res = self.process(run.y[a:b], trace=trace)
            events.extend(res.events)
            sub_events.extend(res.subsystem_events)
            traces.append(res.trace)
        frame = pd.concat(traces, ignore_index=True) if trace else pd.DataFrame()
        if tb.time_kind != "rows" or base or len(tb.grid_of_row) != tb.n_grid:
            if trace:
                rows = tb.grid_of_row + base
                frame = frame[frame["sample"].isin(rows)].copy()
                frame["sample"] = np.searchsorted(rows, frame["sample"].to_numpy())
                if tb.time_values is not None:
                    frame.insert(1, "time", tb.time_values[frame["sample"].to_numpy()])
            events = [map_event_to_rows(ev, tb, base) for ev in events]
            sub_events = [map_event_to_rows(ev, tb, base) for ev in sub_events]
        return PlantResult(
            events=events,
            trace=frame.reset_index(drop=True),
            subsystem_events=sub_events,
            config=self.config,
            threshold=self.threshold,
            n_samples=tb.n_grid,
        )

    def _trace_frame(self, rows: list[dict[str, Any]]) -> pd.DataFrame:
        n = len(rows)
        frame: dict[str, Any] = {"sample": np.array([r["sample"] for r in rows], dtype=np.int64)}
        for k, name in enumerate(self.names):
            frame[f"z:{name}"] = np.array([r["z"][k] for r in rows]) if n else np.empty(0)
        for k, name in enumerate(self.names):
            frame[f"sigma:{name}"] = np.array([r["sigma"][k] for r in rows]) if n else np.empty(0)
        for k, name in enumerate(self.names):
            frame[f"paper_t:{name}"] = (
                np.array([r["paper_t"][k] for r in rows]) if n else np.empty(0)
            )
        frame["stat"] = np.array([r["stat"] for r in rows], dtype=float)
        frame["best"] = [r["best"] for r in rows]
        frame["open"] = np.array([r["open"] for r in rows], dtype=bool)
        for k, (name, d) in enumerate(zip(self.names, self.subsystems, strict=True)):
            th = (
                np.array([r["theta"][k] for r in rows]).reshape(n, d.structure.n_params)
                if n
                else np.empty((0, d.structure.n_params))
            )
            for j, p in enumerate(d.structure.param_names):
                frame[f"{name}:{p}"] = th[:, j]
        return pd.DataFrame(frame)

    # ------------------------------------------------------------------ checkpoint
    def save(self, path: str | Path) -> None:
        """Checkpoint everything (subsystems and fusion) to one ``.npz`` file (no pickle)."""
        arrays: dict[str, np.ndarray] = {
            "format": np.array(CHECKPOINT_FORMAT),
            "kind": np.array("arxfdi-plant"),
            "config": np.array(json.dumps(self.config.to_dict())),
            "t": np.array(self._t),
            "z": self._z,
            "excl": self._excl,
            "scale_var": np.array([s.var for s in self._scales]),
            "scale_count": np.array([s.count for s in self._scales], dtype=np.int64),
            "dec": np.array(
                [
                    int(self._open),
                    self._tau_d,
                    self._t_d,
                    self._close_at,
                    self._next_id,
                    self._close_max,
                    int(self._alarmed),
                ],
                dtype=np.int64,
            ),
            "components": np.array(
                json.dumps([c.to_json() for c in [*self._components, *self._retired]])
            ),
            "faults": np.array(json.dumps({str(k): v for k, v in self._faults.items()})),
            "joint_M": self._M,
            "joint_N": self._N,
            "zu": self._zu,
            "known": self._C,
        }
        if self._n_white:  # the whitening's memory (fusion notes, *Noise law*)
            arrays["zraw"] = self._zraw
        with tempfile.TemporaryDirectory() as tmp:
            for k, d in enumerate(self.subsystems):
                p = Path(tmp) / f"sub{k}.npz"
                d.save(p)
                arrays[f"sub{k}"] = np.frombuffer(p.read_bytes(), dtype=np.uint8)
        with open(path, "wb") as fh:
            np.savez(fh, **arrays)

    @classmethod
    def load(cls, path: str | Path, *, engine: str = "auto") -> PlantDiagnoser:
        """Restore a diagnoser saved with :meth:`save`; it continues exactly where it stopped."""
        st = read_checkpoint(path)
        if str(st.get("kind", "")) != "arxfdi-plant" or int(st["format"]) != CHECKPOINT_FORMAT:
            raise ConfigError(
                f"{path}: not an arxfdi plant checkpoint of format {CHECKPOINT_FORMAT}"
            )
        diag = cls(load_plant_config(json.loads(str(st["config"]))), engine=engine)
        with tempfile.TemporaryDirectory() as tmp:
            for k in range(len(diag.subsystems)):
                p = Path(tmp) / f"sub{k}.npz"
                p.write_bytes(st[f"sub{k}"].tobytes())
                diag.subsystems[k] = Diagnoser.load(p, engine=engine)
        diag._t = int(st["t"])
        diag._z = st["z"].copy()
        if "zraw" in st:
            diag._zraw = st["zraw"].copy().reshape(diag._zraw.shape)
        diag._excl = st["excl"].copy()
        for s, v, c in zip(diag._scales, st["scale_var"], st["scale_count"], strict=True):
            s.var, s.count = float(v), int(c)
        dec = st["dec"]
        diag._open = bool(dec[0])
        diag._tau_d, diag._t_d, diag._close_at, diag._next_id, diag._close_max = (
            int(x) for x in dec[1:6]
        )
        # written before issue 15 (no alarm flag): an open detection continues as if its alarm
        # had been raised, so its isolation is revision 1 as in an uninterrupted run
        diag._alarmed = bool(dec[6]) if dec.size > 6 else True
        comps = [_Component.from_json(c) for c in json.loads(str(st["components"]))]
        diag._components = [c for c in comps if c.active]
        diag._retired = [c for c in comps if not c.active]
        diag._faults = {int(k): v for k, v in json.loads(str(st["faults"])).items()}
        diag._M = st["joint_M"].copy().reshape(len(diag._components), len(diag._components))
        diag._N = st["joint_N"].copy().reshape(len(diag._components))
        diag._zu = st["zu"].copy()
        diag._C = st["known"].copy().reshape(len(diag._components), *diag._zu.shape)
        diag._solve()
        return diag
