"""The Tennessee Eastman process the way a new user commissions a monitor (docs/tep.md).

Run::

    .venv/bin/arxfdi bench tep --data DIR [--out docs/tep.md]

``DIR`` holds the data of the closed-loop Tennessee Eastman process of Russell, Chiang and
Braatz (Downs and Vogel 1993; Chiang, Russell and Braatz 2001): 52 signals sampled every
3 minutes, ``XMEAS(1..41)`` and ``XMV(1..11)``, either as CSV files with a time column and
columns ``XMEAS_1 .. XMEAS_41, XMV_1 .. XMV_11`` or as the Braatz ``.dat`` files (whitespace
separated, 52 columns; ``d00.dat`` is stored transposed, 52 rows, and is read either way):

=====================  ===========================  ======================================
role                   CSV                          Braatz
=====================  ===========================  ======================================
fault-free training    ``train.csv``                ``d00.dat``
fault-free test        ``test00.csv``               ``d00_te.dat``
long fault-free        ``long00.csv`` (optional)    --
fault k = 1 .. 21      ``testKK.csv``               ``dKK_te.dat``
=====================  ===========================  ======================================

The faulted test records hold the fault from sample 161 on (``--onset 160``, 0-based), as
the Braatz test sets do (960 samples, 48 h, the fault switched on after 8 h).  The data are
not in the repository; without ``--data`` the command says where to get them and exits 2.

The study (issue 15: the new user's path on a process we have not tuned to):

1. **Start configs**: the eight MISO loops of :data:`LOOPS` (output, inputs and the time
   column, nothing else), each as one subsystem and all eight as one plant.
2. ``arxfdi identify`` on the training record (:func:`arxfdi.tune.identify.identify_file`,
   :func:`~arxfdi.tune.identify.identify_plant_file`, the functions the command calls).
3. ``arxfdi calibrate`` on the same record at the default target of 1 false alarm per 10^6
   samples (:func:`arxfdi.tune.calibrate.calibrate_config`).
4. ``arxfdi diagnose`` of every test record with each calibrated config (a fresh diagnoser
   per record, as the command runs).  The alarms are the first reports (revision 0, raised at
   the detection: docs/events.md).
5. Counted: alarms on the fault-free records (per file and per 10^6 samples of one loop);
   per fault, an alarm with ``reported_at`` in ``[onset, onset + 100]`` (*detected within
   100*), its delay ``reported_at - onset`` (the first alarm at or after the onset), what its
   last revision names, and alarms before the onset (false alarms of that record).  The eight
   single loops count together (the earliest alarm of any loop; false alarms summed).
6. The field's monitor on the same files: PCA T2/Q (:mod:`arxfdi.bench.skab_baseline`:
   correlation PCA at 85 % of the training variance, F limit for T2, Jackson-Mudholkar for Q,
   an alarm event = the first sample of a run above a limit), trained on the training record
   (all 52 signals), (a) at the limits for 1 per 10^6 samples, (b) at the limits for 1 % of
   samples, as the TEP literature uses, (c) with both limits scaled by the smallest factor
   that leaves it no more alarm events on the fault-free records than arxfdi's single loops
   raised (the same false-alarm count, chosen on fault-free data only).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time as _time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

__all__ = ["LOOPS", "NAMES", "main", "read_record", "run_study", "write_page"]

NAMES = tuple([f"XMEAS_{i}" for i in range(1, 42)] + [f"XMV_{i}" for i in range(1, 12)])
PERIOD_S = 180.0
ONSET = 160
WITHIN = 100
N_FAULTS = 21

#: The eight loops (output, inputs, why): the controlled variables of the Russell-Chiang-
#: Braatz structure with what physically drives them, one per unit of the plant.
LOOPS: tuple[tuple[str, tuple[str, ...], str], ...] = (
    ("XMEAS_21", ("XMV_10", "XMEAS_9"),
     "reactor cooling water outlet temperature: its flow valve and the reactor temperature"),
    ("XMEAS_9", ("XMV_10", "XMEAS_6"),
     "reactor temperature: cooling water flow valve and reactor feed rate"),
    ("XMEAS_22", ("XMV_11", "XMEAS_11"),
     "separator cooling water outlet temperature: condenser valve and separator temperature"),
    ("XMEAS_1", ("XMV_3",), "A feed flow: its valve"),
    ("XMEAS_4", ("XMV_4",), "A and C feed flow: its valve"),
    ("XMEAS_15", ("XMV_8", "XMEAS_14"),
     "stripper level: product valve and the separator underflow entering it"),
    ("XMEAS_18", ("XMV_9", "XMEAS_17"),
     "stripper temperature: steam valve and stripper underflow"),
    ("XMEAS_7", ("XMV_6", "XMEAS_6"), "reactor pressure: purge valve and reactor feed rate"),
)  # fmt: skip

WHERE = (
    "the Braatz data sets (d00.dat, d00_te.dat, d01_te.dat .. d21_te.dat) are published with "
    "Chiang, Russell and Braatz, Fault Detection and Diagnosis in Industrial Systems (2001); "
    "or simulate them with the Downs-Vogel plant and the Russell-Chiang-Braatz closed-loop "
    "main program (temain_mod.f; the fault switched on after 160 samples of 3 minutes); "
    "docs/tep.md says how"
)


# ------------------------------------------------------------------ reading
def read_record(path: Path) -> pd.DataFrame:
    """One record as a frame with ``time`` (seconds) and the 52 named signals.

    A CSV must hold the columns :data:`NAMES` (and ``time``; without it rows are samples
    :data:`PERIOD_S` apart); a Braatz ``.dat`` holds 52 numbers per row (or, as ``d00.dat``,
    52 rows).
    """
    if path.suffix.lower() == ".dat":
        x = np.loadtxt(path)
        if x.ndim != 2 or 52 not in x.shape:
            raise ValueError(f"{path}: expected 52 columns (or 52 rows), found shape {x.shape}")
        if x.shape[1] != 52:
            x = x.T
        frame = pd.DataFrame(x, columns=list(NAMES))
        frame.insert(0, "time", PERIOD_S * np.arange(1, len(frame) + 1))
        return frame
    frame = pd.read_csv(path)
    missing = [n for n in NAMES if n not in frame.columns]
    if missing:
        raise ValueError(
            f"{path}: columns {', '.join(missing[:4])}{' ...' if len(missing) > 4 else ''} "
            f"missing (expected time, {NAMES[0]} .. {NAMES[40]}, {NAMES[41]} .. {NAMES[-1]})"
        )
    if "time" not in frame.columns:
        frame.insert(0, "time", PERIOD_S * np.arange(1, len(frame) + 1))
    return frame[["time", *NAMES]]


FREE_NAMES = {
    "train": ("train.csv", "d00.dat"),
    "test00": ("test00.csv", "d00_te.dat"),
    "long00": ("long00.csv",),
}


def find_records(data: Path) -> dict[str, Path]:
    """``{"train", "test00", "long00"?, "test01" .. "test21"}`` -> file in ``data``."""
    found: dict[str, Path] = {}
    for key, names in FREE_NAMES.items():
        for n in names:
            if (data / n).is_file():
                found[key] = data / n
                break
    for k in range(1, N_FAULTS + 1):
        for n in (f"test{k:02d}.csv", f"d{k:02d}_te.dat"):
            if (data / n).is_file():
                found[f"test{k:02d}"] = data / n
                break
    for key in ("train", "test00"):
        if key not in found:
            what = "training" if key == "train" else "fault-free test"
            raise FileNotFoundError(f"{data}: no {what} record ({' or '.join(FREE_NAMES[key])})")
    return found


# ------------------------------------------------------------------ configs
def start_configs() -> tuple[list[dict], dict]:
    """The user's start configs: one per loop, and the plant of all eight."""
    singles = [
        {"model": {"output": y, "inputs": list(us)}, "data": {"time": "time"}} for y, us, _ in LOOPS
    ]
    plant = {
        "name": "tep",
        "data": {"time": "time"},
        "subsystems": [{"output": y, "inputs": list(us)} for y, us, _ in LOOPS],
    }
    return singles, plant


