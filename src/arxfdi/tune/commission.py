"""What a commissioned monitor can and cannot tell apart, before it goes live (issue 15, item 5).

``arxfdi identify DATA --config START --out MODEL --report DIR`` identifies the model
(:mod:`arxfdi.tune.identify`), then :func:`commission_file` runs the identified configuration
on the same fault-free data and collects what an engineer needs to judge it; the page is
written by :mod:`arxfdi.report.commission` (docs/commissioning.md):

* the **fit**: structure, criterion, one-step and free-run fits on the estimation rows and a
  hold-out, the operating point;
* the **residual**: whiteness (Ljung-Box; autocorrelations of lags 1..20 against the
  ``+-1.96 / sqrt(N)`` band of white noise) and distribution (skewness, excess kurtosis, tail
  quantiles, the Student-t fit), i.e. the noise model written as ``[noise]``
  (:mod:`arxfdi.tune.noise`);
* the **false-alarm rate** the configuration can promise: at its detection threshold, the rate
  the tail fit of the statistics' block maxima expects with its interval, and the alarms a run
  on the training data counts (:func:`arxfdi.tune.calibrate.assess_threshold`);
* **detectability**: for each fault (location x shape) the smallest magnitude detected with
  probability 0.9 by the default mode's statistic of the longest span it uses::

      omega_90 = (h + 1.2816 sqrt(k)) s / ||h_i[0:L]||

  (``h`` the threshold, ``s`` the noise scale, ``k >= 1`` the measured variance inflation of
  the statistics, ``L = 3m + 1`` for persistent shapes and ``m + 1`` otherwise; one test, the
  parameter-uncertainty factor left out), in the signal's units, in training SDs of the signal,
  and as the benchmark's SNR ``omega ||h_i[0:m]|| / sigma_e``; it can be reported ``L - 1``
  samples after the onset at the earliest;
* **isolability**: on the default mode's common span ``[d - m, d + 3m]`` the noise-free
  pattern of fault ``i`` at onset ``d`` is ``x_i = [0 (m), h_i(0..3m)]``; an explanation ``j``
  with onset ``d + sigma``, ``|sigma| <= m``, fits it with correlation ``rho_ij = max_sigma
  |x_i' x_{j,sigma}| / (||x_i|| ||x_{j,sigma}||)``.  At magnitude ``omega`` the best fit of ``j``
  explains ``rho^2`` of the fault's ``chi^2 = omega^2 ||x_i||^2 / s^2``, so ``j`` leaves the
  candidate set (``delta chi^2 > chi2_1^-1(1 - candidate_level)``, docs/detection-modes.md)
  once::

      omega > omega_sep(i, j) = s sqrt(chi2_1^-1(1 - level) / (1 - rho_ij^2)) / ||x_i||

  (never when ``rho_ij = 1``).  The paper window's isolability classes
  (:mod:`arxfdi.model.isolability`, ``rho >= 0.99`` on ``2m + 1`` samples) are listed too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from arxfdi.io.config import Config, load_config
from arxfdi.model.isolability import correlation_matrix, isolability_classes
from arxfdi.tune.calibrate import Calibration, assess_threshold
from arxfdi.tune.identify import SelectionResult, _regressors, free_run, identify_file

__all__ = ["Commissioning", "commission_file", "detectability", "pattern_separation", "separation"]

#: detection probability of the detectable size, and its normal quantile
POWER = 0.9
Z_POWER = float(stats.norm.ppf(POWER))
#: correlations at or above this are "never told apart" (1 - rho^2 < 2e-4)
NEVER = 0.9999


@dataclass
class Commissioning:
    """Everything the commissioning report shows (module docstring)."""

    source: str
    selection: SelectionResult
    config: Config
    assessment: Calibration
    detectability: list[dict[str, Any]]
    separation: dict[str, list[dict[str, Any]]]
    classes: list[list[str]]
    acf: np.ndarray  # lags 1..len
    acf_band: float
    y: np.ndarray  # output on the common rows, deviations from the operating point
    one_step: np.ndarray
    free_run: np.ndarray
    rows: np.ndarray
    messages: list[str] = field(default_factory=list)


def _signature_matrix(config: Config, length: int):
    from arxfdi.diagnoser import Diagnoser

    diag = Diagnoser(config, engine="reference")
    theta = np.asarray(config.identification.theta, dtype=float)
    return diag, diag.bank.matrix(diag.structure, theta, length)


def detectability(config: Config, threshold: float, inflation: float, signal_sd: dict) -> list:
    """The detectable size of every fault of ``config``'s bank (module docstring)."""
    from types import SimpleNamespace

    from arxfdi.engine.default import persistent_signatures

    m = config.detection.half_window
    diag, H = _signature_matrix(config, 3 * m + 1)
    pers = persistent_signatures(SimpleNamespace(m=m, bank=diag.bank))
    s = config.noise.scale or config.identification.sigma1
    sigma_e = config.identification.sigma1
    k = max(1.0, float(inflation)) if np.isfinite(inflation) else 1.0
    rows = []
    for i, label in enumerate(diag.bank.labels):
        loc, shape = diag.bank.pair(i)
        L = 3 * m + 1 if pers[i] else m + 1
        norm = float(np.linalg.norm(H[i, :L]))
        norm_m = float(np.linalg.norm(H[i, : m + 1]))
        omega = (threshold + Z_POWER * math.sqrt(k)) * s / norm if norm > 0 else math.inf
        sd = signal_sd.get(loc, math.nan)
        rows.append(
            {
                "label": label,
                "location": loc,
                "shape": shape,
                "span": L,
                "omega_90": omega,
                "in_sd": omega / sd if sd and np.isfinite(sd) and sd > 0 else math.nan,
                "snr": omega * norm_m / sigma_e if np.isfinite(omega) else math.inf,
                "earliest": L - 1,
            }
        )
    return rows


