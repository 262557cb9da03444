"""Fusion of several MISO subsystems: faults of *signals* isolated by a joint fit (docs/mimo.md).

A MIMO plant is decomposed into MISO subsystems ``k = 1..K`` (paper section 2; the paper runs one
procedure per output and notes, in its conclusion, that a fault on a signal shared by several
subsystems gives redundancy that raises isolation power).  Here a fault belongs to a **signal**
``s`` (a sensor or an actuator: the output of one subsystem, an input of others) or to the
**equation noise** of one subsystem.  A fault on signal ``s`` with shape ``P_D`` and magnitude
``omega`` (eq. 5) appears in the residual of *every* subsystem ``k`` that ``s`` enters (eq. 8b)::

    z_k(t) = e_k(t) + omega g_ks(t - tau),     g_ks = impulse response of P_L^ks(q) P_D(q)

    P_L^ks = A_k(q)               if s is the output of subsystem k
    P_L^ks = -B_kj(q) q^-nd_kj    if s is input j of subsystem k
    P_L^ks = 1                    for the equation noise of subsystem k (enters k only)

with **one** magnitude ``omega`` in the signal's own units and one onset ``tau``.  The noises
``e_k`` are white with scales ``sigma_k`` (estimated on-line, :class:`NoiseScale`).

Joint fit (weighted least squares, known scales)
    Over a *common span* of residuals ``t = a .. b-1`` of all subsystems, a candidate
    ``c = (s, shape, tau)`` with ``a <= tau < b`` has::

        N_c = sum_k sum_{t=tau}^{b-1} g_ks(t - tau) z_k(t) / sigma_k^2
        D_c = sum_k sum_{t=tau}^{b-1} g_ks(t - tau)^2     / sigma_k^2
        omega_c = N_c / D_c,     chi_c = N_c / sqrt(D_c),     chi_c ~ N(0, 1) under no fault

    and its weighted residual sum of squares over the span is
    ``RSS_c = sum_k sum_t z_k(t)^2 / sigma_k^2 - chi_c^2``: every candidate is scored on the
    *same* residuals, so comparing ``RSS_c`` (equivalently ``-2 log L_c``) is comparing
    ``chi_c^2``.  The best candidate maximises ``chi_c^2``.

Candidate set
    A candidate stays in the set when ``chi_best^2 - chi_c^2 = 2 log(L_best / L_c)`` is below the
    ``chi^2(1)`` quantile at ``1 - level`` (``[fusion] level``, default 0.05): the
    likelihood-ratio test of "c explains the data as well as the best" for models with one free
    magnitude each.  The set is reported per (signal, shape) with its best onset, best first.

Detection (the fusion's own confirmation test)
    Sample by sample the joint statistic is scanned for every candidate (signal or noise, shape)
    and every scan length ``l`` in ``[fusion] spans`` (post-onset samples, default
    ``m+1, 2m+1, 4m+1``: steps and drifts keep accumulating evidence after ``m + 1`` samples)
    with onset ``tau = t - l + 1``.  A detection is raised when ``max |chi| >= h``.  With the
    long-run noise scales the statistic is Gaussian, so the threshold follows from the user's
    false-alarm rate by a Bonferroni bound over the ``N_tests = n_candidates x n_spans`` tests
    of one sample::

        P(alarm at t | no fault) <= N_tests * 2 Q(h) = K * FA / 10^6
        h = Phi^-1(1 - K FA / (2 N_tests 10^6))

    (``FA = [fusion] false_alarms_per_million``, per subsystem, default 1; ``K`` subsystems).
    A shape with a finite impulse response whose signatures fit in the shortest span (the
    outlier) gives the same ``chi`` for an onset at every span, so it is scanned, and counted
    in ``N_tests``, once.
    The paper's per-subsystem t tests (``[detection] threshold``) still run in each
    :class:`arxfdi.Diagnoser`; their events are kept for comparison but do not raise fused
    events (with ``n - 1 = 20`` degrees of freedom they give about 50 false alarms per 10^6
    samples at threshold 6).

Noise law (``[subsystems.noise] ar, dof``, as ``arxfdi identify`` writes them)
    Real residuals are neither white nor Gaussian (docs/real-data.md).  A subsystem with a
    fitted noise law enters the fusion as the single-subsystem default mode uses it
    (:mod:`arxfdi.engine.noise`):

    * *colour*: the fusion runs on the whitened residual ``w_k = C_k(q) z_k``
      (``C_k(q) = 1 - sum_j c_kj q^-j``, ``[noise] ar``) and every signature is whitened alike,
      ``P_L -> C_k(q) P_L`` (the fault's effect on ``w_k``): the scan, the isolation's fits,
      the accommodation's joint fit and the withdrawal test all see white residuals, and every
      equation above holds with ``z_k, g_ks`` read as ``w_k, C_k g_ks``.  ``sigma_k`` is then
      the robust scale of ``w_k``; a commissioned scale ``[noise] scale`` (of the raw
      residual) seeds it as ``scale / sqrt(sum_j psi_j^2)`` (``psi`` the impulse response of
      ``1 / C_k``).  Prewhitening: Ljung, *System Identification*, 2nd ed., 1999, sec. 10.6;
      :func:`whitened_polynomial`, :meth:`PolyMap.build`.
    * *tails*: with Student-t innovations (``[noise] dof = nu_k``) the standardised whitened
      residual is ``w_k / sigma_k = T / kappa(nu_k)`` (``kappa`` the robust scale of a
      standard ``t_nu``, :func:`arxfdi.engine.noise.student_robust_scale`), and a fused
      statistic ``chi_c = sum_k sum_t a_kt w_kt / sigma_k`` (``a`` its normalised weights
      ``g / (sigma_k sqrt(D_c))``) is a weighted sum of Student variables of several laws.
      Its tail at the threshold is that of one big jump over the Gaussian bulk
      (:func:`arxfdi.engine.noise.mixed_tail_probability`); every test ``(span, location,
      shape)`` gets the factor ``f_c = c_c / h`` with ``P(|chi_c| > c_c) = 2 Q(h)``, the
      Gaussian tail the Bonferroni bound assigns to it, and the scan alarms on
      ``max_c |chi_c| / f_c >= h``.  The factors are computed once, from the configured
      ``theta``, the commissioned scales and the derived ``h`` of the false-alarm target
      (never an explicit threshold), as in the default mode.  The isolation's fits stay
      least squares; an outlier signature (one or two taps) pays most, a step over
      ``4m + 1`` samples little.  Unlike the single-subsystem default mode there is no
      winsorised second statistic for persistent signatures.

    A plant whose subsystems have no ``ar`` and no ``dof`` runs exactly as without a noise
    law (every factor 1, no filter).

Isolation
    After a detection with scanned onset ``tau_D``, the diagnoser waits until the common span
    ``a = tau_D - m .. b = tau_D + m + isolation_span`` is complete, then fits every candidate
    signal and shape at every onset ``tau = tau_D - m .. max(tau_D + m, t_D)`` over that span
    (``t_D`` the sample of the detection, at or after the fault's onset; signatures rebuilt
    from the latest parameter estimates) and reports the best with its candidate set.  The
    onsets up to ``t_D`` matter when the longest scan span crosses the threshold first with an
    onset far before the fault's (a ramp fitted across a step).
    The isolation is sequential: while the candidate set holds more than one (signal, shape)
    and the span is shorter than ``[fusion] max_isolation_span`` after the latest onset, the
    span grows by one sample and the fit is repeated.
    *Alarm first* (issue 15): the detection itself is reported at once, as revision 0 of the id
    it reserves with ``isolation = "pending"`` and the same fit on the residuals so far
    (``tau_D - m .. t_D``, every onset up to ``t_D``); the isolation is revision 1 of that id
    with ``isolation = "final"`` (see *Accommodation* for the one exception).

Accommodation (one joint fit of every accommodated fault)
    After an event the identified fault is removed from the measurements from the next sample
    on (signal faults: the recorded signal minus ``omega P_D xi``; noise faults: the residual of
    their subsystem).  Every accommodated step or drift is a *component* ``c`` of one joint
    recursive weighted least-squares fit on the residuals ``z_u`` with the applied corrections
    added back::

        M += sum_k g_k(t) g_k(t)' / sigma_k^2,   N += sum_k g_k(t) z_u,k(t) / sigma_k^2
        omega = M^-1 N,   cov(omega) = M^-1,   z_acc = z_u - g(t)' omega

    (``g_k(t)``: the components' signatures at ``t``; an outlier is removed from the stored
    residuals and from ``N``).  Detection and isolation after an accommodation use the partial
    statistic ``chi_c = g_c' z_acc / sqrt(D_c - b_c' M^-1 b_c)`` (:func:`joint_fit` with
    ``known``), N(0, 1) without a new fault.  A later detection whose scanned best
    explanation is a persistent fault on a signal that already has one raises no alarm of its
    own: if its isolation names that signal too it adds a component (its own shape and onset)
    to that fault and is reported as a *revision* of it (same ``id``, ``revision + 1``),
    otherwise it is a new fault reported at its isolation (revision 0, final).  A detection
    that raised an alarm is always a fault of its own id.

Withdrawal (prequential test)
    From its isolation on, each fault ``f`` accumulates
    ``E_f += sum_k [z_o^2 - (z_o - u_f)^2] / sigma_k^2`` with ``u_f`` its correction predicted
    with the magnitudes of the previous sample and ``z_o`` the residual without the other
    faults' corrections: 2 log of the out-of-sample likelihood ratio of the fault as estimated
    against no fault.  When ``E_f <= -h^2`` (the accommodation has made the residuals worse
    than not accommodating, by the evidence a detection needs) the fault is withdrawn: its
    correction stops and a revision with ``status = "withdrawn"`` and magnitude 0 is emitted.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import stats

from arxfdi.errors import ConfigError
from arxfdi.model.faults import NOISE, FaultShape, location_polynomial
from arxfdi.model.structure import ARXStructure

__all__ = [
    "Candidate",
    "CandidateMap",
    "FusedEvent",
    "JointFit",
    "NoiseScale",
    "PolyMap",
    "candidate_set",
    "fusion_threshold",
    "joint_fit",
    "local_signatures",
    "shape_matrix",
    "whitened_polynomial",
]


# ---------------------------------------------------------------------- candidates
@dataclass(frozen=True)
class Candidate:
    """A fault location of the plant: a signal, or the equation noise of one subsystem.

    ``entries`` lists ``(k, local_location)``: the subsystems the fault enters and the location
    it has there (the subsystem's output name, an input name, or ``"noise"``).
    """

    label: str  # signal name, or "noise:<subsystem>"
    kind: str  # "sensor" (output of a subsystem), "input" (only an input), "equation"
    entries: tuple[tuple[int, str], ...]

    @property
    def signal(self) -> str | None:
        return None if self.kind == "equation" else self.label


@dataclass(frozen=True)
class CandidateMap:
    """Candidate locations x shapes of a plant; index ``c = loc * n_D + d`` (location-major).

    ``local_index[k]`` maps each local location of subsystem ``k`` (in the order of
    ``local_locations[k]``) to its candidate location index.
    """

    locations: tuple[Candidate, ...]
    shapes: tuple[FaultShape, ...]
    local_locations: tuple[tuple[str, ...], ...]
    local_index: tuple[np.ndarray, ...]

    @classmethod
    def build(
        cls,
        structures: Sequence[ARXStructure],
        names: Sequence[str],
        signal_locations: Sequence[str],
        noise_subsystems: Sequence[int],
        shapes: Sequence[FaultShape],
    ) -> CandidateMap:
        """Every signal in ``signal_locations`` enters every subsystem it appears in."""
        outputs = {s.output for s in structures}
        locs: list[Candidate] = []
        for sig in signal_locations:
            entries = []
            for k, s in enumerate(structures):
                if sig == s.output or sig in s.input_names:
                    entries.append((k, sig))
            if not entries:
                raise ConfigError(f"fault location {sig!r} enters no subsystem")
            locs.append(Candidate(sig, "sensor" if sig in outputs else "input", tuple(entries)))
        for k in noise_subsystems:
            locs.append(Candidate(f"{NOISE}:{names[k]}", "equation", ((k, NOISE),)))
        local_locations = []
        local_index = []
        for k in range(len(structures)):
            ll, li = [], []
            for ci, cand in enumerate(locs):
                for kk, loc in cand.entries:
                    if kk == k:
                        ll.append(loc)
                        li.append(ci)
            local_locations.append(tuple(ll))
            local_index.append(np.array(li, dtype=np.int64))
        return cls(tuple(locs), tuple(shapes), tuple(local_locations), tuple(local_index))

    @property
    def n_locations(self) -> int:
        return len(self.locations)

    @property
    def n_shapes(self) -> int:
        return len(self.shapes)

    @property
    def size(self) -> int:
        return self.n_locations * self.n_shapes

    @property
    def labels(self) -> list[str]:
        return [f"{c.label}/{s.name}" for c in self.locations for s in self.shapes]

    def index_of(self, label: str) -> int:
        return [c.label for c in self.locations].index(label)


# ---------------------------------------------------------------------- signatures
def shape_matrix(shapes: Sequence[FaultShape], n_taps: int, length: int) -> np.ndarray:
    """``S[d, j, :] = r_d(. - j)`` over ``length`` samples: shape responses delayed by ``j``."""
    out = np.zeros((len(shapes), n_taps, length))
    for d, sh in enumerate(shapes):
        r = sh.response(length)
        for j in range(min(n_taps, length)):
            out[d, j, j:] = r[: length - j]
    return out


def whitened_polynomial(p: np.ndarray, whitening: np.ndarray | None) -> np.ndarray:
    """``C(q) P_L(q)``: the taps of a location polynomial seen through the subsystem's
    whitening filter (module notes, *Noise law*); ``p`` itself without one."""
    if whitening is None or whitening.size == 1:
        return p
    return np.convolve(whitening, p)


def local_signatures(
    structure: ARXStructure,
    theta: np.ndarray,
    locations: Sequence[str],
    S: np.ndarray,
    whitening: np.ndarray | None = None,
) -> np.ndarray:
    """``G[l, d, :]``: impulse responses of ``C(q) P_L(q) P_D(q)`` (eq. 8b; ``C = 1`` without
    a whitening filter) for local locations.

    ``S`` is :func:`shape_matrix` with at least ``max len(C P_L)`` taps.
    """
    n_taps = S.shape[1]
    P = np.zeros((len(locations), n_taps))
    for i, loc in enumerate(locations):
        p = whitened_polynomial(location_polynomial(structure, theta, loc), whitening)
        P[i, : p.size] = p
    return np.einsum("lj,djn->ldn", P, S)


@dataclass(frozen=True)
class PolyMap:
    """``P[l, :]``, the coefficients of ``P_L(q)`` of local locations, filled from ``theta``.

    Same values as :func:`arxfdi.model.faults.location_polynomial` (output: ``[1, -a_1 .. -a_na]``;
    input ``j``: ``-b_j`` at powers ``nd_j .. nd_j + nb_j - 1``; noise: ``[1]``), by one
    scatter-add instead of Python calls: ``P = P0``, ``P.flat[pos] += sign * theta[idx]``.
    With a whitening filter ``C(q) = sum_j C_j q^-j`` the taps are those of ``C(q) P_L(q)``
    (:func:`whitened_polynomial`): ``P0`` convolved with ``C`` and every parameter entered at
    ``pos + j`` with ``sign C_j`` (positions then repeat, hence the add).
    """

    P0: np.ndarray
    pos: np.ndarray
    idx: np.ndarray
    sign: np.ndarray

    @classmethod
    def build(
        cls,
        structure: ARXStructure,
        locations: Sequence[str],
        n_taps: int,
        whitening: np.ndarray | None = None,
    ) -> PolyMap:
        plain = cls._build(structure, locations, n_taps)
        if whitening is None or whitening.size == 1:
            return plain
        r = whitening.size - 1
        P0 = np.zeros_like(plain.P0)
        for i in range(P0.shape[0]):
            w = np.convolve(whitening, plain.P0[i])[:n_taps]
            P0[i, : w.size] = w
        row, col = np.divmod(plain.pos, n_taps)
        pos, idx, sign = [], [], []
        for j in range(r + 1):
            ok = col + j < n_taps
            pos.append(row[ok] * n_taps + col[ok] + j)
            idx.append(plain.idx[ok])
            sign.append(plain.sign[ok] * whitening[j])
        return cls(P0, np.concatenate(pos), np.concatenate(idx), np.concatenate(sign))

    @classmethod
    def _build(cls, structure: ARXStructure, locations: Sequence[str], n_taps: int) -> PolyMap:
        P0 = np.zeros((len(locations), n_taps))
        pos, idx, sign = [], [], []
        for i, loc in enumerate(locations):
            if loc == structure.output:
                P0[i, 0] = 1.0
                for a in range(structure.na):
                    pos.append(i * n_taps + a + 1)
                    idx.append(a)
                    sign.append(-1.0)
            elif loc == NOISE:
                P0[i, 0] = 1.0
            else:
                j = structure.input_index(loc)
                sl = structure.input_slice(j)
                for off, k in enumerate(structure.inputs[j].powers):
                    pos.append(i * n_taps + k)
                    idx.append(sl.start + off)
                    sign.append(-1.0)
        return cls(P0, np.array(pos, dtype=np.int64), np.array(idx, dtype=np.int64), np.array(sign))

    def matrix(self, theta: np.ndarray) -> np.ndarray:
        P = self.P0.copy()
        np.add.at(P.reshape(-1), self.pos, self.sign * theta[self.idx])
        return P


def fusion_threshold(false_alarms_per_million: float, n_subsystems: int, n_tests: int) -> float:
    """``h = Phi^-1(1 - K FA / (2 N_tests 10^6))`` (module notes, Bonferroni bound)."""
    if not false_alarms_per_million > 0:
        raise ConfigError(
            f"[fusion] false_alarms_per_million = {false_alarms_per_million} must be > 0"
        )
    alpha = n_subsystems * false_alarms_per_million / 1e6
    return float(stats.norm.isf(alpha / (2.0 * n_tests)))


# ---------------------------------------------------------------------- noise scale
#: E[min(x^2, 9)] for x ~ N(0, 1): the bias of the winsorised variance.
_WINSOR_C = 3.0
_WINSOR_BIAS = float(
    (1 - 2 * stats.norm.sf(_WINSOR_C))
    - 2 * _WINSOR_C * stats.norm.pdf(_WINSOR_C)
    + _WINSOR_C**2 * 2 * stats.norm.sf(_WINSOR_C)
)


@dataclass
class NoiseScale:
    """Robust long-run noise scale ``sigma_k`` of one subsystem's residual.

    Winsorised exponentially weighted variance::

        v(t) = v(t-1) + w(t) (min(z^2, 9 v(t-1)) / beta - v(t-1)),   w(t) = max(1 / n, 1 / W)

    with ``beta = E[min(x^2, 9)] = 0.9950`` for Gaussian ``x`` (so ``v`` is unbiased for white
    Gaussian residuals), ``n`` the number of updates and ``W = [fusion] noise_window``.  The
    first update sets ``v = z^2``.  Residuals inside a detection's span are not used.
    """

    window: int
    var: float = float("nan")
    count: int = 0

    def update(self, z: float) -> None:
        z = float(z)  # Python floats: the same IEEE arithmetic as numpy's, less per-call work
        if not math.isfinite(z):
            return
        self.count += 1
        if self.count == 1 or not math.isfinite(self.var) or self.var <= 0.0:
            self.var = max(z * z, 1e-300)
            return
        w = max(1.0 / self.count, 1.0 / self.window)
        zz = min(z * z, _WINSOR_C**2 * self.var) / _WINSOR_BIAS
        self.var += w * (zz - self.var)

    @property
    def sigma(self) -> float:
        return float(np.sqrt(self.var)) if self.count else float("nan")


# ---------------------------------------------------------------------- joint fit
@dataclass(frozen=True)
class JointFit:
    """Joint fits of every candidate (index ``c``) at every onset offset ``o`` on a common span.

    ``num[c, o]`` and ``den[c, o]`` are ``N_c``, ``D_c`` of the module notes (weighted);
    ``local_num[k]``/``local_den[k]`` are the unweighted per-subsystem sums, shape
    ``(n_local_locations_k, n_D, n_onsets)``.
    """

    start: int  # sample of span offset 0 (= first candidate onset)
    num: np.ndarray
    den: np.ndarray
    local_num: tuple[np.ndarray, ...]
    local_den: tuple[np.ndarray, ...]

    @property
    def chi2(self) -> np.ndarray:
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(self.den > 0, self.num**2 / np.where(self.den > 0, self.den, 1.0), 0.0)

    @property
    def omega(self) -> np.ndarray:
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(self.den > 0, self.num / np.where(self.den > 0, self.den, 1.0), 0.0)


def _hankel(x: np.ndarray, n_onsets: int) -> np.ndarray:
    """``H[o, j] = x[o + j]`` (zero beyond the end): rows are the span seen from onset ``o``."""
    L = x.size
    out = np.zeros((n_onsets, L))
    for o in range(n_onsets):
        out[o, : L - o] = x[o:]
    return out


def joint_fit(
    cmap: CandidateMap,
    Z: Sequence[np.ndarray],
    G: Sequence[np.ndarray],
    sigmas: Sequence[float],
    n_onsets: int,
    start: int = 0,
    known: np.ndarray | None = None,
    known_cov: np.ndarray | None = None,
) -> JointFit:
    """Joint weighted fits over a common span (module notes).

    ``Z[k]`` is subsystem ``k``'s residual over the span (``NaN`` = missing: left out of every
    sum), ``G[k]`` its local signatures :func:`local_signatures` over the span length, and
    candidate onsets are the first ``n_onsets`` samples of the span.

    ``known`` (shape ``(n_c, K, span)``) are the signatures of faults already in a joint fit
    (accommodated components, magnitudes estimated with covariance ``known_cov = M^-1``) and
    ``Z`` the residuals of that fit: ``den`` is then the *partial* one,
    ``D_c - b_c' M^-1 b_c`` with ``b_cj = sum_k sum_t g_c known_jk / sigma_k^2`` (module notes,
    "Accommodation"), so that ``chi_c`` stays N(0, 1) without a new fault.
    """
    n_d = cmap.n_shapes
    num = np.zeros((cmap.n_locations, n_d, n_onsets))
    den = np.zeros((cmap.n_locations, n_d, n_onsets))
    lnum, lden = [], []
    for k, (z, g) in enumerate(zip(Z, G, strict=True)):
        z = np.asarray(z, dtype=float)
        mask = np.isfinite(z)
        hz = _hankel(np.where(mask, z, 0.0), n_onsets)
        hm = _hankel(mask.astype(float), n_onsets)
        ln = np.einsum("ldj,oj->ldo", g, hz)
        ld = np.einsum("ldj,oj->ldo", g * g, hm)
        lnum.append(ln)
        lden.append(ld)
        s2 = float(sigmas[k]) ** 2
        if cmap.local_index[k].size and np.isfinite(s2) and s2 > 0:
            np.add.at(num, cmap.local_index[k], ln / s2)
            np.add.at(den, cmap.local_index[k], ld / s2)
    if known is not None and known.shape[0]:
        n_c = known.shape[0]
        b = np.zeros((n_c, cmap.n_locations, n_d, n_onsets))
        for k, (z, g) in enumerate(zip(Z, G, strict=True)):
            s2 = float(sigmas[k]) ** 2
            if not (cmap.local_index[k].size and np.isfinite(s2) and s2 > 0):
                continue
            mask = np.isfinite(np.asarray(z, dtype=float))
            for j in range(n_c):
                hk = _hankel(np.where(mask, known[j, k], 0.0), n_onsets)
                lb = np.einsum("ldj,oj->ldo", g, hk)
                np.add.at(b[j], cmap.local_index[k], lb / s2)
        den = den - np.einsum("jldo,jm,mldo->ldo", b, known_cov, b)
        den = np.maximum(den, 0.0)
    return JointFit(
        start=start,
        num=num.reshape(cmap.size, n_onsets),
        den=den.reshape(cmap.size, n_onsets),
        local_num=tuple(lnum),
        local_den=tuple(lden),
    )


def candidate_set(fit: JointFit, level: float) -> tuple[list[tuple[int, int]], float]:
    """``(c, o)`` pairs not significantly worse than the best, best first, one per ``c``.

    Test: ``chi_best^2 - chi_c^2 < chi2_1.ppf(1 - level)`` (module notes).  Returns the list and
    the critical value.
    """
    crit = float(stats.chi2.isf(level, 1))
    chi2 = fit.chi2
    best_o = np.argmax(chi2, axis=1)
    best_v = chi2[np.arange(chi2.shape[0]), best_o]
    top = float(best_v.max())
    order = np.argsort(-best_v, kind="stable")
    keep = [(int(c), int(best_o[c])) for c in order if top - best_v[c] < crit or c == order[0]]
    return keep, crit


# ---------------------------------------------------------------------- events
@dataclass(frozen=True)
class FusedEvent:
    """A fault of the plant diagnosed by fusion.

    ``location`` is the faulty signal's name (``kind`` "sensor" or "input") or
    ``"noise:<subsystem>"`` (``kind`` "equation"); ``shape``, ``occurred_at`` (onset ``tau``),
    ``magnitude`` (``omega`` in the signal's own units, ``unit``) and ``t_statistic`` (the joint
    ``chi``) are those of the best candidate.  ``detected_at`` is the sample at which the scan
    statistic crossed the threshold, ``reported_at`` the sample that completed the span.
    ``subsystems`` lists, for every subsystem the fault enters, its name, the role of the
    location there, its own statistic ``chi_k = g'z_k / (sigma_k ||g||)`` on the span and
    ``saw`` (``|chi_k| >= threshold``).  ``candidates`` lists the (location, shape) pairs not
    significantly worse than the best (best first) with onset, magnitude, ``chi2`` and
    ``delta`` (``chi_best^2 - chi_c^2``); ``other_signals`` the other locations among them.
    ``isolation`` is ``"pending"`` for the alarm raised at the detection (revision 0, fitted on
    the residuals so far) and ``"final"`` for the isolation and every later revision.
    """

    id: int
    revision: int
    location: str
    kind: str
    shape: str
    detected_at: int
    occurred_at: int
    magnitude: float
    unit: str
    t_statistic: float
    reported_at: int
    subsystems: tuple[dict, ...] = ()
    candidates: tuple[dict, ...] = ()
    other_signals: tuple[str, ...] = ()
    test: str = ""
    isolation: str = "final"
    extra: dict = field(default_factory=dict, compare=False)

    @property
    def output(self) -> str:
        """The subsystems the fault enters (compatibility with the per-subsystem table)."""
        return "+".join(s["name"] for s in self.subsystems)

    def to_dict(self) -> dict[str, Any]:
        d = {
            "id": self.id,
            "revision": self.revision,
            "location": self.location,
            "kind": self.kind,
            "shape": self.shape,
            "detected_at": self.detected_at,
            "occurred_at": self.occurred_at,
            "magnitude": self.magnitude,
            "unit": self.unit,
            "t_statistic": self.t_statistic,
            "reported_at": self.reported_at,
            "subsystems": [dict(s) for s in self.subsystems],
            "candidates": [dict(c) for c in self.candidates],
            "other_signals": list(self.other_signals),
            "test": self.test,
            "isolation": self.isolation,
        }
        d.update(self.extra)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> FusedEvent:
        known = {
            "id", "revision", "location", "kind", "shape", "detected_at", "occurred_at",
            "magnitude", "unit", "t_statistic", "reported_at", "subsystems", "candidates",
            "other_signals", "test", "isolation",
        }  # fmt: skip
        return cls(
            id=int(d["id"]),
            revision=int(d.get("revision", 0)),
            location=str(d["location"]),
            kind=str(d.get("kind", "")),
            shape=str(d["shape"]),
            detected_at=int(d["detected_at"]),
            occurred_at=int(d["occurred_at"]),
            magnitude=float(d["magnitude"]),
            unit=str(d.get("unit", "")),
            t_statistic=float(d["t_statistic"]),
            reported_at=int(d["reported_at"]),
            subsystems=tuple(d.get("subsystems", ())),
            candidates=tuple(d.get("candidates", ())),
            other_signals=tuple(d.get("other_signals", ())),
            test=str(d.get("test", "")),
            isolation=str(d.get("isolation", "final")),
            extra={k: v for k, v in d.items() if k not in known},
        )