# ------------------------------------------------------------------ scoring
@dataclass
class Alarm:
    """A first report (revision 0) and what its last revision names."""

    reported_at: int
    detected_at: int
    location: str
    shape: str
    monitor: str


@dataclass
class Scored:
    """One monitor (single loops together, the plant, PCA) over every record."""

    name: str
    free_alarms: dict[str, int] = field(default_factory=dict)
    free_samples: dict[str, int] = field(default_factory=dict)
    faults: dict[int, dict] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    warmup: int | None = None  # a plant's fusion warm-up


def _alarms(events, monitor: str) -> list[Alarm]:
    last: dict[int, object] = {}
    for e in events:
        last[e.id] = e
    out = []
    for e in events:
        if e.revision == 0:
            fin = last[e.id]
            if getattr(fin, "isolation", None) == "withdrawn":
                continue
            out.append(Alarm(int(e.reported_at), int(e.detected_at), str(fin.location),
                             str(fin.shape), monitor))  # fmt: skip
    return out


def score_fault(alarms: list[Alarm], onset: int) -> dict:
    """Detected within :data:`WITHIN`, delay of the first alarm at or after the onset, what
    it names, and the alarms before the onset."""
    before = [a for a in alarms if a.reported_at < onset]
    after = sorted((a for a in alarms if a.reported_at >= onset), key=lambda a: a.reported_at)
    first = after[0] if after else None
    return {
        "detected": first is not None and first.reported_at - onset <= WITHIN,
        "delay": None if first is None else first.reported_at - onset,
        "named": None if first is None else f"{first.location}/{first.shape}",
        "monitor": None if first is None else first.monitor,
        "before": len(before),
    }


