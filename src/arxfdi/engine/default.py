"""The default detection mode: calibrated false alarms, candidate sets, accommodation.

The paper's procedure (``[detection] mode = "paper"``, :mod:`arxfdi.engine.paper`) tests each
window with a Student statistic whose variance is estimated from the same 21 residuals: heavy
tails, hence a hand-tuned threshold and many false alarms; it isolates one signature although
some are indistinguishable on one subsystem; and a persistent fault keeps disturbing the
residual and the identification.  The default mode keeps the paper's model, signatures and
robust identification and changes the decision around them.

**Residual and identification.**  ``z(t) = Y_c(t) - phi_c(t)' theta`` on measurements *corrected*
for the faults already diagnosed (accommodation, below).  Identification (eqs. 12-13, RLS or
fixed, as configured) runs ``D = 5m + 1`` samples behind: at real time ``t`` it consumes sample
``t - D``.  Every diagnosis is complete before identification reaches the samples it concerns,
so identification never sees an undiagnosed fault's onset; the common span of every event
(below) is excluded from identification altogether (*freeze*), which is how an outlier never
disturbs the parameters.

**Noise scale.**  ``s^2`` is a clipped running mean of identification's a-priori errors:
``s^2 += (min(e^2, 9 s^2) / kappa - s^2) g_k`` with ``kappa = E[min(Z^2, 9)] = 0.9950``
for Gaussian ``Z`` (unbiased under H0), over samples not frozen, with the gain
``g_k = max(min(1, c / k), 1 / K)``, ``c = 3``, ``K = scale_memory``.  The ramp ``c / k`` weights
the ``j``-th of ``k`` errors like ``(j / k)^(c - 1)``: the start-up transient of identification
(theta from 0, errors many times the noise) fades out instead of staying in an equally weighted
mean (it kept ``s`` at 1.7 sigma_e for hundreds of samples on slowly excited streams, masking
faults), at the price of an effective sample size of ``(2c - 1) k / c^2 = 0.56 k``, which the
threshold's degrees of freedom use; after ``cK`` updates the gain is ``1 / K`` (memory ``K``).
The robust identification (``method = "robust"``) classifies against this scale: eq. 13's
``delta(t) = 1`` iff ``|e| > 3 s`` and a regular sample has weight ``r(t) = s^2``
(:func:`arxfdi.engine.identification.update` with ``scale2``); before the scale is established (the
first ``warmup / 2`` scale updates) every sample is regular with ``r = sigma_1(0)^2``.

**Detection** (generalised likelihood ratio with known variance).  For signature ``h_i`` and
onset ``d``, over ``L`` samples: ``g_i(d, L) = sum_k h_i(k) z(d + k) / (s ||h_i[0:L]||)``.  At
each real time ``t`` the statistics of onset ``d = t - L + 1`` are formed for ``L = m + 1``
(every signature) and ``L = 3m + 1`` (signatures that persist beyond ``m + 1`` samples: their
evidence keeps accumulating).  Under H0 each is Student with the scale's degrees of freedom
(Gaussian in the long run): with ``N_h`` statistics per sample the threshold is
``c = t_{dof}^{-1}(1 - r / (2 N_h))`` for ``r = false_alarms_per_million * 1e-6`` per sample
(Bonferroni: conservative, since the statistics are correlated and exceedances cluster).  An
explicit ``[detection] threshold`` replaces ``c`` (for example from ``arxfdi calibrate``).

*Parameter uncertainty.*  The residuals of a window are predictions with the current estimate,
so under H0 ``Z = e + Phi_c (theta - theta_hat)``: while identification converges (or with
slowly varying inputs) the second term is correlated over the window and resembles a step.
With ``C`` the estimate's covariance (``P`` for the robust reading, whose regular samples have
weight ``1 / s^2``; ``s^2 P`` for plain RLS; none for ``fixed``), the variance of ``g_i`` is
``kappa_i = 1 + v_i' C v_i / (s^2 ||h_i||^2)`` with ``v_i = sum_k h_i(k) phi_c(d + k)``.
That is its variance *under H0*: the regressors of the window are moved by the fault being
tested (a fault on the output or an input sensor enters ``phi``; in a closed loop the
controller moves the inputs), so ``v_i`` is formed with the ``L`` regressors *before* the
onset hypothesis, ``phi_c(d - L + k)`` (the window's own at the start of a segment, where
those are not available).  Identification is frozen over every common span and runs ``D``
behind, so ``C`` is the covariance of the estimate that predicts the window.
A statistic that reaches ``c`` is divided by ``sqrt(kappa_i)`` before the decision (the others
cannot pass: ``kappa >= 1``), so the cost is paid only at would-be alarms; the trace keeps the
raw ``g_i``.  ``kappa - 1`` is about ``p / n`` after ``n`` updates for white inputs (1 % at
``n = 1000``) and up to ``L p / n`` for slowly varying ones.

**Alarm first** (issue 15).  Detection at real time ``t_D`` by the hypothesis of onset ``d*``
is reported at once (:meth:`DefaultEngine._pending`): revision 0 of a new id with
``isolation = "pending"``, the pairs below fitted on the residuals so far ``[d* - m, t_D]`` (onsets
up to ``t_D - m``).  Its isolation is revision 1 of the same id.

**Isolation with candidate sets.**  The detection opens a common span
``S = [d* - m, max(d* + 3m, t_D + m)]``; at its end every pair
``(i, d)`` with ``d`` in ``[d* - m, t_D]`` (a long-span detection may come well after the onset)
is fitted on the same span: ``omega = H'Z / H'H``, ``chi2 = (H'Z)^2 / (s^2 H'H)`` (``H`` zero before
``d``).  The best pair gives location, shape, onset and magnitude; for every signature its best
onset is a *candidate* when ``chi2_best - chi2_i <= chi2_1^{-1}(1 - candidate_level)`` (the
likelihood-ratio test of the two explanations with known variance), with ``onset_range`` the
first and last onsets of that signature that pass the same test: the candidate set is the set of
(signature, onset) pairs not significantly worse than the best.  *Confirmation*: if even the
best pair has ``chi2 < c^2`` on the common span (the window crossed ``c`` by chance and the
samples that followed did not carry it on), the alarm is withdrawn (revision 1,
``isolation = "withdrawn"``) and the search resumes after the detection time.  *Bursts*:
outlier-like diagnoses whose onsets follow each other within ``BURST_SPANS`` common spans are
revisions of one event (:meth:`DefaultEngine._decide`).

**Noise model** (:mod:`arxfdi.engine.noise`, ``[noise] ar`` and ``dof``).  The residual is
whitened, ``w = C(q) z`` (``zbuf`` holds ``w``, ``zraw`` the raw ``z`` behind it), every
signature and the parameter uncertainty's regressors alike, and each statistic is divided by
its tail factor ``f_i`` (Student-t innovations) before the decision and the confirmation.

**Accommodation.**  The diagnosed fault ``omega P_D(q) xi^d`` is subtracted from its measured
signal (the output or an input; for the equation noise, from the regressand) from its onset on,
the stored residuals are corrected, and its magnitude keeps being re-estimated by recursive
least squares on the corrected residual with regressor ``h(t - d)``.  When the number of samples
since the onset doubles, a significant change (more than 3 standard errors) is emitted as a
revision: same ``id``, ``revision + 1``.  A second, different fault is detected on the corrected
residual as usual.

**Re-isolation** (:meth:`DefaultEngine._revisions`).  A step or drift diagnosed with several
candidate pairs keeps refitting all of them for ``SETTLE_SPANS`` common spans (span fit plus
moments of the residual without its correction; past the transient of ``P_L`` a step's
signature is constant and a drift's linear, :func:`tail_coefficients`); a pair better than the
accommodated one by more than ``c^2`` replaces it, the checkpoints narrow the candidate set,
and meanwhile a new detection needs ``SETTLE_FACTOR c``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import lru_cache

import numpy as np
from scipy import stats

from arxfdi.engine.decision import Detection
from arxfdi.engine.identification import IdentificationState, update
from arxfdi.engine.noise import (
    NoiseLaw,
    clip_level,
    robust_factors,
    tail_factors,
    whiten_rows,
)
from arxfdi.engine.paper import EngineSpec, RunOutput, in_range, run_by_steps
from arxfdi.model.faults import NOISE, location_polynomial

__all__ = [
    "DefaultEngine",
    "default_threshold",
    "noise_setup",
    "persistent_signatures",
    "residual_statistics",
    "scale_dof",
    "scale_gain",
]

#: Ramp of the scale's gain: ``gain_n = max(min(1, SCALE_RAMP / n), 1 / K)`` (see the module
#: docstring, *Noise scale*).
SCALE_RAMP = 3.0

#: After an ambiguous persistent diagnosis, for this many common spans re-isolation resolves
#: the candidates (see DefaultEngine._revisions) and a new detection needs SETTLE_FACTOR times
#: the threshold: what follows is first evidence for the re-isolation (a misdiagnosed drift's
#: residual looks like a new step), while a large new fault is still seen.  Re-isolation uses
#: the residuals of that horizon only (later, a growing drift's evidence is dominated by the
#: parameter estimate's error, not by what tells the candidates apart).
SETTLE_SPANS = 4
SETTLE_FACTOR = 2.0

#: A burst: outlier-like diagnoses whose onsets follow each other within this many common
#: spans are revisions of one event (DefaultEngine._decide; the re-isolation's horizon).
BURST_SPANS = SETTLE_SPANS


def raw_width(D: int, m: int, max_lag: int, order: int = 0) -> int:
    """Samples of the raw buffers: identification ``D`` behind, and the regressors of the
    ``3m + 1`` samples before a long-span onset hypothesis (parameter uncertainty), with the
    ``order`` earlier ones the noise model's whitening ``C(q)`` of that order reaches."""
    return max(D + 1, 2 * (3 * m + 1) + order) + max_lag


