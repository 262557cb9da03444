"""Structure selection on fault-free data: orders ``na``, ``nb_j`` and delays ``nd_j`` (issue 6).

The model is the MISO ARX of paper eq. 1 in arxfdi's regression convention
(``docs/conventions.md``)::

    y(t) = sum_{i=1..na} a_i y(t-i) + sum_j sum_{k=nd_j..nd_j+nb_j-1} b_jk u_j(t-k) + e(t)

with **no constant term** (the diagnoser has none either): the model works on deviations
from the operating point.  ``arxfdi identify`` (:func:`identify_file`; :func:`select_structure`
with ``centre=True``) takes the **operating point** as the mean of every signal over its finite
samples (the least-squares intercept's job, done before the
fit), subtracts it, and reports it (``offsets``): ``arxfdi identify`` writes it as
``[model] offsets``, which every diagnoser subtracts from the samples it is given, so raw
historian data go in as they are.

Grid (bounded)
--------------
``na in 0..max_order``, ``nb_j in 1..max_order``, ``nd_j in 0..max_delay`` for every input.
The full grid has ``(max_order + 1) * (max_order * (max_delay + 1))^p`` candidates.  When that is
at most ``full_grid_limit`` (default 2000) every candidate is fitted; otherwise a
**coordinate-wise search** starts from ``start`` (the input config's ``[model]``, clipped into
the grid) and, sweep after sweep, re-chooses ``na`` and then each input's pair ``(nb_j, nd_j)``
with the others held fixed, until a sweep changes nothing (at most ``max_sweeps`` sweeps, so at
most ``max_sweeps * (max_order + 1 + p * max_order * (max_delay + 1))`` fits).  Coordinate
search finds a local minimum of the criterion; the report says which search ran.

Common estimation sample
------------------------
All candidates are fitted by batch least squares on the **same** rows ``t``: those whose
largest-grid regressor exists, i.e. ``y(t-L..t)`` and ``u(t-L..t)`` are all finite with
``L = max(max_order, max_delay + max_order - 1)``.  Comparing an information criterion between
models fitted on different samples would be meaningless; the criteria are computed from
``RSS`` on that sample of ``N`` rows.

Criteria (``V = RSS / N``, ``k = n_params``)
--------------------------------------------
* ``bic`` (default): ``N ln V + k ln N`` (Schwarz).  BIC is consistent (it picks the true
  orders as ``N`` grows, where AIC keeps a positive probability of overfitting), and every
  extra parameter costs the diagnoser twice: its on-line estimate adds noise to the signatures
  rebuilt from ``theta(t)``.  Prefer the smallest adequate model.
* ``aic``: ``N ln V + 2 k`` (Akaike).
* ``fpe``: ``V (N + k) / (N - k)`` (Akaike's final prediction error), compared as is.

What commissioning keeps
------------------------
* ``covariance = sigma_e^2 (Phi' Phi)^-1``: the covariance of the least-squares ``theta`` on the
  common sample, written as ``[identification] p0`` (the full matrix) in the units of the
  configured recursion: ``P`` is that covariance for the robust reading (its regular samples
  are weighted ``1 / s^2``, eq. 12 with ``r = s^2``) and ``covariance / sigma_e^2`` for plain
  RLS (``r = 1``); so the on-line estimate continues as if it had seen the training rows,
  instead of starting from ``p0 = 1e4`` as if it knew nothing.  (It assumes white residuals;
  with coloured ones it is optimistic by about the long-run variance ratio of
  :mod:`arxfdi.tune.noise`.)
* the noise model of the residuals (:func:`arxfdi.tune.noise.fit_noise_model`): ``[noise]
  scale``, ``samples = N``, and the tails (``dof``) and colour (``ar``) when they are found.

Reported diagnostics of the chosen model
----------------------------------------
* ``sigma_e = sqrt(RSS / (N - k))``: the estimated equation-noise level, written as
  ``[identification] sigma1``;
* fits as **NRMSE fit %**, ``100 (1 - ||y - yhat|| / ||y - mean(y)||)`` (100 = perfect, 0 = no
  better than the mean, negative = worse), for the one-step prediction ``yhat = phi' theta``
  and for the free-run simulation (``yhat`` fed back in place of ``y``, started from the
  measured values at the start of each stretch of consecutive finite samples);
* the same two fits on a **hold-out**: parameters re-estimated on the first ``1 - holdout`` of
  the common sample, fits on the rest;
* the Ljung-Box whiteness test of the one-step residuals ``e`` on the common sample:
  ``Q = N (N + 2) sum_{k=1..h} r_k^2 / (N - k)`` with ``r_k`` the sample autocorrelation and
  ``h = min(20, N // 5)`` lags, referred to chi-square with ``h`` degrees of freedom (no ARMA
  parameters are fitted to the residuals; residuals on both sides of a gap are concatenated,
  a small approximation).  A p-value below 0.05 says the residuals are not white: the ARX
  model leaves structure in them, and the diagnoser's window test (which assumes white noise,
  Assumption 2) will see more false alarms than its Student distribution predicts.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from arxfdi.errors import ConfigError, DataError
from arxfdi.io.config import Config, config_to_toml, load_config, read_start_config
from arxfdi.model.structure import ARXStructure, InputSpec
from arxfdi.tune.noise import NoiseModel, fit_noise_model

__all__ = [
    "CRITERIA",
    "Candidate",
    "SelectionResult",
    "fit_arx",
    "free_run",
    "identify_file",
    "identify_plant_file",
    "information_criterion",
    "ljung_box",
    "nrmse_fit",
    "plant_toml",
    "select_structure",
]

CRITERIA = ("bic", "aic", "fpe")


# ----------------------------------------------------------------------------- pure functions
def information_criterion(rss: float, n: int, k: int, name: str) -> float:
    """AIC, BIC or FPE of a least-squares fit with ``k`` parameters on ``n`` rows (see module)."""
    if name not in CRITERIA:
        raise ConfigError(f"criterion {name!r} is unknown; allowed: {list(CRITERIA)}")
    if n <= k:
        return math.inf
    v = max(rss / n, np.finfo(float).tiny)
    if name == "aic":
        return n * math.log(v) + 2.0 * k
    if name == "bic":
        return n * math.log(v) + k * math.log(n)
    return v * (n + k) / (n - k)


def nrmse_fit(y: np.ndarray, yhat: np.ndarray) -> float:
    """NRMSE fit in percent, ``100 (1 - ||y - yhat|| / ||y - mean(y)||)``.

    Pairs where either value is ``NaN`` are left out; an infinite ``yhat`` (a diverging
    simulation) gives ``-inf``.
    """
    y = np.asarray(y, dtype=float)
    yhat = np.asarray(yhat, dtype=float)
    ok = np.isfinite(y) & ~np.isnan(yhat)
    if not ok.any():
        return math.nan
    if not np.all(np.isfinite(yhat[ok])):
        return -math.inf
    den = np.linalg.norm(y[ok] - y[ok].mean())
    if den == 0.0:
        return math.nan
    return float(100.0 * (1.0 - np.linalg.norm(y[ok] - yhat[ok]) / den))


def ljung_box(e: np.ndarray, lags: int | None = None) -> tuple[float, int, float]:
    """Ljung-Box ``(Q, h, p-value)`` of the sequence ``e`` (see module docstring)."""
    e = np.asarray(e, dtype=float)
    e = e[np.isfinite(e)]
    n = e.size
    h = min(20, n // 5) if lags is None else int(lags)
    if h < 1 or n < h + 2:
        raise DataError(f"Ljung-Box test needs more residuals than lags: {n} residuals, {h} lags")
    d = e - e.mean()
    c0 = float(d @ d)
    if c0 == 0.0:
        return 0.0, h, 1.0
    r = np.array([float(d[:-k] @ d[k:]) / c0 for k in range(1, h + 1)])
    q = float(n * (n + 2) * np.sum(r**2 / (n - np.arange(1, h + 1))))
    return q, h, float(stats.chi2.sf(q, h))


def fit_arx(
    structure: ARXStructure, y: np.ndarray, u: np.ndarray, rows: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Batch least squares on the given rows ``t``: returns ``(theta, e)``, ``e = y - Phi theta``.

    ``rows`` must have complete regressors for ``structure`` (``t >= max_lag``, finite values).
    """
    phi = _regressors(structure, y, u, rows)
    theta, *_ = np.linalg.lstsq(phi, y[rows], rcond=None)
    return theta, y[rows] - phi @ theta


