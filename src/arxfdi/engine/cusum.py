"""Page's CUSUM: the recursion, its average run length, and thresholds from a false-alarm rate.

Shared by the stochastic tests (:mod:`~arxfdi.engine.variance`,
:mod:`~arxfdi.engine.parameter`).  A CUSUM of log-likelihood-ratio increments ``X_t``::

    S_t = max(0, S_{t-1} + X_t),        alarm when S_t >= h                    (Page 1954)

is the optimal detector of a change from a known pre-change to a known post-change law
(Lorden 1971; Moustakides 1986): among tests whose mean time to a false alarm (ARL0) is at least
``gamma`` it minimises the worst mean delay.  Lorden's first-order bound on that delay is
``log(gamma) / KL``; the exact value is the ARL of the CUSUM under the post-change law.

**Average run length** (:func:`arl`).  ``L(s)``, the mean number of samples to an alarm from
``S = s``, solves Page's integral equation (Page 1954; Goel and Wu 1971)::

    L(s) = 1 + L(0) P(s + X <= 0) + int_0^h L(y) f(y - s) dy

solved here by *product integration*: ``L`` is piecewise linear on ``n + 1`` equally spaced
nodes of ``[0, h]`` and every integral of ``f`` against a hat function is exact, from the
increment law's distribution function ``G(u) = P(X <= u)`` and first partial moment
``M(u) = E[X; X <= u]`` (for chi-square increments ``f`` is unbounded, so quadrature of ``f``
itself would not converge); atoms of the law (a clipped increment) are added by linear
interpolation of ``L``.  The error is ``O(n^-2)``; :func:`arl` returns the Richardson
extrapolation ``(4 L_2n - L_n) / 3`` (4 significant digits at ``n = 60`` in the tests).

**Thresholds** (:func:`threshold`).  The false-alarm rate per sample of a CUSUM is ``1 / ARL0``;
a bank of ``J`` CUSUMs sharing a rate ``r`` gives each ``r / J`` (Bonferroni; the rates of a
union add at most).  ``h`` solves ``ARL0(h) = J / r`` (secant iteration on ``log ARL0``, which
is nearly linear in ``h``).  When the pre-change law itself is estimated (the reference scale
or model frozen from ``N`` commissioning samples) the rate is *averaged over the estimation
error*: ``rate(h) = E_eps[1 / ARL0(h | eps)]`` by Gauss-Hermite quadrature over the error's
normal sampling distribution (:func:`threshold` with :func:`gauss_hermite` points).

**Gaussian increments** (:func:`siegmund_arl`).  For increments ``N(mu, sigma^2)`` Siegmund's
corrected diffusion approximation (Siegmund 1985, *Sequential Analysis*, eq. 10.16 with the
overshoot constant ``rho = 0.583``)::

    ARL(h) = (exp(-2 mu h' / sigma^2) - 1 + 2 mu h' / sigma^2) / (2 mu^2 / sigma^2),
    h' = h + 1.166 sigma

is accurate to a few per cent; :func:`gaussian_parts` gives the exact law for :func:`arl`.

References
----------
E. S. Page (1954), Continuous inspection schemes, *Biometrika* 41, 100-115.
G. Lorden (1971), Procedures for reacting to a change in distribution, *Ann. Math. Stat.* 42.
A. L. Goel and S. M. Wu (1971), Determination of ARL and a contour nomogram for CUSUM charts
to control normal mean, *Technometrics* 13, 221-230.
D. Siegmund (1985), *Sequential Analysis: Tests and Confidence Intervals*, Springer.
M. Basseville and I. Nikiforov (1993), *Detection of Abrupt Changes*, Prentice Hall, ch. 5.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from scipy import linalg, special

__all__ = [
    "arl",
    "cusum_batch",
    "cusum_step",
    "gauss_hermite",
    "gaussian_arl",
    "gaussian_parts",
    "grid_size",
    "siegmund_arl",
    "threshold",
]

#: ``(G, M)`` of the continuous part of an increment law at the points ``u`` (arrays).
Parts = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
#: atoms of the increment law: ``[(value, probability), ...]``
Atoms = Sequence[tuple[float, float]]

SIEGMUND_RHO = 0.583  # E[overshoot] / sigma of a Gaussian random walk (Siegmund 1985)


def cusum_step(S: np.ndarray, x: np.ndarray) -> np.ndarray:
    """One step of a bank of CUSUMs: ``max(0, S + x)`` (new array)."""
    return np.maximum(0.0, S + x)


def cusum_batch(S0: np.ndarray, X: np.ndarray) -> np.ndarray:
    """The CUSUM path of every column of ``X`` (rows are samples) from ``S0``; a loop of
    :func:`cusum_step` (tests say so).  Returns ``S`` after every row, shape of ``X``."""
    out = np.empty_like(X, dtype=float)
    S = np.asarray(S0, float)
    for k in range(X.shape[0]):
        S = cusum_step(S, X[k])
        out[k] = S
    return out


def gaussian_parts(mu: float, sd: float) -> Parts:
    """``(G, M)`` of the law ``N(mu, sd^2)``: ``G = Phi(z)``, ``M = mu Phi(z) - sd phi(z)``."""

    def parts(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        z = (u - mu) / sd
        G = special.ndtr(z)
        return G, mu * G - sd * np.exp(-0.5 * z * z) / np.sqrt(2.0 * np.pi)

    return parts


def _arl_nodes(h: float, parts: Parts, atoms: Atoms, n: int) -> float:
    """``L(0)`` by product integration with ``n`` intervals (see the module docstring).

    The kernel depends on ``y_j - s_i = (j - i) w`` only, so ``G`` and ``M`` are evaluated at
    the ``2n + 1`` multiples of the node spacing ``w`` and the matrices are gathered from them.
    """
    s = np.linspace(0.0, h, n + 1)
    w = h / n
    Gd, Md = parts(np.arange(-n, n + 1) * w)
    i = np.arange(n + 1)[:, None]
    j = np.arange(n)[None, :]
    lo = j - i + n  # index of y_j - s_i
    dG = Gd[lo + 1] - Gd[lo]  # P(y_j - s_i < X <= y_j+1 - s_i)
    Iy = s[:, None] * dG + (Md[lo + 1] - Md[lo])  # int over [y_j, y_j+1] of y f(y - s_i) dy
    K = np.zeros((n + 1, n + 1))
    K[:, :-1] += (s[None, 1:] * dG - Iy) / w
    K[:, 1:] += (Iy - s[None, :-1] * dG) / w
    K[:, 0] += Gd[n - np.arange(n + 1)]  # to S = 0: P(X <= -s_i)
    for value, prob in atoms:
        if prob <= 0.0:
            continue
        y = s + value
        low = y <= 0.0
        K[low, 0] += prob
        inside = ~low & (y < h)
        jj = np.minimum((y[inside] / w).astype(int), n - 1)
        f = y[inside] / w - jj
        rows = np.flatnonzero(inside)
        np.add.at(K, (rows, jj), prob * (1.0 - f))
        np.add.at(K, (rows, jj + 1), prob * f)
    return _first_of_solution(K)


def _first_of_solution(K: np.ndarray, tiny: float = 1e-16) -> float:
    """``L_0`` of ``(I - K) L = 1`` with banded solves.

    Transitions move ``S`` by a bounded number of nodes except to ``S = 0`` (column 0), so
    ``I - K = B - k e_0'`` with ``B`` banded (column 0 replaced by ``e_0``) and ``k = K[:, 0]``:
    ``L = B^-1 1 + L_0 B^-1 k`` gives ``L_0 = x_0 / (1 - y_0)``.  Entries below ``tiny`` are
    dropped (their effect on ``L`` is below ``tiny * ARL``, relative).  Banded LAPACK avoids the
    dense solve, whose multi-threaded BLAS crawls on a loaded machine.
    """
    n1 = K.shape[0]
    k0 = K[:, 0].copy()
    B = -K
    B[:, 0] = 0.0
    B[np.diag_indices(n1)] += 1.0
    B[np.abs(B) < tiny] = 0.0
    rows, cols = np.nonzero(B)
    lower = int(max(0, np.max(rows - cols)))
    upper = int(max(0, np.max(cols - rows)))
    ab = np.zeros((lower + upper + 1, n1))
    ab[upper + rows - cols, cols] = B[rows, cols]
    sol = linalg.solve_banded((lower, upper), ab, np.column_stack((np.ones(n1), k0)))
    x0, y0 = sol[0]
    if not (np.isfinite(x0) and np.isfinite(y0) and y0 < 1.0):
        return float("inf")
    return float(x0 / (1.0 - y0))


def arl(h: float, parts: Parts, atoms: Atoms = (), *, n: int = 60) -> float:
    """Average run length from ``S = 0`` of a CUSUM with threshold ``h`` (Richardson of ``n``
    and ``2n`` product-integration nodes)."""
    if not h > 0:
        return 1.0
    l1 = _arl_nodes(h, parts, atoms, n)
    l2 = _arl_nodes(h, parts, atoms, 2 * n)
    return max(1.0, (4.0 * l2 - l1) / 3.0)


def grid_size(h: float, sd: float, *, lo: int = 40, hi: int = 300) -> int:
    """Product-integration intervals for threshold ``h`` and increments of standard deviation
    ``sd``: three per ``sd`` (the hat functions must resolve the increment law; with the
    Richardson step to six, the ARL is then within about 1 %), within ``[lo, hi]``."""
    if not (np.isfinite(h) and np.isfinite(sd)):
        return hi
    return int(min(max(np.ceil(3.0 * h / max(sd, 1e-12)), lo), hi))


def gaussian_arl(h: float, mu: float, sd: float) -> float:
    """ARL of ``N(mu, sd^2)`` increments: product integration while three intervals per ``sd``
    fit in 300, else (small increments: the diffusion regime) Siegmund's approximation,
    accurate to 1 % there (tests)."""
    if 3.0 * h / sd > 300:
        return siegmund_arl(h, mu, sd)
    return arl(h, gaussian_parts(mu, sd), n=grid_size(h, sd))


def siegmund_arl(h: float, mu: float, sd: float) -> float:
    """Siegmund's approximation of the ARL of a CUSUM with ``N(mu, sd^2)`` increments."""
    hp = h + 2.0 * SIEGMUND_RHO * sd
    if abs(mu) < 1e-12 * sd:
        return (hp / sd) ** 2
    c = 2.0 * mu / (sd * sd)
    if -c * hp > 700:
        return float("inf")
    return float((np.expm1(-c * hp) + c * hp) / (c * mu))


