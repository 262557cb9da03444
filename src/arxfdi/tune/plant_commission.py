"""What a commissioned *plant* monitor can and cannot tell apart (issue 15, item 5, for
``[[subsystems]]``): ``arxfdi identify PLANT_DATA --config START --report DIR``.

The plant's detection and isolation are the fusion's (:mod:`arxfdi.plant.fusion`): one
magnitude ``omega`` per fault of a signal (or of one subsystem's equation noise) seen in the
residuals of every subsystem it enters, ``z_k(t) = e_k(t) + omega g_ks(t - tau)``.  After
:func:`arxfdi.tune.identify.identify_plant_file` this module collects, on the same fault-free
data:

* per subsystem, the fit, the residual's whiteness and distribution (as the single-subsystem
  report, :mod:`arxfdi.tune.commission`);
* the **false-alarm rate** the fusion threshold can promise:
  :func:`arxfdi.tune.calibrate.assess_plant_threshold` (tail fit of the scan statistic's block
  maxima, alarms counted by a run; rates per 10^6 subsystem samples, as ``[fusion]
  false_alarms_per_million`` counts them);
* **detectability**: the scan statistic of candidate ``c = (s, d)`` over ``l`` samples after
  the onset is ``chi = N / sqrt(D)`` with, for a fault of size ``omega``, ``E chi = omega
  sqrt(D_l)``, ``D_l = sum_k sum_{t < l} g_ks(t)^2 / sigma_k^2`` (module notes of
  :mod:`arxfdi.plant.fusion`).  Detected with probability 0.9 by one scan length::

      omega_90 = (f h + 1.2816) / sqrt(D_l)

  (``f`` the statistic's tail factor under the subsystems' noise laws, 1 without tails; ``g``
  and ``sigma_k`` whitened with a noise law's ``ar``: :mod:`arxfdi.plant.fusion`, *Noise
  law*), taking the scan length ``l`` of ``[fusion] spans`` that gives the smallest size (a finite
  response is scanned at the shortest only); in the signal's units and in training SDs of the
  signal; reported ``l - 1`` samples after the onset at the earliest;
* **isolability**: on the common span ``tau_D - m .. tau_D + m + isolation_span`` the
  weighted noise-free pattern of candidate ``i`` at onset ``tau`` is ``x_i`` (every subsystem's
  ``g_ks / sigma_k`` stacked); a candidate ``j`` with onset ``tau + sigma``, ``|sigma| <= m``,
  fits it with correlation ``rho_ij = max_sigma |x_i' x_j,sigma| / (||x_i|| ||x_j,sigma||)``
  and leaves the candidate set (``[fusion] level``) once::

      omega > omega_sep(i, j) = sqrt(chi2_1^-1(1 - level) / (1 - rho_ij^2)) / ||x_i||

  (never when ``rho_ij = 1``) - the single-subsystem formula of :mod:`arxfdi.tune.commission`
  with the scales inside ``x``.  The parameter uncertainty and the noise scales' own error are
  left out, as there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy import stats

from arxfdi.tune.calibrate import Calibration, assess_plant_threshold
from arxfdi.tune.commission import Z_POWER, _acf, pattern_separation
from arxfdi.tune.identify import SelectionResult, _regressors, free_run, identify_plant_file

__all__ = [
    "PlantCommissioning",
    "SubsystemFit",
    "commission_plant_file",
    "plant_detectability",
    "plant_separation",
]


@dataclass
class SubsystemFit:
    """One subsystem's fit and residual (what the single-subsystem report's first sections
    show)."""

    name: str
    selection: SelectionResult
    acf: np.ndarray
    acf_band: float
    y: np.ndarray  # output on the common rows, deviations from the operating point
    one_step: np.ndarray
    free_run: np.ndarray
    rows: np.ndarray


@dataclass
class PlantCommissioning:
    """Everything the plant commissioning report shows (module docstring)."""

    source: str
    config: Any  # PlantConfig
    threshold: float
    warmup: int
    assessment: Calibration
    subsystems: list[SubsystemFit]
    detectability: list[dict[str, Any]]
    separation: dict[str, list[dict[str, Any]]]
    messages: list[str] = field(default_factory=list)


def stacked_signatures(diag, length: int) -> np.ndarray:
    """``X[i, k, t]``: candidate ``i`` (location-major, :class:`CandidateMap` order) in
    subsystem ``k``'s residual ``t`` samples after the onset, over that subsystem's scale
    (``g_ks(t) / sigma_k``; zero where the fault does not enter ``k``), at the commissioned
    ``theta``.  With a noise law (``[subsystems.noise] ar``) the signature and the scale are
    those the fusion uses: ``C_k(q) g_ks`` over the whitened residual's scale
    ``sigma_k / sqrt(sum psi_j^2)`` (:mod:`arxfdi.plant.fusion`, *Noise law*)."""
    from arxfdi.plant.fusion import PolyMap, shape_matrix

    cmap = diag.cmap
    K = len(diag.subsystems)
    n_taps = diag._n_white + max(
        max([d.structure.na + 1, *(sp.max_lag + 1 for sp in d.structure.inputs)])
        for d in diag.subsystems
    )
    S = shape_matrix(cmap.shapes, n_taps, length)
    X = np.zeros((cmap.size, K, length))
    for k, (d, c) in enumerate(zip(diag.subsystems, diag._sub_configs, strict=True)):
        theta = np.asarray(c.identification.theta, dtype=float)
        sigma = float(c.noise.scale or c.identification.sigma1)
        law = diag._laws[k]
        if law is not None:
            sigma /= math.sqrt(law.psi2())
        P = PolyMap.build(d.structure, cmap.local_locations[k], n_taps, diag._whiten[k])
        P = P.matrix(theta)
        G = np.einsum("lj,djn->ldn", P, S)  # (local locations, shapes, length)
        for l_i, ci in enumerate(cmap.local_index[k]):
            for dd in range(cmap.n_shapes):
                X[ci * cmap.n_shapes + dd, k] += G[l_i, dd] / sigma
    return X


def plant_detectability(diag, signal_sd: dict[str, float]) -> list[dict[str, Any]]:
    """The detectable size of every fusion candidate (module docstring)."""
    cmap = diag.cmap
    spans = list(diag.spans)
    X = stacked_signatures(diag, max(spans))
    cum = np.cumsum((X**2).sum(axis=1), axis=1)  # D_l at index l - 1
    rows = []
    for ci, cand in enumerate(cmap.locations):
        for dd, shp in enumerate(cmap.shapes):
            i = ci * cmap.n_shapes + dd
            best = (math.inf, spans[0])
            for a, ell in enumerate(spans):
                if not diag._span_mask[a, dd]:
                    continue
                D = float(cum[i, ell - 1])
                # the level |chi| must reach: the threshold times the statistic's tail factor
                level = diag.threshold * float(diag._factors[a, ci, dd])
                omega = (level + Z_POWER) / math.sqrt(D) if D > 0 else math.inf
                best = min(best, (omega, ell))
            omega, ell = best
            sd = signal_sd.get(cand.label, math.nan)
            rows.append(
                {
                    "label": f"{cand.label}/{shp.name}",
                    "location": cand.label,
                    "kind": cand.kind,
                    "shape": shp.name,
                    "subsystems": [diag.names[k] for k, _ in cand.entries],
                    "span": ell,
                    "omega_90": omega,
                    "in_sd": omega / sd if sd and np.isfinite(sd) and sd > 0 else math.nan,
                    "earliest": ell - 1,
                }
            )
    return rows


def plant_separation(diag) -> dict[str, list[dict[str, Any]]]:
    """Per candidate ``i``: every other ``j`` with ``rho_ij`` and ``omega_sep(i, j)``, most
    confusable first (module docstring)."""
    n = 2 * diag.m + diag.isolation_span
    margin = float(stats.chi2.isf(diag.level, 1))
    return pattern_separation(stacked_signatures(diag, n), diag.m, diag.cmap.labels, margin)


def commission_plant_file(
    data: str | Path,
    config: str | Path | dict,
    *,
    criterion: str = "bic",
    max_order: int = 4,
    max_delay: int = 3,
) -> tuple[PlantCommissioning, dict[str, Any], list[SelectionResult], list[str]]:
    """Identify a plant on fault-free ``data`` (:func:`identify_plant_file`) and analyse the
    result (module docstring); returns ``(commissioning, plant mapping, results, messages)``."""
    from arxfdi.plant.config import load_plant_config
    from arxfdi.plant.data import load_plant_data
    from arxfdi.plant.diagnoser import PlantDiagnoser

    d, results, messages = identify_plant_file(
        data, config, criterion=criterion, max_order=max_order, max_delay=max_delay
    )
    plant_cfg = load_plant_config(d)
    diag = PlantDiagnoser(plant_cfg)
    run = load_plant_data(data, diag)
    assessment = assess_plant_threshold(plant_cfg, run)
    pos = {s: i for i, s in enumerate(diag.signals)}
    offsets = plant_cfg.offsets or {}
    fits = []
    signal_sd: dict[str, float] = {}
    for k, res in enumerate(results):
        s = res.structure
        y = run.y[:, pos[s.output]] - offsets.get(s.output, 0.0)
        u = np.column_stack(
            [run.y[:, pos[n]] - offsets.get(n, 0.0) for n in s.input_names]
        ).reshape(len(y), len(s.input_names))
        rows = res.rows
        n_e = int(np.isfinite(res.residuals).sum())
        fits.append(
            SubsystemFit(
                name=diag.names[k],
                selection=res,
                acf=_acf(res.residuals),
                acf_band=1.96 / math.sqrt(max(n_e, 1)),
                y=y[rows],
                one_step=_regressors(s, y, u, rows) @ res.theta,
                free_run=free_run(s, res.theta, y, u)[rows],
                rows=rows,
            )
        )
        signal_sd.update(res.signal_sd)
    com = PlantCommissioning(
        source=Path(data).name,
        config=plant_cfg,
        threshold=float(diag.threshold),
        warmup=int(diag.fusion_warmup),
        assessment=assessment,
        subsystems=fits,
        detectability=plant_detectability(diag, signal_sd),
        separation=plant_separation(diag),
        messages=list(messages),
    )
    return com, d, results, messages
