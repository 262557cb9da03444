"""``[identification] method = "kalman"``: a robust, noise-adaptive Kalman filter for theta.

The paper closes with "a robust Kalman filter can then be used" for the stochastic case.  Model
(parameters as a random walk, heavy-tailed measurement noise of unknown variance)::

    theta_t = theta_{t-1} + w_t,            w_t ~ N(0, Q),  Q = diag(process_noise)
    y_t     = phi_t' theta_t + v_t,         v_t | lambda_t ~ N(0, R / lambda_t)
    lambda_t ~ Gamma(nu / 2, nu / 2)        (Student-t noise with nu = dof degrees of freedom)
    R ~ InvGamma(alpha, beta)               (the noise variance, learnt on line)

**Variational-Bayes update** (Sarkka and Nummenmaa 2009 for ``R``; the Student-t scale mixture
as in Agamennoni, Nieto and Nebot 2012 and Roth, Ozkan and Gustafsson 2013).  Per sample::

    predict   P^- = P + Q;   alpha = rho alpha_{t-1} + 1/2;   beta^- = rho beta_{t-1}
    iterate (``iterations`` times, from lambda_bar = 1, beta = beta^-):
        R_eff  = (beta / alpha) / lambda_bar
        K      = P^- phi / (phi' P^- phi + R_eff)
        theta  = theta^- + K e,                 e = y - phi' theta^-   (a-priori error)
        P      = P^- - K phi' P^-
        r2     = (y - phi' theta)^2 + phi' P phi
        beta   = beta^- + lambda_bar r2 / 2
        lambda_bar = (nu + 1) / (nu + r2 alpha / beta)            (robust = "student")

**Outliers in the regressor** (``output_lags = na``, set by the diagnoser).  An outlier on the
output *sensor* is a large ``y_t``; the robust weight takes care of it as the regressand, but the
same measured value is also ``y(t-1) .. y(t-na)`` of the next ``na`` regressors, where it is a
leverage point outside the filter's model (``phi' theta`` then carries ``a_i o``: the error and
the gain are both large).  As in robust identification of AR/ARX models with additive outliers,
the measurement is *cleaned* before it enters later regressors: a sample whose final weight is
below ``CLEAN_WEIGHT = 1/2`` (the filter's own outlier count ``tau``) is replaced, in the
regressors of the next ``na`` updates, by its a-priori prediction ``phi_t' theta_{t-1}`` (the
robust filter-cleaner of Martin 1981 and Masreliez and Martin 1977, with a hard-rejection psi;
Maronna, Martin and Yohai 2006, ch. 8), provided that prediction is the better of the two: its
variance ``phi' P^- phi`` below the noise variance ``R`` (not while theta is still far from
learnt, when a prediction is worse than a measurement and cleaning with it would feed the filter
its own error: in 2 of 40 runs of docs/stochastic.md the start-up then took thousands of
samples).  The prediction does not depend on ``e_t``, so a clean sample replaced by mistake
(``e^2 > (dof + 2) R``: with ``dof = 4`` and the t scale ``R = 0.69 sigma^2`` the filter learns
from Gaussian errors, ``|e| > 2.04 sigma``, 4.2 % of Gaussian samples) adds noise to one later
error, no bias.  The filter keeps the last ``na`` regressands it saw and
their cleaned values; a regressor entry is replaced only when the ``na`` output entries of the
regressor are exactly those regressands, one update later each (so skipped updates, gaps and an
engine's own corrections of diagnosed faults never misalign it).  A large ``y_t`` may also be a
true output (an outlier of the equation noise ``v_t``, an *innovation* outlier: it propagates
through the dynamics and belongs in the regressor); the two are told apart at the next update,
as in Fox (1972): the regressor (as measured, or cleaned) whose a-priori error
``|y_{t+1} - phi' theta_t|`` is smaller is used, and a measurement judged a true output is not
cleaned from the later regressors either.

**Robust start** (``start`` samples, set by the diagnoser when no commissioned ``theta`` is
given; robust filters only).  A filter started from a diffuse prior (``theta = 0``,
``P0 = p0 I``) fits its first ``n_params`` samples exactly: an outlier among them (or in the
first regressor) cannot be told, its fit leaves ``theta`` far off with ``P`` already small, the
variational ``R`` absorbs the misfit and keeps the next outliers' weights near 1 (3 of 40 runs
of docs/stochastic.md before this start).  So robust filters of time series are started from a
robust batch estimate on a first block (Maronna, Martin and Yohai 2006, ch. 8): the filter
runs as above on the first ``start`` samples and keeps their rows ``(phi_i, y_i)`` (checkpointed
with the state); at the ``start``-th update its state is replaced by

1. an **MM-estimate** of ``theta`` on the block (Yohai 1987; Maronna, Martin and Yohai 2006,
   ch. 5): a high-breakdown start by least trimmed squares, ``h = floor((n + p + 1) / 2)``
   of the ``n`` squared residuals (FAST-LTS: ``N_SUBSETS`` random elemental ``p``-subsets, two
   concentration steps each, the ``KEEP`` best iterated to convergence; Rousseeuw and Van
   Driessen 2006; a fixed seed, so the start depends on the data only), the bisquare M-scale
   ``s`` of its residuals (``sum rho_c0(r_i / s) = 0.5 (n - p)``, ``c0 = 1.547``: breakdown
   1/2), then the bisquare M-estimate with ``s`` fixed (``c1 = 4.685``: 95 % Gaussian
   efficiency) by iteratively reweighted least squares from the LTS fit.  Sensor outliers are
   leverage points of the block's regressors; the LTS start and the redescending bisquare give
   them weight 0, which no monotone M-estimate (Huber's) would;
2. the filter's **own noise variance and weights** at that ``theta``: the fixed point
   ``R = mean(lambda_i r_i^2)`` of its variational update with its weight ``lambda(r / sqrt R)``
   (Student-t: the EM estimate of the t scale, ``lambda = (nu + 1) / (nu + r^2 / R)``; Huber:
   ``min(1, c / |r / sqrt R|)``), from ``R = s^2``;
3. the **covariance** the update above would have reached on the block with these weights
   and ``theta`` known to be near: ``P = R (sum lambda_i phi_i phi_i')^-1 + (n / 3) Q``
   (information ``lambda_i phi_i phi_i' / R`` per sample, as in the gain ``K``; the ``(n / 3) Q``
   is the variance of a random walk's end about its block mean), stored normalised
   ``P_tilde = P / R``; ``beta = alpha_n R``; ``tau`` = the block's samples with ``lambda < 1/2``;
   the last ``na`` regressands flagged so are cleaned from the next regressors as above.

``start = start_samples(p) = max(100, 10 p)`` in the diagnoser: the warm-up of a model that is
not commissioned (:data:`arxfdi.io.config.WARMUP_UNKNOWN`, samples in which the engines raise no
alarm by default), and at least ``10 p``.  If the block's regressors do not determine ``theta``
(rank ``< p``: a constant input) the filter continues from its own state.  With
``robust = "none"`` (the textbook filter) and with a commissioned ``theta`` (``arxfdi identify``
writes it and its covariance, an informed prior) there is no such start.

``rho`` (``noise_forgetting``) lets ``R`` follow slow changes (Sarkka and Nummenmaa's heuristic
dynamics; memory about ``1 / (1 - rho)``); ``rho = 1`` accumulates.  With ``robust = "huber"``
the weight is Huber's ``lambda_bar = min(1, c / |e / sqrt(phi' P^- phi + R)|)``, ``c = 1.345``
(95 % efficiency at the Gaussian; Huber 1964), with ``robust = "none"`` ``lambda_bar = 1``.
With ``robust = "none"`` and a fixed ``R`` (``prior_strength`` large, ``rho = 1``) one step is the
textbook Kalman filter (a test says so); with ``Q = 0`` it is then recursive least squares.

**State record** (:class:`KalmanState`, a :class:`~arxfdi.engine.identification.IdentificationState`
so that every engine stores and checkpoints it unchanged): ``theta``; ``P`` *normalised* by the
current noise variance, ``P_tilde = P / R_hat`` with ``R_hat = beta / alpha`` (the same convention
as plain RLS, whose ``P`` times the noise variance is the covariance); ``s1 = beta``;
``s2 = R_hat``; ``tau`` the number of samples weighted below 1/2 (outliers);
``t`` the number of updates, from which ``alpha_t = rho^t alpha_0 + (1 - rho^t) / (2 (1 - rho))``
follows (``alpha_0 + t / 2`` for ``rho = 1``).  ``P(0) = p0 I`` (normalised),
``beta_0 = alpha_0 sigma_1(0)^2``.

Guards as in :func:`arxfdi.engine.identification.update`: an update whose inputs or results are
not finite is refused and the state is left unchanged.

References
----------
A. J. Fox (1972), Outliers in time series, *J. Royal Statistical Society B* 34, 350-363.
R. D. Martin (1981), Robust methods for time series, in *Applied Time Series Analysis II*
(D. F. Findley, ed.), Academic Press, 683-759.
C. J. Masreliez and R. D. Martin (1977), Robust Bayesian estimation for the linear model and
robustifying the Kalman filter, *IEEE Trans. Automatic Control* 22(3), 361-371.
R. A. Maronna, R. D. Martin and V. J. Yohai (2006), *Robust Statistics: Theory and Methods*,
Wiley, ch. 8 (time series: additive outliers, robust filters).
S. Sarkka and A. Nummenmaa (2009), Recursive noise adaptive Kalman filtering by variational
Bayesian approximations, *IEEE Trans. Automatic Control* 54(3), 596-600.
G. Agamennoni, J. I. Nieto and E. M. Nebot (2012), Approximate inference in state-space models
with heavy-tailed noise, *IEEE Trans. Signal Processing* 60(10), 5024-5037.
M. Roth, E. Ozkan and F. Gustafsson (2013), A Student's t filter for heavy tailed process and
measurement noise, *ICASSP 2013*, 5770-5774.
P. J. Huber (1964), Robust estimation of a location parameter, *Ann. Math. Stat.* 35, 73-101.
V. J. Yohai (1987), High breakdown-point and high efficiency robust estimates for regression,
*Ann. Statist.* 15(2), 642-656.
P. J. Rousseeuw and K. Van Driessen (2006), Computing LTS regression for large data sets,
*Data Mining and Knowledge Discovery* 12, 29-45.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from arxfdi.engine.identification import IdentificationState
from arxfdi.errors import ConfigError
from arxfdi.io.config import WARMUP_UNKNOWN

__all__ = [
    "KalmanOptions",
    "KalmanState",
    "alpha_at",
    "init_kalman",
    "mm_estimate",
    "robust_start",
    "start_samples",
    "update",
]

HUBER_C = 1.345
#: a sample weighted below this is an outlier: counted in ``tau``, cleaned from later regressors
CLEAN_WEIGHT = 0.5
ROBUST = ("student", "huber", "none")
#: robust start (module docstring): elemental subsets and kept candidates of FAST-LTS
N_SUBSETS = 500
KEEP = 10
#: bisquare constants: M-scale of breakdown 1/2 (b = 0.5) and 95 % efficient M-step
BISQUARE_SCALE_C = 1.547645
BISQUARE_EFF_C = 4.685061


@dataclass(frozen=True)
class KalmanOptions:
    """The filter's constants (``[identification.kalman]``, docs/configuration.md)."""

    process_noise: tuple[float, ...]
    dof: float = 4.0
    robust: str = "student"
    noise_forgetting: float = 0.999
    prior_strength: float = 1.0
    iterations: int = 5
    output_lags: int = 0  # na: phi[:na] are y(t-1) .. y(t-na) (regressor cleaning)
    start: int = 0  # samples of the robust start (module docstring); 0: none

    def __post_init__(self) -> None:
        if self.robust not in ROBUST:
            raise ConfigError(f"kalman robust = {self.robust!r} is unknown; allowed: {ROBUST}")
        if not all(np.isfinite(q) and q >= 0 for q in self.process_noise):
            raise ConfigError(f"kalman process_noise {list(self.process_noise)} must be >= 0")
        if self.start < 0:
            raise ConfigError(f"kalman start = {self.start} must be >= 0")