def fit_width(arr: np.ndarray, width: int, fill: float = np.nan) -> np.ndarray:
    """``arr`` (samples along axis 0, newest last) padded at the front with ``fill`` to
    ``width`` rows: a buffer of a checkpoint written with a shorter window (before issue 15)."""
    arr = np.asarray(arr, float)
    short = width - arr.shape[0]
    if short <= 0:
        return arr[-width:] if width else arr[:0]
    pad = np.full((short, *arr.shape[1:]), fill)
    return np.concatenate((pad, arr))


def scale_gain(n: int, memory: int) -> float:
    """Gain of the ``n``-th update of the noise scale (``n >= 1``)."""
    return max(min(1.0, SCALE_RAMP / n), 1.0 / memory)


@lru_cache(maxsize=64)
def threshold_table(p_tail: float, memory: int) -> np.ndarray:
    """Student thresholds ``t_dof^-1(1 - p_tail)`` for ``dof = 1 .. 2 memory - 1`` (cached,
    read-only: ten thousand quantiles took two thirds of a diagnoser's construction)."""
    table = np.ascontiguousarray(stats.t.isf(p_tail, np.arange(1, 2 * memory)), dtype=float)
    table.setflags(write=False)
    return table


def scale_dof(n: int, memory: int) -> int:
    """Degrees of freedom of the scale after ``n`` updates, for the Student threshold.

    The weights of the ramped mean grow like ``j^(c-1)`` (``c = SCALE_RAMP``): its effective
    sample size is ``(2c - 1) n / c^2``; an exponentially weighted mean of memory ``K`` has
    ``2K - 1``.  Returns ``min(max(ESS - 1, 1), 2K - 1)``.
    """
    c = SCALE_RAMP
    ess = int((2.0 * c - 1.0) * n / (c * c))
    return min(max(ess - 1, 1), 2 * memory - 1)


#: E[min(Z^2, 9)] for standard normal Z: the clipped second moment.
KAPPA = float(
    stats.chi2.cdf(9.0, 3) + 9.0 * 2.0 * stats.norm.sf(3.0)
)  # E[Z^2 1{|Z|<3}] = P(chi2_3 < 9)


def persistent_signatures(spec: EngineSpec, theta: np.ndarray | None = None) -> np.ndarray:
    """Signatures whose shape still acts after ``m + 1`` samples (steps, drifts, ...)."""
    m = spec.m
    out = []
    for sh in spec.bank.shapes:
        r = sh.response(3 * m + 1)
        out.append(bool(np.any(np.abs(r[m + 1 :]) > 1e-9 * max(1.0, np.abs(r).max()))))
    n_d = len(spec.bank.shapes)
    return np.array([out[i % n_d] for i in range(spec.bank.size)])


def default_threshold(rate_per_million: float, n_stats: int, dof: float | None = None) -> float:
    """Detection threshold ``c`` with ``n_stats`` statistics per sample (Bonferroni)."""
    p = rate_per_million * 1e-6 / (2.0 * n_stats)
    if dof is None or not np.isfinite(dof):
        return float(stats.norm.isf(p))
    return float(stats.t.isf(p, dof))


def noise_setup(spec: EngineSpec, noise: NoiseLaw | None, rate: float, n_stats: int) -> tuple:
    """The noise model's constants (:mod:`arxfdi.engine.noise`):
    ``(noise, cw, f_short, f_long, fr_short, fr_long, clip)``.

    ``noise`` is ``None`` if the model says nothing; ``cw`` the whitening taps of ``C(q)``
    (``[1.]`` without one); ``f_*`` the tail factors of the short (``m + 1``) and long
    (``3m + 1``) spans (ones without a model), computed from the configured ``theta`` at the
    Gaussian threshold ``c`` of the false-alarm target ``[detection] false_alarms_per_million``
    (never at an explicit threshold: the factors put every statistic on the Gaussian scale the
    target assigns to it, and a threshold -- derived or calibrated by ``arxfdi calibrate`` on
    these very statistics -- is applied to them); with
    Student-t tails, ``fr_*`` the factors of the winsorised statistics of the persistent
    signatures (``inf``: not used) and ``clip`` their clipping level ``b`` in units of ``s``
    (0: none).  A signature with both statistics gives each half of its tail, ``Q(c)``.
    """
    N, m = spec.bank.size, spec.m
    inf = np.full(N, np.inf)
    if noise is None or noise.empty:
        return None, np.ones(1), np.ones(N), np.ones(N), inf, inf.copy(), 0.0
    cw = noise.whitening
    c = default_threshold(rate, n_stats)
    H = whiten_rows(spec.bank.matrix(spec.structure, spec.ident0.theta, 3 * m + 1), cw)
    if noise.dof is None:
        return (noise, cw, tail_factors(H[:, : m + 1], c, noise), tail_factors(H, c, noise),
                inf, inf.copy(), 0.0)  # fmt: skip
    pers = persistent_signatures(spec)
    half = float(stats.norm.sf(c))
    out = []
    for L in (m + 1, 3 * m + 1):
        fr = np.full(N, np.inf)
        fr[pers] = robust_factors(H[pers, :L], c, noise, half)
        tails = np.where(np.isfinite(fr), half, 2.0 * half)
        out.append((tail_factors(H[:, :L], c, noise, tails), fr))
    (fs, frs), (fl, frl) = out
    return noise, cw, fs, fl, frs, frl, clip_level(noise)


