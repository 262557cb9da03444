"""Parameter changes (shapes ``parameter``, ``parameter_drift``): CUSUMs of the reference score.

The reference model is the commissioned one (``theta_0``: the configured ``theta`` with
``method = "fixed"``, otherwise least squares on the commissioning samples), never the on-line
estimate, which would follow the change.  Its residual ``eps_t = y_t - phi_t' theta_0`` has
variance ``sigma_0^2`` (frozen) before the change; after a change ``theta = theta_0 + Delta``,
``eps_t = Delta' phi_t + e_t``.

**Directions** (:func:`directions`), named as event locations: a parameter ``a1``,
``b_<input>_<k>`` (docs/conventions.md; ``d`` is its unit vector), ``gain:<input>`` (``d`` holds
that input's coefficients of ``theta_0``: a relative change ``g`` scales them all by ``1 + g``)
and ``dynamics`` (``d`` holds ``a_1 .. a_na`` of ``theta_0``: ``A(q)``'s coefficients scaled).
Directions that are parallel (``dynamics`` and ``a1`` when ``na = 1``) share their CUSUMs and
are both candidates of what they detect.

**Increments** (local approach: the efficient score of the reference model in direction
``d``, ``s_t = d' phi_t eps_t / sigma_0^2``, Basseville and Nikiforov 1993, section 8.1; Zhang,
Basseville and Benveniste 1994).  For the design change ``Delta = delta d`` the conditional
log-likelihood ratio is::

    X_t = delta s_t - delta^2 w_t / 2,      w_t = (d' phi_t)^2 / sigma_0^2

Under ``H0`` its mean is ``-I``, ``I = delta^2 d' Sigma d / (2 sigma_0^2)`` the information per
sample of the design (``Sigma = E[phi phi']`` from the commissioning samples), and its martingale
part has conditional variance ``delta^2 w_t``, twice the drift: in information time the CUSUM is
a Gaussian random walk with increments ``N(-I, 2I)`` whatever the regressors' correlation, so
that law sets the thresholds.

**Designs** (:func:`designs`).  Both signs of every direction, at the information levels
``information`` (default ``I = 0.01, 0.04`` per sample: a grid of ratio 4, the design changes of
about 1000 and 250 samples' optimal delay at 1 false alarm per 10^6 samples), so
``delta = sqrt(2 I sigma_0^2 / d' Sigma d)``; or a user's ``changes`` for named directions (the
design is then ``+-change``).

**Thresholds.**  The family's rate is split evenly among its ``J`` CUSUMs (Bonferroni) and each
threshold solves ``ARL0(h) = J / r`` for ``N(-I, 2I)`` increments (product integration,
:mod:`arxfdi.engine.cusum`).  A reference estimated from ``N`` samples is off by
``Delta theta ~ N(0, sigma^2 Sigma^-1 / N)``, which adds ``N(0, 2 I / N)`` to the increments'
mean, and a scale estimated from ``N`` samples multiplies their variance by
``v = sigma^2 / sigma_0^2``, ``v^-1 ~ 1 + N(0, 2 / N)``: the rate is averaged over both errors
(Gauss-Hermite, 20 x 3 nodes).  The first term grows like ``1 / (N I)``: a design whose change is
not large against the reference's own uncertainty gets a high threshold (docs/stochastic.md).

*How many nodes.*  In information time the CUSUM is a random walk of drift ``mu = -I + se eps``
and variance ``2 I``: its rate is about ``exp(-h |mu| / I) = exp(-h) exp(h se eps / I)``, so
the average over ``eps`` is that of ``exp(c eps)`` with ``c = h se / I = h sqrt(2 / (N I))``:
``c`` is about 2.6 at the first commissioning (``N = 5000``, ``I = 0.01``, ``h = 13``) and 6 to 9
after a re-commissioning from 1000 samples.  A 3-point rule gives ``2/3 + cosh(sqrt(3) c) / 3``
for ``exp(c^2 / 2)``: 14 % low at ``c = 2.6`` and 5 to 9 times low at ``c = 6..9``, so those
thresholds were too low and the false alarms above the rate (docs/stochastic.md, the measured
counts).  The reference dimension uses 20 points (within 1.2 % of a fine quadrature for
``c <= 9``), the scale dimension (``c = h sqrt(2 / N) < 1``) 3.

**Isolation** (:func:`fit_directions`).  On the samples since the reference was frozen (at most
``memory``), for every direction, every onset ``o`` and both shapes, least squares of the
magnitude with the regressor ``r(t - o) v_t`` (``v_t = d' phi_t``; ``r = 1`` for a step,
``t - o + 1`` for a drift): ``chi2 = (sum r v eps)^2 / (sigma_0^2 sum r^2 v^2)``, the
likelihood-ratio statistic (twice the log-likelihood gain).  Reverse cumulative sums give every
onset at once.

References
----------
M. Basseville and I. Nikiforov (1993), *Detection of Abrupt Changes: Theory and Application*,
Prentice Hall, sections 5.2 and 8.1.
Q. Zhang, M. Basseville and A. Benveniste (1994), Early warning of slight changes in systems,
*Automatica* 30, 95-113 (the local approach).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from arxfdi.engine import cusum
from arxfdi.errors import ConfigError
from arxfdi.model.structure import ARXStructure

__all__ = [
    "DEFAULT_INFORMATION",
    "DirectionFit",
    "ParameterBank",
    "designs",
    "directions",
    "fit_directions",
    "location_names",
]

DEFAULT_INFORMATION = (0.01, 0.04)
_GH_NODES = 3  # per dimension when only the scale is estimated
_GH_NODES_REF = (20, 3)  # (reference error, scale error): see "How many nodes"


def location_names(structure: ARXStructure) -> list[str]:
    """Every location a parameter change may name: parameters, ``gain:<input>``, ``dynamics``."""
    names = list(structure.param_names)
    names += [f"gain:{n}" for n in structure.input_names]
    if structure.na:
        names.append("dynamics")
    return names


def default_locations(structure: ARXStructure) -> list[str]:
    """The default locations: ``dynamics`` (if ``na > 0``) and ``gain:<input>`` of every input."""
    return (["dynamics"] if structure.na else []) + [f"gain:{n}" for n in structure.input_names]


def check_locations(structure: ARXStructure, locations: list[str]) -> None:
    allowed = location_names(structure)
    bad = [loc for loc in locations if loc not in allowed]
    if bad:
        raise ConfigError(f"unknown parameter location(s) {bad}; allowed: {allowed}")
    if len(set(locations)) != len(locations):
        raise ConfigError(f"parameter locations {locations} contain duplicates")


def directions(structure: ARXStructure, theta0: np.ndarray, locations: list[str]) -> np.ndarray:
    """Rows ``d`` of the named directions in parameter space (see the module docstring)."""
    check_locations(structure, locations)
    n = structure.n_params
    out = np.zeros((len(locations), n))
    names = list(structure.param_names)
    for i, loc in enumerate(locations):
        if loc in names:
            out[i, names.index(loc)] = 1.0
        elif loc == "dynamics":
            out[i, : structure.na] = theta0[: structure.na]
        else:
            sl = structure.input_slice(structure.input_index(loc.split(":", 1)[1]))
            out[i, sl] = theta0[sl]
    return out


def _unique_directions(D: np.ndarray) -> tuple[np.ndarray, list[list[int]]]:
    """Distinct directions (up to scale and sign) and, for each, the locations sharing it."""
    groups: list[list[int]] = []
    reps: list[np.ndarray] = []
    for i, d in enumerate(D):
        nd = np.linalg.norm(d)
        if nd == 0:
            continue
        u = d / nd
        for g, r in zip(groups, reps, strict=True):
            if abs(abs(float(u @ r)) - 1.0) < 1e-9:
                g.append(i)
                break
        else:
            groups.append([i])
            reps.append(u)
    return (np.array([D[g[0]] for g in groups]).reshape(-1, D.shape[1]), groups)


@lru_cache(maxsize=256)
def _threshold(info: float, arl0: float, n_ref: float, n_scale: float) -> float:
    se_ref = np.sqrt(2.0 * info / n_ref) if np.isfinite(n_ref) else 0.0
    se_scale = np.sqrt(2.0 / n_scale) if np.isfinite(n_scale) else 0.0

    def arl_of(h: float, eps: np.ndarray) -> float:
        mu = -info + se_ref * eps[0]
        v = 1.0 / max(1.0 + se_scale * eps[1], 0.2)
        return cusum.gaussian_arl(h, mu, np.sqrt(2.0 * info * v))

    if se_ref > 0:
        exact: dict[tuple[float, float], float] = {}

        def arl_ref(h: float, eps: np.ndarray) -> float:
            # Siegmund's closed form at every node, times its error at eps = 0 from the exact
            # law (product integration, once per h and scale node): the 60 nodes then cost
            # 3 exact evaluations, not 60 (the error ratio varies slowly with the drift)
            v = 1.0 / max(1.0 + se_scale * eps[1], 0.2)
            sd = np.sqrt(2.0 * info * v)
            key = (h, v)
            if key not in exact:
                exact[key] = cusum.gaussian_arl(h, -info, sd) / cusum.siegmund_arl(h, -info, sd)
            return cusum.siegmund_arl(h, -info + se_ref * eps[0], sd) * exact[key]

        pts, wts = cusum.gauss_hermite(_GH_NODES_REF, 2)
        return cusum.threshold(1.0 / arl0, arl_ref, points=pts, weights=wts)
    if se_scale > 0:
        pts, wts = cusum.gauss_hermite(_GH_NODES, 2)
        return cusum.threshold(1.0 / arl0, arl_of, points=pts, weights=wts)
    return cusum.threshold(1.0 / arl0, arl_of, points=np.zeros((1, 2)), weights=np.ones(1))


@dataclass(frozen=True)
class ParameterBank:
    """The CUSUM designs: ``Delta`` rows (``J x n_params``), information, thresholds, and the
    direction (index into :attr:`D`) of each design."""

    locations: tuple[str, ...]
    D: np.ndarray  # named directions (rows), as in :func:`directions`
    groups: tuple[tuple[int, ...], ...]  # location indices sharing each distinct direction
    delta: np.ndarray  # (J, n_params): the design changes
    info: np.ndarray  # (J,)
    h: np.ndarray  # (J,)
    direction: np.ndarray  # (J,) distinct-direction index of each design

    @property
    def size(self) -> int:
        return int(self.h.size)

    def increments(self, phi: np.ndarray, eps: float, sigma2: float) -> np.ndarray:
        """``X_j = (Delta_j' phi eps - (Delta_j' phi)^2 / 2) / sigma_0^2`` for every design."""
        v = self.delta @ phi
        return (v * eps - 0.5 * v * v) / sigma2


def designs(
    structure: ARXStructure,
    theta0: np.ndarray,
    locations: list[str],
    Sigma: np.ndarray,
    sigma2: float,
    *,
    information: tuple[float, ...] = DEFAULT_INFORMATION,
    changes: dict[str, float] | None = None,
    rate: float,
    n_ref: float,
    n_scale: float,
) -> ParameterBank:
    """Build the bank (see the module docstring); ``rate`` is the family's rate per sample."""
    D = directions(structure, theta0, locations)
    U, groups = _unique_directions(D)
    changes = dict(changes or {})
    rows, infos, dirs = [], [], []
    for g_idx, (d, members) in enumerate(zip(U, groups, strict=True)):
        wd = float(d @ Sigma @ d) / sigma2  # information of a unit change, times 2
        if not wd > 0:
            continue
        given = [abs(changes[locations[i]]) for i in members if locations[i] in changes]
        if given:
            levels = [(c, 0.5 * c * c * wd) for c in given if c > 0]
        else:
            levels = [(np.sqrt(2.0 * i / wd), i) for i in information]
        for delta, info in levels:
            for sign in (1.0, -1.0):
                rows.append(sign * delta * d)
                infos.append(info)
                dirs.append(g_idx)
    J = len(rows)
    info_arr = np.array(infos, float)
    h = np.array(
        [_threshold(float(round(i, 12)), J / rate, float(n_ref), float(n_scale)) for i in infos]
    )
    return ParameterBank(
        locations=tuple(locations),
        D=D,
        groups=tuple(tuple(g) for g in groups),
        delta=np.array(rows, float).reshape(J, -1),
        info=info_arr,
        h=h,
        direction=np.array(dirs, dtype=np.int64),
    )