def start_samples(n_params: int) -> int:
    """``start`` of the robust start: ``max(WARMUP_UNKNOWN, 10 n_params)`` (module docstring)."""
    return max(WARMUP_UNKNOWN, 10 * int(n_params))


@dataclass
class KalmanState(IdentificationState):
    """An identification state with the filter's constants (see the module docstring)."""

    options: KalmanOptions | None = None
    #: rows (regressand seen, its cleaned value) of the last ``output_lags`` updates, newest
    #: first (NaN where none yet); see "Outliers in the regressor"
    recent: np.ndarray | None = None
    #: rows ``[phi_i, y_i]`` of the first ``t`` updates while the robust start waits for its
    #: ``options.start`` samples (shape ``(start, n_params + 1)``, NaN beyond ``t``); None after
    block: np.ndarray | None = None

    def copy(self) -> KalmanState:
        recent = None if self.recent is None else self.recent.copy()
        block = None if self.block is None else self.block.copy()
        return KalmanState(self.theta.copy(), self.P.copy(), self.s1, self.s2, self.tau, self.t,
                           self.n_rejected, options=self.options, recent=recent,
                           block=block)  # fmt: skip

    @classmethod
    def wrap(
        cls,
        state: IdentificationState,
        options: KalmanOptions,
        recent: np.ndarray | None = None,
        block: np.ndarray | None = None,
    ) -> KalmanState:
        """The same numbers with the constants attached (after a checkpoint is read);
        ``recent`` and ``block`` as checkpointed (:attr:`recent`, :attr:`block`), or none (a
        checkpoint without ``block`` continues without the robust start)."""
        if recent is not None:
            recent = np.array(recent, float).reshape(2, -1)
        if block is not None:
            block = np.array(block, float).reshape(options.start, state.theta.size + 1)
        return cls(state.theta, state.P, state.s1, state.s2, state.tau, state.t,
                   state.n_rejected, options=options, recent=recent, block=block)  # fmt: skip


