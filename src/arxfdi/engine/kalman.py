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
samples).  The prediction does not depend on ``e_t``, so a clean
sample replaced by mistake (``|e| > 2.45 sigma`` with ``dof = 4``: 1.4 % of Gaussian samples)
adds noise to one later error, no bias.  The filter keeps the last ``na`` regressands it saw and
their cleaned values; a regressor entry is replaced only when the ``na`` output entries of the
regressor are exactly those regressands, one update later each (so skipped updates, gaps and an
engine's own corrections of diagnosed faults never misalign it).  A large ``y_t`` may also be a
true output (an outlier of the equation noise ``v_t``, an *innovation* outlier: it propagates
through the dynamics and belongs in the regressor); the two are told apart at the next update,
as in Fox (1972): the regressor (as measured, or cleaned) whose a-priori error
``|y_{t+1} - phi' theta_t|`` is smaller is used, and a measurement judged a true output is not
cleaned from the later regressors either.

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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from arxfdi.engine.identification import IdentificationState
from arxfdi.errors import ConfigError

__all__ = ["KalmanOptions", "KalmanState", "alpha_at", "init_kalman", "update"]

HUBER_C = 1.345
#: a sample weighted below this is an outlier: counted in ``tau``, cleaned from later regressors
CLEAN_WEIGHT = 0.5
ROBUST = ("student", "huber", "none")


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

    def __post_init__(self) -> None:
        if self.robust not in ROBUST:
            raise ConfigError(f"kalman robust = {self.robust!r} is unknown; allowed: {ROBUST}")
        if not all(np.isfinite(q) and q >= 0 for q in self.process_noise):
            raise ConfigError(f"kalman process_noise {list(self.process_noise)} must be >= 0")


@dataclass
class KalmanState(IdentificationState):
    """An identification state with the filter's constants (see the module docstring)."""

    options: KalmanOptions | None = None
    #: rows (regressand seen, its cleaned value) of the last ``output_lags`` updates, newest
    #: first (NaN where none yet); see "Outliers in the regressor"
    recent: np.ndarray | None = None

    def copy(self) -> KalmanState:
        recent = None if self.recent is None else self.recent.copy()
        return KalmanState(self.theta.copy(), self.P.copy(), self.s1, self.s2, self.tau, self.t,
                           self.n_rejected, options=self.options, recent=recent)  # fmt: skip

    @classmethod
    def wrap(
        cls, state: IdentificationState, options: KalmanOptions, recent: np.ndarray | None = None
    ) -> KalmanState:
        """The same numbers with the constants attached (after a checkpoint is read);
        ``recent`` as checkpointed (:attr:`recent`), or none."""
        if recent is not None:
            recent = np.array(recent, float).reshape(2, -1)
        return cls(state.theta, state.P, state.s1, state.s2, state.tau, state.t,
                   state.n_rejected, options=options, recent=recent)  # fmt: skip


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
        options = KalmanOptions(tuple(q) * n, options.dof, options.robust,
                                options.noise_forgetting, options.prior_strength,
                                options.iterations, options.output_lags)  # fmt: skip
    elif len(q) != n:
        raise ConfigError(f"kalman process_noise has {len(q)} values, expected 1 or {n}")
    r0 = float(state.s1)
    recent = np.full((2, options.output_lags), np.nan) if options.output_lags else None
    return KalmanState(state.theta.copy(), state.P.copy(), options.prior_strength * r0, r0,
                       0, 0, 0, options=options, recent=recent)  # fmt: skip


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
    return (
        KalmanState(
            np.array(theta, float),
            Pn,
            float(beta),
            float(r_hat),
            tau,
            state.t + 1,
            state.n_rejected,
            options=opts,
            recent=recent,
        ),
        e_raw,
        True,
    )