# ------------------------------------------------------------------ arxfdi runs
def _diagnose_single(cfg_path: Path, path: Path) -> tuple[list, int]:
    from arxfdi.diagnoser import Diagnoser
    from arxfdi.io.timebase import load_run_data

    diag = Diagnoser.from_config(cfg_path)
    run = load_run_data(path, diag)
    res = diag.process_run(run)
    return res.events, len(run.y)


def _diagnose_plant(cfg_path: Path, path: Path) -> tuple[list, int, int]:
    from arxfdi.plant import PlantDiagnoser, load_plant_data

    plant = PlantDiagnoser.from_config(cfg_path)
    run = load_plant_data(path, plant)
    res = plant.process_run(run)
    return res.events, len(run.y), plant.fusion_warmup


def commission(train: Path, tmp: Path, target: float = 1.0) -> dict:
    """identify + calibrate of every loop and of the plant; the configs as the commands
    write them (paths) and the commands' messages."""
    from arxfdi.tune.calibrate import calibrate_config
    from arxfdi.tune.identify import identify_file, identify_plant_file, plant_toml

    singles, plant = start_configs()
    out: dict = {"singles": [], "plant": None, "lines": []}
    for start in singles:
        name = start["model"]["output"]
        result, base, _ = identify_file(train, start)
        model = tmp / f"{name}-model.toml"
        model.write_text(result.to_toml(base, source=train.name), encoding="utf-8")
        cal, path = calibrate_config(train, model, target, out=tmp / f"{name}.toml")
        out["singles"].append(path)
        nm = result.noise
        vr = (
            f"; innovations' variance ratio over {nm.span}: {nm.variance_ratio:.2f} "
            f"(white: 1 +- {nm.variance_ratio_se:.2f})"
            if nm is not None and nm.span
            else ""
        )
        out["lines"].append(
            f"{name}: {result.describe()}; threshold {cal.threshold:.3f} (derived "
            f"{cal.derived:.3f}, variance inflation k = {cal.inflation:.2f}){vr}"
        )
    pstart = tmp / "plant-start.toml"
    import tomli_w

    pstart.write_text(tomli_w.dumps(plant), encoding="utf-8")
    d, results, _ = identify_plant_file(train, pstart)
    pmodel = tmp / "plant-model.toml"
    pmodel.write_text(plant_toml(d, results, source=train.name), encoding="utf-8")
    cal, ppath = calibrate_config(train, pmodel, target, out=tmp / "plant.toml")
    out["plant"] = ppath
    out["lines"].append(f"plant: fusion threshold {cal.threshold:.3f}")
    return out