def alpha_at(t: int, options: KalmanOptions) -> float:
    """``alpha_t`` of the noise variance's inverse-gamma law after ``t`` updates."""
    rho, a0 = options.noise_forgetting, options.prior_strength
    if rho >= 1.0:
        return a0 + 0.5 * t
    rt = rho**t
    return rt * a0 + 0.5 * (1.0 - rt) / (1.0 - rho)


def init_kalman(state: IdentificationState, options: KalmanOptions) -> KalmanState:
    """The filter's initial state from :func:`~arxfdi.engine.identification.init_state`'s:
    ``theta(0)``, ``P_tilde(0) = P(0)``, ``beta_0 = alpha_0 sigma_1(0)^2`` (``state.s1`` is
    ``sigma_1(0)^2`` there)."""
    n = state.theta.size
    q = options.process_noise
    if len(q) == 1 and n != 1:
        options = replace(options, process_noise=tuple(q) * n)
    elif len(q) != n:
        raise ConfigError(f"kalman process_noise has {len(q)} values, expected 1 or {n}")
    r0 = float(state.s1)
    recent = np.full((2, options.output_lags), np.nan) if options.output_lags else None
    block = None
    if options.start and options.robust != "none":
        block = np.full((options.start, n + 1), np.nan)
    return KalmanState(state.theta.copy(), state.P.copy(), options.prior_strength * r0, r0,
                       0, 0, 0, options=options, recent=recent, block=block)  # fmt: skip


