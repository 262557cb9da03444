"""Detection-quality benchmark: ``arxfdi bench quality [--quick]`` (issue 5).

One run generates seeded scenarios (:mod:`arxfdi.scenarios`), runs every method on the *same*
streams, scores them (:mod:`arxfdi.metrics`), calibrates thresholds on fault-free training
streams (:mod:`arxfdi.calibration`), computes the isolability of the annealing plant
(:mod:`arxfdi.isolability`) and writes ``benchmarks.md`` with its figures
``figures/benchmarks-*.png``.  Every number on the page is this program's output.

Methods
    * ``paper``: the paper's procedure, robust RLS (eqs. 12-13) + window t tests (eqs. 14-16,
      section 3.3) — ``[identification] method = "robust"``;
    * ``rls``: plain RLS in its place;
    * ``known-theta``: ``method = "fixed"`` with the true ``theta`` (an upper bound for what
      identification can give);
    * ``CUSUM``, ``GLR`` (:mod:`arxfdi.baselines`) and, when the optional ``river`` package is
      installed, river's ``PageHinkley`` and ``ADWIN``, all on ``z / sigma_e`` of the
      ``paper`` run, for detection only;
    * ``default``: the default detection mode (issue 9, :mod:`arxfdi.default_engine`;
      ``[detection] mode = "default"``, robust identification) at
      ``false_alarms_per_million = default_rate`` (1), and at each equal-false-alarm target.
      Its decision cannot be replayed from a trace, so every rate is a run of its own; its
      alarms are its first reports (:func:`arxfdi.metrics.alarms_from_reports`).  On the
      annealing plant at the SNRs of ``bank15_snrs``, both modes also run with the paper's own
      bank of 15 signatures (no noise location; the paper mode by replay on that subset).

All diagnoser runs go through :class:`arxfdi.Diagnoser` (``from_config`` + ``process``).  Each
stream is run once per diagnoser method with ``trace=True``; other thresholds are applied
offline by :func:`arxfdi.calibration.replay` (exact; tested against direct runs).

Sizes are parameters (:class:`QualitySettings`); :data:`FULL` and :data:`QUICK` are the two
presets of the command.  Work is spread over ``workers`` processes; results do not depend on
their number (every stream has its own seed).
"""

from __future__ import annotations

import copy
import json
import math
import os
import platform
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from arxfdi.baselines import cusum_alarms, glr_alarms, river_alarms, river_available
from arxfdi.calibration import (
    Calibration,
    Recording,
    alarm_centres,
    calibrate,
    choose_threshold,
    replay,
    segments_from_trace,
)
from arxfdi.diagnoser import Diagnoser
from arxfdi.errors import ArxfdiError, ConfigError
from arxfdi.isolability import correlation_matrix, indistinguishable_pairs, isolability_classes
from arxfdi.metrics import (
    MISSED,
    Alarm,
    alarms_from_events,
    alarms_from_reports,
    confusion_matrix,
    holm,
    paired_comparison,
    score,
    summarise,
)
from arxfdi.scenarios import (
    SNR_GRID,
    Plant,
    annealing_plant,
    fault_free_stream,
    fault_scenario,
    random_plant,
)

__all__ = [
    "FULL",
    "QUICK",
    "QualityResults",
    "QualitySettings",
    "run_quality",
    "write_page",
]

DIAG_METHODS = {"paper": "robust", "rls": "rls", "known-theta": "fixed"}
DETECTORS = ("CUSUM", "GLR")
#: the paper's procedure with the paper's bank (output and inputs, no noise location)
PAPER_BANK = "paper-no-noise-bank"
RIVER = ("PageHinkley", "ADWIN")
#: the default detection mode (issue 9)
DEFAULT = "default"
#: the window methods (one diagnosis per alarm) and the default mode
DIAGNOSERS = (*DIAG_METHODS, DEFAULT)
#: both modes with the paper's own 15-signature bank (annealing plant, ``bank15_snrs``)
BANK15 = {"paper": "paper (15)", DEFAULT: "default (15)"}