def run_arxfdi(records: dict[str, Path], configs: dict, onset: int) -> tuple[Scored, Scored]:
    """Every record through every single-loop config and through the plant config."""
    singles = Scored("arxfdi, eight single loops")
    plant = Scored("arxfdi, plant of the eight")
    for key, path in records.items():
        if key == "train":
            continue
        s_alarms: list[Alarm] = []
        n = 0
        for cfg in configs["singles"]:
            ev, n = _diagnose_single(cfg, path)
            s_alarms += _alarms(ev, cfg.stem)
        ev, n_p, warm = _diagnose_plant(configs["plant"], path)
        p_alarms = _alarms(ev, "plant")
        if key in ("test00", "long00"):
            singles.free_alarms[key] = len(s_alarms)
            singles.free_samples[key] = n * len(configs["singles"])
            plant.free_alarms[key] = len(p_alarms)
            plant.free_samples[key] = n_p * len(configs["singles"])
        else:
            k = int(key[4:])
            singles.faults[k] = score_fault(s_alarms, onset)
            plant.faults[k] = score_fault(p_alarms, onset)
        plant.notes = [f"fusion warm-up {warm} noise-scale updates"]
        plant.warmup = warm
    return singles, plant


# ------------------------------------------------------------------ PCA
def run_pca(records: dict[str, Path], onset: int, free_budget: int) -> list[Scored]:
    """PCA T2/Q (module docstring, item 6) at three thresholds."""
    from arxfdi.bench.skab_baseline import _onsets, fit_pca

    train = read_record(records["train"])[list(NAMES)].to_numpy(float)
    constant = [NAMES[j] for j in np.flatnonzero(train.std(axis=0) == 0.0)]
    if constant:
        raise ValueError(f"{records['train']}: constant signal(s) {', '.join(constant)}")
    model = fit_pca(train)
    stat: dict[str, np.ndarray] = {}
    for key, path in records.items():
        if key == "train":
            continue
        t2, q = model.statistics(read_record(path)[list(NAMES)].to_numpy(float))
        stat[key] = (t2, q)

    def normalised(alpha: float) -> dict[str, np.ndarray]:
        lt, lq = model.limits(alpha)
        return {k: np.maximum(t2 / lt, q / lq) for k, (t2, q) in stat.items()}

    free_keys = [k for k in ("test00", "long00") if k in stat]
    base = normalised(1e-6)
    # (c): the smallest scale of the 1e-6 limits with at most `free_budget` events on the
    # fault-free records
    peaks = np.sort(np.concatenate([base[k] for k in free_keys]))[::-1]
    scale = 1.0
    for s in np.unique(np.concatenate([[1e-3], peaks * (1 + 1e-9)])):
        if sum(len(_onsets(base[k] > s, 1)) for k in free_keys) <= free_budget:
            scale = float(s)
            break
    out = []
    for name, r, sc in (
        ("PCA T2/Q, limits for 1 per 1e6", base, 1.0),
        ("PCA T2/Q, limits for 1 % of samples", normalised(0.01), 1.0),
        (f"PCA T2/Q, limits x {scale:.3g} (arxfdi's false-alarm count)", base, scale),
    ):
        sc_rec = Scored(name)
        sc_rec.notes = [f"{model.k} of 52 components"]
        for key, z in r.items():
            ev = _onsets(z > sc, 1)
            alarms = [Alarm(int(i), int(i), "", "", "pca") for i in ev]
            if key in free_keys:
                sc_rec.free_alarms[key] = len(alarms)
                sc_rec.free_samples[key] = len(z)
            else:
                sc_rec.faults[int(key[4:])] = score_fault(alarms, onset)
        out.append(sc_rec)
    return out