def gauss_hermite(nodes: int | Sequence[int], dim: int) -> tuple[np.ndarray, np.ndarray]:
    """Points ``(K, dim)`` and weights ``(K,)`` of the Gauss-Hermite rule for ``E[g(eps)]``,
    ``eps ~ N(0, I_dim)`` (tensor product); ``nodes`` per dimension (one number for all, or one
    per dimension).  An ``n``-point rule is exact for polynomials of degree ``2n - 1``; a rate
    ``1 / ARL0(h | eps)`` grows like ``exp(c eps)`` with ``c`` up to about ``h se / I`` (module
    :mod:`~arxfdi.engine.parameter`), which needs more points the larger ``c`` is."""
    sizes = [int(nodes)] * dim if np.ndim(nodes) == 0 else [int(n) for n in nodes]
    if len(sizes) != dim:
        raise ValueError(f"gauss_hermite: {len(sizes)} node counts for {dim} dimensions")
    rules = []
    for n in sizes:
        x, w = special.roots_hermitenorm(n)
        rules.append((x, w / w.sum()))
    grids = np.meshgrid(*[x for x, _ in rules], indexing="ij")
    wg = np.meshgrid(*[w for _, w in rules], indexing="ij")
    pts = np.column_stack([g.ravel() for g in grids])
    return pts, np.prod(np.column_stack([g.ravel() for g in wg]), axis=1)


