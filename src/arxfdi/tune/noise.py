"""The equation noise measured at commissioning: scale, tails and colour of the residual.

``arxfdi identify`` fits the ARX model by least squares and leaves the one-step residuals
``e(t) = y(t) - phi(t)' theta`` on the common estimation sample.  :func:`fit_noise_model`
describes them; the result becomes the config's ``[noise]`` section (docs/configuration.md)
and a table of the commissioning report (docs/commissioning.md).

Scale
    ``scale`` is the fixed point of the default mode's winsorised variance
    (:mod:`arxfdi.engine.default`, *Noise scale*)::

        s^2 = mean(min(e^2, 9 s^2)) / kappa,   kappa = E[min(Z^2, 9)] = 0.9950 (Z Gaussian)

    found by iterating from the sample variance (a contraction: the map's slope is below 1).
    It is what the engine's scale converges to on these residuals, so the engine can start
    from it (``[noise] samples`` updates' worth); for Gaussian noise it is the SD, for
    heavy-tailed noise it is the SD of the bulk (a 10-sigma spike moves it by no more than a
    3-sigma one).

Tails
    Sample skewness and excess kurtosis (0 for Gaussian noise) of ``e``; the quantiles of
    ``|e| / scale`` at 0.99 and 0.999 beside the Gaussian 2.58 and 3.29, and the largest;
    ``dof``: the degrees of freedom of a Student-t fitted by maximum likelihood to the
    innovations ``w`` of the AR model below (``e`` itself when it is white; location 0, free
    scale; :func:`scipy.stats.t.fit`) -- the default mode whitens the residual and takes the
    Student-t as the law of ``w`` (:mod:`arxfdi.engine.noise`) --, reported when the likelihood-
    ratio test against the Gaussian (the limit ``dof -> inf``) rejects it at the 1 % level
    (``2 (l_t - l_N) > chi2_1^-1(0.98)``: the boundary makes the usual chi-square(1) reference
    conservative by a factor 2), else ``None``; fitted values below 2.1 are reported as 2.1 (the
    variance must exist for the window statistics to be standardised).

Colour
    ``ar``: the coefficients ``c_1 .. c_r`` of the AR model ``e(t) = sum_k c_k e(t-k) + w(t)``
    fitted by least squares for ``r = 0 .. max_ar``, ``r`` chosen by BIC (``N ln(RSS/N) +
    r ln N``; empty when ``r = 0`` wins).  ``long_run_ratio = (var(w) / var(e)) /
    (1 - sum c)^2`` is the long-run variance of ``e`` (its spectral density at frequency 0)
    over ``var(e)``: the variance a long sum of residuals -- the statistic of a step -- has
    relative to white noise of the same variance (1 when white).  Residuals on both sides of a
    gap are joined, a small approximation.  ``long_run_ratio`` is the AR model's own: 1 when
    BIC keeps order 0, whatever the residual does at lower frequencies.  So the colour the AR
    model misses is measured directly: ``variance_ratio`` is the variance ratio of Lo and
    MacKinlay (1988) of the innovations ``w`` over ``span`` samples (the longest window of the
    default mode, ``3m + 1``), ``VR = var(S_L) / (L var(w))`` with ``S_L`` the overlapping
    sums of ``L`` consecutive ``w``, 1 for white innovations with standard error
    ``sqrt(2 (2L - 1)(L - 1) / (3 L n))``; beyond 2.33 standard errors (1 %, one-sided) it is
    said: the window statistics of that span are ``sqrt(VR)`` times wider than the noise model
    says (``arxfdi calibrate`` measures the same as its variance inflation ``k``).

Checks of new data against the commissioning (``arxfdi diagnose``)
    :func:`level_messages`: a signal whose median lies more than :data:`LEVEL_SDS` SDs
    (in the new data) from its ``[model] offsets`` value; :func:`scale_message`: a noise scale
    at the end of the run more than :data:`SCALE_RATIO` times away from the commissioned one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import stats

from arxfdi.engine.paper import MAX_ABS_VALUE

__all__ = [
    "KAPPA",
    "NoiseModel",
    "fit_ar",
    "fit_noise_model",
    "level_messages",
    "robust_scale",
    "scale_message",
    "steady_state_shift",
]

#: E[min(Z^2, 9)] for standard normal Z (the engine's constant, arxfdi.engine.default.KAPPA)
KAPPA = float(stats.chi2.cdf(9.0, 3) + 9.0 * 2.0 * stats.norm.sf(3.0))


def robust_scale(e: np.ndarray, *, clip: float = 3.0, tol: float = 1e-12) -> float:
    """Fixed point of ``s^2 = mean(min(e^2, clip^2 s^2)) / kappa`` (module docstring)."""
    e = np.asarray(e, dtype=float)
    e = e[np.isfinite(e)]
    if e.size == 0:
        return math.nan
    e2 = e * e
    s2 = float(e2.mean())
    if s2 == 0.0:
        return 0.0
    kappa = (
        KAPPA
        if clip == 3.0
        else float(stats.chi2.cdf(clip**2, 3) + clip**2 * 2.0 * stats.norm.sf(clip))
    )
    for _ in range(500):
        new = float(np.minimum(e2, clip * clip * s2).mean()) / kappa
        if abs(new - s2) <= tol * s2:
            s2 = new
            break
        s2 = new
    return math.sqrt(s2)


def fit_ar(e: np.ndarray, max_order: int = 5) -> tuple[list[float], float]:
    """``(coefficients, innovation variance)`` of the BIC-best AR model of ``e`` (module)."""
    e = np.asarray(e, dtype=float)
    e = e[np.isfinite(e)]
    e = e - e.mean()
    n_all = e.size
    best: tuple[float, list[float], float] | None = None
    for r in range(0, max_order + 1):
        if n_all - max_order < 10 * (r + 1):
            break
        y = e[max_order:]
        if r == 0:
            c = np.empty(0)
            w = y
        else:
            X = np.column_stack([e[max_order - k : n_all - k] for k in range(1, r + 1)])
            c, *_ = np.linalg.lstsq(X, y, rcond=None)
            w = y - X @ c
        n = y.size
        rss = max(float(w @ w), np.finfo(float).tiny)
        bic = n * math.log(rss / n) + r * math.log(n)
        if best is None or bic < best[0]:
            best = (bic, [float(v) for v in c], rss / n)
    if best is None:
        return [], float(e.var()) if e.size else math.nan
    return best[1], best[2]


@dataclass(frozen=True)
class NoiseModel:
    """What :func:`fit_noise_model` measured (module docstring); ``to_config`` gives ``[noise]``."""

    n: int
    sd: float
    scale: float
    skewness: float
    excess_kurtosis: float
    q99: float  # quantile 0.99 of |e| / scale (Gaussian: 2.576)
    q999: float  # quantile 0.999 of |e| / scale (Gaussian: 3.291)
    max_abs: float  # max |e| / scale
    dof: float | None
    dof_fitted: float
    loglik_ratio: float  # 2 (l_t - l_N)
    ar: tuple[float, ...]
    innovation_sd: float
    long_run_ratio: float  # long-run variance of e over var(e): (var(w)/var(e)) / (1 - sum c)^2
    variance_ratio: float = 1.0  # Lo-MacKinlay VR of w over `span` samples (module docstring)
    span: int = 0  # 0: not measured
    variance_ratio_se: float = 0.0  # its standard error for white innovations

    @property
    def low_frequency_colour(self) -> bool:
        """The innovations' variance ratio beyond 2.33 standard errors (module docstring)."""
        return self.span > 0 and self.variance_ratio > 1.0 + 2.33 * self.variance_ratio_se

    @property
    def heavy_tailed(self) -> bool:
        return self.dof is not None

    @property
    def coloured(self) -> bool:
        return bool(self.ar)

    def to_config(self) -> dict:
        """The ``[noise]`` section: ``scale``, ``samples``, and ``dof`` / ``ar`` when found."""
        d: dict = {"scale": float(self.scale), "samples": int(self.n)}
        if self.dof is not None:
            d["dof"] = float(self.dof)
        if self.ar:
            d["ar"] = [float(c) for c in self.ar]
        return d

    def summary_lines(self) -> list[str]:
        tails = f"Student-t dof {self.dof:.3g}" if self.dof is not None else "Gaussian tails"
        colour = (
            "AR(" + str(len(self.ar)) + ") " + ", ".join(f"{c:+.3f}" for c in self.ar)
            if self.ar
            else "white (AR order 0 by BIC)"
        )
        return [
            f"noise: robust scale {self.scale:.6g} (SD {self.sd:.6g}) from {self.n} residuals; "
            f"excess kurtosis {self.excess_kurtosis:.2f}, |e|/scale quantiles 0.99 "
            f"{self.q99:.2f} (Gaussian 2.58), 0.999 {self.q999:.2f} (3.29), max "
            f"{self.max_abs:.1f}; {tails}; colour {colour} (long-run variance x "
            f"{self.long_run_ratio:.2f})",
            *self.variance_ratio_lines(),
        ]

    def variance_ratio_lines(self) -> list[str]:
        if not self.span:
            return []
        line = (
            f"noise: sums of {self.span} innovations (the longest window): variance ratio "
            f"{self.variance_ratio:.2f} (white: 1 +- {self.variance_ratio_se:.2f})"
        )
        if self.low_frequency_colour:
            line += (
                f"; colour at low frequencies the AR model misses: the {self.span}-sample "
                f"window statistics are about {math.sqrt(self.variance_ratio):.2f} times wider "
                "than the noise model says (arxfdi calibrate measures it as the variance "
                "inflation k and raises the threshold by it where the data cannot show the "
                "tail)"
            )
        return [line]