def residual_statistics(spec: EngineSpec, noise: NoiseLaw | None, theta: np.ndarray,
                        z: np.ndarray, scale: float,
                        rate: float) -> list[tuple[int, int, np.ndarray]]:  # fmt: skip
    """The default mode's detection statistics over a record of raw residuals ``z`` (the
    trace's ``z``), as :meth:`DefaultEngine._glr` forms them sample by sample, before the
    parameter-uncertainty factor: ``[(i, L, g)]`` for every signature ``i`` and span ``L``
    (``m + 1``; ``3m + 1`` too for the persistent ones), ``g[t]`` the statistic of onset
    ``t - L + 1`` completed at sample ``t`` (NaN where a residual of its span is missing).

    With a noise model ``noise`` (:func:`noise_setup` at the false-alarm target ``rate``)
    the residual is whitened, ``w = C(q) z``, the signatures at ``theta`` alike, each
    statistic is divided by its tail factor, and a persistent signature takes the larger of
    its raw and winsorised statistics; without one ``g = h'z / (s ||h||)``.  ``arxfdi
    calibrate`` fits its tail to these (:func:`arxfdi.tune.calibrate.default_statistics`).
    """
    m = spec.m
    pers = persistent_signatures(spec)
    n_stats = spec.bank.size + int(pers.sum())
    noise, cw, f_s, f_l, fr_s, fr_l, clip = noise_setup(spec, noise, rate, n_stats)
    z = np.asarray(z, dtype=float)
    n = z.size
    w = z.copy()
    for j in range(1, cw.size):  # w(t) = sum_j C_j z(t - j); NaN until r residuals exist
        w[j:] += cw[j] * z[:-j]
        w[:j] = np.nan
    H = spec.bank.matrix(spec.structure, theta, 3 * m + 1)
    if cw.size > 1:
        H = whiten_rows(H, cw)
    bad = ~np.isfinite(w)
    w0 = np.where(bad, 0.0, w)
    wc = np.clip(w0, -clip * scale, clip * scale) if clip > 0.0 else None
    out = []
    for i, h in enumerate(H):
        for L in (m + 1, 3 * m + 1) if pers[i] else (m + 1,):
            hl = h[:L]
            hh = float(hl @ hl)
            if n < L or not hh > 0:
                continue
            short = L == m + 1
            f = (f_s if short else f_l)[i] if noise is not None else 1.0
            norm = scale * math.sqrt(hh)
            nbad = np.convolve(bad.astype(float), np.ones(L), mode="valid")
            vals = np.correlate(w0, hl, mode="valid") / norm / f
            fr = (fr_s if short else fr_l)[i] if noise is not None else np.inf
            if wc is not None and np.isfinite(fr):
                vr = np.correlate(wc, hl, mode="valid") / norm / fr
                vals = np.where(np.abs(vr) > np.abs(vals), vr, vals)
            g = np.full(n, np.nan)
            g[L - 1 :] = np.where(nbad > 0, np.nan, vals)
            out.append((i, L, g))
    return out


class _ShapeClock:
    """The impulse response ``r(k)`` of ``P_D`` over a sliding range of lags (O(1) memory)."""

    def __init__(self, num: tuple, den: tuple, window: int) -> None:
        self.num = np.asarray(num, float)
        self.den = np.asarray(den, float)
        self.window = window
        self.values = np.zeros(window)  # r(age - window + 1 .. age)
        self.age = -1

    def advance_to(self, age: int) -> None:
        """``r(k) = (num[k] - sum_{j >= 1} den[j] r(k - j)) / den[0]`` for the ages up to
        ``age`` (the recursion of ``P_D``'s impulse response; ``num[k] = 0`` past its end),
        on a list of the latest values (the same float operations in the same order as on
        the array, without a new array per step)."""
        if self.age >= age:
            return
        num, den, window = self.num.tolist(), self.den.tolist(), self.window
        values = self.values.tolist()  # r(self.age - window + 1 .. self.age), newest last
        while self.age < age:
            k = self.age + 1
            acc = num[k] if k < len(num) else 0.0
            for j in range(1, len(den)):
                if k - j >= 0 and j <= window:
                    acc -= den[j] * values[-j]
            values.append(acc / den[0])
            if len(values) > 2 * window:
                del values[:-window]
            self.age = k
        self.values = np.array(values[-window:], dtype=float)

    def at(self, lag: int) -> float:
        if lag < 0 or lag > self.age or lag <= self.age - self.window:
            return 0.0
        return float(self.values[lag - self.age - 1])


#: shapes whose signature is a polynomial in the lag after the transient of P_L (re-isolation):
#: (num, den) -> degree of the tail (None: the signature vanishes)
_TAIL_SHAPES = {((1.0,), (1.0,)): None, ((1.0,), (1.0, -1.0)): 0, ((1.0,), (1.0, -2.0, 1.0)): 1}


def tail_coefficients(p_l: np.ndarray, num: tuple, den: tuple, delta: int) -> tuple[float, float]:
    """``(a, b)`` with ``h(tau + delta) = a + b tau`` past the transient (re-isolation).

    ``h(lag) = sum_j p_l(j) r(lag - j)`` with ``r`` the shape's response: 0 (outlier),
    1 (step), ``lag + 1`` (drift), so ``h = P_L(1)`` for a step and
    ``P_L(1) (lag + 1) - sum_j j p_l(j)`` for a drift, ``lag = tau + delta``.
    """
    deg = _TAIL_SHAPES[(tuple(num), tuple(den))]
    if deg is None:
        return 0.0, 0.0
    c = float(np.sum(p_l))
    if deg == 0:
        return c, 0.0
    j1 = float(np.arange(p_l.size) @ p_l)
    return c * (delta + 1) - j1, c


def _clock_at_age(shape, window: int, age: int) -> _ShapeClock:
    """A clock of ``shape`` advanced to ``age`` (closed form for the tail shapes)."""
    clock = _ShapeClock(shape.num, shape.den, window)
    key = (tuple(shape.num), tuple(shape.den))
    if key in _TAIL_SHAPES:
        k = np.arange(age - window + 1, age + 1, dtype=float)
        deg = _TAIL_SHAPES[key]
        vals = (k == 0) * 1.0 if deg is None else (k >= 0) * (1.0 if deg == 0 else k + 1.0)
        clock.values = np.asarray(vals, float)
        clock.age = age
    else:
        clock.advance_to(age)
    return clock


@dataclass
class _ActiveFault:
    event_id: int
    revision: int
    index: int
    onset: int
    omega: float
    p_omega: float  # variance factor of omega (times s^2)
    reported: float
    checkpoint: int
    clock: _ShapeClock
    candidates: tuple = field(default=())
    # re-isolation (see _reisolate): every candidate's (index, onset, N, D) on the common span,
    # and the moments [sum z_f, sum tau z_f, n, sum tau, sum tau^2] of the raw residual
    # z_f = z + omega g since ``track_from``, tau = t - origin
    alts: tuple = field(default=())
    origin: int = 0
    track_from: int = 0
    moments: np.ndarray = field(default_factory=lambda: np.zeros(5))


def onset_fits(
    H: np.ndarray,
    Zc: np.ndarray,
    Zr: np.ndarray | None,
    missing: np.ndarray,
    offsets: np.ndarray,
    s2: float,
) -> tuple:
    """The per-onset loop of :meth:`DefaultEngine._span_fits`: every signature at every onset.

    ``Zc`` holds the span's residuals (zero where ``missing``), ``H`` the signatures over the
    span, ``offsets`` the onsets relative to the span's first sample.  Signature ``i`` with
    onset offset ``o`` is ``H_d = [0 .. 0, h_i(0 .. n - 1 - o)]`` with its missing samples set
    to zero; returns ``(chi, om, hhs, chi_r)`` with ``hhs = H_d'H_d``, ``om = H_d'Z / H_d'H_d``,
    ``chi = (H_d'Z)^2 / (s2 H_d'H_d)`` and ``chi_r`` the same of the winsorised residual ``Zr``
    (``None`` without one); ``chi = chi_r = -inf`` and ``om = 0`` for a signature without
    energy (``H_d'H_d = 0``).  ``arxfdi.engine.default_kernel`` has the compiled twin.
    """
    N, n = H.shape[0], Zc.shape[0]
    chi = np.full((N, offsets.size), -np.inf)
    om = np.zeros((N, offsets.size))
    hhs = np.zeros((N, offsets.size))
    chi_r = None if Zr is None else np.full((N, offsets.size), -np.inf)
    any_missing = bool(missing.any())
    for k, o in enumerate(offsets):
        Hd = np.zeros((N, n))
        Hd[:, o:] = H[:, : n - o]
        if any_missing:
            Hd[:, missing] = 0.0
        hh = np.einsum("ij,ij->i", Hd, Hd)
        hz = Hd @ Zc
        good = hh > 0
        hhs[:, k] = hh
        if good.all():  # the usual case: the same element-wise operations, no masks
            om[:, k] = hz / hh
            chi[:, k] = hz**2 / (s2 * hh)
            if Zr is not None:
                chi_r[:, k] = (Hd @ Zr) ** 2 / (s2 * hh)
            continue
        om[good, k] = hz[good] / hh[good]
        chi[good, k] = hz[good] ** 2 / (s2 * hh[good])
        if Zr is not None:
            chi_r[good, k] = (Hd[good] @ Zr) ** 2 / (s2 * hh[good])
    return chi, om, hhs, chi_r