# ------------------------------------------------------------------ robust start
def _bisquare_rho(u: np.ndarray, c: float) -> np.ndarray:
    """Tukey's bisquare rho normalised to a maximum of 1."""
    v = np.minimum(np.abs(u) / c, 1.0)
    return 1.0 - (1.0 - v * v) ** 3


def _m_scale(r: np.ndarray, p: int) -> float:
    """The bisquare M-scale of residuals ``r``: ``sum rho_c0(r_i / s) = 0.5 (n - p)``, by the
    fixed point ``s^2 <- s^2 sum rho(r / s) / (0.5 (n - p))`` from the normalised median
    absolute residual (Maronna, Martin and Yohai 2006, sec. 2.8)."""
    s = float(np.median(np.abs(r))) / 0.6745
    if not s > 0:
        return 0.0
    target = 0.5 * (r.size - p)
    for _ in range(200):
        new = s * np.sqrt(np.sum(_bisquare_rho(r / s, BISQUARE_SCALE_C)) / target)
        if abs(new - s) <= 1e-12 * s:
            return float(new)
        s = new
    return float(s)


def _lstsq(X: np.ndarray, y: np.ndarray) -> np.ndarray | None:
    sol, _, rank, _ = np.linalg.lstsq(X, y, rcond=None)
    return sol if rank == X.shape[1] else None