def variance_ratio(w: np.ndarray, span: int) -> tuple[float, float]:
    """``(VR, se)``: the Lo-MacKinlay variance ratio of ``w`` over ``span`` samples and its
    standard error for white ``w`` (module docstring; overlapping sums, homoskedastic)."""
    w = np.asarray(w, dtype=float)
    n, L = int(w.size), int(span)
    if L < 2 or n < 2 * L:
        return 1.0, math.inf
    x = w - w.mean()
    var = float(np.mean(x**2))
    if var == 0.0:
        return 1.0, math.inf
    c = np.concatenate([[0.0], np.cumsum(x)])
    sums = c[L:] - c[:-L]
    vr = float(np.mean(sums**2)) / (L * var)
    se = math.sqrt(2.0 * (2 * L - 1) * (L - 1) / (3.0 * L * n))
    return vr, se


def fit_noise_model(
    e: np.ndarray, *, max_ar: int = 5, level: float = 0.01, span: int = 0
) -> NoiseModel:
    """Scale, tails and colour of the residuals ``e`` (module docstring); with ``span`` the
    variance ratio of the innovations over that many samples too."""
    e = np.asarray(e, dtype=float)
    e = e[np.isfinite(e)]
    n = int(e.size)
    if n < 20:
        from arxfdi.errors import DataError

        raise DataError(f"the noise model needs at least 20 residuals, got {n}")
    s = robust_scale(e)
    sd = float(e.std(ddof=0))
    if s == 0.0 or sd == 0.0:
        return NoiseModel(n, sd, s, 0.0, 0.0, 0.0, 0.0, 0.0, None, math.inf, 0.0, (), 0.0, 1.0)
    a = np.abs(e) / s
    skew = float(stats.skew(e))
    kurt = float(stats.kurtosis(e))  # excess (Fisher)
    ar, var_w = fit_ar(e, max_ar)
    # the tails are those of the innovations w = C(q) e (the engine's Student-t is their law)
    r = len(ar)
    w = e[r:] - sum(c * e[r - k : e.size - k] for k, c in enumerate(ar, start=1)) if r else e
    with np.errstate(all="ignore"):
        df, _, sc = stats.t.fit(w, floc=0.0)
    ll_t = float(np.sum(stats.t.logpdf(w, df, 0.0, sc)))
    ll_n = float(np.sum(stats.norm.logpdf(w, 0.0, float(w.std(ddof=0)))))
    lr = 2.0 * (ll_t - ll_n)
    crit = float(stats.chi2.isf(2.0 * level, 1))
    dof = max(float(df), 2.1) if (np.isfinite(df) and lr > crit) else None
    var_e = float(np.var(e - e.mean()))
    long_run = (var_w / var_e) / (1.0 - sum(ar)) ** 2 if var_e > 0 else 1.0
    return NoiseModel(
        n=n,
        sd=sd,
        scale=float(s),
        skewness=skew,
        excess_kurtosis=kurt,
        q99=float(np.quantile(a, 0.99)),
        q999=float(np.quantile(a, 0.999)),
        max_abs=float(a.max()),
        dof=dof,
        dof_fitted=float(df),
        loglik_ratio=lr,
        ar=tuple(ar),
        innovation_sd=math.sqrt(var_w),
        long_run_ratio=float(long_run),
        **_vr_fields(w, span),
    )