def separation(config: Config) -> dict[str, list[dict[str, Any]]]:
    """Per fault ``i``: every other explanation ``j`` with ``rho_ij`` and ``omega_sep(i, j)``,
    most confusable first (module docstring)."""
    m = config.detection.half_window
    diag, H = _signature_matrix(config, 4 * m + 1)
    s = config.noise.scale or config.identification.sigma1
    margin = float(stats.chi2.isf(config.detection.candidate_level, 1))
    return pattern_separation(H[:, None, :], m, diag.bank.labels, margin, s)


def pattern_separation(
    H: np.ndarray, m: int, labels: list[str], margin: float, scale: float = 1.0
) -> dict[str, list[dict[str, Any]]]:
    """:func:`separation` of noise-free patterns ``H[i, k, t]`` (candidate ``i``, residual
    ``k`` of a stack, ``t`` samples after the onset, over the span's length ``n``): ``x_i`` is
    ``m`` zeros then ``H_i``, ``x_{j, sigma}`` starts ``m + sigma`` samples in (``|sigma| <=
    m``), each flattened over ``k``; ``omega_sep = scale sqrt(margin / (1 - rho^2)) / ||x_i||``
    (module docstring; :mod:`arxfdi.tune.plant_commission` stacks a plant's subsystems)."""
    N, K, n = H.shape
    X = np.zeros((N, K, n))
    X[:, :, m:] = H[:, :, : n - m]
    shifted = np.zeros((N, 2 * m + 1, K, n))  # x_{j, sigma}, sigma = -m .. m
    for a, sig in enumerate(range(-m, m + 1)):
        start = m + sig
        shifted[:, a, :, start:] = H[:, :, : n - start]
    X = X.reshape(N, K * n)
    shifted = shifted.reshape(N, 2 * m + 1, K * n)
    xn = np.linalg.norm(X, axis=1)
    sn = np.linalg.norm(shifted, axis=2)
    dots = np.einsum("ik,jak->ija", X, shifted)
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = np.abs(dots) / (xn[:, None, None] * sn[None, :, :])
    rho = np.minimum(np.where(np.isfinite(rho), rho, 0.0).max(axis=2), 1.0)
    out: dict[str, list[dict[str, Any]]] = {}
    for i, li in enumerate(labels):
        rows = []
        for j, lj in enumerate(labels):
            if j == i:
                continue
            r = float(rho[i, j])
            never = r >= NEVER or xn[i] == 0
            w = math.inf if never else scale * math.sqrt(margin / (1.0 - r * r)) / xn[i]
            rows.append({"other": lj, "rho": r, "omega_sep": w})
        rows.sort(key=lambda d: -d["rho"])
        out[li] = rows
    return out


def _acf(e: np.ndarray, lags: int = 20) -> np.ndarray:
    d = e[np.isfinite(e)] - np.nanmean(e)
    c0 = float(d @ d)
    if c0 == 0.0:
        return np.zeros(lags)
    return np.array([float(d[:-k] @ d[k:]) / c0 for k in range(1, lags + 1)])


def commission_file(
    data: str | Path,
    config: str | Path | dict | Config,
    *,
    criterion: str = "bic",
    max_order: int = 4,
    max_delay: int = 3,
) -> tuple[Commissioning, Config, list[str]]:
    """Identify on fault-free ``data`` (as :func:`arxfdi.tune.identify.identify_file`) and
    analyse the result (module docstring); returns ``(commissioning, base, messages)``."""
    from arxfdi.diagnoser import Diagnoser
    from arxfdi.io.timebase import load_run_data

    result, base, messages = identify_file(
        data, config, criterion=criterion, max_order=max_order, max_delay=max_delay
    )
    cfg = result.to_config(base)
    diag = Diagnoser(cfg)
    run = load_run_data(data, diag)
    if cfg.detection.mode == "default":
        assessment = assess_threshold(cfg, run)
        threshold, infl = assessment.threshold, assessment.inflation
    else:
        threshold = diag.detection_threshold
        infl = math.nan
        assessment = Calibration(threshold, math.nan, math.nan, 0, 0, math.nan, method="assessed")
    s = result.structure
    y0, u0 = cfg.model.offset_vector()
    y = run.y - y0
    u = run.u - np.asarray(u0, dtype=float)
    rows = result.rows
    one_step = _regressors(s, y, u, rows) @ result.theta
    sim = free_run(s, result.theta, y, u)[rows]
    rho = correlation_matrix(s, result.theta, diag.bank, cfg.detection.half_window)
    n_e = int(np.isfinite(result.residuals).sum())
    com = Commissioning(
        source=Path(data).name,
        selection=result,
        config=cfg,
        assessment=assessment,
        detectability=detectability(cfg, threshold, infl, result.signal_sd),
        separation=separation(cfg),
        classes=isolability_classes(rho, 0.99),
        acf=_acf(result.residuals),
        acf_band=1.96 / math.sqrt(max(n_e, 1)),
        y=y[rows],
        one_step=one_step,
        free_run=sim,
        rows=rows,
        messages=list(messages),
    )
    return com, load_config(base), messages