def _lts(X: np.ndarray, y: np.ndarray) -> np.ndarray | None:
    """Least trimmed squares (FAST-LTS: elemental starts, concentration steps)."""
    n, p = X.shape
    h = (n + p + 1) // 2
    rng = np.random.default_rng(0)  # fixed: the start depends on the data only

    def cstep(theta):
        r2 = (y - X @ theta) ** 2
        keep = np.argpartition(r2, h - 1)[:h]
        new = _lstsq(X[keep], y[keep])
        return theta if new is None else new

    def objective(theta):
        return float(np.sum(np.partition((y - X @ theta) ** 2, h - 1)[:h]))

    cands = []
    for _ in range(N_SUBSETS):
        idx = rng.choice(n, p, replace=False)
        theta = _lstsq(X[idx], y[idx])
        if theta is None:
            continue
        theta = cstep(cstep(theta))
        cands.append((objective(theta), theta))
    if not cands:
        return None
    cands.sort(key=lambda c: c[0])
    best_obj, best = np.inf, None
    for obj, theta in cands[:KEEP]:
        for _ in range(100):
            new = cstep(theta)
            new_obj = objective(new)
            if new_obj >= obj:
                break
            theta, obj = new, new_obj
        if obj < best_obj:
            best_obj, best = obj, theta
    return best


def mm_estimate(X: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, float] | None:
    """``(theta, s)``: the MM-estimate of the regression ``y = X theta + e`` (LTS start,
    bisquare M-scale ``s``, bisquare M-step; module docstring, *Robust start*), or None when
    ``X`` has rank below its columns."""
    X, y = np.asarray(X, float), np.asarray(y, float)
    n, p = X.shape
    if n <= p or _lstsq(X, y) is None:
        return None
    theta = _lts(X, y)
    if theta is None:
        return None
    s = _m_scale(y - X @ theta, p)
    if not s > 0:
        return theta, 0.0
    for _ in range(100):
        u = (y - X @ theta) / (BISQUARE_EFF_C * s)
        w = np.where(np.abs(u) < 1.0, (1.0 - u * u) ** 2, 0.0)
        sw = np.sqrt(w)
        new = _lstsq(X * sw[:, None], y * sw)
        if new is None:
            break
        done = np.max(np.abs(new - theta)) <= 1e-10 * (1.0 + np.max(np.abs(theta)))
        theta = new
        if done:
            break
    return theta, s