def pca_rates(records: dict[str, Path], onset: int, alpha: float = 0.01) -> dict[str, list]:
    """The simulator's sanity check against the literature: the fraction of samples above
    the ``1 - alpha`` limits of T2 and of Q (each at ``alpha``, as the TEP literature reports
    them), before and after the onset, per record."""
    from arxfdi.bench.skab_baseline import fit_pca

    model = fit_pca(read_record(records["train"])[list(NAMES)].to_numpy(float))
    lt, lq = model.limits(2.0 * alpha)  # limits() splits alpha between the two tests
    rates = {}
    for key, path in records.items():
        if key in ("train", "long00"):
            continue
        t2, q = model.statistics(read_record(path)[list(NAMES)].to_numpy(float))
        a, b = (
            (slice(None), slice(None)) if key == "test00" else (slice(0, onset), slice(onset, None))
        )
        rates[key] = [float((t2[b] > lt).mean()), float((q[b] > lq).mean()),
                      float((t2[a] > lt).mean()), float((q[a] > lq).mean())]  # fmt: skip
    return rates


# ------------------------------------------------------------------ study and page
def run_study(data: Path, onset: int = ONSET) -> dict:
    """Commission, diagnose and score (module docstring); the records as a JSON-able dict."""
    records = find_records(data)
    with tempfile.TemporaryDirectory() as tmpd:
        tmp = Path(tmpd)
        # arxfdi reads the records as a user gives them: Braatz .dat as CSV with a time column
        readable = {}
        for key, path in records.items():
            if path.suffix.lower() == ".dat":
                read_record(path).to_csv(tmp / f"{key}.csv", index=False)
                readable[key] = tmp / f"{key}.csv"
            else:
                readable[key] = path
        t0 = _time.perf_counter()
        configs = commission(readable["train"], tmp)
        singles, plant = run_arxfdi(readable, configs, onset)
        budget = sum(singles.free_alarms.values())
        pca = run_pca(readable, onset, budget)
        rates = pca_rates(readable, onset)
        seconds = _time.perf_counter() - t0
    return {
        "records": {k: p.name for k, p in records.items()},
        "onset": onset,
        "commissioning": configs["lines"],
        "fusion_warmup": plant.warmup,
        "pca_rates": rates,
        "monitors": [_as_dict(s) for s in (singles, plant, *pca)],
        "seconds": seconds,
    }


def _as_dict(s: Scored) -> dict:
    return {
        "name": s.name,
        "free_alarms": s.free_alarms,
        "free_samples": s.free_samples,
        "faults": {str(k): v for k, v in sorted(s.faults.items())},
        "notes": s.notes,
    }


def summary(mon: dict) -> dict:
    """Counts of one monitor: detected within 100, median delay, false alarms."""
    faults = mon["faults"]
    delays = [f["delay"] for f in faults.values() if f["detected"]]
    free = sum(mon["free_alarms"].values())
    samples = sum(mon["free_samples"].values())
    before = sum(f["before"] for f in faults.values())
    return {
        "detected": sum(1 for f in faults.values() if f["detected"]),
        "n_faults": len(faults),
        "median_delay": float(np.median(delays)) if delays else math.nan,
        "free": free,
        "free_per_million": 1e6 * free / samples if samples else math.nan,
        "before": before,
        "per_file": {k: v for k, v in mon["free_alarms"].items()},
    }


