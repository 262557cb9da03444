"""The residual's noise model in the default mode: colour (AR whitening) and tails (Student-t).

The default mode's statistics assume a white Gaussian residual of scale ``s``.  Real plants give
neither (docs/real-data.md: the DaISy winding residual has excess kurtosis about 9 and spikes of
6-14 sigma are part of its normal noise; the dryer's and the glass furnace's residuals are
coloured).  The noise model is measured at commissioning on fault-free residuals (``arxfdi
identify`` writes it as ``[noise] ar`` and ``[noise] dof``, docs/configuration.md) and the
engine uses it so that its statistics' null distribution holds:

**Colour.**  ``z(t) = w(t) / C(q)`` with ``C(q) = 1 - c_1 q^-1 - ... - c_r q^-r`` (``[noise] ar``
= ``c_1 .. c_r``, the AR model ``e(t) = sum_k c_k e(t - k) + w(t)`` of the residual).  The
detection runs on the *whitened* residual ``w = C(q) z`` and every signature is whitened alike,
``h_w = C(q) h`` (a fault's effect on ``w``: ``P_L(q) C(q) P_D(q)``), so the statistic
``g_i = h_w' W / (s ||h_w||)`` is the likelihood ratio of white noise again (prewhitening;
Ljung, *System Identification*, 2nd ed., 1999, sec. 10.6 and 7.6).  The variance of ``w`` is
that of ``z`` divided by ``sum_j psi_j^2`` (``psi`` the impulse response of ``1 / C(q)``).

**Tails.**  The innovation is Student-t with ``nu = [noise] dof`` degrees of freedom:
``w = rho s T`` with ``T ~ t_nu`` and ``rho = 1 / (kappa(nu) sqrt(sum_j psi_j^2))``, where
``kappa(nu)`` is the engine's robust scale of a standard ``t_nu`` (the fixed point of
``s^2 = E[min(T^2, 9 s^2)] / 0.9950``, docs/detection-modes.md), since the engine's ``s`` is that
functional of the raw residual.  A statistic is ``g = rho sum_k a_k T_k`` with ``a = h_w /
||h_w||`` over its span.  With ``T = Z sqrt(V)``, ``V ~ InvGamma(nu / 2, nu / 2)`` (the
Student-t as a scale mixture of normals), ``g`` is Gaussian given the ``V_k``; its tail is
dominated by one large ``V_k`` (the single big jump of sums of heavy-tailed variables, e.g.
Embrechts, Klueppelberg and Mikosch, *Modelling Extremal Events*, 1997, sec. 1.3), so

    P(|g| > c) ~= 2 Q(c / sigma_g)
                 + sum_k ( E_V[ 2 Q(c / (rho sqrt(m_V (1 - a_k^2) + a_k^2 V))) ]
                           - 2 Q(c / sigma_g) )^+,

``m_V = E[V] = nu / (nu - 2)``, ``sigma_g = rho sqrt(m_V)``: the Gaussian bulk plus the excess of
one sample being a spike (exact for one tap and in the Gaussian limit; the expectation over
``V`` by quadrature).  Each statistic ``i`` gets its own level ``c_i`` with
``P(|g_i| > c_i) = 2 Q(c)``, the Gaussian tail the false-alarm target assigns to it, and is
divided by ``f_i = c_i / c`` before the decision (:func:`tail_factors`): an outlier signature,
whose weight sits on one or two taps, then needs more than the spikes the plant always has,
while a step over ``3m + 1`` samples pays much less.  Without tails ``f_i = rho``
(whitening's change of scale).  The factors are computed once, from the configured ``theta``
(the commissioned model; signatures change little afterwards).

**Winsorised statistics** (with tails).  Power-law tails make even a long sum pay for its
largest sample: under ``nu = 3.8`` a step over 16 samples gets ``f ~ 8``, since one spike of a
hundred scales is expected at the target rate.  The persistent signatures (steps, drifts)
therefore also get the statistic of the residual clipped at ``b s``, ``b = 3 rho kappa(nu) =
3 / sqrt(sum psi^2)`` (three robust scales of ``w``, the engine's 3-scale rule; Huber and
Ronchetti, *Robust Statistics*, 2nd ed., 2009, ch. 4), ``g^r = h_w' clip(W) / (s ||h_w||)``: a
sum of bounded variables, whose tail is computed by the saddlepoint approximation of Lugannani
and Rice from the clipped innovation's cumulant generating function
(:func:`robust_tail_probability`; e.g. Butler, *Saddlepoint Approximations with Applications*,
2007, sec. 1.2), checked against Monte Carlo.  Its factor ``f^r_i`` is close to 1 for steps; a
signature whose clipped statistic cannot reach its level (an outlier: one or two taps) keeps
the raw statistic alone.  Each persistent signature then gives half of its tail to each
statistic (``Q(c)`` each, Bonferroni) and alarms on the larger of ``|g_i| / f_i`` and
``|g^r_i| / f^r_i``; the isolation's fits stay least squares on the unclipped residual.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy import integrate, special, stats

from arxfdi.errors import ConfigError

__all__ = [
    "NoiseLaw",
    "clip_level",
    "mixed_tail_factor",
    "mixed_tail_probability",
    "noise_law",
    "robust_factors",
    "robust_tail_probability",
    "student_robust_scale",
    "tail_factors",
    "tail_probability",
    "whiten_rows",
]

#: E[min(Z^2, 9)] for standard normal Z (arxfdi.engine.default.KAPPA).
_KAPPA = float(stats.chi2.cdf(9.0, 3) + 9.0 * 2.0 * stats.norm.sf(3.0))
#: Quadrature of E_V[.] over the probability ``p`` of the Gamma variable behind ``V``: cells
#: log-spaced from 1e-40 (where ``V`` is large and the spikes live) to 0.1, then linear to 1;
#: midpoint rule (``_P_MID``, cell masses ``_P_MASS``).
_P_EDGES = np.concatenate(([0.0], np.logspace(-40, -1, 800), np.linspace(0.1, 1.0, 181)[1:]))
_P_MID = 0.5 * (_P_EDGES[1:] + _P_EDGES[:-1])
_P_MASS = np.diff(_P_EDGES)


def _sf2(x: np.ndarray) -> np.ndarray:
    """``2 Q(x) = erfc(x / sqrt 2)``."""
    return special.erfc(np.asarray(x, float) / math.sqrt(2.0))


@lru_cache(maxsize=32)
def student_robust_scale(nu: float) -> float:
    """``kappa(nu)``: the engine's robust scale of a standard Student-t with ``nu`` degrees of
    freedom, the fixed point of ``k^2 = E[min(T^2, 9 k^2)] / E[min(Z^2, 9)]``."""
    dist = stats.t(nu)
    k2 = 1.0
    for _ in range(200):
        c = 3.0 * math.sqrt(k2)
        inner, _ = integrate.quad(lambda x: x * x * dist.pdf(x), -c, c, limit=200)
        new = (inner + c * c * 2.0 * dist.sf(c)) / _KAPPA
        if abs(new - k2) <= 1e-13 * k2:
            k2 = new
            break
        k2 = new
    return math.sqrt(k2)


@dataclass(frozen=True)
class NoiseLaw:
    """The law of the residual the default mode's statistics assume (module docstring):
    ``ar`` = ``c_1 .. c_r``, ``dof`` the Student-t degrees of freedom (``None``: Gaussian).

    It is read from the configuration's ``[noise] ar`` and ``dof``, which commissioning
    measures (:class:`arxfdi.tune.noise.NoiseModel`, written by ``arxfdi identify``)."""

    ar: tuple[float, ...] = ()
    dof: float | None = None

    def __post_init__(self) -> None:
        if any(not math.isfinite(c) for c in self.ar):
            raise ConfigError("[noise] ar must hold finite numbers")
        if self.dof is not None and not (math.isfinite(self.dof) and self.dof > 2.0):
            raise ConfigError(f"[noise] dof = {self.dof} must be a number > 2")
        roots = np.roots([1.0, *(-c for c in self.ar)]) if self.ar else np.zeros(0)
        if np.any(np.abs(roots) >= 1.0):
            raise ConfigError(f"[noise] ar = {list(self.ar)} is not a stable AR model")

    @property
    def empty(self) -> bool:
        return not self.ar and self.dof is None

    @property
    def whitening(self) -> np.ndarray:
        """Taps of ``C(q) = 1 - sum c_j q^-j``."""
        return np.array([1.0, *(-c for c in self.ar)])

    def psi2(self, n: int = 2000) -> float:
        """``sum_j psi_j^2`` of ``1 / C(q)``: var(z) / var(w)."""
        if not self.ar:
            return 1.0
        from scipy import signal

        imp = np.zeros(n)
        imp[0] = 1.0
        psi = signal.lfilter([1.0], self.whitening, imp)
        return float(psi @ psi)

    @property
    def rho(self) -> float:
        """Scale of ``w / s`` per unit of ``T`` (module docstring)."""
        kappa = student_robust_scale(float(self.dof)) if self.dof is not None else 1.0
        return 1.0 / (kappa * math.sqrt(self.psi2()))

    def to_dict(self) -> dict:
        d: dict = {"ar": [float(c) for c in self.ar]}
        if self.dof is not None:
            d["dof"] = float(self.dof)
        return d


def noise_law(source) -> NoiseLaw | None:
    """The noise model of ``source``: a :class:`NoiseLaw`, a mapping with ``ar`` and ``dof``
    (the ``[noise]`` keys; others are ignored), an object with those attributes (the
    configuration's ``[noise]`` section), or ``None``.  ``None`` when it says nothing (white
    Gaussian)."""
    if source is None:
        return None
    if isinstance(source, NoiseLaw):
        model = source
    elif isinstance(source, Mapping):
        model = NoiseLaw(tuple(float(c) for c in source.get("ar") or ()), _dof(source.get("dof")))
    else:
        model = NoiseLaw(
            tuple(float(c) for c in getattr(source, "ar", None) or ()),
            _dof(getattr(source, "dof", None)),
        )
    return None if model.empty else model


@lru_cache(maxsize=32)
def _inverse_gamma_nodes(nu: float) -> np.ndarray:
    """``V = (nu / 2) / G`` at the quadrature nodes, ``G ~ Gamma(nu / 2)`` (read-only)."""
    g = stats.gamma.ppf(_P_MID, 0.5 * nu)
    V = 0.5 * nu / np.maximum(g, 1e-300)
    V.setflags(write=False)
    return V


def _dof(v) -> float | None:
    return None if v is None else float(v)


def whiten_rows(H: np.ndarray, taps: np.ndarray) -> np.ndarray:
    """``C(q)`` applied along each row of ``H`` from rest (``h_w(k) = sum_j C_j h(k - j)``)."""
    H = np.atleast_2d(np.asarray(H, float))
    out = H * taps[0]
    for j in range(1, taps.size):
        if j < H.shape[1]:
            out[:, j:] += taps[j] * H[:, :-j]
    return out


def tail_probability(c, a2: np.ndarray, model: NoiseLaw) -> np.ndarray:
    """``P(|g| > c)`` of a statistic with squared weights ``a2`` (summing to 1) under
    ``model`` (module docstring; exact when ``dof`` is None)."""
    c = np.atleast_1d(np.asarray(c, float))
    rho = model.rho
    if model.dof is None:
        return _sf2(c / rho)
    nu = float(model.dof)
    m_v = nu / (nu - 2.0)
    sigma_g = rho * math.sqrt(m_v)
    base = _sf2(c / sigma_g)
    V = _inverse_gamma_nodes(nu)
    dp = _P_MASS
    out = base.copy()
    for a in np.unique(np.round(np.asarray(a2, float), 12)):
        count = int(np.sum(np.isclose(a2, a, rtol=0, atol=1e-12)))
        var = m_v * (1.0 - a) + a * V  # (len(V),)
        ev = (_sf2(c[:, None] / (rho * np.sqrt(var[None, :]))) * dp[None, :]).sum(axis=1)
        out += count * np.maximum(ev - base, 0.0)
    return np.minimum(out, 1.0)


def tail_factors(
    H: np.ndarray, c: float, model: NoiseLaw | None, tail: np.ndarray | float | None = None
) -> np.ndarray:
    """``f_i = c_i / c`` for the whitened signatures ``H`` (one row per statistic, over its
    span): ``c_i`` solves ``P(|g_i| > c_i) = tail_i`` (default ``2 Q(c)``; :func:`tail_probability`,
    bisection on ``log c``).  All ones without a model; ``rho`` for a row of zeros or without
    tails."""
    H = np.atleast_2d(np.asarray(H, float))
    if model is None:
        return np.ones(H.shape[0])
    rho = model.rho
    out = np.full(H.shape[0], rho)
    if model.dof is None:
        return out
    tails = np.broadcast_to(float(_sf2(c)) if tail is None else np.asarray(tail, float), out.shape)
    return np.array(
        [
            _one_factor(np.ascontiguousarray(h).tobytes(), float(c), model, float(tl), rho)
            for h, tl in zip(H, tails, strict=True)
        ]
    )


@lru_cache(maxsize=4096)
def _log_bisect(prob, lo: float, hi: float, target: float) -> float:
    """The level ``x`` in ``[exp(lo), exp(hi)]`` where the decreasing tail probability
    ``prob(x)`` falls to ``exp(target)``: bisection on ``log x`` to 1e-6 (at most 50 steps)."""
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        if math.log(max(prob(math.exp(mid)), 1e-320)) > target:
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-6:
            break
    return math.exp(0.5 * (lo + hi))


def _one_factor(hb: bytes, c: float, model: NoiseLaw, tail: float, rho: float) -> float:
    """The factor of one signature row (:func:`tail_factors`; cached: a diagnoser built again
    with the same configuration, as the benchmarks do, does not recompute it)."""
    h = np.frombuffer(hb, dtype=float)
    target = math.log(tail)
    hh = float(h @ h)
    if not hh > 0:
        return rho
    a2 = h * h / hh
    # the bulk alone at the target: c_i is no lower
    lo = math.log(max(float(stats.norm.isf(0.5 * tail)), 1e-3) * rho * math.sqrt(
        model.dof / (model.dof - 2.0)))  # fmt: skip
    hi = lo + 1.0
    while math.log(float(tail_probability(math.exp(hi), a2, model)[0])) > target:
        hi += 1.0
    return _log_bisect(lambda x: float(tail_probability(x, a2, model)[0]), lo, hi, target) / c


# ------------------------------------------------------------------ robust (winsorised) statistic
#: Gauss-Legendre nodes and weights on [-1, 1] for the clipped innovation's MGF.
_GL_X, _GL_W = np.polynomial.legendre.leggauss(160)


def clip_level(model: NoiseLaw) -> float:
    """``b``: the whitened residual is clipped at ``b s`` for the winsorised statistic, three of
    its robust scales (the engine's 3-scale rule): ``b = 3 rho kappa(nu) = 3 / sqrt(sum psi^2)``."""
    return 3.0 / math.sqrt(model.psi2())


@lru_cache(maxsize=32)
def _clipped_law(nu: float, rho: float, b: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Nodes ``y`` and weights of the density of ``Y = rho T`` on ``(-b, b)`` (read-only) and the
    mass ``p_b = P(Y >= b)`` of each atom at ``+-b``."""
    y = b * _GL_X
    w = b * _GL_W * stats.t.pdf(y / rho, nu) / rho
    y.setflags(write=False)
    w.setflags(write=False)
    return y, w, float(stats.t.sf(b / rho, nu))


def _cgf(theta: np.ndarray, law) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``log M``, ``M'/M`` and ``M''/M - (M'/M)^2`` of the clipped innovation at ``theta``."""
    y, w, pb = law
    b = float(abs(y).max()) / float(abs(_GL_X).max())
    th = np.asarray(theta, float)[..., None]
    top = np.abs(th) * b  # e^(theta y) <= e^(|theta| b): scaled for overflow
    core = w * np.exp(th * y - top)
    atoms = np.concatenate((np.exp(th * b - top), np.exp(-th * b - top)), axis=-1) * pb
    vals = np.concatenate((np.broadcast_to(y, core.shape), np.broadcast_to(
        np.array([b, -b]), atoms.shape)), axis=-1)  # fmt: skip
    mass = np.concatenate((core, atoms), axis=-1)
    tot = mass.sum(axis=-1)
    m1 = (mass * vals).sum(axis=-1) / tot
    m2 = (mass * vals * vals).sum(axis=-1) / tot
    return np.log(tot) + top[..., 0], m1, m2 - m1 * m1


def robust_tail_probability(c: float, a: np.ndarray, model: NoiseLaw) -> float:
    """``P(|sum_k a_k Y_k| >= c)`` for ``Y_k`` iid clipped innovations ``clip(rho T, +-b)``
    (:func:`clip_level`), by the saddlepoint approximation of Lugannani and Rice (1980; e.g.
    Butler, *Saddlepoint Approximations with Applications*, 2007, sec. 1.2), two-sided by
    symmetry.  0 beyond the largest value the sum can take."""
    a = np.asarray(a, float)
    a = a[a != 0.0]
    b = clip_level(model)
    if c >= b * float(np.abs(a).sum()) * (1.0 - 1e-9):
        return 0.0
    law = _clipped_law(float(model.dof), model.rho, b)

    def k_all(theta: float) -> tuple[float, float, float]:
        lm, m1, v = _cgf(a * theta, law)
        return float(lm.sum()), float((a * m1).sum()), float((a * a * v).sum())

    lo, hi = 0.0, 1.0
    while k_all(hi)[1] < c:
        hi *= 2.0
        if hi > 1e8:
            return 0.0
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        if k_all(mid)[1] < c:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-12 * hi:
            break
    th = 0.5 * (lo + hi)
    kk, _, k2 = k_all(th)
    w = math.sqrt(max(2.0 * (th * c - kk), 0.0))
    u = th * math.sqrt(k2)
    if w < 1e-6 or u <= 0:
        return float(2.0 * stats.norm.sf(c / math.sqrt(max(k_all(0.0)[2], 1e-300))))
    one = stats.norm.sf(w) + stats.norm.pdf(w) * (1.0 / u - 1.0 / w)
    return float(min(1.0, max(2.0 * one, 0.0)))


def robust_factors(H: np.ndarray, c: float, model: NoiseLaw | None, tail: float) -> np.ndarray:
    """Factors ``f_i = c_i / c`` of the winsorised statistics ``h' Y / ||h||`` (``Y`` the
    clipped residual in units of ``s``): ``c_i`` with tail ``P(|g| >= c_i) = tail``
    (:func:`robust_tail_probability`, bisection on ``log c``); ``inf`` (never used) where no
    level reaches it below the largest value the statistic can take, or without tails."""
    H = np.atleast_2d(np.asarray(H, float))
    out = np.full(H.shape[0], np.inf)
    if model is None or model.dof is None:
        return out
    for i, h in enumerate(H):
        out[i] = _robust_one(np.ascontiguousarray(h).tobytes(), float(c), model, float(tail))
    return out


@lru_cache(maxsize=4096)
def _robust_one(hb: bytes, c: float, model: NoiseLaw, tail: float) -> float:
    """The factor of one row (:func:`robust_factors`; cached as :func:`_one_factor`)."""
    h = np.frombuffer(hb, dtype=float)
    hh = float(h @ h)
    if not hh > 0:
        return math.inf
    a = h / math.sqrt(hh)
    top = clip_level(model) * float(np.abs(a).sum())
    if robust_tail_probability(0.99 * top, a, model) > tail:
        return math.inf  # the statistic cannot reach the level: it would alarm at its bound
    target = math.log(tail)
    lo, hi = math.log(0.01 * top), math.log(0.99 * top)
    return _log_bisect(lambda x: robust_tail_probability(x, a, model), lo, hi, target) / c


# ------------------------------------------------------------------ sums over several laws
def mixed_tail_probability(c, parts) -> np.ndarray:
    """``P(|g| > c)`` of ``g = sum_k sum_t a_kt rho_k T_kt`` with independent standard
    Student-t ``T_kt`` of ``nu_k`` degrees of freedom (Gaussian for ``nu_k = None``): a
    statistic summed over several residuals, each with its own law (the plant's fused scan,
    :mod:`arxfdi.plant.fusion`, *Noise law*).  ``parts`` lists ``(a2_k, rho_k, nu_k)``, the
    squared weights (all parts together summing to 1).

    The approximation of :func:`tail_probability` (one big jump) with the bulk's variance
    ``sigma_g^2 = sum_k rho_k^2 m_k sum_t a2_kt`` (``m_k = nu_k / (nu_k - 2)``, 1 for a
    Gaussian part) and, for every tap of a Student part, the excess of that one sample being a
    spike::

        P ~= 2 Q(c / sigma_g) + sum_kt (E_V[2 Q(c / sqrt(sigma_g^2 - rho_k^2 a2_kt (m_k - V)))]
                                        - 2 Q(c / sigma_g))^+

    It equals :func:`tail_probability` for one part with ``rho_k = model.rho``.
    """
    c = np.atleast_1d(np.asarray(c, float))
    var_g = 0.0
    for a2, rho, nu in parts:
        m_v = 1.0 if nu is None else nu / (nu - 2.0)
        var_g += rho * rho * m_v * float(np.sum(a2))
    sigma_g = math.sqrt(var_g)
    base = _sf2(c / sigma_g)
    out = base.copy()
    dp = _P_MASS
    for a2, rho, nu in parts:
        if nu is None:
            continue
        m_v = nu / (nu - 2.0)
        V = _inverse_gamma_nodes(float(nu))
        a2 = np.asarray(a2, float)
        a2 = a2[a2 > 0.0]
        if not a2.size:
            continue
        var = np.maximum(var_g - rho * rho * a2[:, None] * (m_v - V[None, :]), 1e-300)
        sd = np.sqrt(var)  # (taps, nodes)
        for i, ci in enumerate(c):
            ev = _sf2(ci / sd) @ dp
            out[i] += float(np.sum(np.maximum(ev - base[i], 0.0)))
    return np.minimum(out, 1.0)


def mixed_tail_factor(parts, c: float) -> float:
    """``f = c' / c`` with ``P(|g| > c') = 2 Q(c)`` under :func:`mixed_tail_probability`: the
    factor a fused statistic is divided by so that its tail at the threshold ``c`` is the
    Gaussian one the false-alarm target assigns to it.  1 when every part is Gaussian with
    ``rho = 1``."""
    if all(nu is None and rho == 1.0 for _, rho, nu in parts):
        return 1.0
    key = tuple(
        (np.ascontiguousarray(a2, dtype=float).tobytes(), float(rho), nu) for a2, rho, nu in parts
    )
    return _mixed_one(key, float(c))


@lru_cache(maxsize=4096)
def _mixed_one(key: tuple, c: float) -> float:
    """:func:`mixed_tail_factor` of one statistic (cached as :func:`_one_factor`: a plant
    built again with the same configuration does not recompute it)."""
    parts = [(np.frombuffer(b, dtype=float), rho, nu) for b, rho, nu in key]
    tail = float(_sf2(c))
    target = math.log(tail)
    var_g = sum(
        rho * rho * (1.0 if nu is None else nu / (nu - 2.0)) * float(np.sum(a2))
        for a2, rho, nu in parts
    )
    lo = math.log(max(float(stats.norm.isf(0.5 * tail)), 1e-3) * math.sqrt(var_g))
    from scipy.optimize import brentq

    def excess(x: float) -> float:
        p = float(mixed_tail_probability(math.exp(x), parts)[0])
        return math.log(max(p, 1e-320)) - target

    hi = lo + 1.0
    while excess(hi) > 0.0:
        hi += 1.0
    if excess(lo) <= 0.0:
        return math.exp(lo) / c
    return math.exp(brentq(excess, lo, hi, xtol=1e-7)) / c