def _weights(r: np.ndarray, R: float, options: KalmanOptions) -> np.ndarray:
    """The filter's weight ``lambda`` of errors ``r`` at noise variance ``R``."""
    if options.robust == "student":
        return (options.dof + 1.0) / (options.dof + r * r / R)
    z = np.abs(r) / np.sqrt(R)
    return np.minimum(1.0, HUBER_C / np.maximum(z, 1e-300))


def robust_start(
    X: np.ndarray, y: np.ndarray, options: KalmanOptions
) -> tuple[np.ndarray, np.ndarray, float, np.ndarray] | None:
    """``(theta, P_tilde, R, lambda)`` of the robust start on the block ``(X, y)`` (module
    docstring, steps 1-3), or None when the block does not determine ``theta``."""
    est = mm_estimate(X, y)
    if est is None:
        return None
    theta, s = est
    r = y - X @ theta
    R = s * s if s > 0 else float(np.mean(r * r))
    if not (np.isfinite(R) and R > 0):
        return None
    for _ in range(200):  # the filter's own variance: R = mean(lambda r^2)
        new = float(np.mean(_weights(r, R, options) * r * r))
        if not (np.isfinite(new) and new > 0):
            return None
        done = abs(new - R) <= 1e-12 * R
        R = new
        if done:
            break
    lam = _weights(r, R, options)
    info = (X * lam[:, None]).T @ X
    try:
        P = np.linalg.inv(info) + (X.shape[0] / 3.0) * np.diag(options.process_noise) / R
    except np.linalg.LinAlgError:
        return None
    if not np.all(np.isfinite(P)):
        return None
    return theta, 0.5 * (P + P.T), R, lam


def _started(state: KalmanState) -> KalmanState:
    """``state`` (after its ``start``-th update) replaced by the robust start of its block."""
    opts = state.options
    block = state.block
    X, y = block[:, :-1], block[:, -1]
    got = robust_start(X, y, opts)
    new = state.copy()
    new.block = None
    if got is None:
        return new
    theta, P, R, lam = got
    new.theta, new.P, new.s2 = np.array(theta, float), P, float(R)
    new.s1 = alpha_at(state.t, opts) * float(R)
    new.tau = int(np.sum(lam < CLEAN_WEIGHT))
    rec = new.recent
    if rec is not None and rec.shape[1]:
        na = rec.shape[1]
        for j in range(min(na, y.size)):  # rec's columns: the newest update first
            i = y.size - 1 - j
            if rec[0, j] == y[i]:
                rec[1, j] = float(X[i] @ theta) if lam[i] < CLEAN_WEIGHT else y[i]
    return new


def _cleaned(state: KalmanState, phi: np.ndarray, y: float) -> tuple[np.ndarray, np.ndarray | None]:
    """``(phi, recent)``: ``phi`` with flagged past outputs replaced by their predictions when
    that explains ``y`` better (module docstring, additive or innovation outlier)."""
    rec = state.recent
    if rec is None or rec.shape[1] == 0 or phi.size < rec.shape[1]:
        return phi, rec
    na = rec.shape[1]
    if not np.array_equal(phi[:na], rec[0]):  # not the regressands of the last na updates
        return phi, rec
    swap = rec[1] != rec[0]
    if not np.any(swap):
        return phi, rec
    out = phi.copy()
    out[:na][swap] = rec[1][swap]
    with np.errstate(invalid="ignore", over="ignore"):
        e_clean, e_raw = abs(y - out @ state.theta), abs(y - phi @ state.theta)
    if e_clean < e_raw:
        return out, rec  # an outlier of the measurement: it stays out of the regressors
    kept = rec.copy()  # an outlier of the process (a true output): the measurement stays
    kept[1] = kept[0]
    return phi, kept