def _vr_fields(w: np.ndarray, span: int) -> dict:
    if span <= 0:
        return {}
    vr, se = variance_ratio(w, span)
    if not math.isfinite(se):
        return {}
    return {"variance_ratio": vr, "span": int(span), "variance_ratio_se": se}


#: the data's median may lie this many SDs of the signal from the configured operating
#: point before ``arxfdi diagnose`` warns (a plant at its operating point sits within about 1)
LEVEL_SDS = 3.0
#: ... and the noise scale at the end of a run this many times from the commissioned one
SCALE_RATIO = 3.0


def level_messages(
    names: list[str],
    columns: list[np.ndarray],
    offsets: dict[str, float] | None,
    source: str,
    *,
    structure=None,
    theta=None,
    scale: float | None = None,
) -> list[str]:
    """Warnings for signals whose level in the data is far from the configured operating point.

    ``|median(x) - x0| > LEVEL_SDS * spread`` with ``x0`` the ``[model] offsets`` value (0 when
    absent) and ``spread`` the larger of the robust SD ``1.4826 MAD`` and the SD of the signal
    in these data (at least ``1e-9 max(1, |x0|)``).  The SD is there for signals that sit at a
    few levels (a set-point, a switched input): their MAD is the spread of one level only, and
    a set-point current of the DaISy winding record at its training mean, spending 70 % of the
    time at one level, lay "3.3 robust SDs" from its operating point with the MAD alone.

    With the model (``structure``, ``theta``, noise ``scale``; ``names`` in the structure's
    order, output first) the levels are also read through it: the residual of constant
    deviations ``Delta_x = median(x) - x0`` of every signal at once is the steady-state shift
    ``b = A(1) Delta_y - sum_j B_j(1) Delta_u_j`` (:func:`steady_state_shift`).  When it stays
    within ``LEVEL_SDS`` noise scales the model explains the levels (the plant at another
    operating point it describes, such as the second half of the DaISy dryer record, 3.6 SDs
    up in temperature with 0 false alarms): one note instead of the warnings.
    """
    far = []
    off = offsets or {}
    delta = []
    for name, x in zip(names, columns, strict=True):
        x = np.asarray(x, dtype=float)
        # values beyond +-1e150 are missing samples (docs/data.md), as for the diagnosers
        x = x[np.isfinite(x) & (np.abs(x) <= MAX_ABS_VALUE)]
        x0 = float(off.get(name, 0.0))
        if x.size < 2:
            delta.append(0.0)
            continue
        med = float(np.median(x))
        delta.append(med - x0)
        spread = max(1.4826 * float(np.median(np.abs(x - med))), float(x.std()))
        spread = max(spread, 1e-9 * max(1.0, abs(x0)))
        dist = abs(med - x0) / spread
        if dist > LEVEL_SDS:
            far.append((name, med, spread, dist, x0))
    if not far:
        return []
    shift = None
    if structure is not None and theta is not None and scale and np.isfinite(scale):
        shift = steady_state_shift(structure, theta, delta) / float(scale)
        if abs(shift) <= LEVEL_SDS:
            listed = ", ".join(f"{n!r} {d:.3g} SDs" for n, _m, _s, d, _x in far)
            return [
                f"{source}: the level of {listed} from the config's operating point is "
                f"explained by the model: the steady-state residual moves by {shift:.2g} "
                "noise scales (the plant at another operating point the model describes)"
            ]
    out = []
    for name, med, spread, dist, x0 in far:
        where = f"[model] offsets {name} = {x0:.6g}" if name in off else "no [model] offsets"
        moved = (
            f"; the levels move the steady-state residual by {shift:.3g} noise scales"
            if shift is not None
            else ""
        )
        out.append(
            f"warning: {source}: signal {name!r} sits at {med:.6g} (SD {spread:.3g}), "
            f"{dist:.3g} SDs from the config's operating point ({where}){moved}: the model "
            "works on deviations from it, so residuals will be dominated by the level; "
            "identify on data from this operating point (`arxfdi identify` writes [model] "
            "offsets) or set [model] offsets"
        )
    return out