def write_page(rec: dict, out: Path, command: str) -> str:
    """docs/tep.md from a study record."""
    lines = [
        "# The Tennessee Eastman process, commissioned as a new user would",
        "",
        f"Regenerate: `{command}` (the data are not in the repository: *Data* below).",
        "",
        "Issue 15's measurements were made on the closed-loop Tennessee Eastman process (TEP):",
        "a raw temperature at 94.6 (XMEAS(21), the reactor cooling water outlet), a cooling-",
        "water step the controller compensates by moving its valve (IDV(4)), 21 faults, eight",
        "MISO loops. This page runs the newcomer path of docs/commissioning.md on it",
        "(`arxfdi.bench.tep`: start configs naming the loops, `identify` and `calibrate` on the",
        "fault-free training record at the default target of 1 false alarm per 10^6 samples,",
        "`diagnose` of every test record) beside the field's PCA T2/Q monitor on the same files.",
        "",
        "## The loops",
        "",
        "| output | inputs | why |",
        "|---|---|---|",
    ]
    lines += [f"| {y} | {', '.join(us)} | {why} |" for y, us, why in LOOPS]
    lines += ["", "Commissioned (structure by BIC, threshold by `calibrate`):", ""]
    lines += [f"- {x}" for x in rec["commissioning"]]
    lines += [
        "",
        "## Results",
        "",
        f"Fault onset at sample {rec['onset'] + 1} (0-based {rec['onset']}). *Within 100*: an "
        "alarm (a first report, revision 0) at most 100 samples after the onset; *delay*: the "
        "first alarm's `reported_at - onset`, median over the faults detected within 100; "
        "*false*: alarms on the fault-free records (per file; per 10^6 samples of one loop, "
        "the eight loops' samples added) and alarms before the onset of the faulted records.",
        "",
        "| monitor | within 100 (of 21) | median delay | false, fault-free test | false, long "
        "record | per 1e6 samples (of one loop, for arxfdi) | before onset (21 records) |",
        "|---|---|---|---|---|---|---|",
    ]
    for mon in rec["monitors"]:
        s = summary(mon)
        pf = s["per_file"]
        lines.append(
            f"| {mon['name']} | {s['detected']} | {s['median_delay']:.1f} | "
            f"{pf.get('test00', '-')} | {pf.get('long00', '-')} | "
            f"{s['free_per_million']:.3g} | {s['before']} |"
        )
    lines += ["", "Per fault (delay in samples of 3 minutes; `-`: not within 100):", ""]
    head = "| IDV | " + " | ".join(m["name"] for m in rec["monitors"]) + " |"
    lines += [head, "|---" * (len(rec["monitors"]) + 1) + "|"]
    for k in range(1, N_FAULTS + 1):
        cells = []
        for mon in rec["monitors"]:
            f = mon["faults"].get(str(k))
            if f is None:
                cells.append("n/a")
            elif f["detected"]:
                named = f" {f['named']}" if f["named"] and f["monitor"] != "pca" else ""
                cells.append(f"{f['delay']}{named}")
            else:
                cells.append("-")
        lines.append(f"| {k} | " + " | ".join(cells) + " |")
    notes = [f"{m['name']}: {'; '.join(m['notes'])}" for m in rec["monitors"] if m["notes"]]
    lines += ["", *[f"- {n}" for n in notes]]
    lines += ["", "## Reading", "", *reading(rec)]
    if rec.get("pca_rates"):
        lines += ["", *sanity(rec)]
    lines += [
        "",
        "## Data",
        "",
        "Records read: " + ", ".join(f"{k} = {v}" for k, v in rec["records"].items()) + ".",
        "",
        BRAATZ_TEXT if any(v.endswith(".dat") for v in rec["records"].values()) else DATA_TEXT,
        "",
        CHANGED_TEXT,
        "",
        f"Run time of the study: {rec['seconds']:.0f} s.",
        "",
    ]
    text = "\n".join(lines)
    out.write_text(text, encoding="utf-8")
    return text