@dataclass(frozen=True)
class DirectionFit:
    """Best fit of one (location, shape): onset, magnitude (``delta`` for a step, slope per
    sample for a drift, in units of the direction), ``chi2`` and the onsets within the margin."""

    location: str
    shape: str
    onset: int
    magnitude: float
    chi2: float
    onset_range: tuple[int, int]
    info: float  # sum r^2 v^2 / sigma^2 at the best onset (1 / variance of the magnitude)


def _rev_cumsum(x: np.ndarray) -> np.ndarray:
    return np.cumsum(x[::-1])[::-1]


def fit_directions(
    bank: ParameterBank,
    samples: np.ndarray,
    Phi: np.ndarray,
    eps: np.ndarray,
    sigma2: float,
    shapes: tuple[str, ...],
    margin: float,
) -> list[DirectionFit]:
    """Every (location, shape) of the bank fitted on the segment (see the module docstring).

    ``samples`` are the sample indices of the rows of ``Phi`` and ``eps`` (increasing; gaps
    allowed).  One entry per location and shape; parallel locations have the same ``chi2``.
    """
    if samples.size == 0:
        return []
    s = (samples - samples[0]).astype(float)
    out: list[DirectionFit] = []
    for i, loc in enumerate(bank.locations):
        v = Phi @ bank.D[i]
        if not np.any(v):
            continue
        ve, vv = v * eps, v * v
        fits = {}
        if "parameter" in shapes:
            fits["parameter"] = (_rev_cumsum(ve), _rev_cumsum(vv))
        if "parameter_drift" in shapes:
            A0, A1 = _rev_cumsum(ve), _rev_cumsum(s * ve)
            B0, B1, B2 = _rev_cumsum(vv), _rev_cumsum(s * vv), _rev_cumsum(s * s * vv)
            o1 = s - 1.0  # tau_t = s_t - s_o + 1 = s_t - (s_o - 1)
            fits["parameter_drift"] = (A1 - o1 * A0, B2 - 2.0 * o1 * B1 + o1 * o1 * B0)
        for shape, (N, Dn) in fits.items():
            good = Dn > 1e-300
            chi = np.where(good, N * N / (sigma2 * np.where(good, Dn, 1.0)), 0.0)
            j = int(np.argmax(chi))
            within = np.flatnonzero(chi[j] - chi <= margin)
            out.append(
                DirectionFit(
                    location=loc,
                    shape=shape,
                    onset=int(samples[j]),
                    magnitude=float(N[j] / Dn[j]) if good[j] else 0.0,
                    chi2=float(chi[j]),
                    onset_range=(int(samples[within.min()]), int(samples[within.max()])),
                    info=float(Dn[j] / sigma2),
                )
            )
    return out