def free_run(
    structure: ARXStructure, theta: np.ndarray, y: np.ndarray, u: np.ndarray
) -> np.ndarray:
    """Free-run simulation ``yhat`` of eq. 1 with ``y`` replaced by ``yhat`` in the regressor.

    Each stretch of consecutive finite samples longer than ``max_lag`` is simulated on its own,
    started from the measured ``y`` over its first ``max_lag`` samples (which are returned as
    ``NaN``, not as a prediction).  Elsewhere the result is ``NaN``.
    """
    theta = structure.check_theta(theta)
    y = np.asarray(y, dtype=float)
    u = np.asarray(u, dtype=float).reshape(len(y), structure.p)
    L, na = structure.max_lag, structure.na
    a = theta[:na]
    ok = np.isfinite(y) & np.all(np.isfinite(u), axis=1)
    out = np.full(len(y), np.nan)
    # exogenous part x(t) = sum_j B_j(q) q^-nd_j u_j(t), valid where all lags are finite
    x = np.zeros(len(y))
    for j in range(structure.p):
        b = structure.b_poly(theta, j)
        x += np.convolve(np.nan_to_num(u[:, j]), b)[: len(y)]
    for a0, b0 in _runs(ok):
        if b0 - a0 <= L:
            continue
        sim = y[a0:b0].copy()
        with np.errstate(over="ignore", invalid="ignore"):
            for t in range(L, b0 - a0):
                past = sim[t - na : t][::-1] if na else np.empty(0)
                sim[t] = a @ past + x[a0 + t]
                if not np.isfinite(sim[t]):
                    sim[t:] = np.inf
                    break
        out[a0 + L : b0] = sim[L:]
    return out