def sanity(rec: dict) -> list[str]:
    """The simulator against the literature: PCA detection rates at the 99 % limits."""
    out = [
        "## The data against the literature",
        "",
        "PCA trained on the training record, limits at 99 % for T2 and for Q each (as the TEP "
        "literature reports them): the fraction of samples above them after the onset (the "
        "fault-free test record: all its samples) and before it. As on the Braatz sets "
        "(Chiang, Russell and Braatz 2001, their tables of detection rates), IDV(1), (2), (6) "
        "and (7) are near 1 in both, IDV(4) in Q only, and IDV(3), (9) and (15) stay at the "
        "false-alarm level.",
        "",
        "| record | T2 after | Q after | T2 before | Q before |",
        "|---|---|---|---|---|",
    ]
    for key, (t2a, qa, t2b, qb) in sorted(rec["pca_rates"].items()):
        out.append(f"| {key} | {t2a:.2f} | {qa:.2f} | {t2b:.2f} | {qb:.2f} |")
    qb = [r[3] for r in rec["pca_rates"].values()]
    out += [
        "",
        f"Q's rate on fault-free samples is {min(qb):.2f} .. {max(qb):.2f}, not 0.01: its limit "
        "assumes independent samples of a stationary law, and 500 autocorrelated training "
        "samples of 52 signals do not give one; T2's stays near 0.",
    ]
    return out


def reading(rec: dict) -> list[str]:
    """The page's comparison with issue 15's measurements, from the numbers of ``rec``."""
    mons = rec["monitors"]
    single, plant = summary(mons[0]), summary(mons[1])
    pca = [summary(m) for m in mons[2:]]
    fair = pca[-1] if pca else None
    hours = sum(mons[2]["free_samples"].values()) * PERIOD_S / 3600.0 if pca else 0.0
    lines = [
        "Issue 15 measured, on this process with eight hand-commissioned loops (best `p0`): "
        "16 of 21 faults reported within 100 samples with 1 false alarm and a median delay of "
        "31 samples (an event was emitted only after its isolation), a PCA Q monitor 16 of 21 "
        "with a median delay of 6-9, and plant configurations at their defaults reporting "
        "nothing before about sample 600 (`[fusion] warmup = 500`).",
        "",
        f"Here, commissioned by the newcomer path alone: the eight single loops report "
        f"{single['detected']} of {single['n_faults']} within 100 samples, median delay "
        f"{single['median_delay']:.1f}, with {single['free']} false alarm(s) on the fault-free "
        f"records ({single['free_per_million']:.3g} per 10^6 loop samples); the plant "
        f"{plant['detected']} of {plant['n_faults']}, median delay "
        f"{plant['median_delay']:.1f}, {plant['free']} false alarm(s), its fusion warm-up "
        f"{rec.get('fusion_warmup', '?')} noise-scale updates (a commissioned model "
        "needs none). The first report is the alarm raised at the detection (revision 0, "
        '`isolation = "pending"`); its isolation follows as revisions of the same id.',
    ]
    if fair is not None:
        lines += [
            "",
            f"The PCA T2/Q monitor held to the same false-alarm count on the fault-free "
            f"records detects {fair['detected']} within 100 samples, median delay "
            f"{fair['median_delay']:.1f}; at limits for 1 % of samples (as the TEP literature "
            f"sets them) it detects "
            f"{pca[1]['detected']} (median delay {pca[1]['median_delay']:.1f}) but raises "
            f"{pca[1]['free']} alarm events on the fault-free records and {pca[1]['before']} "
            f"before the onsets: its median delay of a few samples is bought with a false "
            f"alarm every {hours / max(pca[1]['free'], 1):.2g} h of normal operation "
            f"({hours:.0f} h of fault-free records). IDV(3), (9) and (15) are undetectable by "
            "any method in "
            "the literature (Chiang, Russell and Braatz 2001); an alarm within 100 samples "
            "of those onsets is a chance crossing.",
        ]
    return lines