#: Thresholds are searched up to this value; a design that needs more is not testable.
H_MAX = 80.0


def threshold(
    rate: float,
    arl_of: Callable[[float, np.ndarray], float],
    *,
    points: np.ndarray | None = None,
    weights: np.ndarray | None = None,
    h0: float | None = None,
    tol: float = 1e-4,
) -> float:
    """``h`` with false-alarm rate ``rate`` per sample: ``sum_k w_k / arl_of(h, eps_k) = rate``.

    ``arl_of(h, eps)`` is the in-control ARL when the estimated reference is off by ``eps``
    standard errors of its estimate (a vector); by default only ``eps = 0`` is used.  With
    :func:`gauss_hermite` points and weights the sum is the expected rate over ``eps ~ N(0, I)``.
    ``log(rate(h))`` is nearly linear in ``h`` (``ARL0 ~ C e^h`` for log-likelihood-ratio
    increments): from ``h0`` (default ``log(1 / rate) - 2``) the root is bracketed, then found by
    the Illinois variant of regula falsi to a relative error ``tol`` of the rate.  Returns
    ``inf`` when even ``H_MAX`` does not bring the rate down (an estimation error so large that
    the design cannot be tested at that rate).
    """
    if points is None:
        points, weights = np.zeros((1, 1)), np.ones(1)

    def g(h: float) -> float:
        with np.errstate(all="ignore"):
            r = sum(wk / arl_of(h, ek) for ek, wk in zip(points, weights, strict=True))
        if not np.isfinite(r):
            return np.inf
        return float(np.log(r) - np.log(rate)) if r > 0 else -np.inf

    lo = max(np.log(1.0 / rate) - 2.0, 1.0) if h0 is None else h0
    f_lo = g(lo)
    while f_lo < 0 and lo > 0.5:  # rate already below the target: move down
        lo *= 0.5
        f_lo = g(lo)
    hi, f_hi = lo, f_lo
    while f_hi > 0:
        lo, f_lo = hi, f_hi
        if hi >= H_MAX:
            return float("inf")
        hi = min(hi + 2.0, H_MAX)
        f_hi = g(hi)
    if f_lo <= 0:
        return float(lo)
    side = 0
    h = hi
    for _ in range(100):
        if not np.isfinite(f_hi):
            h = 0.5 * (lo + hi)
        else:
            h = hi - f_hi * (hi - lo) / (f_hi - f_lo)
        f = g(h)
        if abs(f) < tol or hi - lo < 1e-9:
            break
        if f > 0:
            lo, f_lo = h, f
            if side == -1:
                f_hi *= 0.5
            side = -1
        else:
            hi, f_hi = h, f
            if side == 1:
                f_lo *= 0.5
            side = 1
    return float(h)