class DefaultEngine:
    """Per-sample engine of the default mode (see the module docstring)."""

    def __init__(self, spec: EngineSpec, *, rate_per_million: float, candidate_level: float,
                 scale_memory: int, threshold: float | None, sigma1: float,
                 post: int | None = None, noise: NoiseLaw | None = None) -> None:  # fmt: skip
        self.spec = spec
        self.m = spec.m
        m = spec.m
        self.post = 3 * m if post is None else post  # common span ends at d* + post or later
        # the span starts at d* - m and ends at max(d* + post, t_det + m), t_det <= d* + 3m
        self.span = max(self.post, 4 * m) + m + 1
        self.D = self.span  # identification lag: every span is decided before it is identified
        self.rate = rate_per_million
        self.level = candidate_level
        self.K = scale_memory
        self.fixed_threshold = threshold
        self.sigma1 = sigma1
        self.persistent = persistent_signatures(spec)
        self.n_stats = spec.bank.size + int(self.persistent.sum())
        self.chi2_margin = float(stats.chi2.isf(candidate_level, 1))
        # threshold per degrees of freedom of the scale, 1 .. 2K - 1 (then constant)
        p_tail = rate_per_million * 1e-6 / (2.0 * self.n_stats)
        self._thr_table = threshold_table(p_tail, scale_memory)
        s = spec.structure
        self._loc_kind = []  # per location: ("y", -1) | ("u", j) | ("e", -1)
        for loc in spec.bank.locations:
            if loc == s.output:
                self._loc_kind.append(("y", -1))
            elif loc == NOISE:
                self._loc_kind.append(("e", -1))
            else:
                self._loc_kind.append(("u", s.input_index(loc)))
        self._set_noise(noise)
        self.reset()

    def _set_noise(self, noise: NoiseLaw | None) -> None:
        """The noise model (:func:`noise_setup`)."""
        (self.noise, self.cw, self.f_short, self.f_long, self.fr_short, self.fr_long,
         self.clip) = noise_setup(self.spec, noise, self.rate, self.n_stats)  # fmt: skip

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        s = self.spec.structure
        self.W = raw_width(self.D, self.m, s.max_lag, self.cw.size - 1)
        self.t = 0
        self.raw_y = np.full(self.W, np.nan)  # samples t-W+1 .. t
        self.raw_u = np.full((self.W, s.p), np.nan)
        self.zbuf = np.full(self.span, np.nan)  # w(t-span+1 .. t): whitened (= z without noise)
        self.zraw = np.full(self.span, np.nan)  # z(t-span+1 .. t): the raw residuals
        self.seg_start = 0
        self.seg_updates = 0  # identification updates in this segment
        self.first_ever = -1
        self.ident = self.spec.ident0.copy()
        self.scale2 = self.sigma1**2
        self.scale_n = self.spec.scale_prior  # commissioned: [noise] samples (EngineSpec)
        self.n_skipped = 0
        self.next_id = 0
        self.active: list[_ActiveFault] = []
        self.frozen: list[tuple[int, int]] = []  # identification excluded on [a, b]
        self.resume_at = 0
        self.open = False
        self.open_onset = -1
        self.open_detect = -1
        self.open_decide = -1
        self.open_time = -1
        self.open_alarmed = True  # the open detection raised its alarm (revision 0, pending)
        self.burst_id = -1  # event of the current burst of outlier-like diagnoses (-1: none)
        self.burst_until = -1  # a detection with its onset up to here continues the burst
        self.burst_rev = 0  # the burst event's last revision
        self.last_z = np.nan
        self.last_t_row: np.ndarray | None = None

    @property
    def theta(self) -> np.ndarray:
        return self.ident.theta

    @property
    def scale(self) -> float:
        return float(np.sqrt(self.scale2))

    def threshold(self) -> float:
        if self.fixed_threshold is not None:
            return self.fixed_threshold
        return float(self._thr_table[scale_dof(self.scale_n, self.K) - 1])

    # -------------------------------------------------------------- corrections
    def _correction(self, loc_index: int, sample: int) -> float:
        """Sum of the diagnosed faults at location ``loc_index`` at ``sample``."""
        total = 0.0
        n_d = len(self.spec.bank.shapes)
        for f in self.active:
            if f.index // n_d == loc_index and sample >= f.onset:
                total += f.omega * f.clock.at(sample - f.onset)
        return total

    def _corrected(self, sample: int) -> tuple[np.ndarray, np.ndarray, float] | None:
        """Corrected ``(phi, y, regressand)`` of ``sample`` from the raw buffers, or None."""
        s = self.spec.structure
        L = s.max_lag
        first = self.t - self.W  # the buffers hold samples first .. self.t - 1
        k = sample - first
        if k - L < 0 or sample - L < self.seg_start:
            return None
        ys = self.raw_y[k - L : k + 1].copy()  # samples sample-L .. sample
        us = self.raw_u[k - L : k + 1].copy()
        reg_corr = 0.0
        for li, (kind, j) in enumerate(self._loc_kind):
            if not self.active:
                break
            if kind == "y":
                ys -= [self._correction(li, q) for q in range(sample - L, sample + 1)]
            elif kind == "u":
                us[:, j] -= [self._correction(li, q) for q in range(sample - L, sample + 1)]
            else:
                reg_corr += self._correction(li, sample)
        parts = [ys[L - s.na : L][::-1]]
        for j, sp in enumerate(s.inputs):
            parts.append(us[L - np.arange(sp.delay, sp.delay + sp.nb), j])
        phi = np.concatenate(parts)
        y = ys[L]
        if not (np.isfinite(y) and np.all(np.isfinite(phi))):
            return None
        return phi, y, y - reg_corr

    def _is_frozen(self, sample: int) -> bool:
        if self.open and sample >= self.open_onset - self.m:
            return True
        return any(a <= sample <= b for a, b in self.frozen)

    # --------------------------------------------------------------- segments
    def new_segment(self) -> list[tuple[Detection, int]]:
        out = self._decide(self.t - 1) if self.open else []  # close with what it has
        self.raw_y[:] = np.nan
        self.raw_u[:] = np.nan
        self.zbuf[:] = np.nan
        self.zraw[:] = np.nan
        self.seg_start = self.t
        self.seg_updates = 0
        return out

    # -------------------------------------------------------------- signatures
    def _signatures(self, length: int) -> np.ndarray:
        """Every signature over ``length`` samples, whitened by ``C(q)`` (noise model)."""
        spec = self.spec
        theta = spec.ident0.theta if spec.fixed_h is not None else self.ident.theta
        H = spec.bank.matrix(spec.structure, theta, length)
        return H if self.cw.size == 1 else whiten_rows(H, self.cw)

    def _taps(self, theta: np.ndarray, loc: str) -> np.ndarray:
        """Taps of ``P_L(q) C(q)``: a location's polynomial, whitened (noise model)."""
        p_l = location_polynomial(self.spec.structure, theta, loc)
        return p_l if self.cw.size == 1 else np.convolve(p_l, self.cw)

    def _whitened(self, z: float) -> float:
        """``w(t) = z(t) - sum_j c_j z(t - j)`` with the stored raw residuals (NaN if one is
        missing); ``zraw`` must end at ``t - 1``."""
        if self.cw.size == 1:
            return z
        r = self.cw.size - 1
        return float(z + self.cw[1:] @ self.zraw[::-1][:r])

    # ------------------------------------------------------------------- step
    def step(self, y: float, u: np.ndarray) -> list[tuple[Detection, int]]:
        spec, m = self.spec, self.m
        y, u = in_range(y, u)
        if not (np.isfinite(y) and np.all(np.isfinite(u))):
            self.n_skipped += 1
        t = self.t
        self.t = t + 1  # buffers now end at sample t
        self.raw_y = np.append(self.raw_y[1:], y)
        self.raw_u = np.vstack((self.raw_u[1:], u[None, :]))
        for f in self.active:
            f.clock.advance_to(t - f.onset)
        out: list[tuple[Detection, int]] = []
        # 1. detection residual on corrected data
        cur = self._corrected(t)
        z = np.nan
        if cur is not None:
            phi, _, yr = cur
            z = float(yr - phi @ self.ident.theta)
        w = self._whitened(z)  # the detection's residual (z itself without a noise model)
        self.zraw = np.append(self.zraw[1:], z)
        self.zbuf = np.append(self.zbuf[1:], w)
        self.last_z = z
        # 2. magnitude tracking of accommodated faults (not while a new detection is open)
        if np.isfinite(w) and not self.open and self.active:
            self._track(t, w)
        # 3. delayed identification of sample t - D, and the noise scale
        self._identify(t - self.D)
        # 4. detection statistics for onsets completed now
        self.last_t_row = None
        enabled = self.seg_updates >= spec.warmup and self.scale_n >= max(2, spec.warmup // 2)
        if enabled:
            H = self._signatures(3 * m + 1)
            short = self._glr(H, t - m, m + 1)
            self.last_t_row = short
            if not self.open:
                best_abs, best_d = -1.0, -1
                cand = [(short, t - m, m + 1)]
                if self.persistent.any():
                    long_ = self._glr(H, t - 3 * m, 3 * m + 1)
                    long_[~self.persistent] = 0.0
                    cand.append((long_, t - 3 * m, 3 * m + 1))
                cand = [c for c in cand if c[1] >= self.resume_at and np.all(np.isfinite(c[0]))]
                for g, d, _ in cand:
                    a = float(np.max(np.abs(g)))
                    if a > best_abs:
                        best_abs, best_d = a, d
                thr = self.threshold() * (SETTLE_FACTOR if self._settling(t) else 1.0)
                if best_d >= 0 and best_abs >= thr and spec.method != "fixed":
                    # parameter uncertainty: only statistics that reach the threshold
                    best_abs, best_d = -1.0, -1
                    for g, d, length in cand:
                        a = self._uncertain_max(H, g, d, length, thr)
                        if a > best_abs:
                            best_abs, best_d = a, d
                if best_d >= 0 and best_abs >= thr:
                    self.open = True
                    self.open_onset = best_d
                    self.open_detect = best_d
                    self.open_time = t
                    self.open_decide = max(best_d + self.post, t + m)
                    out.extend(self._pending(t))  # alarm first: the isolation follows
        # 5. isolation at the end of the common span
        if self.open and t >= self.open_decide:
            out.extend(self._decide(t))
        # 6. revisions of accommodated faults; forget those whose shape no longer acts
        out.extend(self._revisions(t))
        if self.active:
            self._prune(t)
        return out

    def _glr(self, H: np.ndarray, onset: int, length: int) -> np.ndarray:
        """``g_i(onset, length) / f_i`` for every signature (``NaN`` if residuals are missing;
        ``f_i`` the tail factor of the noise model for this span, 1 without one)."""
        t = self.t - 1
        first = t - self.span + 1
        a = onset - first
        if a < 0:
            return np.full(H.shape[0], np.nan)
        Z = self.zbuf[a : a + length]
        if Z.size < length or not np.all(np.isfinite(Z)):
            return np.full(H.shape[0], np.nan)
        h = H[:, :length]
        hh = np.einsum("ij,ij->i", h, h)
        hz = h @ Z
        s = self.scale
        with np.errstate(divide="ignore", invalid="ignore"):
            g = np.where(hh > 0, hz / (s * np.sqrt(np.where(hh > 0, hh, 1.0))), 0.0)
        if self.noise is None:
            return g
        short = length == self.m + 1
        g = g / (self.f_short if short else self.f_long)
        if self.clip > 0.0:  # the winsorised statistic of the persistent signatures
            fr = self.fr_short if short else self.fr_long
            with np.errstate(divide="ignore", invalid="ignore"):
                gr = (
                    np.where(
                        hh > 0,
                        (h @ np.clip(Z, -self.clip * s, self.clip * s))
                        / (s * np.sqrt(np.where(hh > 0, hh, 1.0))),
                        0.0,
                    )
                    / fr
                )
            g = np.where(np.abs(gr) > np.abs(g), gr, g)
        return g

    def _settling(self, t: int) -> bool:
        """True while a persistent fault diagnosed less than ``4 span`` samples ago still has
        several candidates: its re-isolation explains what follows unless a new detection
        reaches ``SETTLE_FACTOR`` times the threshold."""
        return any(f.alts and len(f.candidates) > 1
                   and t < f.track_from + SETTLE_SPANS * self.span
                   for f in self.active)  # fmt: skip

    def _uncertain_max(self, H: np.ndarray, g: np.ndarray, d: int, length: int,
                       thr: float) -> float:  # fmt: skip
        """``max |g_i| / sqrt(kappa_i)`` over the ``|g_i| >= thr`` of onset ``d`` (else -1).

        ``kappa_i = 1 + v_i' C v_i / (s^2 h_i'h_i)`` with ``v_i = sum_k h_i(k) phi_c(d - L + k)``
        over the ``L = length`` regressors *before* the onset hypothesis, and ``C`` the
        covariance of the parameter estimate (``P`` for the robust reading, whose regular
        samples are weighted ``1 / s^2``; ``s^2 P`` for plain RLS).  The variance the statistic
        has under H0 is wanted; the regressors of the window itself are moved by the fault
        being tested (a sensor fault on an input or the output enters ``phi``; in a closed
        loop the controller moves the inputs), and with them ``v_i`` grew with the fault and
        deflated its own evidence (issue 15: a raw 14.7 divided by ``sqrt(14)``).  The ``L``
        samples before the onset are what the regressors are without it.  Where they are not
        all available (the start of a segment) the window's own are used.
        """
        idx = np.flatnonzero(np.abs(g) >= thr)
        if idx.size == 0:
            return -1.0
        r = self.cw.size - 1  # with whitening the regressors are whitened too: C(q) phi
        rows = [self._corrected(d - length + k) for k in range(-r, length)]
        if any(x is None for x in rows):
            rows = [self._corrected(d + k) for k in range(-r, length)]
        if any(x is None for x in rows):
            return float(np.max(np.abs(g[idx])))
        Phi = np.array([x[0] for x in rows])  # (r + length, n_params): samples base - r ..
        C = self.ident.P if self.spec.method == "robust" else self.scale2 * self.ident.P
        h = H[idx, :length]
        # v = sum_k h(k) (C(q) phi)(base + k) = sum_j phi(base + j) sum_q c_q h(j + q)
        coef = np.zeros((idx.size, r + length))
        for q, cq in enumerate(self.cw):
            coef[:, r - q : r - q + length] += cq * h
        V = coef @ Phi
        q = np.einsum("ij,jk,ik->i", V, C, V)
        hh = np.einsum("ij,ij->i", h, h)
        kappa = 1.0 + q / (self.scale2 * hh)
        return float(np.max(np.abs(g[idx]) / np.sqrt(kappa)))

    def _identify(self, sample: int) -> None:
        if sample < self.seg_start or self._is_frozen(sample):
            return
        cur = self._corrected(sample)
        if cur is None:
            return
        phi, _, yr = cur
        established = self.scale_n >= max(2, self.spec.warmup // 2)
        self.ident, e, ok = update(
            self.ident,
            phi,
            yr,
            method=self.spec.method,
            forgetting=self.spec.forgetting,
            scale2=self.scale2 if established else self.sigma1**2,
            classify=established,
        )
        if not ok:
            return
        if self.first_ever < 0:
            self.first_ever = self.t - 1
        self.seg_updates += 1
        if self.seg_updates > self.spec.warmup // 2 or self.scale_n > 0:
            c2 = 9.0 * self.scale2
            self.scale_n += 1
            gain = scale_gain(self.scale_n, self.K)
            self.scale2 += (min(e * e, c2) / KAPPA - self.scale2) * gain

    # --------------------------------------------------------------- isolation
    _onset_fits = staticmethod(onset_fits)  # the compiled engine's view has its own

    def _span_fits(self, t: int, b: int, last_onset: int | None = None) -> tuple:
        """Fits of every ``(signature, onset)`` pair of the open detection on ``[d* - m, b]``.

        Onsets run from ``d* - m`` to ``last_onset`` (default: the detection time; within the
        span, not before ``resume_at``).  Returns
        ``(a, first, onsets, chi, om, hhs, order, best_k, chi_i, chi_r)``:
        ``chi[i, k] = (H'Z)^2 / (s^2 H'H)``, ``om = H'Z / H'H``, ``hhs = H'H`` of signature
        ``i`` with onset ``onsets[k]``, the signatures by decreasing best ``chi`` (``order``)
        and each signature's best onset (``best_k``) with its ``chi`` (``chi_i``);
        ``chi_r`` the same ``chi`` of the winsorised residual (noise model with tails; else
        ``None``).
        """
        spec, m = self.spec, self.m
        d0 = self.open_onset
        first = t - self.span + 1  # zbuf holds samples first .. t
        a = max(d0 - m, first)
        Z = self.zbuf[a - first : b - first + 1]
        ok = np.isfinite(Z)
        Zc = np.where(ok, Z, 0.0)
        H = self._signatures(b - a + 1)
        N = spec.bank.size
        # every onset from m before the detected hypothesis to the detection time
        last = self.open_time if last_onset is None else last_onset
        onsets = [d for d in range(d0 - m, last + 1) if a <= d <= b and d >= self.resume_at]
        if not onsets:
            onsets = [d0]
        s2 = self.scale2
        robust = self.clip > 0.0
        Zr = np.clip(Zc, -self.clip * np.sqrt(s2), self.clip * np.sqrt(s2)) if robust else None
        offsets = np.array(onsets, dtype=np.int64) - a
        chi, om, hhs, chi_r = self._onset_fits(H, Zc, Zr, ~ok, offsets, s2)
        best_k = np.argmax(chi, axis=1)
        chi_i = chi[np.arange(N), best_k]
        order = np.argsort(-chi_i, kind="stable")
        return a, first, onsets, chi, om, hhs, order, best_k, chi_i, chi_r

    def _candidate_set(self, fits) -> tuple[list[dict], list[tuple]]:
        """The candidates (event dicts, best first) and re-isolation pairs of :meth:`_span_fits`:
        every signature whose best fit is within ``chi2_1^-1(1 - candidate_level)`` of the
        best, with the range of its onsets that pass the same test."""
        _, _, onsets, chi, om, hhs, order, best_k, chi_i, _ = fits
        best_chi = float(chi_i[order[0]])
        cands = []
        alts = []
        for i in order:
            if best_chi - chi_i[i] > self.chi2_margin or not np.isfinite(chi_i[i]):
                break
            loc, shape = self.spec.bank.pair(int(i))
            k = int(best_k[i])
            stat = float(np.sign(om[i, k]) * np.sqrt(max(chi_i[i], 0.0)))
            within = np.flatnonzero(best_chi - chi[i] <= self.chi2_margin)  # onsets in the set
            alts.extend(
                (int(i), int(onsets[q]), float(om[i, q] * hhs[i, q]), float(hhs[i, q]))
                for q in within
            )
            cands.append(
                {
                    "location": loc,
                    "shape": shape,
                    "occurred_at": int(onsets[k]),
                    "onset_range": [int(onsets[within.min()]), int(onsets[within.max()])],
                    "magnitude": float(om[i, k]),
                    "statistic": stat,
                    "delta_chi2": float(best_chi - chi_i[i]),
                }
            )
        return cands, alts

    def _fit_detection(self, fits, cands, revision: int, isolation: str) -> Detection:
        """The event of the open detection from its best pair (:meth:`_span_fits`)."""
        _, _, onsets, chi, om, _, order, best_k, _, _ = fits
        i_star = int(order[0])
        k_star = int(best_k[i_star])
        omega = float(om[i_star, k_star])
        return Detection(
            detected_at=self.open_detect,
            occurred_at=int(onsets[k_star]),
            index=i_star,
            magnitude=omega,
            t_statistic=float(np.sign(omega) * np.sqrt(max(float(chi[i_star, k_star]), 0.0))),
            candidates=tuple(cands),
            event_id=self.next_id,
            revision=revision,
            isolation=isolation,
        )

    def _pending(self, t: int) -> list[tuple[Detection, int]]:
        """The alarm of a detection just opened at ``t``: revision 0, ``isolation = "pending"``,
        with the pairs fitted on the residuals so far, ``[d* - m, t]``, for the onsets
        ``d* - m .. t - m`` (at least the ``m + 1`` samples of the short span: a later onset
        has too few samples to tell the signatures apart, and with one sample every signature
        fits equally well).  Nothing else changes: the isolation at the end of the common span
        decides (:meth:`_decide`)."""
        if self.burst_id >= 0 and self.open_onset <= self.burst_until:
            # inside a burst of outlier-like diagnoses: the burst's event already alarms; this
            # detection is reported at its isolation (a revision of the burst, or a new fault:
            # its first samples cannot tell a spike from the start of a step)
            self.open_alarmed = False
            return []
        self.open_alarmed = True
        fits = self._span_fits(t, t, t - self.m)
        cands, _ = self._candidate_set(fits)
        return [(self._fit_detection(fits, cands, 0, "pending"), t)]

    def _decide(self, t: int) -> list[tuple[Detection, int]]:
        """Isolation at the end of the common span: revision 1 of the open detection's alarm,
        ``"final"`` (the fault is accommodated) or ``"withdrawn"`` (not confirmed).

        *Bursts.*  An outlier-like diagnosis (a signature that no longer acts after ``m + 1``
        samples) opens a burst of ``BURST_SPANS`` common spans after its onset; a detection
        whose onset falls in it raised no alarm (:meth:`_pending`): if its isolation is
        outlier-like it is the next revision of the burst's event (and extends the burst),
        otherwise a new fault reported here as revision 0 (a step that begins within the
        burst is reported at its isolation, not at its detection); unconfirmed, it is not
        reported at all.  Chance
        alarms at the target rate ``r`` per sample fall within ``G`` samples of each other
        with probability about ``r G`` (2e-4 for ``G = 204``, ``r = 1e-6``): a string of
        them is a burst of raised noise, one event.
        """
        spec = self.spec
        self.open = False
        fits = self._span_fits(t, min(self.open_onset + self.post, t))
        a, first, onsets, _, om, hhs, order, best_k, chi_i, chi_r = fits
        i_star = int(order[0])
        k_star = int(best_k[i_star])
        best_chi = float(chi_i[i_star])
        c = self.threshold()
        cands, alts = self._candidate_set(fits)
        # confirmed when some explanation reaches the threshold on the span (each chi2 divided
        # by its tail factor of the noise model; 1 without one)
        confirmed = (
            best_chi >= c * c
            if self.noise is None
            else bool(np.max(chi_i / self.f_long**2) >= c * c)
        )
        if not confirmed and chi_r is not None:  # or its winsorised statistic does
            confirmed = bool(np.max(np.max(chi_r, axis=1) / self.fr_long**2) >= c * c)
        if not confirmed:
            # not confirmed: on the common span no explanation reaches the detection's evidence
            self.resume_at = self.open_time + 1
            if not self.open_alarmed:
                return []  # nothing was reported for it
            det = self._fit_detection(fits, cands, 1, "withdrawn")
            self.next_id += 1
            return [(det, t)]
        b = min(self.open_onset + self.post, t)
        onset = int(onsets[k_star])
        omega = float(om[i_star, k_star])
        outlier_like = not bool(self.persistent[i_star])
        if not self.open_alarmed and outlier_like and self.burst_id >= 0:
            self.burst_rev += 1  # the next revision of the burst's event
            det = replace(
                self._fit_detection(fits, cands, self.burst_rev, "final"),
                event_id=self.burst_id,
            )
            event_id, revision, new_id = self.burst_id, self.burst_rev, False
        else:
            revision = 1 if self.open_alarmed else 0
            det = self._fit_detection(fits, cands, revision, "final")
            event_id, new_id = self.next_id, True
            if outlier_like and self.open_alarmed:
                self.burst_id, self.burst_rev = event_id, revision
        if outlier_like and self.burst_id == event_id:
            self.burst_until = onset + BURST_SPANS * self.span
        # accommodation: subtract the fault from its signal; correct the stored residuals
        shape = spec.bank.shapes[i_star % len(spec.bank.shapes)]
        clock = _ShapeClock(shape.num, shape.den, self.W)
        clock.advance_to(t - onset)
        fault = _ActiveFault(
            event_id=event_id,
            revision=revision,
            index=i_star,
            onset=onset,
            omega=omega,
            p_omega=1.0 / hhs[i_star, k_star] if hhs[i_star, k_star] > 0 else np.inf,
            reported=omega,
            checkpoint=2 * (b - onset + 1),
            clock=clock,
            candidates=tuple(cands),
        )
        n_sh = len(spec.bank.shapes)
        tails = [_TAIL_SHAPES.get((sh.num, sh.den), -1) for sh in spec.bank.shapes]
        if tails[i_star % n_sh] in (0, 1) and all(tails[a[0] % n_sh] != -1 for a in alts):
            fault.alts = tuple(alts)  # a persistent fault whose candidates all have tails
            fault.origin = onset
            fault.track_from = t + spec.structure.max_lag + 1
        self.active.append(fault)
        if new_id:
            self.next_id += 1
        h_full = self._signatures(t - onset + 1)[i_star]  # up to the decision time t >= b
        for q in range(max(onset, first), t + 1):
            if np.isfinite(self.zbuf[q - first]):
                self.zbuf[q - first] -= (
                    omega * h_full[q - onset] if q - onset < h_full.size else 0.0
                )
        if self.cw.size > 1:  # the raw residuals too (whitening's memory), unwhitened
            theta = spec.ident0.theta if spec.fixed_h is not None else self.ident.theta
            h_raw = spec.bank.matrix(spec.structure, theta, t - onset + 1)[i_star]
            for q in range(max(onset, first), t + 1):
                if np.isfinite(self.zraw[q - first]):
                    self.zraw[q - first] -= omega * h_raw[q - onset]
        else:
            self.zraw = self.zbuf.copy()
        self.frozen.append((a, b))
        self.frozen = [(p, q) for p, q in self.frozen if q >= t - self.D - 1]
        self.resume_at = onset + 1
        return [(det, t)]

    def _prune(self, t: int) -> None:
        """Forget faults whose shape no longer acts (outliers, decayed custom shapes)."""
        keep = []
        for f in self.active:
            done = f.clock.age > self.W and np.all(np.abs(f.clock.values) < 1e-12)
            if not done:
                keep.append(f)
        self.active = keep

    def _signature_at(self, f: _ActiveFault, lag: int, p_l: np.ndarray) -> float:
        return float(sum(p_l[j] * f.clock.at(lag - j) for j in range(p_l.size)))

    def _track(self, t: int, z: float) -> None:
        """Recursive least squares on each accommodated magnitude (innovation: ``z``)."""
        spec = self.spec
        theta = spec.ident0.theta if spec.fixed_h is not None else self.ident.theta
        for f in self.active:
            loc, _ = spec.bank.pair(f.index)
            p_l = self._taps(theta, loc)
            g = self._signature_at(f, t - f.onset, p_l)
            if f.alts and f.track_from <= t < f.track_from + SETTLE_SPANS * self.span:
                zf = z + f.omega * g  # the residual without this fault's correction
                tau = float(t - f.origin)
                f.moments += np.array([zf, tau * zf, 1.0, tau, tau * tau])
            if g == 0.0 or not np.isfinite(f.p_omega):
                continue
            k = f.p_omega * g / (1.0 + g * g * f.p_omega)
            f.omega += k * z
            f.p_omega -= k * g * f.p_omega

    def _alt_fits(self, f: _ActiveFault) -> list[tuple[int, int, float, float, float]]:
        """``(i_k, d_k, N_k, D_k, chi2_k)`` of every remaining candidate of ``f`` (re-isolation).

        Candidate ``k`` (signature ``i_k``, onset ``d_k``) explains the raw residual
        ``z_f = z + omega_f h_f`` (this fault's correction removed) on the common span (its
        ``N_k = H_k'Z``, ``D_k = H_k'H_k`` at the decision) and, from ``track_from`` on, with its
        tail ``h_k(t - d_k) = a_k + b_k tau`` (:func:`tail_coefficients`, current theta), so
        ``N_k += a_k S0 + b_k S1`` and ``D_k += a_k^2 n + 2 a_k b_k T1 + b_k^2 T2`` from the
        moments; ``chi2_k = N_k^2 / (s^2 D_k)``.
        """
        spec = self.spec
        theta = spec.ident0.theta if spec.fixed_h is not None else self.ident.theta
        n_sh = len(spec.bank.shapes)
        S0, S1, n0, T1, T2 = f.moments
        taps = {loc: self._taps(theta, loc) for loc in spec.bank.locations}
        rows = []
        for i, d, N, D in f.alts:
            sh = spec.bank.shapes[i % n_sh]
            a, b = tail_coefficients(taps[spec.bank.pair(i)[0]], sh.num, sh.den, f.origin - d)
            Nk = N + a * S0 + b * S1
            Dk = D + a * a * n0 + 2.0 * a * b * T1 + b * b * T2
            rows.append((i, d, Nk, Dk, Nk * Nk / (self.scale2 * Dk) if Dk > 0 else 0.0))
        return rows

    def _switch(self, f: _ActiveFault, t: int, i: int, d: int, Nk: float, Dk: float) -> None:
        """Accommodate candidate ``(i, d)`` instead of ``f``'s explanation, from now on: its
        correction replaces the old one in the measurements, and the stored residuals from
        the earlier onset on are recomputed from the corrected measurements (current theta;
        the tracked magnitude had changed since they were stored)."""
        spec = self.spec
        first = t - self.span + 1
        old_onset = f.onset
        f.index, f.onset = i, d
        f.clock = _clock_at_age(spec.bank.shapes[i % len(spec.bank.shapes)], self.W, t - d)
        f.omega, f.p_omega = Nk / Dk, 1.0 / Dk
        for q in range(max(first, min(old_onset, d)), t + 1):
            if np.isfinite(self.zbuf[q - first]):
                cur = self._corrected(q)
                if cur is not None:
                    z = cur[2] - cur[0] @ self.ident.theta
                    if self.cw.size > 1:  # whitened with the recomputed raw residuals
                        self.zraw[q - first] = z
                        k = q - first
                        r = self.cw.size - 1
                        if k >= r:
                            z = float(self.cw @ self.zraw[k - r : k + 1][::-1])
                        else:
                            z = np.nan
                    self.zbuf[q - first] = z
        if self.cw.size == 1:
            self.zraw = self.zbuf.copy()
        new_shape = spec.bank.shapes[i % len(spec.bank.shapes)]
        key = (tuple(new_shape.num), tuple(new_shape.den))
        if key in _TAIL_SHAPES and _TAIL_SHAPES[key] is None:
            f.alts = ()  # now an outlier-like fault: nothing to re-isolate, no settling

    def _narrow(self, f: _ActiveFault, rows) -> bool:
        """Candidates of ``f`` from ``rows``: the pairs within the margin of the best, one entry
        per signature (its best onset, the range of its onsets in the set), the accommodated
        explanation first (with its own onset; it is the explanation in force until another
        is better by the switching margin, so its ``delta_chi2`` may be positive, even beyond
        the candidate margin), the others by decreasing ``chi2``.
        Every pair stays in ``alts``: a drift's evidence against a step grows slowly, so a pair
        out of the set may come back.  Returns True when the set changed."""
        spec = self.spec
        best = max(r[4] for r in rows)
        cur = next(r for r in rows if r[0] == f.index and r[1] == f.onset)
        keep = [r for r in rows if best - r[4] <= self.chi2_margin]
        onsets: dict[int, list[int]] = {}
        for r in keep:
            onsets.setdefault(r[0], []).append(r[1])
        onsets.setdefault(f.index, []).append(f.onset)
        per_sig = {}
        for r in sorted(keep, key=lambda r: -r[4]):
            per_sig.setdefault(r[0], r)
        per_sig[f.index] = cur
        order = [f.index] + [
            i for i in sorted(per_sig, key=lambda i: -per_sig[i][4]) if i != f.index
        ]
        cands = []
        for i in order:
            _, d, Nk, Dk, chi = per_sig[i]
            loc, shape = spec.bank.pair(i)
            cands.append(
                {
                    "location": loc,
                    "shape": shape,
                    "occurred_at": int(d),
                    "onset_range": [int(min(onsets[i])), int(max(onsets[i]))],
                    "magnitude": float(Nk / Dk),
                    "statistic": float(np.sign(Nk) * np.sqrt(chi)),
                    "delta_chi2": float(best - chi),
                }
            )
        changed = [(c["location"], c["shape"]) for c in cands] != [
            (c["location"], c["shape"]) for c in f.candidates
        ]
        f.candidates = tuple(cands)
        return changed

    def _revisions(self, t: int) -> list[tuple[Detection, int]]:
        """Re-isolation (every sample) and revisions (at checkpoints) of accommodated faults.

        While a persistent fault keeps more than one candidate, its candidates -- every
        (signature, onset) pair of the decision's set, so a drift's onset is resolved by what
        follows too -- are refitted on all residuals since the decision (:meth:`_alt_fits`)
        after every sample.  The accommodated explanation is replaced (:meth:`_switch`) when
        another is better by more than the detection threshold squared: the same evidence a
        new fault would need (a smaller margin, tested after every sample, flips between
        near-twins and corrupts identification with inconsistent corrections).  When the
        number of samples since the onset doubles, the set is narrowed to the pairs within
        ``chi2_1^-1(1 - candidate_level)`` of the best (:meth:`_narrow`), and a revision is
        emitted if the set or its order changed or the magnitude moved by more than 3 standard
        errors.  A revision reports the accommodated explanation: it changes only on the
        switching evidence (reporting whichever near-twin fits best at the moment would flip
        between df1 and df2).
        """
        out = []
        thr = self.threshold()
        switch_at = max(self.chi2_margin, thr * thr)
        for f in self.active:
            changed = False
            rows = None
            if len(f.alts) > 1 and f.track_from <= t < f.track_from + SETTLE_SPANS * self.span:
                rows = self._alt_fits(f)
                cur = next(r for r in rows if r[0] == f.index and r[1] == f.onset)
                best = max(rows, key=lambda r: r[4])
                if best[4] - cur[4] > switch_at:
                    self._switch(f, t, *best[:4])
                    rows = self._alt_fits(f) if f.alts else None
                    if rows:
                        self._narrow(f, rows)
                    changed = True
            age = t - f.onset + 1
            at_checkpoint = age >= f.checkpoint
            if at_checkpoint:
                while f.checkpoint <= age:
                    f.checkpoint *= 2
                if len(f.alts) > 1 and not changed:
                    rows = self._alt_fits(f)
                    cur = next(r for r in rows if r[0] == f.index and r[1] == f.onset)
                    best = max(rows, key=lambda r: r[4])
                    if best[4] - cur[4] > switch_at:
                        self._switch(f, t, *best[:4])
                        rows = self._alt_fits(f) if f.alts else None
                        changed = True
                    if rows:
                        changed = self._narrow(f, rows) or changed
            se = np.sqrt(f.p_omega * self.scale2)
            if changed or (at_checkpoint and abs(f.omega - f.reported) > 3.0 * se):
                f.revision += 1
                f.reported = f.omega
                out.append(
                    (
                        Detection(
                            detected_at=f.onset,
                            occurred_at=f.onset,
                            index=f.index,
                            magnitude=float(f.omega),
                            t_statistic=f.omega / se if se > 0 else np.inf,
                            candidates=f.candidates,
                            event_id=f.event_id,
                            revision=f.revision,
                        ),
                        t,
                    )
                )
        return out

    # -------------------------------------------------------------------- run
    def run(self, y: np.ndarray, u: np.ndarray, record: bool) -> RunOutput:
        """:meth:`step` over every row (see :func:`arxfdi.engine.paper.run_by_steps`)."""
        return run_by_steps(self, y, u, record)

    # --------------------------------------------------------------- checkpoint
    def state_dict(self) -> dict[str, np.ndarray]:
        fi = np.array(
            [
                [f.event_id, f.revision, f.index, f.onset, f.checkpoint, f.clock.age]
                for f in self.active
            ],
            dtype=np.int64,
        ).reshape(-1, 6)
        ff = np.array([[f.omega, f.p_omega, f.reported] for f in self.active]).reshape(-1, 3)
        fc = np.array([f.clock.values for f in self.active]).reshape(-1, self.W)
        import json

        cands = np.array(json.dumps([list(f.candidates) for f in self.active]))
        alts = np.array(json.dumps([[list(a) for a in f.alts] for f in self.active]))
        track = np.array([[f.origin, f.track_from] for f in self.active], dtype=np.int64)
        moments = np.array([f.moments for f in self.active], float).reshape(-1, 5)
        return {
            "mode": np.array("default"),
            "t": np.array(self.t),
            "raw_y": self.raw_y.copy(),
            "raw_u": self.raw_u.copy(),
            "zbuf": self.zbuf.copy(),
            "zraw": self.zraw.copy(),
            "burst": np.array(
                [self.burst_id, self.burst_until, self.burst_rev, int(self.open_alarmed)],
                dtype=np.int64,
            ),
            "ints": np.array(
                [
                    self.seg_start,
                    self.seg_updates,
                    self.first_ever,
                    self.scale_n,
                    self.n_skipped,
                    self.next_id,
                    self.resume_at,
                    int(self.open),
                    self.open_onset,
                    self.open_detect,
                    self.open_decide,
                    self.open_time,
                    self.ident.tau,
                    self.ident.t,
                    self.ident.n_rejected,
                ],
                dtype=np.int64,
            ),
            "floats": np.array([self.scale2, self.ident.s1, self.ident.s2]),
            "theta": self.ident.theta.copy(),
            "P": self.ident.P.copy(),
            "frozen": np.array(self.frozen, dtype=np.int64).reshape(-1, 2),
            "fault_int": fi,
            "fault_float": ff,
            "fault_clock": fc,
            "fault_candidates": cands,
            "fault_alts": alts,
            "fault_track": track.reshape(-1, 2),
            "fault_moments": moments,
            "n_skipped": np.array(self.n_skipped),
            "first_ever": np.array(self.first_ever),
        }

    def load_state_dict(self, st: dict[str, np.ndarray]) -> None:
        import json

        self.t = int(st["t"])
        self.raw_y = fit_width(st["raw_y"], self.W)
        n_raw = np.asarray(st["raw_y"]).size
        self.raw_u = fit_width(
            np.asarray(st["raw_u"], float).reshape(n_raw, self.spec.structure.p), self.W
        )
        self.zbuf = np.array(st["zbuf"], float)
        # the raw residuals behind the whitened ones (before issue 15: no whitening, the same)
        self.zraw = np.array(st["zraw"] if "zraw" in st else st["zbuf"], float)
        # before issue 15: no bursts, and an open detection continues as if its alarm had been
        # raised (its isolation is then revision 1, as in an uninterrupted run)
        burst = [int(x) for x in st["burst"]] if "burst" in st else [-1, -1, 0, 1]
        self.burst_id, self.burst_until, self.burst_rev = burst[:3]
        self.open_alarmed = bool(burst[3])
        iv = [int(x) for x in st["ints"]]
        (self.seg_start, self.seg_updates, self.first_ever, self.scale_n, self.n_skipped,
         self.next_id, self.resume_at, op, self.open_onset, self.open_detect,
         self.open_decide, self.open_time, tau, t_upd, n_rej) = iv  # fmt: skip
        self.open = bool(op)
        scale2, s1, s2 = (float(x) for x in st["floats"])
        self.scale2 = scale2
        self.ident = IdentificationState(
            np.array(st["theta"], float), np.array(st["P"], float), s1, s2, tau, t_upd, n_rej
        )
        self.frozen = [(int(a), int(b)) for a, b in st["frozen"]]
        cands = json.loads(str(st["fault_candidates"]))
        self.active = []
        for k, (fi, ff) in enumerate(zip(st["fault_int"], st["fault_float"], strict=True)):
            shape = self.spec.bank.shapes[int(fi[2]) % len(self.spec.bank.shapes)]
            stored = np.array(st["fault_clock"][k], float)
            if stored.size == self.W:
                clock = _ShapeClock(shape.num, shape.den, self.W)
                clock.values = stored
                clock.age = int(fi[5])
            else:  # a checkpoint with a shorter window: the clock recomputed at its age
                clock = _clock_at_age(shape, self.W, int(fi[5]))
            self.active.append(
                _ActiveFault(
                    event_id=int(fi[0]),
                    revision=int(fi[1]),
                    index=int(fi[2]),
                    onset=int(fi[3]),
                    omega=float(ff[0]),
                    p_omega=float(ff[1]),
                    reported=float(ff[2]),
                    checkpoint=int(fi[4]),
                    clock=clock,
                    candidates=tuple(cands[k]),
                )
            )
        if "fault_alts" in st:  # absent in checkpoints written before re-isolation
            alts = json.loads(str(st["fault_alts"]))
            for k, f in enumerate(self.active):
                f.alts = tuple((int(i), int(d), float(N), float(D)) for i, d, N, D in alts[k])
                f.origin, f.track_from = (int(x) for x in st["fault_track"][k])
                f.moments = np.array(st["fault_moments"][k], float)