def _remember(rec: np.ndarray | None, y: float, clean: float) -> np.ndarray | None:
    if rec is None or rec.shape[1] == 0:
        return rec
    return np.column_stack(([y, clean], rec[:, :-1]))


def update(state: KalmanState, phi: np.ndarray, y: float) -> tuple[KalmanState, float, bool]:
    """One filter step; returns ``(new_state, e, accepted)`` with ``e = y - phi' theta(t-1)``
    (``phi`` as given: the cleaning of "Outliers in the regressor" is internal to the update)."""
    opts = state.options
    if opts is None:
        raise ConfigError("method = 'kalman' needs a KalmanState (see arxfdi.engine.kalman)")
    phi_raw = np.asarray(phi, float)
    phi, rec = _cleaned(state, phi_raw, float(y))
    e = float(y - phi @ state.theta) if np.all(np.isfinite(phi)) and np.isfinite(y) else np.nan
    # the engines' residual is the a-priori error of the regressor as measured (its signatures
    # are those of the measured signals); the filter itself updates on the cleaned one
    e_raw = e if phi is phi_raw else float(y - phi_raw @ state.theta)
    if not np.isfinite(e):
        new = state.copy()
        new.n_rejected += 1
        new.recent = _remember(rec, float(y), float(y))
        return new, e_raw, False
    rho = opts.noise_forgetting
    a_prev = alpha_at(state.t, opts)
    alpha = rho * a_prev + 0.5
    beta_m = rho * state.s1
    r_prev = state.s1 / a_prev
    with np.errstate(over="ignore", invalid="ignore"):
        Pm = r_prev * state.P + np.diag(opts.process_noise)
        Pphi = Pm @ phi
        ppp = float(phi @ Pphi)
        beta, lam = beta_m, 1.0
        theta, P = state.theta, Pm
        for _ in range(max(1, opts.iterations)):
            r_eff = (beta / alpha) / lam
            den = ppp + r_eff
            if not (np.isfinite(den) and den > 0.0):
                break
            K = Pphi / den
            theta = state.theta + K * e
            P = Pm - np.outer(K, Pphi)
            P = 0.5 * (P + P.T)
            res = y - float(phi @ theta)
            r2 = res * res + float(phi @ P @ phi)
            if opts.robust == "student":
                beta = beta_m + 0.5 * lam * r2
                lam = (opts.dof + 1.0) / (opts.dof + r2 * alpha / beta)
            elif opts.robust == "huber":
                beta = beta_m + 0.5 * lam * r2
                z = abs(e) / np.sqrt(ppp + beta / alpha)
                lam = min(1.0, HUBER_C / z) if z > 0 else 1.0
            else:
                beta = beta_m + 0.5 * r2
        r_hat = beta / alpha
        Pn = P / r_hat
    ok = np.isfinite(r_hat) and r_hat > 0 and np.all(np.isfinite(theta)) and np.all(np.isfinite(Pn))
    if not ok:
        new = state.copy()
        new.n_rejected += 1
        new.recent = _remember(rec, float(y), float(y))
        return new, e_raw, False
    outlier = opts.robust != "none" and lam < CLEAN_WEIGHT
    tau = state.tau + (1 if outlier else 0)
    # a prediction replaces a measurement only when it is the better of the two: its
    # variance phi' P^- phi below the noise variance (not while theta is still being learnt)
    clean = outlier and ppp <= r_hat
    recent = _remember(rec, float(y), float(y - e) if clean else float(y))
    block = state.block
    if block is not None:  # the robust start's rows (as measured)
        block = block.copy()
        block[state.t, :-1], block[state.t, -1] = phi_raw, float(y)
    new = KalmanState(
        np.array(theta, float),
        Pn,
        float(beta),
        float(r_hat),
        tau,
        state.t + 1,
        state.n_rejected,
        options=opts,
        recent=recent,
        block=block,
    )
    if block is not None and new.t >= block.shape[0]:
        new = _started(new)
    return new, e_raw, True