def _runs(ok: np.ndarray) -> list[tuple[int, int]]:
    """Half-open ``[a, b)`` stretches where ``ok`` is True."""
    edges = np.diff(np.concatenate(([0], ok.astype(np.int8), [0])))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True))


def _regressors(structure: ARXStructure, y: np.ndarray, u: np.ndarray, rows: np.ndarray):
    cols = [y[rows - i] for i in range(1, structure.na + 1)]
    for j, s in enumerate(structure.inputs):
        cols += [u[rows - k, j] for k in s.powers]
    return np.column_stack(cols) if cols else np.empty((len(rows), 0))


def _common_rows(y: np.ndarray, u: np.ndarray, lag: int) -> np.ndarray:
    ok = np.isfinite(y) & np.all(np.isfinite(u), axis=1)
    # t is usable when ok[t - lag .. t] are all True
    win = np.convolve(ok.astype(np.int64), np.ones(lag + 1, dtype=np.int64))[: len(y)]
    rows = np.flatnonzero(win == lag + 1)
    return rows[rows >= lag]


# ----------------------------------------------------------------------------- results
@dataclass(frozen=True)
class Candidate:
    """One fitted candidate: structure, number of parameters, RSS and criterion value."""

    na: int
    nb: tuple[int, ...]
    nd: tuple[int, ...]
    k: int
    rss: float
    criterion: float