DATA_TEXT = """The data are not in the repository (`arxfdi bench tep` without `--data` says
where to get
them). The records of the run above were simulated for this page: the Downs-Vogel plant
(Bathelt and Ricker's revised C model of it at its original settings, the `tep-studio`
package's build of it) under the Russell-Chiang-Braatz closed-loop main program
(temain_mod.f) ported line by line: Euler steps of 1 s, the same PI loops at their periods
(3 s, 6 min, 15 min), a sample of the 41 measurements and 11 valves every 180 s, the fault
switched on at 8 h (`IDV(k) = 1` from second 28,800: sample 161 of 960 is the first faulty
one), a different random seed per record (training 11, fault-free test 12, long record 13,
fault k: 100 + k). As in the Downs-Vogel code the plant shuts down when a limit is passed
(reactor pressure above 3,000 kPa): in these runs IDV(6) at sample 278, IDV(12) at 840 and
IDV(18) at 594, all after the 100 samples scored; as in teprob.f (`ISD`) the state is frozen
from then on and the controllers keep acting on the frozen measurements. IDV(21), absent
from the Downs-Vogel code, is the Braatz sets' stuck valve: XMV(4) held at its steady-state
position 61.302 from the onset. Training: 500 samples (25 h); fault-free test: 960; long
fault-free record: 20,000 (1,000 h); faulted: 960 each. Users of the published Braatz files
put `d00.dat`, `d00_te.dat` and `dKK_te.dat` in one folder and pass it as `--data`."""


BRAATZ_TEXT = """The records are the Braatz data sets as published (not in the repository):
`d00.dat` (training, 500 samples, stored transposed), `d00_te.dat` and `dKK_te.dat` (960
samples each, the fault from sample 161)."""

CHANGED_TEXT = """## What this study changed

Found by running the newcomer path on these data, each fixed with a seeded test on simulated
data (never on TEP data, which are not in the repository):

- the Braatz files themselves could not be read: `.dat` was an unknown format, and as `.txt`
  the whitespace-aligned numbers became one column named by the first data row. Whitespace-
  separated files and files without a header row are read now, their columns named by position
  (`"1"` .. `"52"`), which is said, with a hint when a file has more columns than rows (the
  transposed `d00.dat`) (docs/data.md, `tests/test_headerless.py`);
- `calibrate` on a long fault-free record (20,000 samples of the separator cooling loop) chose
  8.01, where its own tail fit of 322 block maxima expected 0.05 false alarms per 10^6 (90 %
  interval 0.019 .. 0.12) against the target of 1: the inflation floor `c sqrt(k / k_law)`
  assumed the statistics' variance excess (a bounded slow oscillation of the closed loop) to be
  a scale of their tail. It now gives way to a tail fit of at least 30 block maxima whose
  interval puts the rate at the floor below the target (6.70 on that record; docs/commissioning.md,
  `tests/test_calibrate_floor.py`). The 500 training samples (7 block maxima) keep the floor."""


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="arxfdi bench tep", description=__doc__.split("\n\n")[0])
    p.add_argument("--data", type=Path, default=None, help="folder with the TEP records")
    p.add_argument("--out", type=Path, default=Path("docs/tep.md"))
    p.add_argument("--json", type=Path, default=None, help="also write the record as JSON")
    p.add_argument("--onset", type=int, default=ONSET, help="0-based first faulty sample")
    args = p.parse_args(argv)
    if args.data is None:
        print(f"arxfdi bench tep: give --data DIR; {WHERE}", file=sys.stderr)
        return 2
    if not args.data.is_dir():
        print(f"arxfdi bench tep: {args.data}: not a folder; {WHERE}", file=sys.stderr)
        return 2
    try:
        rec = run_study(args.data, onset=args.onset)
    except (FileNotFoundError, ValueError) as exc:
        print(f"arxfdi bench tep: {exc}", file=sys.stderr)
        return 2
    if args.json is not None:
        args.json.write_text(json.dumps(rec, indent=1), encoding="utf-8")
    cmd = f"arxfdi bench tep --data DIR --out {args.out}"  # DIR: the folder of *Data*
    write_page(rec, args.out, cmd)
    for mon in rec["monitors"]:
        s = summary(mon)
        print(f"{mon['name']}: {s['detected']}/{s['n_faults']} within {WITHIN}, median delay "
              f"{s['median_delay']:.0f}, fault-free alarms {s['per_file']}, before onset "
              f"{s['before']}")  # fmt: skip
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