def steady_state_shift(structure, theta, delta) -> float:
    """The residual ``y - phi' theta`` of constant deviations ``delta`` (output first, then the
    inputs in the structure's order) held long enough: ``A(1) Delta_y - sum_j B_j(1)
    Delta_u_j``, computed from the structure's own regressor (docs/conventions.md signs)."""
    n = structure.max_lag + 1
    d = np.asarray(delta, dtype=float)
    y = np.full(n, d[0])
    u = np.tile(d[1:], (n, 1)).reshape(n, structure.p)
    phi = structure.regressor_matrix(y, u)[-1]
    return float(d[0] - phi @ np.asarray(theta, dtype=float))


def scale_message(scale: float | None, expected: float | None, source: str) -> str | None:
    """A warning when the noise scale at the end of a run is :data:`SCALE_RATIO` times off."""
    if not scale or not expected or not (np.isfinite(scale) and np.isfinite(expected)):
        return None
    ratio = scale / expected
    if 1.0 / SCALE_RATIO <= ratio <= SCALE_RATIO:
        return None
    return (
        f"warning: {source}: the robust noise scale at the end of the run is {scale:.4g}, "
        f"{ratio:.3g} times the {expected:.4g} measured at commissioning ([noise] scale, or "
        "[identification] sigma1): the data do not behave like the training data (operating "
        "point, units, another plant, a persistent fault?)"
    )