@dataclass
class SelectionResult:
    """The chosen structure, its batch least-squares ``theta`` and the diagnostics."""

    structure: ARXStructure
    theta: np.ndarray
    criterion: str
    criterion_value: float
    search: str  # "full" or "coordinate"
    grid: dict[str, Any]
    n_rows: int  # N, the common estimation sample
    first_row: int
    sigma_e: float
    fit_one_step: float
    fit_free_run: float
    holdout_fit_one_step: float
    holdout_fit_free_run: float
    ljung_box_q: float
    ljung_box_lags: int
    ljung_box_p: float
    stable: bool
    candidates: list[Candidate]  # sorted, best first
    messages: list[str] = field(default_factory=list)
    #: operating point subtracted before the fit (signal -> mean), empty if not centred
    offsets: dict[str, float] = field(default_factory=dict)
    #: covariance of theta, sigma_e^2 (Phi' Phi)^-1 on the common sample
    covariance: np.ndarray | None = None
    noise: NoiseModel | None = None
    residuals: np.ndarray | None = None  # e on the common sample (rows first_row ..)
    rows: np.ndarray | None = None  # the common sample's rows
    signal_sd: dict[str, float] = field(default_factory=dict)

    @property
    def n_evaluated(self) -> int:
        return len(self.candidates)

    @property
    def white(self) -> bool:
        """Ljung-Box does not reject whiteness at the 5 % level."""
        return self.ljung_box_p >= 0.05

    def describe(self) -> str:
        """Structure in one line: ``na=2; u1: nb=2 nd=1; ...``."""
        s = self.structure
        parts = [f"na={s.na}"] + [f"{i.name}: nb={i.nb} nd={i.delay}" for i in s.inputs]
        return "; ".join(parts)

    def summary_lines(self) -> list[str]:
        g = self.grid
        lines = [
            f"structure: {self.describe()} ({self.structure.n_params} parameters)",
            f"criterion: {self.criterion.upper()} = {self.criterion_value:.6g} over "
            f"{self.n_evaluated} candidates ({self.search} search; na 0..{g['max_order']}, "
            f"nb 1..{g['max_order']}, nd 0..{g['max_delay']}), common sample N = {self.n_rows} "
            f"rows from row {self.first_row}",
            f"noise level sigma_e = {self.sigma_e:.6g}",
            f"fit (NRMSE %): one-step {self.fit_one_step:.1f}, free-run {self.fit_free_run:.1f}; "
            f"hold-out one-step {self.holdout_fit_one_step:.1f}, "
            f"free-run {self.holdout_fit_free_run:.1f}",
            f"whiteness (Ljung-Box, {self.ljung_box_lags} lags): Q = {self.ljung_box_q:.1f}, "
            f"p = {self.ljung_box_p:.3g} ({'white' if self.white else 'NOT white'})",
            f"model is {'stable' if self.stable else 'UNSTABLE'} (poles of A)",
        ]
        if self.offsets:
            lines.append(
                "operating point ([model] offsets): "
                + ", ".join(f"{k} = {v:.6g}" for k, v in self.offsets.items())
            )
        if self.covariance is not None:
            sd = np.sqrt(np.diag(self.covariance))
            lines.append(
                f"covariance of theta ([identification] p0): standard errors {sd.min():.3g} .. "
                f"{sd.max():.3g}"
            )
        if self.noise is not None:
            lines += self.noise.summary_lines()
        return lines

    def p0_for(self, method: str) -> list[list[float]] | None:
        """``[identification] p0`` for ``method`` (module docstring, *What commissioning keeps*)."""
        if self.covariance is None or method == "fixed":
            return None
        c = self.covariance if method == "robust" else self.covariance / self.sigma_e**2
        c = 0.5 * (c + c.T)
        return [[float(v) for v in row] for row in c]

    def to_config(self, base: Config | dict | str | Path) -> Config:
        """``base`` with ``[model]`` replaced (operating point included), ``[identification]
        sigma1, theta, p0`` set and ``[noise]`` measured."""
        base = load_config(base)
        d = base.to_dict()
        d["model"] = self.structure.to_dict()
        if self.offsets:
            d["model"]["offsets"] = {k: float(v) for k, v in self.offsets.items()}
        ident = dict(d.get("identification", {}))
        ident["sigma1"] = float(self.sigma_e)
        ident["theta"] = [float(v) for v in self.theta]
        p0 = self.p0_for(ident.get("method", "robust"))
        if p0 is not None:
            ident["p0"] = p0
        d["identification"] = ident
        if self.noise is not None:
            d["noise"] = self.noise.to_config()
        faults = dict(d.get("faults", {}))
        if "locations" in faults:  # keep only locations that still exist
            allowed = {self.structure.output, *self.structure.input_names, "noise"}
            faults["locations"] = [loc for loc in faults["locations"] if loc in allowed]
            d["faults"] = faults
        return load_config(d)

    def to_toml(self, base: Config | dict | str | Path, *, source: str = "data") -> str:
        """TOML text of :meth:`to_config`, headed by comments with the diagnostics."""
        header = [f"# identified by `arxfdi identify` from {source}"]
        header += [f"# {line}" for line in self.summary_lines()]
        header += [f"# note: {line}" for line in self.messages]
        return "\n".join(header) + "\n" + config_to_toml(self.to_config(base))