@dataclass(frozen=True)
class QualitySettings:
    """Sizes, seeds and settings of one benchmark run (all stated on the page)."""

    name: str = "full"
    root_seed: int = 2026
    sigma_e: float = 0.2
    half_window: int = 10
    warmup: int = 100
    threshold: float = 6.0
    snrs: tuple[float, ...] = SNR_GRID
    onset_range: tuple[int, int] = (400, 600)
    tail: int = 300
    #: annealing plant: scenarios per fault type x SNR (18 types)
    per_cell: int = 100
    #: annealing plant: fault-free samples in streams of ``ff_stream`` samples
    ff_total: int = 1_000_000
    ff_stream: int = 50_000
    #: random MISO plants (plant seeds 0..n-1): scenarios per type x SNR per plant
    n_random: int = 20
    random_per_cell: int = 2
    random_ff_per_plant: int = 50_000
    #: threshold sweeps (diagnosers: max |t_i|; CUSUM and GLR: their h)
    sweep: tuple[float, ...] = (3.0, 3.5, 4.0, 4.5, 5.0, 5.5, 6.0, 7.0, 8.0, 9.0, 10.0, 12.0)
    cusum_sweep: tuple[float, ...] = (3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 10.0, 12.0, 15.0, 20.0)
    glr_sweep: tuple[float, ...] = (4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0, 12.0, 15.0, 20.0)
    cusum_drift: float = 0.5
    glr_window: int = 50
    #: equal-false-alarm comparison: targets per 10^6 samples (calibrated on even streams;
    #: the default mode runs at its own ``false_alarms_per_million`` = each target)
    targets: tuple[float, ...] = (1.0, 10.0, 50.0, 200.0)
    #: the default mode's ``false_alarms_per_million`` (the configuration default)
    default_rate: float = 1.0
    #: SNRs at which both modes also run with the paper's 15-signature bank (annealing)
    bank15_snrs: tuple[float, ...] = (3.0, 5.0, 10.0, 20.0)
    #: river sweeps on the standardised residual: PageHinkley lambda (its drift ``delta`` is
    #: ``ph_delta``, in standard deviations, like CUSUM's k) and ADWIN's confidence delta
    river: bool = True
    ph_delta: float = 0.5
    ph_thresholds: tuple[float, ...] = (5.0, 8.0, 10.0, 15.0, 20.0, 30.0, 50.0)
    adwin_deltas: tuple[float, ...] = (1e-5, 1e-4, 0.002, 0.02, 0.1, 0.3)
    workers: int = 2

    def __post_init__(self) -> None:
        for key in ("per_cell", "ff_total", "ff_stream", "workers"):
            if getattr(self, key) < 1:
                raise ConfigError(f"benchmark setting {key} = {getattr(self, key)} must be >= 1")
        if self.ff_total < 2 * self.ff_stream:
            raise ConfigError(
                "benchmark setting ff_total must hold at least two streams (train and test)"
            )

    @property
    def horizon(self) -> int:
        """Alarms up to ``onset + horizon`` detect the fault (room for the isolation)."""
        return self.tail - 2 * self.half_window - 1

    @property
    def n_ff_streams(self) -> int:
        return -(-self.ff_total // self.ff_stream)


#: ``arxfdi bench quality``: 100 scenarios per fault type x SNR on the annealing plant
#: (18 types x 4 SNR = 7,200), 2 per type x SNR on each of 20 random plants (2,568), 10^6
#: fault-free samples on the annealing plant and 5 x 10^4 on each random plant.
FULL = QualitySettings()
#: ``arxfdi bench quality --quick`` (CI): SNR 5 and 20, 8 scenarios per cell (288), the same
#: 10^6 fault-free annealing samples as FULL, two random plants.
QUICK = QualitySettings(
    name="quick",
    snrs=(5.0, 20.0),
    onset_range=(300, 400),
    tail=200,
    per_cell=8,
    ff_total=1_000_000,
    ff_stream=50_000,
    n_random=2,
    random_per_cell=1,
    random_ff_per_plant=0,
    sweep=(4.0, 5.0, 6.0, 8.0),
    cusum_sweep=(5.0, 8.0, 12.0),
    glr_sweep=(6.0, 9.0, 12.0),
    targets=(1.0, 50.0),
    bank15_snrs=(20.0,),
    ph_thresholds=(10.0, 20.0),
    adwin_deltas=(0.002, 0.1),
    workers=1,
)


def _plant(key: tuple[str, int], sigma_e: float) -> Plant:
    kind, seed = key
    return annealing_plant(sigma_e) if kind == "annealing" else random_plant(seed, sigma_e)


#: fresh diagnosers per configuration in this process (see :func:`_fresh`)
_PROTOTYPES: dict[str, Diagnoser] = {}


def _fresh(cfg: dict) -> Diagnoser:
    """A fresh diagnoser of ``cfg``: a copy of one built once per process.

    Building a diagnoser costs ~8 ms (the default mode's kernel tabulates its thresholds);
    a copy of an unused one is the same object state in ~0.5 ms (tested:
    ``tests/test_bench_quality.py``).
    """
    key = json.dumps(cfg, sort_keys=True)
    proto = _PROTOTYPES.get(key)
    if proto is None:
        if len(_PROTOTYPES) > 256:
            _PROTOTYPES.clear()
        proto = _PROTOTYPES[key] = Diagnoser.from_config(cfg)
    return copy.deepcopy(proto)


def _default_config(plant: Plant, s: QualitySettings, rate: float, *, noise: bool = True):
    """The default mode on ``plant``: robust identification, ``false_alarms_per_million``."""
    cfg = plant.config("robust", half_window=s.half_window, warmup=s.warmup)
    cfg["detection"] = {
        "mode": "default",
        "half_window": s.half_window,
        "warmup": s.warmup,
        "false_alarms_per_million": float(rate),
    }
    if not noise:
        cfg["faults"]["locations"] = [x for x in plant.locations if x != "noise"]
    return cfg


def _default_rates(plant: Plant, s: QualitySettings) -> list[tuple[str, float]]:
    """``(setting, false_alarms_per_million)`` runs of the default mode on ``plant``.

    ``"default"`` is ``default_rate``; on the annealing plant also ``"cal:<target>"`` for the
    equal-false-alarm targets (a target equal to ``default_rate`` reuses that run).
    """
    out = [("default", s.default_rate)]
    if plant.plant_id == 0:
        out += [(f"cal:{t:g}", t) for t in s.targets]
    return out


def _monitor_start(plant: Plant, s: QualitySettings) -> int:
    """First residual of the first evaluated window: ``max_lag + warmup``."""
    return plant.structure.max_lag + s.warmup


def _river_settings(s: QualitySettings) -> list[tuple[str, float, dict]]:
    """``(detector, swept value, constructor parameters)``: PageHinkley over its threshold
    lambda (drift ``delta = s.ph_delta``), ADWIN over its confidence ``delta``."""
    if not (s.river and river_available()):
        return []
    out = [
        ("PageHinkley", h, {"threshold": h, "delta": s.ph_delta, "min_instances": 30})
        for h in s.ph_thresholds
    ]
    out += [("ADWIN", d, {"delta": d}) for d in s.adwin_deltas]
    return out


# ---------------------------------------------------------------- workers
def _ff_job(args: tuple) -> dict[str, Any]:
    """Fault-free stream: every diagnoser, recorded ``max_abs_t``; the residual of ``paper``."""
    key, index, n, s = args
    plant = _plant(key, s.sigma_e)
    sc = fault_free_stream(plant, n, index, root_seed=s.root_seed)
    out: dict[str, Any] = {"plant": plant.name, "index": index, "n": n, "seconds": {}}
    for name, method in DIAG_METHODS.items():
        _warm(_config(plant, method, s), sc)
        diag = Diagnoser.from_config(_config(plant, method, s))
        t0 = time.perf_counter()
        res = diag.process(sc.y, sc.u, trace=True)
        out["seconds"][name] = time.perf_counter() - t0
        centres, maxabs, _ = segments_from_trace(res.trace)
        out[name] = (centres, maxabs.astype(np.float64))
        out[f"{name}:events"] = len(res.events)
        if name == "paper":
            # the paper's own bank (no noise location): a subset of the recorded t columns
            cols = [f"t:{lab}" for lab in diag.bank.labels if not lab.startswith("noise/")]
            sub = np.abs(res.trace[cols].to_numpy(dtype=float))
            ok = ~np.isnan(sub).any(axis=1)
            out[PAPER_BANK] = (
                res.trace["sample"].to_numpy(dtype=np.int64)[ok],
                sub[ok].max(axis=1),
            )
            s0 = _monitor_start(plant, s)
            x = res.trace["z"].to_numpy(dtype=float)[s0:] / s.sigma_e
            out["x"] = x
            out["river"] = {
                (det, v): int(river_alarms(x, det, **params).size)
                for det, v, params in _river_settings(s)
            }
    runs: dict[float, int] = {}
    for setting, rate in _default_rates(plant, s):
        if rate not in runs:
            diag = Diagnoser.from_config(_default_config(plant, s, rate))
            main = setting == "default"
            if main:
                _warm(_default_config(plant, s, rate), sc)
            t0 = time.perf_counter()
            res = diag.process(sc.y, sc.u, trace=main)
            if main:
                out["seconds"][DEFAULT] = time.perf_counter() - t0
                out[f"{DEFAULT}:threshold"] = float(diag.detection_threshold)
            runs[rate] = sum(1 for e in res.events if e.revision == 0)
            out[f"{DEFAULT}:threshold@{rate:g}"] = float(diag.detection_threshold)
        out[f"{DEFAULT}@{setting}"] = runs[rate]
    return out


def _warm(cfg: dict, sc) -> None:
    """Compile (or load) the kernel outside the timed run: a short traced run."""
    Diagnoser.from_config(cfg).process(sc.y[:300], sc.u[:300], trace=True)


def _config(plant: Plant, method: str, s: QualitySettings, threshold: float | None = None):
    return plant.config(
        method,
        threshold=s.threshold if threshold is None else threshold,
        half_window=s.half_window,
        warmup=s.warmup,
    )


def _fault_job(args: tuple) -> list[dict[str, Any]]:
    """One fault scenario: every method and threshold, scored against the truth."""
    key, index, loc, shape, snr, s, thresholds = args
    plant = _plant(key, s.sigma_e)
    sc = fault_scenario(
        plant, loc, shape, snr, index, root_seed=s.root_seed, m=s.half_window,
        onset_range=s.onset_range, tail=s.tail,
    )  # fmt: skip
    m, truth = s.half_window, sc.truth
    base = {"plant": plant.name, "scenario": index}
    recs: list[dict[str, Any]] = []

    def add(method: str, setting: str, threshold: float, alarms: list[Alarm], **extra) -> None:
        o = score(alarms, truth, horizon=s.horizon).to_dict()
        recs.append({**base, "method": method, "setting": setting, "threshold": threshold, **o,
                     **extra})  # fmt: skip

    bank15 = plant.plant_id == 0 and snr in s.bank15_snrs and loc != "noise"
    for name, method in DIAG_METHODS.items():
        diag = _fresh(_config(plant, method, s))
        res = diag.process(sc.y, sc.u, trace=True)
        add(name, "default", s.threshold, alarms_from_events(res.events, m))
        rec = Recording.from_trace(diag, res.trace)
        for setting, h in thresholds.get(name, []):
            add(name, setting, h, _replayed(replay(diag, rec, h), m))
        if name == "paper" and bank15:
            labels = [lab for lab in diag.bank.labels if not lab.startswith("noise/")]
            dets = replay(diag, rec, s.threshold, labels=labels)
            add(BANK15["paper"], "default", s.threshold, _replayed(dets, m))
        if name == "paper":
            s0 = _monitor_start(plant, s)
            x = res.trace["z"].to_numpy(dtype=float)[s0:] / s.sigma_e
            for det in DETECTORS:
                for setting, h in thresholds.get(det, []):
                    idx = _detector(det, x, h, s)
                    add(det, setting, h, [Alarm(int(s0 + i)) for i in idx])
            for det, v, params in _river_settings(s):
                idx = river_alarms(x, det, **params)
                add(det, "grid", v, [Alarm(int(s0 + i)) for i in idx])
    # the default mode: one run per false-alarm rate (the "threshold" column holds the rate)
    # (at the default rate in two chunks, a batch being a loop of updates: the threshold in
    # force at the onset, which the scale's degrees of freedom still raise)
    runs: dict[float, list[Alarm]] = {}
    thr_onset = math.nan
    for setting, rate in _default_rates(plant, s):
        if rate not in runs:
            diag = _fresh(_default_config(plant, s, rate))
            if rate == s.default_rate:
                d = truth.onset
                events = diag.process(sc.y[:d], sc.u[:d], trace=False).events
                thr_onset = float(diag.detection_threshold)
                events += diag.process(sc.y[d:], sc.u[d:], trace=False).events
            else:
                events = diag.process(sc.y, sc.u, trace=False).events
            runs[rate] = alarms_from_reports(events)
        add(DEFAULT, setting, rate, runs[rate], thr_onset=thr_onset)
    if bank15:
        diag = _fresh(_default_config(plant, s, s.default_rate, noise=False))
        events = diag.process(sc.y, sc.u, trace=False).events
        add(BANK15[DEFAULT], "default", s.default_rate, alarms_from_reports(events))
    return recs


def _replayed(dets, m: int) -> list[Alarm]:
    """Alarms of replayed detections (known at ``t_D + m``, reported at ``t_D + 3m``)."""
    return [
        Alarm(d.detected_at + m, *lab.split("/"), d.occurred_at, d.magnitude,
              reported=d.detected_at + 3 * m)
        for d, lab in dets
    ]  # fmt: skip


def _detector(name: str, x: np.ndarray, h: float, s: QualitySettings) -> np.ndarray:
    if name == "CUSUM":
        return cusum_alarms(x, h, drift=s.cusum_drift)
    return glr_alarms(x, h, window=s.glr_window)


def _map(fn, jobs: list, workers: int) -> list:
    if workers <= 1 or len(jobs) <= 1:
        return [fn(j) for j in jobs]
    import multiprocessing as mp

    ctx = mp.get_context("spawn" if os.name == "nt" else "fork")
    with ctx.Pool(workers) as pool:
        return pool.map(fn, jobs, chunksize=max(1, len(jobs) // (8 * workers)))


# ---------------------------------------------------------------- results
@dataclass
class QualityResults:
    """Everything the page shows (frames are the program's output)."""

    settings: QualitySettings
    outcomes: pd.DataFrame  # one row per (scenario, method, setting)
    false_alarms: pd.DataFrame  # plant, method, setting, threshold, alarms, monitored, rate
    calibrations: pd.DataFrame  # method, target, threshold, train/test rates
    fa_curve: pd.DataFrame  # annealing: method, threshold, alarm rate, exceedance rate
    isolability: pd.DataFrame  # annealing rho matrix
    random_isolability: pd.DataFrame  # per random plant: pairs >= 0.99, classes
    runtime_s: float
    speed: dict[str, float]  # samples/s of Diagnoser.process per method (fault-free runs)
    river: bool
    info: dict[str, Any] = field(default_factory=dict)
    #: per plant: the fault types the isolability analysis calls isolable (max rho < 0.9)
    isolable: dict[str, list[str]] = field(default_factory=dict)
    #: the default mode's threshold in force at the end of the first fault-free stream
    default_threshold: float = math.nan

    def headline(self) -> dict[str, float]:
        """Figures the quick test asserts (annealing plant, threshold 6)."""
        o = self.outcomes
        a = o[(o["plant"] == "annealing") & (o["setting"] == "default")]
        out: dict[str, float] = {}
        for name in DIAGNOSERS:
            g = a[a["method"] == name]
            top = g[g["snr"] == max(self.settings.snrs)]
            out[f"{name}:detection@max_snr"] = float(top["detected"].mean())
            out[f"{name}:isolation@max_snr"] = float(top["isolated"].mean())
            steps = top[top["type"] == "T2/step"]
            out[f"{name}:T2/step:isolation@max_snr"] = float(steps["isolated"].mean())
            out[f"{name}:coverage@max_snr"] = float(top["covered"].mean())
        fa = self.false_alarms
        for name in DIAGNOSERS:
            row = fa[(fa["plant"] == "annealing") & (fa["method"] == name)]
            row = row[row["setting"] == "default"]
            out[f"{name}:fa_per_million"] = float(row["rate"].iloc[0])
        rnd = fa[(fa["plant"] != "annealing") & (fa["method"] == DEFAULT)]
        rnd = rnd[rnd["setting"] == "default"]
        if len(rnd):
            out[f"{DEFAULT}:fa_per_million:random"] = float(
                1e6 * rnd["alarms"].sum() / rnd["monitored"].sum()
            )
        return out


def _fa_rows(plant: str, method: str, setting: str, h: float, alarms: int, n: int) -> dict:
    return {
        "plant": plant,
        "method": method,
        "setting": setting,
        "threshold": h,
        "alarms": alarms,
        "monitored": n,
        "rate": 1e6 * alarms / n if n else math.nan,
    }


def _count_segments(segs, h: float, m: int) -> int:
    return int(sum(alarm_centres(c, a, h, m).size for c, a in segs))


def run_quality(settings: QualitySettings = FULL, *, progress=None) -> QualityResults:
    """Run the whole benchmark with ``settings``; ``progress(str)`` receives status lines."""
    s = settings
    say = progress or (lambda _msg: None)
    t_start = time.perf_counter()
    m = s.half_window
    anneal = annealing_plant(s.sigma_e)
    randoms = [random_plant(k, s.sigma_e) for k in range(s.n_random)]
    use_river = bool(_river_settings(s))

    # 1. fault-free streams ------------------------------------------------------------
    ff_jobs = [(("annealing", 0), k, s.ff_stream, s) for k in range(s.n_ff_streams)]
    if s.random_ff_per_plant > 0:
        ff_jobs += [(("random", k), 0, s.random_ff_per_plant, s) for k in range(s.n_random)]
    say(f"fault-free: {len(ff_jobs)} stream(s), {sum(j[2] for j in ff_jobs)} samples")
    ff = _map(_ff_job, ff_jobs, s.workers)
    speed = {
        name: sum(r["n"] for r in ff) / max(sum(r["seconds"][name] for r in ff), 1e-12)
        for name in DIAGNOSERS
    }
    fa_rows: list[dict] = []
    by_plant: dict[str, list[dict]] = {}
    for r in ff:
        by_plant.setdefault(r["plant"], []).append(r)

    # 2. calibration on the annealing plant: even streams train, odd streams test ---------
    a_ff = by_plant["annealing"]
    train = [r for r in a_ff if r["index"] % 2 == 0]
    test = [r for r in a_ff if r["index"] % 2 == 1]
    cal_rows: list[dict] = []
    thresholds: dict[str, list[tuple[str, float]]] = {}
    for name in DIAG_METHODS:
        segs_tr = [(*r[name], False) for r in train]
        segs_te = [(r[name][0], r[name][1]) for r in test]
        n_te = sum(len(c) for c, _ in segs_te)
        lst = [("grid", h) for h in s.sweep]
        for target in s.targets:
            cal: Calibration = calibrate(segs_tr, m, target)
            te = _count_segments(segs_te, cal.threshold, m)
            cal_rows.append(
                {
                    "method": name,
                    "target": target,
                    "threshold": cal.threshold,
                    "train_rate": cal.rate_per_million,
                    "test_rate": 1e6 * te / n_te,
                    "train_exceedance": cal.exceedance_per_million,
                    "cluster_factor": cal.cluster_factor,
                    "train_samples": cal.n_monitored,
                    "test_samples": n_te,
                }
            )
            lst.append((f"cal:{target:g}", cal.threshold))
        thresholds[name] = lst
    for det, sweep in (("CUSUM", s.cusum_sweep), ("GLR", s.glr_sweep)):
        xs_tr = [r["x"] for r in train]
        xs_te = [r["x"] for r in test]
        n_tr, n_te = sum(x.size for x in xs_tr), sum(x.size for x in xs_te)
        lst = [("grid", h) for h in sweep]
        cand = np.round(np.arange(0.5, 60.0, 0.01), 2)
        for target in s.targets:

            def rate(h: float, xs=xs_tr, n=n_tr, det=det) -> float:
                return 1e6 * sum(_detector(det, x, h, s).size for x in xs) / n

            h = choose_threshold(rate, cand, target)
            te = sum(_detector(det, x, h, s).size for x in xs_te)
            cal_rows.append(
                {
                    "method": det,
                    "target": target,
                    "threshold": h,
                    "train_rate": rate(h),
                    "test_rate": 1e6 * te / n_te,
                    "train_exceedance": math.nan,
                    "cluster_factor": math.nan,
                    "train_samples": n_tr,
                    "test_samples": n_te,
                }
            )
            lst.append((f"cal:{target:g}", h))
        thresholds[det] = lst
    # the default mode is not calibrated: its rates on the even and the odd streams
    for target in s.targets:
        key = f"{DEFAULT}@cal:{target:g}"
        n_tr, n_te = sum(r["n"] for r in train), sum(r["n"] for r in test)
        cal_rows.append(
            {
                "method": DEFAULT,
                "target": target,
                "threshold": train[0][f"{DEFAULT}:threshold@{target:g}"],
                "train_rate": 1e6 * sum(r[key] for r in train) / n_tr,
                "test_rate": 1e6 * sum(r[key] for r in test) / n_te,
                "train_exceedance": math.nan,
                "cluster_factor": math.nan,
                "train_samples": n_tr,
                "test_samples": n_te,
            }
        )

    # false-alarm rates on every plant for every threshold used
    for plant_name, rows in by_plant.items():
        for name in DIAG_METHODS:
            segs = [r[name] for r in rows]
            n = sum(len(c) for c, _ in segs)
            ev = sum(r[f"{name}:events"] for r in rows)
            fa_rows.append(_fa_rows(plant_name, name, "default", s.threshold, ev, n))
            for setting, h in thresholds[name]:
                fa_rows.append(
                    _fa_rows(plant_name, name, setting, h, _count_segments(segs, h, m), n)
                )
        segs = [r[PAPER_BANK] for r in rows]
        n = sum(len(c) for c, _ in segs)
        cnt = _count_segments(segs, s.threshold, m)
        fa_rows.append(_fa_rows(plant_name, PAPER_BANK, "default", s.threshold, cnt, n))
        xs = [r["x"] for r in rows]
        n = sum(x.size for x in xs)
        for det in DETECTORS:
            for setting, h in thresholds[det]:
                cnt = sum(_detector(det, x, h, s).size for x in xs)
                fa_rows.append(_fa_rows(plant_name, det, setting, h, cnt, n))
        if use_river:
            for det, v in rows[0]["river"]:
                cnt = sum(r["river"][(det, v)] for r in rows)
                fa_rows.append(_fa_rows(plant_name, det, "grid", v, cnt, n))
        # the default mode: first reports per 10^6 stream samples ("threshold": in force)
        n = sum(r["n"] for r in rows)
        for key in rows[0]:
            if key.startswith(f"{DEFAULT}@"):
                setting = key.split("@", 1)[1]
                rate = s.default_rate if setting == "default" else float(setting[4:])
                h = rows[0][f"{DEFAULT}:threshold@{rate:g}"]
                cnt = sum(r[key] for r in rows)
                fa_rows.append(_fa_rows(plant_name, DEFAULT, setting, h, cnt, n))
    false_alarms = pd.DataFrame(fa_rows)
    curve_rows = []
    for name in DIAG_METHODS:
        segs = [r[name] for r in a_ff]
        n = sum(len(c) for c, _ in segs)
        for h in np.round(np.arange(3.0, 12.01, 0.25), 2):
            exceed = sum(int(np.sum(a >= h)) for _, a in segs)
            curve_rows.append(
                {
                    "method": name,
                    "threshold": float(h),
                    "rate": 1e6 * _count_segments(segs, float(h), m) / n,
                    "exceedance": 1e6 * exceed / n,
                }
            )

    # 3. fault scenarios ------------------------------------------------------------------
    jobs = []
    k = 0
    for loc, sh in anneal.fault_types:
        for snr in s.snrs:
            for _ in range(s.per_cell):
                jobs.append((("annealing", 0), k, loc, sh, snr, s, thresholds))
                k += 1
    for p_k, plant in enumerate(randoms):
        k = 0
        for loc, sh in plant.fault_types:
            for snr in s.snrs:
                for _ in range(s.random_per_cell):
                    jobs.append((("random", p_k), k, loc, sh, snr, s, thresholds))
                    k += 1
    say(f"fault scenarios: {len(jobs)}")
    recs = [r for chunk in _map(_fault_job, jobs, s.workers) for r in chunk]
    outcomes = pd.DataFrame(recs)

    # 4. isolability ------------------------------------------------------------------------
    diag = Diagnoser.from_config(_config(anneal, "fixed", s))
    rho = correlation_matrix(anneal.structure, anneal.theta, diag.bank, m)
    isolable = {anneal.name: _isolable(rho)}
    rand_rows = []
    for plant in randoms:
        d = Diagnoser.from_config(_config(plant, "fixed", s))
        r = correlation_matrix(plant.structure, plant.theta, d.bank, m)
        isolable[plant.name] = _isolable(r)
        pairs = indistinguishable_pairs(r, 0.99)
        st = plant.structure
        rand_rows.append(
            {
                "plant": plant.name,
                "p": st.p,
                "na": st.na,
                "nb": ",".join(str(i.nb) for i in st.inputs),
                "nd": ",".join(str(i.delay) for i in st.inputs),
                "types": d.bank.size,
                "pairs>=0.99": len(pairs),
                "classes": "; ".join(
                    "{" + ", ".join(c) + "}" for c in isolability_classes(r, 0.99)
                ),
            }
        )
    runtime = time.perf_counter() - t_start
    info = {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "pandas": pd.__version__,
        "machine": f"{platform.machine()}, {os.cpu_count()} CPU(s)",
    }
    return QualityResults(
        settings=s,
        outcomes=outcomes,
        false_alarms=false_alarms,
        calibrations=pd.DataFrame(cal_rows),
        fa_curve=pd.DataFrame(curve_rows),
        isolability=rho,
        random_isolability=pd.DataFrame(rand_rows),
        runtime_s=runtime,
        speed=speed,
        river=use_river,
        info=info,
        isolable=isolable,
        default_threshold=float(a_ff[0][f"{DEFAULT}:threshold"]),
    )


def _isolable(rho: pd.DataFrame, level: float = 0.9) -> list[str]:
    """Fault types with no other signature correlated ``level`` or more (onset shifts allowed;
    the definition of ``arxfdi.bench_default``)."""
    off = np.abs(rho.to_numpy())
    np.fill_diagonal(off, 0.0)
    return [lab for lab, mx in zip(rho.index, off.max(axis=1), strict=True) if mx < level]


# ---------------------------------------------------------------- page
METHOD_TEXT = {
    "default": "the default detection mode (issue 9; docs/detection-modes.md): robust RLS, "
    "likelihood-ratio tests on the robust long-run noise scale, threshold from "
    "`false_alarms_per_million` (1 unless stated), candidate sets, accommodation",
    "paper": "paper's procedure (robust RLS, eqs. 12-13, + window t tests)",
    "rls": "plain RLS + window t tests",
    "known-theta": "known parameters (true theta) + window t tests",
    "CUSUM": "two-sided CUSUM on z/sigma_e (detection only)",
    "GLR": "window-limited GLR, mean change, known variance, on z/sigma_e (detection only)",
    "PageHinkley": "river PageHinkley on z/sigma_e (detection only)",
    "ADWIN": "river ADWIN on z/sigma_e (detection only)",
}


def _fmt(v: Any, spec: str = ".3f") -> str:
    if v is None:
        return ""
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        if not np.isfinite(v):
            return "–"
        if spec == "d":  # an integer column read through a mixed-type row
            return str(round(float(v)))
        return format(float(v), spec)
    return str(v)


def _table(df: pd.DataFrame, formats: dict[str, str] | None = None, index: bool = True) -> str:
    """A Markdown table (no extra dependency)."""
    formats = formats or {}
    d = df.reset_index() if index else df
    cols = [str(c) for c in d.columns]
    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    for _, row in d.iterrows():
        cells = [_fmt(row[c], formats.get(str(c), ".3f")) for c in d.columns]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


_METRIC_COLS = {
    "n": "n",
    "detection_rate": "detection",
    "delay_mean": "delay mean",
    "delay_p95": "delay p95",
    "type_accuracy": "type right",
    "isolation_accuracy": "isolation",
    "onset_error_mean_abs": "|onset err|",
    "magnitude_error_median": "mag err (median)",
}
_FMT = {
    "n": "d",
    "detection": ".3f",
    "delay mean": ".1f",
    "delay p95": ".1f",
    "type right": ".3f",
    "isolation": ".3f",
    "|onset err|": ".2f",
    "mag err (median)": ".3f",
    "FA / 1e6": ".1f",
    "threshold": ".3f",
}


_FMT.update({"report delay": ".1f", "coverage": ".3f", "set size": ".2f",
             "mag err final": ".3f"})  # fmt: skip


def _metrics(df: pd.DataFrame, by: Sequence[str], extra: bool = False) -> pd.DataFrame:
    """:func:`arxfdi.metrics.summarise` with the page's column names; ``extra`` adds the
    report delay (mean), coverage, mean candidate-set size (over detections) and the median
    final magnitude error (over detections whose last revision names the true type)."""
    out = summarise(df, by).rename(columns=_METRIC_COLS)
    out["n"] = out["n"].astype(int)
    if extra:
        g = df.groupby(list(by), sort=True) if by else df.groupby(lambda _: "all")
        out["report delay"] = g["report_delay"].mean()
        out["coverage"] = g["covered"].mean()
        out["set size"] = g["set_size"].mean()
        gf = df.groupby(list(by), sort=True) if by else df.groupby(lambda _: "all")
        out["mag err final"] = gf["final_magnitude_error"].median()
    return out


def _holm_by(df: pd.DataFrame, key: str) -> pd.Series:
    out = pd.Series(np.nan, index=df.index)
    for _, g in df.groupby(key):
        out[g.index] = holm(g["p_worse"].to_numpy())
    return out


def paired_types(
    outcomes: pd.DataFrame, a: tuple[str, str], b: tuple[str, str], col: str = "isolated"
) -> pd.DataFrame:
    """Per (SNR, fault type): ``col`` of method ``a = (method, setting)`` against ``b`` on the
    same scenarios, with the exact McNemar test (:func:`arxfdi.metrics.paired_comparison`);
    ``p_holm`` adjusts ``p_worse`` over the types of one SNR (Holm).  ``a_only_scenarios``:
    the scenario indices where only ``a`` is right."""
    o = outcomes
    keys = ["plant", "scenario"]

    def pick(ms):
        g = o[(o["method"] == ms[0]) & (o["setting"] == ms[1])]
        return g.set_index(keys)

    A, B = pick(a), pick(b)
    common = A.index.intersection(B.index)
    A, B = A.loc[common], B.loc[common]
    rows = []
    for (snr, typ), g in A.groupby(["snr", "type"], sort=True):
        gb = B.loc[g.index]
        r = paired_comparison(g[col].to_numpy(bool), gb[col].to_numpy(bool))
        only = g.index[g[col].to_numpy(bool) & ~gb[col].to_numpy(bool)]
        rows.append({"snr": snr, "type": typ, **r,
                     "a_only_scenarios": [int(k[1]) for k in only]})  # fmt: skip
    out = pd.DataFrame(rows)
    if len(out):
        out["p_holm"] = _holm_by(out, "snr")
    return out


def _fa(res: QualityResults, plant: str, method: str, setting: str, h: float) -> float:
    fa = res.false_alarms
    sel = fa[(fa["plant"] == plant) & (fa["method"] == method) & (fa["setting"] == setting)]
    if setting != "default":
        sel = sel[np.isclose(sel["threshold"], h)]
    return float(sel["rate"].iloc[0]) if len(sel) else math.nan


def _figures(res: QualityResults, figdir: Path) -> dict[str, str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figdir.mkdir(parents=True, exist_ok=True)
    s = res.settings
    o = res.outcomes
    a = o[o["plant"] == "annealing"]
    fa = res.false_alarms
    fa = fa[fa["plant"] == "annealing"]
    names: dict[str, str] = {}
    methods = [*DIAG_METHODS, *DETECTORS, *(RIVER if res.river else ())]

    # detection rate against false alarms, one panel per SNR
    fig, axes = plt.subplots(1, len(s.snrs), figsize=(4.2 * len(s.snrs), 3.8), squeeze=False)
    for ax, snr in zip(axes[0], s.snrs, strict=True):
        for meth in methods:
            g = a[(a["method"] == meth) & (a["setting"] == "grid") & (a["snr"] == snr)]
            if g.empty:
                continue
            det = g.groupby("threshold")["detected"].mean()
            f = fa[(fa["method"] == meth) & (fa["setting"] == "grid")].set_index("threshold")
            xs = f.loc[det.index, "rate"].to_numpy()
            order = np.argsort(xs)
            style = "-o" if meth in DIAG_METHODS else "--s"
            ax.plot(np.maximum(xs[order], 0.5), det.to_numpy()[order], style, ms=3, label=meth)
        _default_line(ax, a, fa, snr, "detected")
        ax.set_xscale("log")
        ax.set_title(f"SNR {snr:g}")
        ax.set_xlabel("false alarms per 1e6 samples (0 drawn at 0.5)")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("detection rate")
    axes[0][-1].legend(fontsize=7, loc="lower right")
    fig.suptitle("Annealing plant: detection rate against false-alarm rate (threshold sweeps; "
                 "default mode: its false_alarms_per_million)")  # fmt: skip
    fig.tight_layout()
    names["roc"] = "benchmarks-detection-vs-false-alarms.png"
    fig.savefig(figdir / names["roc"], dpi=110)
    plt.close(fig)

    # isolation accuracy against false alarms (diagnosers)
    fig, axes = plt.subplots(1, len(s.snrs), figsize=(4.2 * len(s.snrs), 3.8), squeeze=False)
    for ax, snr in zip(axes[0], s.snrs, strict=True):
        for meth in DIAG_METHODS:
            g = a[(a["method"] == meth) & (a["setting"] == "grid") & (a["snr"] == snr)]
            iso = g.groupby("threshold")["isolated"].mean()
            f = fa[(fa["method"] == meth) & (fa["setting"] == "grid")].set_index("threshold")
            xs = f.loc[iso.index, "rate"].to_numpy()
            order = np.argsort(xs)
            ax.plot(np.maximum(xs[order], 0.5), iso.to_numpy()[order], "-o", ms=3, label=meth)
        _default_line(ax, a, fa, snr, "isolated")
        _default_line(ax, a, fa, snr, "covered", label="default: coverage", style=":D")
        ax.set_xscale("log")
        ax.set_title(f"SNR {snr:g}")
        ax.set_xlabel("false alarms per 1e6 samples (0 drawn at 0.5)")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("isolation accuracy")
    axes[0][-1].legend(fontsize=7)
    fig.suptitle("Annealing plant: isolation accuracy against false-alarm rate (default mode: "
                 "also coverage)")  # fmt: skip
    fig.tight_layout()
    names["iso"] = "benchmarks-isolation-vs-false-alarms.png"
    fig.savefig(figdir / names["iso"], dpi=110)
    plt.close(fig)

    # calibration curve: alarms and window exceedances against the threshold
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(12, 4.2))
    for meth in DIAG_METHODS:
        c = res.fa_curve[res.fa_curve["method"] == meth]
        (line,) = ax.plot(c["threshold"], np.maximum(c["rate"], 0.5), "-", label=f"{meth}: alarms")
        ax.plot(
            c["threshold"], np.maximum(c["exceedance"], 0.5), ":", color=line.get_color(),
            label=f"{meth}: centres with max|t| >= h",
        )  # fmt: skip
    ax.axhline(1e6 / (2 * s.half_window + 1), color="grey", lw=0.8)
    ax.text(3.05, 1e6 / (2 * s.half_window + 1) * 1.15, "1e6 / (2m+1)", fontsize=7)
    ax.set_yscale("log")
    ax.set_xlabel("threshold h on max_i |t_i|")
    ax.set_ylabel("per 1e6 fault-free samples (0 drawn at 0.5)")
    ax.set_title("Annealing plant, fault-free: calibration curve")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    cal = res.calibrations
    for meth in [*DIAG_METHODS, *DETECTORS, DEFAULT]:
        c = cal[cal["method"] == meth].sort_values("target")
        if c.empty:
            continue
        style = "-s" if meth == DEFAULT else "--o"
        ax2.plot(c["target"], np.maximum(c["test_rate"], 0.5), style, ms=4, label=meth)
    lim = [min(s.targets) * 0.5, max(s.targets) * 2]
    ax2.plot(lim, lim, color="grey", lw=0.8, label="measured = target")
    ax2.set_xscale("log")
    ax2.set_yscale("log")
    ax2.set_xlabel("target false alarms per 1e6 (default mode: false_alarms_per_million)")
    ax2.set_ylabel("measured on the held-out (odd) streams (0 drawn at 0.5)")
    ax2.set_title("Held-out false-alarm rate against the target")
    ax2.grid(alpha=0.3)
    ax2.legend(fontsize=7)
    fig.tight_layout()
    names["cal"] = "benchmarks-calibration.png"
    fig.savefig(figdir / names["cal"], dpi=110)
    plt.close(fig)

    # isolability matrix and confusion matrix side by side
    rho = res.isolability
    paper = a[(a["method"] == "paper") & (a["setting"] == "default")]
    conf = confusion_matrix(paper, list(rho.index))
    dflt = a[(a["method"] == DEFAULT) & (a["setting"] == "default")]
    conf_d = confusion_matrix(dflt, list(rho.index))
    fig, axes = plt.subplots(1, 3, figsize=(22, 6.8))
    im = axes[0].imshow(rho.to_numpy(), vmin=0, vmax=1, cmap="viridis")
    axes[0].set_title(f"isolability rho_ij (true i: rows), m = {s.half_window}")
    fig.colorbar(im, ax=axes[0], fraction=0.046)
    im = axes[1].imshow(conf.to_numpy(dtype=float), vmin=0, vmax=1, cmap="magma_r")
    axes[1].set_title(f"paper's procedure, threshold {s.threshold:g}, all SNR: diagnosed (columns)")
    fig.colorbar(im, ax=axes[1], fraction=0.046)
    im = axes[2].imshow(conf_d.to_numpy(dtype=float), vmin=0, vmax=1, cmap="magma_r")
    axes[2].set_title(f"default mode ({s.default_rate:g} FA / 1e6), all SNR: best candidate")
    fig.colorbar(im, ax=axes[2], fraction=0.046)
    for ax, cols in ((axes[0], list(rho.columns)), (axes[1], list(conf.columns)),
                     (axes[2], list(conf_d.columns))):  # fmt: skip
        ax.set_yticks(range(len(rho.index)), list(rho.index), fontsize=7)
        ax.set_xticks(range(len(cols)), cols, rotation=90, fontsize=7)
    fig.tight_layout()
    names["matrix"] = "benchmarks-isolability-confusion.png"
    fig.savefig(figdir / names["matrix"], dpi=100)
    plt.close(fig)

    # the two modes by shape and SNR: detection, exact isolation, coverage
    d = a[a["setting"] == "default"]
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.9), sharey=True)
    for ax, sh in zip(axes, ("outlier", "step", "drift"), strict=True):
        for meth, colour in (("paper", "tab:gray"), (DEFAULT, "tab:blue")):
            g = d[(d["method"] == meth) & d["type"].str.endswith("/" + sh)]
            by = g.groupby("snr")[["detected", "isolated", "covered"]].mean()
            ax.plot(by.index, by["detected"], ":", color=colour, label=f"{meth}: detection")
            ax.plot(by.index, by["isolated"], "o--", color=colour, label=f"{meth}: isolation")
            if meth == DEFAULT:
                ax.plot(by.index, by["covered"], "s-", color=colour, label=f"{meth}: coverage")
        ax.set_xscale("log")
        ax.minorticks_off()
        ax.set_xticks(list(s.snrs), [f"{x:g}" for x in s.snrs])
        ax.set_title(f"{sh}s")
        ax.set_xlabel("SNR")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("fraction of scenarios")
    axes[0].legend(fontsize=7, loc="lower right")
    fig.suptitle(f"Annealing plant: paper mode (threshold {s.threshold:g}) and default mode "
                 f"({s.default_rate:g} FA / 1e6) on the same scenarios")  # fmt: skip
    fig.tight_layout()
    names["modes"] = "benchmarks-default-vs-paper.png"
    fig.savefig(figdir / names["modes"], dpi=110)
    plt.close(fig)
    return names


def _default_line(ax, a, fa, snr, col: str, *, label: str = "default", style: str = "-D"):
    """The default mode at its false-alarm targets: ``col`` against the measured rate."""
    xs, ys = [], []
    for setting in sorted(set(a.loc[a["method"] == DEFAULT, "setting"])):
        if not setting.startswith("cal:"):
            continue
        g = a[(a["method"] == DEFAULT) & (a["setting"] == setting) & (a["snr"] == snr)]
        f = fa[(fa["method"] == DEFAULT) & (fa["setting"] == setting)]
        if g.empty or f.empty:
            continue
        xs.append(float(f["rate"].iloc[0]))
        ys.append(float(g[col].mean()))
    if xs:
        order = np.argsort(xs, kind="stable")
        ax.plot(np.maximum(np.array(xs)[order], 0.5), np.array(ys)[order], style, ms=4,
                color="k", label=label)  # fmt: skip


def _snr_hi(s: QualitySettings) -> float:
    return 10.0 if 10.0 in s.snrs else max(s.snrs)


def _snr_lo(s: QualitySettings) -> float:
    return 5.0 if 5.0 in s.snrs else min(s.snrs)


def _pairs(res: QualityResults) -> dict[str, pd.DataFrame]:
    """The paired per-type comparisons of the page (annealing plant)."""
    s = res.settings
    o = res.outcomes
    a = o[o["plant"] == "annealing"]
    out = {"thr": paired_types(a, ("paper", "default"), (DEFAULT, "default"))}
    eq = f"cal:{s.default_rate:g}"
    if s.default_rate in s.targets:
        out["eq"] = paired_types(a, ("paper", eq), (DEFAULT, "default"))
    if (a["method"] == BANK15[DEFAULT]).any():
        out["bank15"] = paired_types(a, (BANK15["paper"], "default"), (BANK15[DEFAULT], "default"))
    return out


def _worse(p: pd.DataFrame, level: float = 0.05) -> pd.DataFrame:
    return p[p["p_holm"] < level]


def _write_targets(res: QualityResults, w) -> None:
    """The issue-9 targets with the measured values (default settings of the default mode)."""
    from scipy import stats

    s = res.settings
    o = res.outcomes
    d = o[(o["setting"] == "default")]
    a = d[d["plant"] == "annealing"]
    r = d[d["plant"] != "annealing"]
    A, R = a[a["method"] == DEFAULT], r[r["method"] == DEFAULT]
    hi, lo = _snr_hi(s), _snr_lo(s)
    fa = res.false_alarms
    fa = fa[(fa["method"] == DEFAULT) & (fa["setting"] == "default")]
    rows: list[tuple[str, str, str]] = []

    def yes(ok: bool) -> str:
        return "met" if ok else "**not met**"

    fa_a = fa[fa["plant"] == "annealing"].iloc[0]
    rows.append(("false alarms <= 1 per 10^6 fault-free samples, annealing plant",
                 f"{fa_a['rate']:.2f} ({fa_a['alarms']} in {fa_a['monitored']:,})",
                 yes(fa_a["rate"] <= 1.0)))  # fmt: skip
    fr = fa[fa["plant"] != "annealing"]
    if len(fr):
        rate = 1e6 * fr["alarms"].sum() / fr["monitored"].sum()
        rows.append((f"false alarms <= 1 per 10^6, random plants ({len(fr)}, pooled)",
                     f"{rate:.2f} ({fr['alarms'].sum()} in {fr['monitored'].sum():,}; "
                     f"plants with an alarm: {int((fr['alarms'] > 0).sum())})",
                     yes(rate <= 1.0)))  # fmt: skip
    for name, g in (("annealing", A), ("random plants", R)):
        gh = g[g["snr"] == hi]
        if len(gh):
            v = gh["detected"].mean()
            rows.append((f"detection >= 0.99 at SNR {hi:g}, {name}", f"{v:.3f} ({len(gh)})",
                         yes(v >= 0.99)))  # fmt: skip
    for name, g in (("annealing", A), ("random plants", R)):
        gh = g[g["snr"] == hi]
        if not len(gh):
            continue
        cov = gh.groupby(gh["type"].str.split("/").str[1])["covered"].mean()
        rows.append((f"coverage >= 0.97 at SNR {hi:g} for every shape, {name}",
                     ", ".join(f"{k} {v:.3f}" for k, v in cov.items()),
                     yes(bool((cov >= 0.97).all()))))  # fmt: skip
    gl = A[A["snr"] == lo]
    if len(gl):
        cov = gl.groupby(gl["type"].str.split("/").str[1])["covered"].mean()
        sd = cov.reindex(["step", "drift"])
        rows.append((f"coverage >= 0.9 at SNR {lo:g} for steps and drifts, annealing",
                     ", ".join(f"{k} {v:.3f}" for k, v in sd.items()),
                     yes(bool((sd >= 0.9).all()))))  # fmt: skip
        c = res.default_threshold
        bound = float(stats.norm.sf(c - lo) + stats.norm.cdf(-c - lo))
        out = gl[gl["type"].str.endswith("/outlier")]
        det = out["detected"].mean()
        c_on = out["thr_onset"].to_numpy(float)
        b_on = float(np.mean(stats.norm.sf(c_on - lo) + stats.norm.cdf(-c_on - lo)))
        rows.append((f"outliers at SNR {lo:g}: detection near the bound P(|N({lo:g}, 1)| >= c)",
                     f"detected {det:.3f}; bound {b_on:.3f} at the thresholds in force at the "
                     f"onsets (c {np.min(c_on):.2f}..{np.max(c_on):.2f}: the noise scale has a "
                     f"few hundred samples behind it), {bound:.3f} at the long-run c = {c:.3f}; "
                     f"ratio {det / b_on:.2f}", "reported"))  # fmt: skip
    gh = A[A["snr"] == hi]
    if len(gh):
        size = gh["set_size"].mean()
        rows.append((f"mean candidate-set size <= 3.5 at SNR {hi:g}, annealing, 18 signatures",
                     f"{size:.2f}", yes(size <= 3.5)))  # fmt: skip
    b15 = a[(a["method"] == BANK15[DEFAULT]) & (a["snr"] == hi)]
    if len(b15):
        rows.append((f"... with the paper's 15-signature bank (SNR {hi:g})",
                     f"{b15['set_size'].mean():.2f} (coverage {b15['covered'].mean():.3f})",
                     yes(b15["set_size"].mean() <= 3.5)))  # fmt: skip
    pairs = _pairs(res)
    for key, text in (("thr", f"paper at threshold {s.threshold:g}"),
                      ("eq", f"paper at equal false alarms (calibrated to {s.default_rate:g} "
                             "per 10^6)"),
                      ("bank15", f"paper at threshold {s.threshold:g}, both with 15 "
                                 "signatures")):  # fmt: skip
        if key not in pairs:
            continue
        p = pairs[key]
        parts = []
        for snr, g in p.groupby("snr"):
            bad = _worse(g)
            lower = int((g["b"] < g["a"]).sum())
            sig = f", significantly: {', '.join(bad['type'])}" if len(bad) else ""
            parts.append(f"SNR {snr:g}: {lower} of {len(g)} lower{sig}")
        sig_hi = p[(p["snr"] >= hi) & (p["p_holm"] < 0.05)]
        sig_all = _worse(p)
        at_hi = key in ("thr", "bank15")  # the paper mode at threshold 6: see the note
        ok = sig_hi.empty if at_hi else sig_all.empty
        rows.append((f"exact isolation never worse than the paper mode for any fault type "
                     f"({text}; exact McNemar, Holm 0.05 per SNR"
                     + (f"; the target is judged at SNR >= {hi:g}, where both modes detect" if
                        at_hi else "") + ")",
                     "; ".join(parts), yes(ok)))  # fmt: skip
    cc = class_comparison(res)
    cc = cc[cc["size"] > 1]
    if len(cc):
        bad = cc[cc["p_holm"] < 0.05]
        parts = [f"{c} at SNR {v:g}" for c, v in zip(bad["class"], bad["snr"], strict=True)]
        rows.append((f"... pooled over each isolability class (rho >= 0.99; paper at threshold "
                     f"{s.threshold:g}; section 7: inside a class the paper mode favours one "
                     "member)",
                     f"{len(cc['class'].unique())} classes x {len(s.snrs)} SNR: default "
                     f"significantly worse: {'; '.join(parts) if parts else 'none'}; default "
                     f"higher in {int((cc['b'] > cc['a']).sum())} of {len(cc)}",
                     yes(not parts)))  # fmt: skip
    iso = d[d["method"] == DEFAULT]
    iso = iso[
        [t in res.isolable.get(pl, []) for pl, t in zip(iso["plant"], iso["type"], strict=True)]
    ]
    gi = iso[iso["snr"] == hi]
    if len(gi):
        v = gi["isolated"].mean()
        rows.append((f"exact isolation >= 0.9 for isolable fault types (max rho < 0.9), SNR {hi:g}",
                     f"{v:.3f} ({len(gi)} scenarios of {gi.groupby(['plant', 'type']).ngroups} "
                     f"types; annealing: {len(res.isolable.get('annealing', []))} isolable types)",
                     yes(v >= 0.9)))  # fmt: skip
    right = gh[gh["type_right"]]
    if len(right):
        sh = right["type"].str.split("/").str[1]
        m0 = right.groupby(sh)["magnitude_error"].median()
        fin = gh.dropna(subset=["final_magnitude_error"])
        m1 = fin.groupby(fin["type"].str.split("/").str[1])["final_magnitude_error"].median()
        p0, p1 = right["magnitude_error"].median(), fin["final_magnitude_error"].median()
        # an outlier's magnitude is a least-squares fit to its own few samples: error sd
        # sigma_e / ||h||, i.e. 1 / SNR relative (its signature lies inside h(0..m)), so no
        # unbiased estimate has a median relative error below Phi^-1(0.75) / SNR
        bound = float(stats.norm.ppf(0.75)) / hi
        shapes_ok = bool((m1.drop("outlier", errors="ignore") <= 0.05).all())
        out_at = bool(m1.get("outlier", 0.0) <= 1.1 * bound)
        if not (p1 <= 0.05 and shapes_ok and out_at):
            verdict = yes(False)
        elif m1.get("outlier", 0.0) > 0.05:
            verdict = "met (pooled, steps, drifts); outliers at their bound"
        else:
            verdict = yes(True)
        rows.append((f"median relative magnitude error <= 5% at SNR {hi:g} when the best is "
                     "right, annealing (first report / last revision)",
                     f"all {p0:.3f} / {p1:.3f}; "
                     + ", ".join(f"{k} {m0[k]:.3f} / {m1.get(k, math.nan):.3f}" for k in m0.index)
                     + f"; an outlier's information bound Phi^-1(0.75) / SNR = {bound:.3f}",
                     verdict))  # fmt: skip
    rows.append(("after an accommodated persistent fault: one event id, no further alarms, "
                 "parameter error within 2x", "not measured by this benchmark: see "
                 "[default-mode.md](default-mode.md)", "–"))  # fmt: skip
    w("## Issue 9 targets (the default mode, measured on this page)")
    w("")
    w(
        f"The default mode at its default settings (`false_alarms_per_million = "
        f"{s.default_rate:g}`, robust identification) on this page's scenarios and fault-free "
        "streams; the paper mode (threshold "
        f"{s.threshold:g}) on the same streams.  Exact isolation = the page's *isolation* "
        "(type right, onset within +-1 sample)."
    )
    w("")
    w(_table(pd.DataFrame(rows, columns=["target", "measured", "verdict"]), index=False))
    w("")


def _write_isolable(res: QualityResults, rd: pd.DataFrame, w) -> None:
    rows = []
    keep = [t in res.isolable.get(pl, []) for pl, t in zip(rd["plant"], rd["type"], strict=True)]
    iso = rd[keep]
    for (snr, meth), g in iso.groupby(["snr", "method"]):
        if meth not in ("paper", DEFAULT):
            continue
        rows.append({"snr": snr, "method": meth, "n": len(g), "types": g.groupby(
            ["plant", "type"]).ngroups, "detection": g["detected"].mean(),
            "isolation": g["isolated"].mean(), "coverage": g["covered"].mean(),
            "set size": g["set_size"].mean()})  # fmt: skip
    w("Fault types the isolability analysis calls isolable (no other signature with rho >= 0.9; "
      "annealing plant: "
      f"{len(res.isolable.get('annealing', [])) or 'none'}), on the random plants:")  # fmt: skip
    w("")
    if rows:
        w(_table(pd.DataFrame(rows), {**_FMT, "snr": "g", "types": "d"}, index=False))
    else:
        w("None in this run.")
    w("")


def class_comparison(res: QualityResults, level: float = 0.99) -> pd.DataFrame:
    """Exact isolation pooled over each isolability class (rho >= ``level``; types in no
    class are their own), paper mode at the default threshold (A) against the default mode
    (B), per SNR, with the exact McNemar test; and how often each mode *names* each member
    over the class's scenarios (``named A`` / ``named B``, ``type: share`` pairs)."""
    s = res.settings
    o = res.outcomes
    a = o[(o["plant"] == "annealing") & (o["setting"] == "default")]
    types = [f"{loc}/{sh}" for loc, sh in annealing_plant(s.sigma_e).fault_types]
    classes = isolability_classes(res.isolability, level)
    grouped = {t for c in classes for t in c}
    classes += [[t] for t in types if t not in grouped]
    A = a[a["method"] == "paper"].set_index("scenario")
    B = a[a["method"] == DEFAULT].set_index("scenario")
    rows = []
    for c in classes:
        for snr in s.snrs:
            ga = A[A["type"].isin(c) & (A["snr"] == snr)]
            gb = B.loc[ga.index]
            r = paired_comparison(ga["isolated"].to_numpy(bool), gb["isolated"].to_numpy(bool))
            rows.append({
                "class": "{" + ", ".join(c) + "}", "members": tuple(c), "size": len(c),
                "snr": snr, **r,
                "named A": {t: float((ga["diagnosed"] == t).mean()) for t in c},
                "named B": {t: float((gb["diagnosed"] == t).mean()) for t in c},
            })  # fmt: skip
    out = pd.DataFrame(rows)
    out["p_holm"] = _holm_by(out, "snr")
    return out


def _write_class_bias(res: QualityResults, p: pd.DataFrame, w) -> None:
    """Why a type can be 'worse': inside an isolability class the paper mode favours one
    member; pooled over the class, and the share of the class's scenarios each mode names
    the type."""
    s = res.settings
    cc = class_comparison(res)
    flagged = p[p["p_worse"] < 0.05]
    w(f"### Inside the isolability classes (rho >= 0.99; paper mode at threshold {s.threshold:g})")
    w("")
    w(
        "Members of one class cannot be told apart by this subsystem, so which member a mode "
        "*names* is close to a preference, and a mode that favours one member isolates that "
        "member more often and the others less.  Per class and SNR: exact isolation pooled "
        "over the class's scenarios (A = paper, B = default, exact McNemar, Holm over the "
        "classes of one SNR), and for every member the share of the class's scenarios that "
        "each mode diagnoses as that member (a uniform choice gives 1 / size)."
    )
    w("")
    big = cc[cc["size"] > 1]
    if len(big):
        tab = pd.DataFrame({
            "class": big["class"], "snr": big["snr"], "n": big["n"],
            "iso A": big["a"], "iso B": big["b"], "p (B worse)": big["p_worse"],
            "p Holm": big["p_holm"],
            "named A": [", ".join(f"{k.split('/')[0]} {v:.2f}" for k, v in d.items())
                        for d in big["named A"]],
            "named B": [", ".join(f"{k.split('/')[0]} {v:.2f}" for k, v in d.items())
                        for d in big["named B"]],
        })  # fmt: skip
        w(_table(tab, {"snr": "g", "n": "d", "iso A": ".3f", "iso B": ".3f",
                       "p (B worse)": ".3g", "p Holm": ".3g"}, index=False))  # fmt: skip
        w("")
    worse_cls = cc[cc["p_holm"] < 0.05]
    w(
        "Classes (and unclassed types) where the default mode is significantly worse pooled "
        "(Holm < 0.05): "
        + (
            "; ".join(
                f"{c} at SNR {v:g}"
                for c, v in zip(worse_cls["class"], worse_cls["snr"], strict=True)
            )
            if len(worse_cls)
            else "none"
        )
        + "."
    )
    w("")
    if len(flagged):
        lines = []
        for _, f in flagged.iterrows():
            inside = [f["type"] in mem for mem in cc["members"]]
            row = cc[(cc["snr"] == f["snr"]) & np.array(inside, dtype=bool)]
            if row.empty:
                continue
            r = row.iloc[0]
            if r["size"] > 1:
                lines.append(
                    f"* {f['type']} at SNR {f['snr']:g} (raw p {f['p_worse']:.2g}): in the "
                    f"class {r['class']} the paper mode names {f['type']} in "
                    f"{r['named A'][f['type']]:.2f} of the class's scenarios, the default mode "
                    f"in {r['named B'][f['type']]:.2f} (uniform: {1 / r['size']:.2f}); pooled "
                    f"over the class, exact isolation {r['a']:.3f} (paper) vs {r['b']:.3f} "
                    f"(default), p (default worse) {r['p_worse']:.2g}."
                )
            else:
                det = res.outcomes
                det = det[(det["plant"] == "annealing") & (det["setting"] == "default")
                          & (det["type"] == f["type"]) & (det["snr"] == f["snr"])]  # fmt: skip
                dp = det[det["method"] == "paper"]["detected"].mean()
                dd = det[det["method"] == DEFAULT]["detected"].mean()
                lines.append(
                    f"* {f['type']} at SNR {f['snr']:g} (raw p {f['p_worse']:.2g}): in no "
                    f"class; detected by the paper mode in {dp:.2f}, by the default mode in "
                    f"{dd:.2f} of its scenarios."
                )
        if lines:
            w("The types with a raw p < 0.05 in the first comparison:")
            w("")
            for line in lines:
                w(line)
            w("")


def _write_paired(res: QualityResults, w) -> None:
    s = res.settings
    o = res.outcomes
    a = o[o["plant"] == "annealing"]
    pairs = _pairs(res)
    types = [f"{loc}/{sh}" for loc, sh in annealing_plant(s.sigma_e).fault_types]
    w("## 7. The default mode against the paper mode, per fault type (paired)")
    w("")
    w(
        "On the *same* annealing scenarios: exact isolation (type right, onset within +-1) of "
        f"the paper mode (A) and of the default mode at `false_alarms_per_million = "
        f"{s.default_rate:g}` (B).  **A only** / **B only**: scenarios where just that mode "
        "is right; **p (B worse)**: exact McNemar, P(X >= A only) for X ~ Binomial(A only + "
        "B only, 1/2); **p Holm**: Holm-adjusted over the fault types of one SNR.  A type is "
        "flagged **worse** when p Holm < 0.05 (*lower?* when only the raw p < 0.05)."
    )
    w("")
    w(
        f"At threshold {s.threshold:g} the paper mode raises about "
        f"{_fa(res, 'annealing', 'paper', 'default', s.threshold) / s.default_rate:.0f} times "
        "the default mode's nominal false-alarm rate, so at low SNR it detects faults that "
        "only a low threshold reaches (outliers above all: one sample of evidence), and its "
        "exact isolation there is partly bought with false alarms; the second comparison "
        "puts both modes at the same false-alarm rate."
    )
    w("")
    fa6 = _fa(res, "annealing", "paper", "default", s.threshold)
    titles = {
        "thr": f"Paper mode at threshold {s.threshold:g} ({fa6:.0f} false alarms per 10^6) "
        "against the default mode",
        "eq": f"At equal false-alarm rates: paper mode calibrated to {s.default_rate:g} per "
        "10^6 (section 2) against the default mode",
        "bank15": "Both modes with the paper's 15-signature bank (no noise location)",
    }
    for key, p in pairs.items():
        if p.empty:
            continue
        w(f"### {titles[key]}")
        w("")
        if key == "eq":
            c = res.calibrations
            c = c[(c["method"] == "paper") & (c["target"] == s.default_rate)].iloc[0]
            w(f"Paper threshold {c['threshold']:.3f} (held-out rate {c['test_rate']:.1f} per "
              "10^6).")  # fmt: skip
            w("")
        meth_a = {"thr": ("paper", "default"), "eq": ("paper", f"cal:{s.default_rate:g}"),
                  "bank15": (BANK15["paper"], "default")}[key]  # fmt: skip
        meth_b = (BANK15[DEFAULT], "default") if key == "bank15" else (DEFAULT, "default")
        ga = a[(a["method"] == meth_a[0]) & (a["setting"] == meth_a[1])]
        gb = a[(a["method"] == meth_b[0]) & (a["setting"] == meth_b[1])]
        det_a = ga.groupby(["snr", "type"])["detected"].mean()
        det_b = gb.groupby(["snr", "type"])["detected"].mean()
        order = {t: k for k, t in enumerate(types)}
        p = p.assign(_o=p["type"].map(order)).sort_values(["snr", "_o"]).drop(columns="_o")
        # compact: one row per type, exact isolation of both modes and the p-value per SNR
        compact = pd.DataFrame(index=[t for t in types if t in set(p["type"])])
        for snr, g in p.groupby("snr"):
            g = g.set_index("type")
            compact[f"A@{snr:g}"] = g["a"]
            compact[f"B@{snr:g}"] = g["b"]
            compact[f"p@{snr:g}"] = [
                f"**{v:.2g}**" if h < 0.05 else (f"*{v:.2g}*" if v < 0.05 else f"{v:.2g}")
                for v, h in zip(g["p_worse"], g["p_holm"], strict=True)
            ]
        compact.index.name = "fault type"
        w("Exact isolation, A = paper mode, B = default mode; p = p (B worse) (bold: Holm "
          "< 0.05; italics: raw < 0.05 only):")  # fmt: skip
        w("")
        w(_table(compact, {c: ".2f" for c in compact.columns if c[0] in "AB"}))
        w("")
        w("<details><summary>Per SNR: detection, the discordant pairs, p-values</summary>")
        w("")
        summary = []
        for snr, g in p.groupby("snr", sort=True):
            tab = pd.DataFrame({
                "fault type": g["type"], "n": g["n"],
                "det A": [det_a.get((snr, t), math.nan) for t in g["type"]],
                "det B": [det_b.get((snr, t), math.nan) for t in g["type"]],
                "iso A": g["a"], "iso B": g["b"], "A only": g["a_only"],
                "B only": g["b_only"], "p (B worse)": g["p_worse"], "p Holm": g["p_holm"],
                "verdict": ["**worse**" if ph < 0.05 else ("*lower?*" if pw < 0.05 else "")
                            for pw, ph in zip(g["p_worse"], g["p_holm"], strict=True)],
            })  # fmt: skip
            w(f"SNR {snr:g}:")
            w("")
            w(_table(tab, {"n": "d", "A only": "d", "B only": "d", "det A": ".2f",
                           "det B": ".2f", "iso A": ".2f", "iso B": ".2f",
                           "p (B worse)": ".3g", "p Holm": ".3g"}, index=False))  # fmt: skip
            w("")
            summary.append({"snr": snr, "types": len(g), "B lower": int((g["b"] < g["a"]).sum()),
                            "B higher": int((g["b"] > g["a"]).sum()),
                            "raw p < 0.05": int((g["p_worse"] < 0.05).sum()),
                            "Holm p < 0.05": int((g["p_holm"] < 0.05).sum()),
                            "iso A (all)": ga[ga["snr"] == snr]["isolated"].mean(),
                            "iso B (all)": gb[gb["snr"] == snr]["isolated"].mean()})  # fmt: skip
        w("</details>")
        w("")
        w("Summary (types where B is lower / higher, significantly worse):")
        w("")
        w(_table(pd.DataFrame(summary), {"snr": "g", "types": "d", "B lower": "d",
                                         "B higher": "d", "raw p < 0.05": "d",
                                         "Holm p < 0.05": "d"}, index=False))  # fmt: skip
        w("")
    _write_class_bias(res, pairs["thr"], w)
    # where the paper mode is right and the default mode wrong: scenarios to debug
    p = pairs["thr"]
    bad = p[(p["a_only"] > 0) & (p["b"] < p["a"])]
    if len(bad):
        w("<details><summary>Scenarios where the paper mode (threshold "
          f"{s.threshold:g}) isolates exactly and the default mode does not, for the types "
          "where the default mode is lower (first 12 indices per type)</summary>")  # fmt: skip
        w("")
        w("Reproduce one with `arxfdi.scenarios.fault_scenario(annealing_plant("
          f"{s.sigma_e:g}), loc, shape, snr, index, root_seed={s.root_seed}, m="
          f"{s.half_window}, onset_range={s.onset_range}, tail={s.tail})`.")  # fmt: skip
        w("")
        tab = pd.DataFrame({"snr": bad["snr"], "fault type": bad["type"],
                            "indices": [", ".join(str(k) for k in v[:12])
                                        for v in bad["a_only_scenarios"]]})  # fmt: skip
        w(_table(tab, {"snr": "g"}, index=False))
        w("")
        w("</details>")
        w("")


def write_page(res: QualityResults, out_dir: str | Path, *, command: str) -> Path:
    """Write ``benchmarks.md`` and ``figures/benchmarks-*.png`` into ``out_dir``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    figs = _figures(res, out_dir / "figures")
    s = res.settings
    o = res.outcomes
    a = o[o["plant"] == "annealing"]
    r = o[o["plant"] != "annealing"]
    L: list[str] = []
    w = L.append
    n_types = len(annealing_plant(s.sigma_e).fault_types)
    n_anneal = a["scenario"].nunique()
    n_rand = r.groupby(["plant", "scenario"]).ngroups if len(r) else 0
    w("# Detection-quality benchmark")
    w("")
    w(
        f"**This page is the output of `{command}`** (settings `{s.name}`), generated on "
        f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} in {res.runtime_s:.0f} s "
        f"with {s.workers} worker process(es).  Do not edit it by hand: every number and "
        "figure below is computed by `arxfdi.benchmark` and is regenerated by that command."
    )
    if s != FULL:
        w("")
        w(
            f"> **Sizes.** This run used the settings `{s.name}`, smaller than the full "
            f"benchmark (`arxfdi bench quality`: {FULL.per_cell} scenarios per fault type x "
            f"SNR on the annealing plant, {FULL.ff_total:,} fault-free samples, "
            f"{FULL.n_random} random plants).  The differences are listed under Settings."
        )
    w("")
    w(
        "Speed of `Diagnoser.process` in this run (fault-free streams, trace on, kernels "
        "compiled beforehand; a loaded machine: compare ratios): "
        + ", ".join(f"{k} {v:,.0f} samples/s" for k, v in res.speed.items())
        + "."
    )
    w("")
    _write_targets(res, w)
    w("## Settings")
    w("")
    diff = {k: v for k, v in asdict(s).items() if asdict(FULL).get(k) != v}
    rows = [
        ("root seed", s.root_seed),
        ("sigma_e (all plants)", s.sigma_e),
        ("half window m / warm-up / default threshold", f"{s.half_window} / {s.warmup} / "
         f"{s.threshold:g}"),
        ("SNR grid", ", ".join(f"{v:g}" for v in s.snrs)),
        ("onset range / samples after the latest onset", f"{s.onset_range} / {s.tail}"),
        ("detection horizon after the onset", s.horizon),
        ("annealing: scenarios per fault type x SNR", s.per_cell),
        ("annealing: fault types (locations x shapes)", n_types),
        ("annealing: fault scenarios", n_anneal),
        ("annealing: fault-free samples (streams)", f"{s.n_ff_streams * s.ff_stream:,} "
         f"({s.n_ff_streams} x {s.ff_stream:,})"),
        ("random plants (seeds 0..n-1) / scenarios per type x SNR", f"{s.n_random} / "
         f"{s.random_per_cell}"),
        ("random plants: fault scenarios", n_rand),
        ("random plants: fault-free samples per plant", f"{s.random_ff_per_plant:,}"),
        ("CUSUM drift k / GLR window W", f"{s.cusum_drift:g} / {s.glr_window}"),
        ("default mode: false_alarms_per_million / threshold in force", f"{s.default_rate:g} / "
         f"{res.default_threshold:.3f} (end of the first fault-free stream)"),
        ("equal-false-alarm targets per 10^6", ", ".join(f"{t:g}" for t in s.targets)),
        ("both modes with the paper's 15-signature bank at SNR",
         ", ".join(f"{v:g}" for v in s.bank15_snrs if v in s.snrs) or "none"),
        ("river baselines", "run" if res.river else "not run (package `river` not installed)"),
        ("software", ", ".join(f"{k} {v}" for k, v in res.info.items())),
    ]  # fmt: skip
    w(_table(pd.DataFrame(rows, columns=["setting", "value"]), index=False))
    if diff:
        w("")
        w("Differences from the full settings: " + ", ".join(
            f"`{k}` = {v!r} (full: {asdict(FULL)[k]!r})" for k, v in diff.items()
        ) + ".")  # fmt: skip
    w("")
    w("## Scenarios, methods, metrics")
    w("")
    w(
        "Scenarios come from `arxfdi.scenarios`: the annealing-line T2 subsystem of the paper "
        "(section 4) with its PRBS inputs, and random stable MISO ARX systems "
        "(`random_stable_structure`: p = 1..5, na = 1..3, nb = 1..3, nd = 0..2, unit PRBS). "
        "Each fault scenario is its own stream with one fault of one shape (outlier, step, "
        "drift) at one location (the output, an input, or the equation noise `noise`), with "
        "its onset uniform over the onset range and magnitude "
        "omega = SNR sigma_e / ||h_i(0..m)||_2 from the *true* signature h_i (random sign). "
        "Every diagnoser's bank holds all these locations (the paper's application has 15 "
        "signatures without the noise location; here there are "
        f"{n_types}). "
        "Fault-free streams give the false-alarm rates; each seed is "
        "`SeedSequence([root seed, plant id, kind, index])`."
    )
    w("")
    for k, v in METHOD_TEXT.items():
        if k in RIVER and not res.river:
            continue
        w(f"* `{k}`: {v}")
    w("")
    w(
        "Matching (`arxfdi.metrics`): an alarm's time is the sample at which it is known "
        "(window procedure: detection centre t_D + m; sequential detectors: the crossing "
        "sample; the default mode: its report `reported_at`, first reports only — it emits "
        "nothing earlier, and a revision is the same fault).  The first alarm with "
        "onset <= time <= onset + horizon detects the fault; "
        "**delay** = time - onset.  **type right**: location and shape right; **isolation**: "
        "type right and estimated onset within +-1 sample; **|onset err|** (mean) and "
        "**mag err** (median of |omega_hat - omega| / |omega|) over type-right detections. "
        "Detection and isolation are fractions of all scenarios.  **FA / 1e6**: alarms per "
        "10^6 monitored samples of the fault-free streams (monitored: window centres "
        "evaluated, resp. residuals fed to a detector; the default mode: stream samples)."
    )
    w("")

    # --- 1. the paper's setting
    w(f"## 1. Annealing plant, threshold {s.threshold:g} (the paper's setting)")
    w("")
    d = a[a["setting"] == "default"]
    t1 = _metrics(d, ["method"], extra=True).reindex(list(DIAGNOSERS))
    t1.insert(0, "FA / 1e6", [_fa(res, "annealing", mm, "default", s.threshold) for mm in t1.index])
    fa_paper = _fa(res, "annealing", "paper", "default", s.threshold)
    fa_bank = _fa(res, "annealing", PAPER_BANK, "default", s.threshold)
    sel = res.false_alarms
    sel = sel[(sel["plant"] == "annealing") & (sel["method"] == "paper")]
    sel = sel[sel["setting"] == "default"].iloc[0]
    w(
        f"Fault-free: the paper's procedure gives {fa_paper:.1f} false alarms per 10^6 "
        f"samples at threshold {s.threshold:g} ({sel['alarms']} alarms in "
        f"{sel['monitored']:,} monitored samples) with the {n_types} signatures used here, "
        f"and {fa_bank:.1f} per 10^6 with the paper's own bank of "
        f"{n_types - 3} signatures (no noise location; the same runs, replayed on that "
        "subset).  An independent implementation found about 50 per 10^6 "
        "(PAPER-NOTES)."
    )
    w("")
    fd = res.false_alarms
    fd = fd[(fd["plant"] == "annealing") & (fd["method"] == DEFAULT)]
    fd = fd[fd["setting"] == "default"].iloc[0]
    w(
        f"The default mode (`false_alarms_per_million = {s.default_rate:g}`, threshold "
        f"{res.default_threshold:.3f} in force) gives {fd['rate']:.1f} per 10^6 on the same "
        f"streams ({fd['alarms']} first reports in {fd['monitored']:,} samples; its rate is "
        "per stream sample).  So the paper mode at threshold "
        f"{s.threshold:g} runs at {fa_paper / s.default_rate:.0f} times the default mode's "
        "nominal rate: at low "
        "SNR it detects more of the faults that only its many alarms reach (outliers above "
        "all); the comparison at equal false-alarm rates is in sections 2 and 7."
    )
    w("")
    w(
        "Columns added for both modes: **report delay** = sample of the report (the event) - "
        "onset (paper mode: t_D + 3m; the default mode emits nothing before its report, so "
        "its alarm time *is* its report and its delay equals its report delay); "
        "**coverage**: true (location, shape) among the event's candidates with the onset "
        "within +-1 (+-3 for drifts) (a single diagnosis: type right and onset within that "
        "tolerance); **set size**: mean number of candidates over detections (1 for a single "
        "diagnosis); **mag err final**: median relative error of the fault's last revision, over "
        "detections whose last revision names the true type (the default mode may re-isolate "
        "a persistent fault in a revision)."
    )
    w("")
    w("All SNR pooled:")
    w("")
    w(_table(t1, _FMT))
    w("")
    if 10.0 in s.snrs:
        g10 = d[(d["method"] == "paper") & (d["snr"] == 10.0)]
        per = g10.groupby("type")["isolated"].mean()
        drift = per[[t for t in per.index if t.endswith("/drift")]]
        w(
            f"At SNR 10 the paper's procedure isolates {int((per >= 0.5).sum())} of "
            f"{len(per)} fault types in at least half of their scenarios (an independent "
            "implementation found about half of the 15 types); drifts: isolation accuracy "
            f"{drift.min():.2f} .. {drift.max():.2f}."
        )
        w("")
    w("By SNR:")
    w("")
    t2 = _metrics(d, ["method", "snr"], extra=True).reindex(list(DIAGNOSERS), level=0)
    w(_table(t2, {**_FMT, "snr": "g"}))
    w("")

    # --- 2. equal false alarms
    w("## 2. At equal false-alarm rates (calibrated thresholds)")
    w("")
    w(
        "Each method's threshold is calibrated (`arxfdi.calibration`) on the even-numbered "
        "fault-free annealing streams for a target rate, then the rate is measured on the "
        "odd-numbered (held-out) streams; detection and isolation are measured on all fault "
        "scenarios at that threshold.  The detection-only baselines run on z of the "
        "paper's run.  The default mode is not calibrated: it runs with "
        "`false_alarms_per_million` = the target (threshold: the one in force), and its "
        "'FA train' / 'FA test' are its measured rates on the even / odd streams."
    )
    w("")
    cal = res.calibrations
    for target in s.targets:
        rows = []
        for meth in [*DIAG_METHODS, *DETECTORS, DEFAULT]:
            c = cal[(cal["method"] == meth) & (cal["target"] == target)].iloc[0]
            g = a[(a["method"] == meth) & (a["setting"] == f"cal:{target:g}")]
            sm = summarise(g).iloc[0]
            row = {
                "method": meth,
                "threshold": c["threshold"],
                "FA train": c["train_rate"],
                "FA test": c["test_rate"],
                "detection": sm["detection_rate"],
            }
            for snr in s.snrs:
                row[f"det@{snr:g}"] = g[g["snr"] == snr]["detected"].mean()
            row["delay mean"] = sm["delay_mean"]
            row["delay p95"] = sm["delay_p95"]
            row["isolation"] = sm["isolation_accuracy"] if meth in DIAGNOSERS else math.nan
            row["coverage"] = g["covered"].mean() if meth in DIAGNOSERS else math.nan
            rows.append(row)
        w(f"Target {target:g} false alarms per 10^6 samples:")
        w("")
        w(_table(pd.DataFrame(rows), {**_FMT, "FA train": ".1f", "FA test": ".1f"}, index=False))
        w("")
    w(f"![detection against false alarms](figures/{figs['roc']})")
    w("")
    w(f"![isolation against false alarms](figures/{figs['iso']})")
    w("")
    if res.river:
        w("river baselines (one point per setting; PageHinkley: lambda with delta = "
          f"{s.ph_delta:g}; ADWIN: delta):")  # fmt: skip
        w("")
        rows = []
        for meth in RIVER:
            g = a[(a["method"] == meth)]
            for v, gg in g.groupby("threshold"):
                sm = summarise(gg).iloc[0]
                rows.append(
                    {
                        "method": meth,
                        "parameter": v,
                        "FA / 1e6": _fa(res, "annealing", meth, "grid", v),
                        "detection": sm["detection_rate"],
                        "delay mean": sm["delay_mean"],
                        "delay p95": sm["delay_p95"],
                    }
                )
        w(_table(pd.DataFrame(rows), {**_FMT, "parameter": "g"}, index=False))
        w("")

    # --- 3. per fault type
    w(f"## 3. Per fault type (annealing plant, threshold {s.threshold:g})")
    w("")
    types = [f"{loc}/{sh}" for loc, sh in annealing_plant(s.sigma_e).fault_types]
    w(
        f"`default`: the default mode at `false_alarms_per_million = {s.default_rate:g}` "
        "(cov = coverage); the others at threshold "
        f"{s.threshold:g}.  Side by side with paired tests: section 7."
    )
    w("")
    for meth in (DEFAULT, *DIAG_METHODS):
        g = d[d["method"] == meth]
        tab = pd.DataFrame(index=types)
        for snr in s.snrs:
            gs = g[g["snr"] == snr].groupby("type")
            tab[f"det@{snr:g}"] = gs["detected"].mean()
        for snr in s.snrs:
            gs = g[g["snr"] == snr].groupby("type")
            tab[f"iso@{snr:g}"] = gs["isolated"].mean()
        if meth == DEFAULT:
            for snr in s.snrs:
                gs = g[g["snr"] == snr].groupby("type")
                tab[f"cov@{snr:g}"] = gs["covered"].mean()
        sm = _metrics(g, ["type"], extra=meth == DEFAULT)
        cols = ["delay mean", "delay p95", "type right", "|onset err|", "mag err (median)"]
        if meth == DEFAULT:
            cols += ["set size", "mag err final"]
        for col in cols:
            tab[col] = sm[col]
        tab.index.name = "fault type"
        w(f"`{meth}`:")
        w("")
        w(_table(tab, {**_FMT, **{c: ".2f" for c in tab.columns if "@" in c}}))
        w("")

    # --- 4. isolability
    w("## 4. Isolability of the annealing plant and the confusion matrix")
    w("")
    rho = res.isolability
    w(
        "`arxfdi.isolability`: rho_ij = max over onset shifts s = -m..m of the normalised "
        "correlation between the window pattern of fault i (onset shifted by s) and the "
        "window signature of j, from the true theta.  rho near 1 means the window cannot "
        "tell the two apart (noise-free t_j^2 = (n-1) rho^2 / (1 - rho^2))."
    )
    w("")
    pairs = indistinguishable_pairs(rho, 0.97)
    w("Pairs with rho >= 0.97:")
    w("")
    w(_table(pairs, {"rho_ab": ".4f", "rho_ba": ".4f", "rho": ".4f"}, index=False))
    w("")
    w("Isolability classes at rho >= 0.99 (faults the subsystem cannot tell apart):")
    w("")
    for c in isolability_classes(rho, 0.99):
        w(f"* {{{', '.join(c)}}}")
    w("")
    w(f"![isolability and confusion](figures/{figs['matrix']})")
    w("")
    short = {lab: lab.replace("/outlier", "/o").replace("/step", "/s").replace("/drift", "/d")
             for lab in rho.index}  # fmt: skip
    w("<details><summary>The isolability matrix rho_ij (rows: true fault i; o = outlier, "
      "s = step, d = drift)</summary>")  # fmt: skip
    w("")
    w(_table(rho.rename(index=short, columns=short).rename_axis("true i"),
             {c: ".2f" for c in short.values()}))  # fmt: skip
    w("")
    w("</details>")
    w("")
    conf_all = confusion_matrix(d[d["method"] == "paper"], types)
    w("<details><summary>The confusion matrix of the paper's procedure (threshold "
      f"{s.threshold:g}, all SNR; rows: true type, shares of its scenarios)</summary>")  # fmt: skip
    w("")
    w(_table(conf_all.rename(index=short, columns=short).rename_axis("true type"),
             {c: ".2f" for c in [*short.values(), MISSED]}))  # fmt: skip
    w("")
    w("</details>")
    w("")
    paper = d[d["method"] == "paper"]
    conf = confusion_matrix(paper, types)
    wrong = []
    for t in types:
        for col in conf.columns:
            v = conf.loc[t, col]
            if col != t and col != MISSED and v > 0:
                wrong.append((t, col, v, rho.loc[t, col] if col in rho.columns else math.nan))
    wrong.sort(key=lambda x: -x[2])
    w("Most frequent wrong isolations of the paper's procedure (threshold "
      f"{s.threshold:g}, all SNR), with the isolability of the pair:")  # fmt: skip
    w("")
    w(_table(pd.DataFrame(wrong[:15], columns=["true", "diagnosed", "share", "rho"]),
             {"share": ".3f", "rho": ".3f"}, index=False))  # fmt: skip
    w("")
    classes = isolability_classes(rho, 0.99)
    cls_of = {lab: k for k, c in enumerate(classes) for lab in c}
    rows = []
    for meth in DIAGNOSERS:
        g = d[d["method"] == meth]
        same = [
            (dg == tt) or (dg in cls_of and cls_of.get(tt) == cls_of[dg])
            for tt, dg in zip(g["type"], g["diagnosed"], strict=True)
        ]
        rows.append(
            {
                "method": meth,
                "type right": g["type_right"].mean(),
                "type right up to class": float(np.mean(same)),
            }
        )
    w("Isolation up to the isolability classes (a diagnosis inside the true fault's class "
      "counts as right):")  # fmt: skip
    w("")
    w(_table(pd.DataFrame(rows), index=False))
    w("")

    # --- 5. random plants
    w(f"## 5. Random stable MISO plants (threshold {s.threshold:g})")
    w("")
    if len(r):
        rd = r[r["setting"] == "default"]
        w("Pooled over plants; fault type = location kind / shape:")
        w("")
        w(_table(_metrics(rd, ["method", "snr"], extra=True).reindex(list(DIAGNOSERS), level=0),
                 {**_FMT, "snr": "g"}))  # fmt: skip
        w("")
        for meth in ("paper", DEFAULT):
            w(f"`{meth}` by location kind and shape:")
            w("")
            w(_table(_metrics(rd[rd["method"] == meth], ["kind"], extra=meth == DEFAULT), _FMT))
            w("")
        fa = res.false_alarms
        fr = fa[(fa["plant"] != "annealing") & (fa["setting"] == "default")]
        if len(fr):
            piv = fr.pivot(index="plant", columns="method", values="rate")
            w("False alarms per 10^6 samples at the default threshold, per random plant:")
            w("")
            w(_table(piv[list(DIAGNOSERS)], {m_: ".1f" for m_ in DIAGNOSERS}))
            w("")
            dd = fr[fr["method"] == DEFAULT]
            pp = fr[fr["method"] == "paper"]
            rate_d = 1e6 * dd["alarms"].sum() / dd["monitored"].sum()
            w(f"Pooled: the default mode {dd['alarms'].sum()} first reports in "
              f"{dd['monitored'].sum():,} samples ({rate_d:.2f} "
              f"per 10^6); the paper mode {pp['alarms'].sum()} alarms in "
              f"{pp['monitored'].sum():,} monitored samples "
              f"({1e6 * pp['alarms'].sum() / pp['monitored'].sum():.1f} per 10^6).")  # fmt: skip
            w("")
        _write_isolable(res, rd, w)
        w("Isolability per random plant (pairs with rho >= 0.99 and their classes):")
        w("")
        w(_table(res.random_isolability, index=False))
        w("")
    else:
        w("No random plants in this run.")
        w("")

    # --- 6. calibration
    w("## 6. Threshold calibration")
    w("")
    w(
        "`arxfdi calibrate DATA --config CONFIG.toml --false-alarms-per-million X` runs the "
        "configured diagnoser once on fault-free training data, records max_i |t_i(c)| per "
        "window centre and chooses the smallest threshold whose replayed alarm count "
        "(the decision of section 3.3 re-applied offline) is at most X per 10^6 samples "
        "(the paper's 'adaptive thresholds ... on training periods without faults', "
        "section 5).  An alarm at t_D blocks the 2m + 1 centres t_D .. t_D + 2m, and "
        "neighbouring windows share 2m of their 2m + 1 residuals, so exceedances of the "
        "threshold come in clusters: alarms per 10^6 ~= (exceeding centres per 10^6) / "
        "(cluster factor), and never more than 10^6 / (2m + 1) = "
        f"{1e6 / (2 * s.half_window + 1):,.0f}."
    )
    w("")
    w(
        "The `default` rows are not calibrated: the default mode ran with "
        "`false_alarms_per_million` = the target (its threshold follows from that, "
        "`threshold`: the one in force at the end of the first stream), and train / test are "
        "its measured rates on the even / odd streams.  (`arxfdi calibrate` on a default-mode "
        "configuration bisects over full runs instead: its decision cannot be replayed from "
        "a trace.)"
    )
    w("")
    w(_table(cal.set_index("method"), {
        "target": "g", "threshold": ".3f", "train_rate": ".1f", "test_rate": ".1f",
        "train_exceedance": ".1f", "cluster_factor": ".2f", "train_samples": "d",
        "test_samples": "d",
    }))  # fmt: skip
    w("")
    w(f"![calibration curve](figures/{figs['cal']})")
    w("")
    _write_paired(res, w)
    w("## Reproduce")
    w("")
    w(f"`{command}` (about {res.runtime_s / 60:.1f} minutes here), or `make bench`, which "
      "first installs the optional river baselines (`pip install -e '.[river]'`; without "
      "them their rows say *not run*).  The quick variant "
      "`arxfdi bench quality --quick` runs in CI as `tests/test_bench_quality.py`.")  # fmt: skip
    w("")
    path = out_dir / "benchmarks.md"
    path.write_text("\n".join(L), encoding="utf-8")
    (out_dir / "figures" / "benchmarks-headline.json").write_text(
        json.dumps({"settings": s.name, **res.headline()}, indent=2) + "\n", encoding="utf-8"
    )
    return path


def bench_quality(out: str | Path | None, *, quick: bool, workers: int | None, progress=None):
    """The ``arxfdi bench quality`` command: run and write the page; returns its path."""
    s = QUICK if quick else FULL
    if workers is not None:
        if workers < 1:
            raise ArxfdiError(f"--workers {workers} must be >= 1")
        s = replace(s, workers=workers)
    if out is None:
        out = Path("out/benchmarks-quick") if quick else Path("docs")
    res = run_quality(s, progress=progress)
    cmd = "arxfdi bench quality" + (" --quick" if quick else "")
    return write_page(res, out, command=cmd), res