# ----------------------------------------------------------------------------- selection
def _clip_start(start: ARXStructure | None, names: Sequence[str], max_order: int, max_delay: int):
    p = len(names)
    if start is None:
        return min(1, max_order), (1,) * p, (min(1, max_delay),) * p
    by_name = {s.name: s for s in start.inputs}
    nb, nd = [], []
    for name in names:
        spec = by_name.get(name)
        nb.append(min(max(spec.nb if spec else 1, 1), max_order))
        nd.append(min(spec.delay if spec else 1, max_delay))
    return min(start.na, max_order), tuple(nb), tuple(nd)


def select_structure(
    y: np.ndarray,
    u: np.ndarray,
    *,
    output: str,
    inputs: Sequence[str],
    criterion: str = "bic",
    max_order: int = 4,
    max_delay: int = 3,
    start: ARXStructure | None = None,
    full_grid_limit: int = 2000,
    max_sweeps: int = 10,
    holdout: float = 0.3,
    lags: int | None = None,
    centre: bool = False,
    span: int = 31,
) -> SelectionResult:
    """Choose ``na, nb_j, nd_j`` by ``criterion`` over the bounded grid (see module docstring).

    ``y`` has shape ``(n,)`` and ``u`` shape ``(n, p)``; non-finite values (missing samples,
    gaps on the pipeline's grid) remove every row whose largest-grid regressor uses them.
    With ``centre`` (what ``arxfdi identify`` does, :func:`identify_file`) every signal's mean
    is its operating point, subtracted before the fit and returned in ``offsets``; without it
    the data must already be deviations (a mean that is not small is reported).  ``span``:
    the longest window of the detection (``3m + 1``), over which the noise model measures the
    innovations' variance ratio (:func:`arxfdi.tune.noise.fit_noise_model`).
    """
    if criterion not in CRITERIA:
        raise ConfigError(f"criterion {criterion!r} is unknown; allowed: {list(CRITERIA)}")
    for name, value, low in (("max_order", max_order, 1), ("max_delay", max_delay, 0)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
            raise ConfigError(f"{name} = {value!r} is not allowed: it must be an integer >= {low}")
    if not 0.0 < holdout < 1.0:
        raise ConfigError(f"holdout = {holdout} must lie in (0, 1)")
    y = np.asarray(y, dtype=float).reshape(-1)
    p = len(inputs)
    u = np.asarray(u, dtype=float).reshape(len(y), p)
    messages: list[str] = []
    lag = max(max_order, max_delay + max_order - 1)
    rows = _common_rows(y, u, lag)
    n = rows.size
    k_max = max_order + p * max_order
    if n < max(3 * k_max, 30):
        raise DataError(
            f"only {n} rows have a complete regressor for the largest candidate (lag {lag}); "
            f"at least {max(3 * k_max, 30)} are needed: lower --max-order or supply more data"
        )
    offsets: dict[str, float] = {}
    signal_sd: dict[str, float] = {}
    y = y.copy()
    u = u.copy()
    for j, (name, col) in enumerate([(output, y), *zip(inputs, u.T, strict=True)]):
        vals = col[np.isfinite(col)]
        mean = float(vals.mean()) if vals.size else 0.0
        signal_sd[name] = float(vals.std()) if vals.size else math.nan
        if vals.size and float(np.ptp(vals)) <= 1e-12 * max(1.0, abs(mean)):
            # a constant column is collinear with nothing to learn: its coefficients would be
            # noise, and the covariance of theta (p0) could not be written
            role = "the output" if j == 0 else "an input"
            raise DataError(
                f"signal {name!r} ({role}) is constant ({mean:.6g}) on every training row: "
                + (
                    "there is nothing to identify; give training data where it moves"
                    if j == 0
                    else "its coefficients cannot be identified; remove it from the inputs "
                    "or give training data where it moves"
                )
            )
        far = vals.size and abs(mean) > 0.1 * max(vals.std(), 1e-300)
        if centre:
            offsets[name] = mean
            if j == 0:
                y -= mean
            else:
                u[:, j - 1] -= mean
            if far:
                messages.append(
                    f"signal {name!r} has mean {mean:.6g} (SD {vals.std():.4g}): its operating "
                    "point, subtracted before identification and written as [model] offsets "
                    "(every diagnoser subtracts it from the data)"
                )
        elif far:
            messages.append(
                f"signal {name!r} has mean {mean:.4g} (SD {vals.std():.4g}): the ARX model "
                "has no constant term, so subtract the operating point before identification "
                "and diagnosis"
            )
    # all lagged columns once; Gram matrix on the common sample
    ycols = [y[rows - i] for i in range(1, max_order + 1)]
    ucols = [[u[rows - k, j] for k in range(lag + 1)] for j in range(p)]
    X = np.column_stack(ycols + [c for cols in ucols for c in cols])
    target = y[rows]
    G, c, yy = X.T @ X, X.T @ target, float(target @ target)

    def col_index(na: int, nb: tuple[int, ...], nd: tuple[int, ...]) -> list[int]:
        idx = list(range(na))
        for j in range(p):
            base = max_order + j * (lag + 1)
            idx += [base + k for k in range(nd[j], nd[j] + nb[j])]
        return idx

    cache: dict[tuple, Candidate] = {}

    def evaluate(na: int, nb: tuple[int, ...], nd: tuple[int, ...]) -> Candidate:
        key = (na, nb, nd)
        if key not in cache:
            idx = col_index(*key)
            k = len(idx)
            if k == 0:
                rss = yy
            else:
                Gs = G[np.ix_(idx, idx)]
                b, *_ = np.linalg.lstsq(Gs, c[idx], rcond=None)
                rss = max(yy - float(b @ c[idx]), 0.0)
            cache[key] = Candidate(na, nb, nd, k, rss, information_criterion(rss, n, k, criterion))
        return cache[key]

    pair_options = [(b, d) for b in range(1, max_order + 1) for d in range(max_delay + 1)]
    n_full = (max_order + 1) * len(pair_options) ** p
    if n_full <= full_grid_limit:
        search = "full"
        for na in range(max_order + 1):
            for pairs in itertools.product(pair_options, repeat=p):
                if na == 0 and p == 0:
                    continue
                evaluate(na, tuple(q[0] for q in pairs), tuple(q[1] for q in pairs))
    else:
        search = "coordinate"
        na, nb, nd = _clip_start(start, inputs, max_order, max_delay)
        if na == 0 and p == 0:
            na = 1
        best = evaluate(na, nb, nd)
        for _ in range(max_sweeps):
            changed = False
            for na_try in range(0 if p else 1, max_order + 1):
                cand = evaluate(na_try, best.nb, best.nd)
                if cand.criterion < best.criterion:
                    best, changed = cand, True
            for j in range(p):
                for b, d in pair_options:
                    nb_try = (*best.nb[:j], b, *best.nb[j + 1 :])
                    nd_try = (*best.nd[:j], d, *best.nd[j + 1 :])
                    cand = evaluate(best.na, nb_try, nd_try)
                    if cand.criterion < best.criterion:
                        best, changed = cand, True
            if not changed:
                break
        else:
            messages.append(f"coordinate search stopped after {max_sweeps} sweeps")
    ranked = sorted(cache.values(), key=lambda cnd: (cnd.criterion, cnd.k))
    best = ranked[0]
    structure = ARXStructure(
        output,
        best.na,
        [InputSpec(name, best.nb[j], best.nd[j]) for j, name in enumerate(inputs)],
    )
    theta, e = fit_arx(structure, y, u, rows)
    k = structure.n_params
    sigma_e = math.sqrt(float(e @ e) / max(n - k, 1))
    fit1 = nrmse_fit(target, target - e)
    sim = free_run(structure, theta, y, u)
    fitf = nrmse_fit(target, sim[rows])
    # hold-out: re-estimate on the first part of the common sample, score the rest
    cut = round(n * (1.0 - holdout))
    theta_h, _ = fit_arx(structure, y, u, rows[:cut])
    test = rows[cut:]
    ho1 = nrmse_fit(y[test], _regressors(structure, y, u, test) @ theta_h)
    y_ho = y.copy()
    y_ho[: test[0] - structure.max_lag] = np.nan  # simulate from the hold-out start only
    sim_h = free_run(structure, theta_h, y_ho, u)
    hof = nrmse_fit(y[test], sim_h[test])
    q, h, pval = ljung_box(e, lags)
    edge = [f"na = {best.na}"] if best.na == max_order else []
    edge += [
        f"nb_{name} = {best.nb[j]}" for j, name in enumerate(inputs) if best.nb[j] == max_order
    ]
    edge += [
        f"nd_{name} = {best.nd[j]}" for j, name in enumerate(inputs) if best.nd[j] == max_delay
    ]
    if edge:
        messages.append(
            f"{', '.join(edge)} at the edge of the grid: the criterion may prefer larger values "
            "(raise --max-order / --max-delay to see)"
        )
    stable = structure.is_stable(theta)
    if not stable:
        messages.append("the identified A(q) has a pole on or outside the unit circle")
    phi = _regressors(structure, y, u, rows)
    try:
        covariance = sigma_e**2 * np.linalg.inv(phi.T @ phi)
    except np.linalg.LinAlgError:
        covariance = None
        messages.append("the regressors are collinear: no covariance of theta (p0 unchanged)")
    else:
        covariance = 0.5 * (covariance + covariance.T)
        try:
            np.linalg.cholesky(covariance)
        except np.linalg.LinAlgError:
            covariance = None
            messages.append("the covariance of theta is not positive definite (p0 unchanged)")
    noise = fit_noise_model(e, span=span)
    return SelectionResult(
        structure=structure,
        theta=theta,
        criterion=criterion,
        criterion_value=best.criterion,
        search=search,
        grid={"max_order": max_order, "max_delay": max_delay, "full_size": n_full},
        n_rows=n,
        first_row=int(rows[0]),
        sigma_e=sigma_e,
        fit_one_step=fit1,
        fit_free_run=fitf,
        holdout_fit_one_step=ho1,
        holdout_fit_free_run=hof,
        ljung_box_q=q,
        ljung_box_lags=h,
        ljung_box_p=pval,
        stable=stable,
        candidates=ranked,
        messages=messages,
        offsets=offsets,
        covariance=covariance,
        noise=noise,
        residuals=e,
        rows=rows,
        signal_sd=signal_sd,
    )


def identify_file(
    data: str | Path,
    config: str | Path | dict | Config,
    *,
    criterion: str = "bic",
    max_order: int = 4,
    max_delay: int = 3,
    full_grid_limit: int = 2000,
    centre: bool = True,
) -> tuple[SelectionResult, Config, list[str]]:
    """Read ``data`` as ``arxfdi diagnose`` does (``[data]`` time base and gaps) and select.

    The operating point is learned (``centre``, :func:`select_structure`): raw data go in.

    The config supplies the output and input names, the ``[data]`` section and, for the
    coordinate search, the starting structure (its ``[model]`` orders and delays where given,
    :func:`arxfdi.io.config.read_start_config`); everything
    else is copied to the new config.  Returns ``(result, base_config, messages)``.
    """
    from arxfdi.diagnoser import Diagnoser
    from arxfdi.io.timebase import load_run_data

    if isinstance(config, Config):
        base = config
    else:
        name, raw = read_start_config(config)  # orders may be left to the search
        base = load_config(raw, name=name)
    mc = base.model
    # the names are what matters here; the grid's largest lag must not be refused by the
    # identification settings of the base config, so build a throw-away diagnoser
    probe = base.to_dict()
    probe.get("identification", {}).pop("theta", None)
    if probe.get("identification", {}).get("method") == "fixed":
        probe["identification"]["method"] = "robust"
    # reading only: no detection runs on the probe, so its warm-up (100 for a model not yet
    # commissioned) must not make short training data too short (200 rows of the DaISy power
    # plant: "at least 122 consecutive samples are needed")
    probe.setdefault("detection", {})["warmup"] = 0
    diag = Diagnoser.from_config(probe)
    run = load_run_data(data, diag)
    start = ARXStructure(mc.output, mc.na, [i.model_dump() for i in mc.inputs])
    try:
        result = select_structure(
            run.y,
            run.u,
            output=mc.output,
            inputs=[i.name for i in mc.inputs],
            criterion=criterion,
            max_order=max_order,
            max_delay=max_delay,
            start=start,
            full_grid_limit=full_grid_limit,
            centre=centre,
            span=3 * int(base.detection.half_window) + 1,  # the longest window
        )
    except DataError as exc:  # name the file
        raise DataError(f"{data}: {exc}") from None
    return result, base, [*run.messages, *result.messages]


def _half_window(plant, sub) -> int:
    """The detection window ``m`` of subsystem ``sub``: its own ``[subsystems.detection]
    half_window`` when set, else the plant's (the merge of ``PlantConfig``)."""
    own = sub.detection
    if own is not None and "half_window" in own.model_fields_set:
        return int(own.half_window)
    return int(plant.detection.half_window)


def identify_plant_file(
    data: str | Path,
    config: str | Path | dict,
    *,
    criterion: str = "bic",
    max_order: int = 4,
    max_delay: int = 3,
    full_grid_limit: int = 2000,
) -> tuple[dict[str, Any], list[SelectionResult], list[str]]:
    """``arxfdi identify`` for a plant configuration (``[[subsystems]]``, docs/mimo.md).

    Every subsystem's structure is selected on its own signals as :func:`select_structure`
    does (``centre=True``; the subsystem's ``na``, ``inputs`` are the starting point).  The
    plant's ``offsets`` are the means of every signal (the same for every subsystem that uses
    it), each subsystem gets ``[subsystems.identification] theta, sigma1, p0`` (the covariance,
    for the plant's or the subsystem's method) and ``[subsystems.noise]``.  Returns
    ``(plant config mapping, results in subsystem order, messages)``.
    """
    from types import SimpleNamespace

    from arxfdi.plant.config import load_plant_config
    from arxfdi.plant.data import load_plant_data

    name, raw = read_start_config(dict(config) if isinstance(config, dict) else config)
    plant = load_plant_config(raw, name=name)  # orders may be left to the search
    names = plant.signal_order
    run = load_plant_data(data, SimpleNamespace(signals=tuple(names), config=plant))
    X = run.y
    pos = {s: i for i, s in enumerate(names)}
    d = plant.to_dict()
    offsets: dict[str, float] = {}
    results: list[SelectionResult] = []
    messages = list(run.messages)
    subs = []
    for k, sub in enumerate(plant.subsystems):
        inputs = [i.name for i in sub.inputs]
        start = ARXStructure(sub.output, sub.na, [i.model_dump() for i in sub.inputs])
        try:
            res = select_structure(
                X[:, pos[sub.output]],
                X[:, [pos[n] for n in inputs]].reshape(len(X), len(inputs)),
                output=sub.output,
                inputs=inputs,
                criterion=criterion,
                max_order=max_order,
                max_delay=max_delay,
                start=start,
                full_grid_limit=full_grid_limit,
                centre=True,
                span=3 * _half_window(plant, sub) + 1,  # the longest window
            )
        except DataError as exc:  # name the file and the subsystem
            raise DataError(f"{data}: subsystem {sub.label!r}: {exc}") from None
        results.append(res)
        for msg in res.messages:  # a signal's operating point once, the rest per subsystem
            text = msg if msg.startswith("signal ") else f"subsystem {sub.label!r}: {msg}"
            if text not in messages:
                messages.append(text)
        offsets.update(res.offsets)
        raw = dict(d["subsystems"][k])
        raw.update(res.structure.to_dict())
        method = (sub.identification.method if sub.identification else None) or (
            plant.identification.method
        )
        ident = dict(raw.get("identification", {}))
        ident.update(sigma1=float(res.sigma_e), theta=[float(v) for v in res.theta])
        p0 = res.p0_for(method)
        if p0 is not None:
            ident["p0"] = p0
        raw["identification"] = ident
        if res.noise is not None:
            raw["noise"] = res.noise.to_config()
        subs.append(raw)
    d["subsystems"] = subs
    d["offsets"] = {s: float(offsets[s]) for s in names if s in offsets}
    load_plant_config(d)  # still valid
    return d, results, messages


def plant_toml(d: dict[str, Any], results: list[SelectionResult], *, source: str) -> str:
    """TOML text of :func:`identify_plant_file`'s mapping, headed by each subsystem's
    diagnostics as comments."""
    import tomli_w

    from arxfdi.io.config import compact_arrays

    header = [f"# identified by `arxfdi identify` from {source}"]
    for sub, res in zip(d["subsystems"], results, strict=True):
        header.append(f"# subsystem {sub.get('name', sub['output'])!r}:")
        header += [f"#   {line}" for line in res.summary_lines()]
    return "\n".join(header) + "\n" + compact_arrays(tomli_w.dumps(d))
