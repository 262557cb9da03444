"""The real-data study the way a new user commissions a monitor (issue 15): a section of
``docs/real-data.md`` (``arxfdi bench real-data``).

For each DaISy data set (and SKAB) the first half of the raw file is the only thing the user
has; the second half is new data, never seen while commissioning:

1. **Start config**: the example config's ``[model]`` (names and the starting orders of the
   search) and ``[data]`` only; everything else at its default (default detection mode,
   1 false alarm per 10^6 samples, derived warm-up).
2. ``arxfdi identify`` on the first half (:func:`arxfdi.tune.identify.identify_file`, the
   function the command calls): structure by BIC, operating point (``[model] offsets``),
   ``theta``, its covariance as ``[identification] p0``, the noise model as ``[noise]``.
3. ``arxfdi calibrate`` on the first half (:func:`arxfdi.tune.calibrate.calibrate_config`):
   at the default target 1 per 10^6 and at 1000 per 10^6.
4. ``arxfdi diagnose`` on the raw second half with each config (a fresh diagnoser: the
   commissioned model needs no warm-up): first reports (revision 0) are the alarms.
5. Faults at SNR 10 (``omega = SNR sigma_e / ||h_i(0..m)||`` with the diagnoser's ``theta`` at
   the onset, as in the rest of the page) injected into the raw second half at the onsets of
   the paper-mode study, every shape at every location, with the calibrated default-target
   config and with the config as ``identify`` writes it; each trial continues the diagnoser
   from its state at the onset for ``6m + 2`` samples.  *Detected*: a first report with
   ``detected_at`` in ``[d - m, d + 2m]`` whose isolation did not withdraw it; *type right*:
   the last revision of that fault names the true location and shape; *delay*: its first
   report's ``reported_at - d`` (the alarm, raised at the detection: issue 15).
6. Winding: alarms outside rows 1300-1420 (a real disturbance, docs/real-data.md) and the
   number of faults (ids) reported inside them.
7. Winding, why faults at SNR 10 are missed (:func:`outlier_levels`, :func:`law_null_check`):
   per fault type; for each outlier signature the statistic an outlier at SNR 10 makes
   without noise (``omega ||h_w|| / s = SNR sigma_e / s`` in robust scales of the residual),
   the level the fitted law needs at the target (``threshold x f_i``, ``f_i`` the tail factor
   of :mod:`arxfdi.engine.noise`) and the largest the training half's normal noise reached;
   and the derived threshold's false alarms on 10^6 samples drawn from the fitted law itself
   (inputs: the training half's, repeated).
8. The variance test (docs/stochastic.md) for bursts of raised noise (:func:`variance_runs`):
   ``[faults] shapes`` + ``"variance"`` on the calibrated config, ``[stochastic] commission`` =
   the training rows less ``10 m`` (the test commissions on the first samples it sees, so the
   diagnoser runs from the training half on into the test half, as a monitor commissioned on
   that history would; alarms are counted on the test half only), once with the default
   design ratios (increases and decreases) and once with the increases only
   (``[stochastic.variance] ratios`` = those above 1: a burst of raised noise).
9. SKAB: identify and calibrate on the first half of ``anomaly-free.csv``; each labelled file's
   operating point differs (flow about 125 L/min anomaly-free, about 32 in valve1), so its
   ``[model] offsets`` are set to the means of its leading normal part (rows before the first
   ``anomaly = 1``, as the rest of the page centres it); false alarms per hour of normal
   operation, files detected.
10. SKAB as a plant of MISO subsystems (:func:`newuser_skab_plant`).
"""

from __future__ import annotations

import copy
import math
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

from arxfdi.bench.scenarios import Plant, magnitude_for_snr
from arxfdi.diagnoser import Diagnoser
from arxfdi.io.config import config_to_toml, load_config
from arxfdi.io.data import read_table
from arxfdi.io.timebase import load_run_data
from arxfdi.model.faults import inject_fault
from arxfdi.tune.calibrate import calibrate_config
from arxfdi.tune.identify import identify_file
from arxfdi.tune.tail import poisson_interval

__all__ = ["newuser_daisy", "newuser_section", "newuser_skab", "newuser_skab_plant"]

TARGETS = (1.0, 1000.0)
SHAPES = ("outlier", "step", "drift")
WINDING_DISTURBANCE = (1300, 1420)


def _start_config(example: Path) -> dict:
    """What a new user writes: the names (``[model]``) and the time column (``[data]``)."""
    raw = load_config(example).to_dict()
    start = {"model": raw["model"]}
    if "data" in raw:
        start["data"] = raw["data"]
    return start


def _commission(train: Path, start: dict, tmp: Path) -> dict:
    """identify + calibrate (both targets) on ``train``; the configs as the commands write them."""
    result, base, _ = identify_file(train, start)
    model = tmp / "model.toml"
    model.write_text(result.to_toml(base, source=train.name), encoding="utf-8")
    out = {"selection": result, "model": load_config(model), "calibrations": {}}
    for target in TARGETS:
        cal, path = calibrate_config(train, model, target, out=tmp / f"cal-{target:g}.toml")
        out["calibrations"][target] = (cal, load_config(path))
    return out


def _first_reports(events) -> list:
    """The alarms: first reports (revision 0; the default mode's is raised at the detection,
    ``isolation = "pending"``, docs/events.md)."""
    return [e for e in events if e.revision == 0]


def _withdrawn(events) -> set[int]:
    """Ids whose isolation withdrew their alarm (a chance crossing, nothing accommodated)."""
    return {e.id for e in events if e.isolation == "withdrawn"}


def _trials(cfg, y, u, onsets, sigma_e: float, snr: float = 10.0) -> pd.DataFrame:
    """Faults at ``snr`` injected into the test half ``(y, u)`` (raw) at ``onsets`` (module)."""
    diag = Diagnoser(cfg)
    s = diag.structure
    m = diag.m
    H = 6 * m + 2
    y0, u0 = cfg.model.offset_vector()
    rows, pos, sign = [], 0, 1.0
    for d in onsets:
        diag.process(y[pos:d], u[pos:d], trace=False)
        pos = int(d)
        snap = copy.deepcopy(diag)
        plant = Plant("real", 0, s, snap.theta, sigma_e, ())
        for loc in [s.output, *s.input_names]:
            for shape in SHAPES:
                omega = sign * magnitude_for_snr(plant, loc, shape, snr, m)
                sign = -sign
                yf, uf = inject_fault(
                    s, y[: d + H] - y0, u[: d + H] - np.asarray(u0), location=loc,
                    shape=shape, onset=int(d), omega=omega,
                )  # fmt: skip
                r = copy.deepcopy(snap).process(yf[d:] + y0, uf[d:] + np.asarray(u0), trace=False)
                evs = r.events
                first = [e for e in _first_reports(evs) if d - m <= e.detected_at <= d + 2 * m]
                # an alarm whose isolation withdrew it did not find the fault (docs/events.md)
                first = [e for e in first if e.id not in _withdrawn(evs)]
                row = {"type": f"{loc}/{shape}", "shape": shape, "detected": bool(first)}
                if first:
                    last = [e for e in evs if e.id == first[0].id][-1]
                    row["type_right"] = last.location == loc and last.shape == shape
                    row["delay"] = float(first[0].reported_at - d)
                else:
                    row["type_right"] = False
                    row["delay"] = math.nan
                rows.append(row)
    return pd.DataFrame(rows)


def newuser_daisy(spec, root: Path, examples: Path, onsets) -> dict:
    """The new user's path on one DaISy data set (module docstring); ``onsets`` are rows."""
    path = root / spec.folder / spec.file
    frame = read_table(path)
    n = len(frame)
    n_est = n // 2
    with tempfile.TemporaryDirectory() as tmpd:
        tmp = Path(tmpd)
        train, test = tmp / "train.csv", tmp / "test.csv"
        frame.iloc[:n_est].to_csv(train, index=False)
        frame.iloc[n_est:].reset_index(drop=True).to_csv(test, index=False)
        com = _commission(train, _start_config(examples / f"{spec.config}.toml"), tmp)
        configs = {"identified (derived, 1 per 1e6)": com["model"]}
        for target, (_, cfg) in com["calibrations"].items():
            configs[f"calibrated, {target:g} per 1e6"] = cfg
        fa = {}
        for label, cfg in configs.items():
            diag = Diagnoser(cfg)
            run = load_run_data(test, diag)
            ev = _first_reports(diag.process_run(run).events)
            rec = {"n": len([e for e in ev]), "threshold": diag.detection_threshold}
            if spec.key == "winding":
                a, b = (r - n_est for r in WINDING_DISTURBANCE)
                rec["outside"] = sum(1 for e in ev if not a <= e.detected_at <= b)
                rec["inside_ids"] = len({e.id for e in ev if a <= e.detected_at <= b})
            fa[label] = rec
        ds = [int(d) - n_est for d in onsets]
        trials = {}
        for label in ("calibrated, 1 per 1e6", "identified (derived, 1 per 1e6)"):
            cfg = configs[label]
            run = load_run_data(test, Diagnoser(cfg))
            trials[label] = _trials(cfg, run.y, run.u, ds, com["selection"].sigma_e)
        cal_cfg = configs["calibrated, 1 per 1e6"]
        variance = variance_runs(cal_cfg, train, test, winding=spec.key == "winding")
        extra = {}
        if spec.key == "winding":
            extra["levels"] = outlier_levels(
                {"derived": com["model"], "calibrated": cal_cfg}, train, com["selection"].sigma_e
            )
            extra["steps"] = step_levels(
                {"derived": com["model"], "calibrated": cal_cfg},
                *_arrays(test, Diagnoser(com["model"])),
                ds,
                com["selection"].sigma_e,
            )
            extra["null"] = law_null_check(com["model"], train)
            extra["spikes"] = residual_spikes(com["model"], path)
            extra["variance_context"] = variance_context(
                com["model"], path, variance["variance test, default ratios"], n_est
            )
    return {"spec": spec, "n_test": n - n_est, **com, "fa": fa, "trials": trials,
            "variance": variance, **extra}  # fmt: skip


def _arrays(path: Path, diag: Diagnoser) -> tuple[np.ndarray, np.ndarray]:
    run = load_run_data(path, diag)
    return run.y, run.u


def variance_runs(cfg, train: Path, test: Path, *, winding: bool = False) -> dict:
    """The variance test beside ``cfg`` (module docstring, item 8): ``{label: record}`` with
    the first reports on the test half (``n``; for the winding ``outside`` rows 1300-1420 and
    ``inside_ids``, by the detection's row) and their ``(detection row, onset row, location,
    shape, magnitude)`` (rows of the test half)."""
    from arxfdi.engine.variance import default_ratios

    out = {}
    for label, ratios in (
        ("variance test, default ratios", None),
        ("variance test, increases only", [k for k in default_ratios() if k > 1.0]),
    ):
        d = cfg.to_dict()
        d["faults"]["shapes"] = [*d["faults"]["shapes"], "variance"]
        diag0 = Diagnoser(cfg)
        yt, ut = _arrays(train, diag0)
        d["stochastic"] = {"commission": int(yt.size - 10 * diag0.m)}
        if ratios is not None:
            d["stochastic"]["variance"] = {"ratios": ratios}
        diag = Diagnoser(load_config(d))
        diag.process(yt, ut, trace=False)
        y, u = _arrays(test, diag)
        res = diag.process(y, u, trace=False)
        ev = [e for e in _first_reports(res.events)]
        rows = [(e.detected_at - yt.size, e.occurred_at - yt.size, e.location, e.shape,
                 float(e.magnitude)) for e in ev]  # fmt: skip
        rec = {"n": len(ev), "events": rows, "n_test": int(y.size)}
        if winding:
            n_est = yt.size
            a, b = (r - n_est for r in WINDING_DISTURBANCE)
            rec["outside"] = sum(1 for r in rows if not a <= r[0] <= b)
            rec["inside_ids"] = len({e.id for e, r in zip(ev, rows, strict=True) if a <= r[0] <= b})
        out[label] = rec
    return out


def outlier_levels(configs: dict, train: Path, sigma_e: float, snr: float = 10.0) -> list[dict]:
    """Per location (module docstring, item 7): ``injected`` (the noiseless statistic of an
    outlier at ``snr``), ``level:<label>`` (threshold x tail factor of the outlier's statistic
    for each config of ``configs``), ``normal`` (the largest the training half reached)."""
    from arxfdi.engine.default import noise_setup, persistent_signatures, residual_statistics
    from arxfdi.tune.calibrate import NO_ALARM, _with_detection

    base = next(iter(configs.values()))
    quiet = Diagnoser(_with_detection(base, threshold=NO_ALARM))
    y, u = _arrays(train, quiet)
    tr = quiet.process(y, u, trace=True).trace
    spec, law, s = quiet.spec, quiet.noise_law, float(quiet.noise_scale)
    rate = float(base.detection.false_alarms_per_million)
    n_stats = spec.bank.size + int(persistent_signatures(spec).sum())
    _, cw, f_s, *_ = noise_setup(spec, law, rate, n_stats)
    stats_ = residual_statistics(spec, law, quiet.theta, tr["z"].to_numpy(), s, rate)
    shapes = [sh.name for sh in spec.bank.shapes]
    H = spec.bank.matrix(spec.structure, quiet.theta, spec.m + 1)
    rows = []
    for li, loc in enumerate(spec.bank.locations):
        if "outlier" not in shapes:
            break
        i = li * len(shapes) + shapes.index("outlier")  # the bank's index (model.faults)
        h = H[i]
        hw = np.convolve(h, cw)[: h.size]
        omega = snr * sigma_e / float(np.linalg.norm(h))
        g = next(gg for j, L, gg in stats_ if j == i and L == spec.m + 1)
        row = {
            "location": loc,
            "injected": omega * float(np.linalg.norm(hw)) / s,
            "normal": float(np.nanmax(np.abs(g))) * float(f_s[i]),
            "factor": float(f_s[i]),
        }
        for label, cfg in configs.items():
            row[f"level:{label}"] = Diagnoser(cfg).detection_threshold * float(f_s[i])
        rows.append(row)
    return rows


def step_levels(configs: dict, y, u, onsets, sigma_e: float, snr: float = 10.0) -> list[dict]:
    """Per input/output location, why steps at ``snr`` are missed (module docstring, item 7):
    the step of :func:`_trials` injected at every onset into the raw test half ``(y, u)``, the
    engine run on with detection disabled from the same state, and the default mode's
    statistics recomputed from its residuals (:func:`arxfdi.engine.default.residual_statistics`:
    whitened, divided by the tail factors, raw or winsorised, *before* the parameter-
    uncertainty factor ``kappa``).  Without noise, the step signature's statistics over
    ``L = m + 1`` and ``3m + 1`` samples are ``raw = |omega| ||h_w(0..L-1)|| / (s f_L)`` and
    ``winsorised = sum_k h_w(k) clip(|omega| h_w(k) / s, +-b) / (||h_w(0..L-1)|| f^r_L)``
    (:mod:`arxfdi.engine.noise`; ``b`` the clipping level in scales): ``raw`` and
    ``winsorised`` are the largest of each over both spans; ``reached`` the median over onsets
    of the largest statistic of the true signature (either span) within ``[d, d + 2m]``;
    ``crossed:<label>`` the fraction of onsets where it reached that config's threshold;
    ``settles`` the signature's value ``h(3m)`` against its largest (0: a step there is seen
    only while the input's polynomial ``B(q)`` responds, a pulse)."""
    from arxfdi.engine.default import noise_setup, persistent_signatures, residual_statistics
    from arxfdi.tune.calibrate import NO_ALARM, _with_detection

    base = configs["derived"]
    quiet = Diagnoser(_with_detection(base, threshold=NO_ALARM))
    spec, law = quiet.spec, quiet.noise_law
    s_ = quiet.structure
    m = quiet.m
    rate = float(base.detection.false_alarms_per_million)
    n_stats = spec.bank.size + int(persistent_signatures(spec).sum())
    _, cw, f_s, f_l, fr_s, fr_l, clip = noise_setup(spec, law, rate, n_stats)
    shapes = [sh.name for sh in spec.bank.shapes]
    thresholds = {lab: Diagnoser(c).detection_threshold for lab, c in configs.items()}
    H = 6 * m + 2
    y0, u0 = base.model.offset_vector()
    reached: dict[str, list[float]] = {}
    noiseless: dict[str, list[tuple[float, float, float]]] = {}
    pos, sign = 0, 1.0
    lead = 3 * m  # residuals before the onset: the long span's statistics from d on
    for d in onsets:
        before = quiet.process(y[pos:d], u[pos:d], trace=True).trace["z"].to_numpy(dtype=float)
        pos = int(d)
        plant = Plant("real", 0, s_, quiet.theta, sigma_e, ())
        Hm = spec.bank.matrix(spec.structure, quiet.theta, 3 * m + 1)
        for li, loc in enumerate(spec.bank.locations):
            if loc not in [s_.output, *s_.input_names] or "step" not in shapes:
                continue
            i = li * len(shapes) + shapes.index("step")
            omega = sign * magnitude_for_snr(plant, loc, "step", snr, m)
            sign = -sign
            yf, uf = inject_fault(
                s_, y[: d + H] - y0, u[: d + H] - np.asarray(u0), location=loc,
                shape="step", onset=int(d), omega=omega,
            )  # fmt: skip
            fork = copy.deepcopy(quiet)
            tr = fork.process(yf[d:] + y0, uf[d:] + np.asarray(u0), trace=True).trace
            z = np.concatenate((before[-lead:], tr["z"].to_numpy(dtype=float)))
            scale = float(fork.noise_scale)
            best = 0.0
            for j, _span, g in residual_statistics(spec, law, fork.theta, z, scale, rate):
                if j == i:
                    win = g[lead : lead + 2 * m + 1]  # statistics completed at d .. d + 2m
                    if np.any(np.isfinite(win)):
                        best = max(best, float(np.nanmax(np.abs(win))))
            reached.setdefault(loc, []).append(best)
            hw = np.convolve(Hm[i], cw)[: Hm.shape[1]]
            s0 = float(quiet.noise_scale)
            raw = wins = 0.0
            for L, f, fr in ((m + 1, f_s[i], fr_s[i]), (3 * m + 1, f_l[i], fr_l[i])):
                hl = hw[:L]
                nrm = float(np.linalg.norm(hl))
                raw = max(raw, abs(omega) * nrm / s0 / float(f))
                if clip > 0 and np.isfinite(fr):
                    eff = np.clip(abs(omega) * hl / s0, -clip, clip)
                    wins = max(wins, float(hl @ eff) / nrm / float(fr))
            settles = abs(float(Hm[i, -1])) / max(float(np.abs(Hm[i]).max()), 1e-300)
            noiseless.setdefault(loc, []).append((raw, wins, settles))
    rows = []
    for loc in reached:
        r = np.asarray(reached[loc])
        nl = np.asarray(noiseless[loc])
        row = {
            "location": loc,
            "raw": float(np.median(nl[:, 0])),
            "winsorised": float(np.median(nl[:, 1])),
            "settles": float(np.median(nl[:, 2])),
            "reached": float(np.median(r)),
        }
        for lab, h in thresholds.items():
            row[f"threshold:{lab}"] = float(h)
            row[f"crossed:{lab}"] = float(np.mean(r >= h))
        rows.append(row)
    return rows


def residual_spikes(cfg, path: Path, rows=(1200, 1480), width: int = 10, level: float = 5.0):
    """``[(row, largest |z| / s)]``: the ``width``-row windows of ``rows`` in which the
    commissioned model's residual (detection off, the whole file) exceeds ``level`` robust
    scales ``s = [noise] scale`` (the winding's burst, module docstring item 8)."""
    from arxfdi.tune.calibrate import NO_ALARM, _with_detection

    quiet = Diagnoser(_with_detection(cfg, threshold=NO_ALARM))
    y, u = _arrays(path, quiet)
    z = np.abs(quiet.process(y, u, trace=True).trace["z"].to_numpy()) / float(cfg.noise.scale)
    out = []
    for a in range(rows[0], rows[1], width):
        top = float(np.nanmax(z[a : a + width]))
        if top > level:
            out.append((a, top))
    return out


def variance_context(cfg, path: Path, record: dict, n_est: int, level: float = 5.0) -> dict:
    """What the variance test's reports on the winding are (module docstring, item 8): the
    commissioned model's residual ``z`` (detection off, the whole file) in robust scales
    ``s = [noise] scale``: per report (rows of the file) the largest ``|z| / s`` at its onset ..
    onset + 2, the mean square of ``z / s`` over onset .. detection and over the previous
    report's detection .. this onset (the rows its re-commissioning saw); and the training
    half's mean square of ``z / s`` (the test's reference ``sigma_0^2`` in ``s^2``), also
    without the residuals above ``level`` scales, and the bank's downward design ratio."""
    from arxfdi.engine.variance import default_ratios
    from arxfdi.tune.calibrate import NO_ALARM, _with_detection

    quiet = Diagnoser(_with_detection(cfg, threshold=NO_ALARM))
    y, u = _arrays(path, quiet)
    x = quiet.process(y, u, trace=True).trace["z"].to_numpy(dtype=float) / float(cfg.noise.scale)
    train = x[:n_est][np.isfinite(x[:n_est])]
    alarms = []
    previous = None
    for det, onset, _loc, _shape, ratio in record["events"]:
        r, o = int(det) + n_est, int(onset) + n_est
        # after a report the monitor re-commissions its reference on the rows that follow
        after = None if previous is None or previous >= o else float(np.nanmean(x[previous:o] ** 2))
        alarms.append({"row": r, "onset": o, "ratio": float(ratio),
                       "peak": float(np.nanmax(np.abs(x[o : o + 3]))),
                       "ms": float(np.nanmean(x[o : r + 1] ** 2)), "previous": previous,
                       "ms_after_previous": after})  # fmt: skip
        previous = r
    return {
        "alarms": alarms,
        "ms_train": float(np.mean(train**2)),
        "ms_trimmed": float(np.mean(train[np.abs(train) <= level] ** 2)),
        "down": float(min(default_ratios())),
    }


def law_null_check(cfg, train: Path, n: int = 1_000_000, seed: int = 7) -> dict:
    """The derived threshold of ``cfg`` on ``n`` samples drawn from its own model and fitted
    noise law (module docstring, item 7): first reports by (location, shape)."""
    from arxfdi.model.simulate import simulate
    from arxfdi.tune.calibrate import law_residuals

    diag = Diagnoser(cfg)
    s = diag.structure
    y0, u0 = cfg.model.offset_vector()
    _, ut = _arrays(train, diag)
    u = np.tile(ut - np.asarray(u0), (n // len(ut) + 1, 1))[:n]
    law = diag.noise_law
    scale = float(cfg.noise.scale)
    z = law_residuals(law, scale, n, np.random.default_rng(seed))
    # z is the equation error of the model: A(q) y = sum_j B_j(q) u_j + z
    y, _ = simulate(s, np.asarray(cfg.identification.theta), u, noise=z)
    res = diag.process(y + y0, u + np.asarray(u0), trace=False)
    first = _first_reports(res.events)
    return {
        "n": n,
        "threshold": float(diag.detection_threshold),
        "alarms": len(first),
        "by_type": sorted({f"{e.location}/{e.shape}" for e in first}),
    }


def newuser_skab(root: Path, examples: Path) -> dict:
    """The new user's path on SKAB (module docstring, item 7)."""
    from arxfdi.bench.realdata import SKAB_RENAME, _spans

    skab = root / "skab"
    with tempfile.TemporaryDirectory() as tmpd:
        tmp = Path(tmpd)
        free = pd.read_csv(skab / "anomaly-free" / "anomaly-free.csv", dtype=str,
                           keep_default_na=False).rename(columns=SKAB_RENAME)  # fmt: skip
        n_est = len(free) // 2
        train = tmp / "train.csv"
        free.iloc[:n_est].to_csv(train, index=False)
        com = _commission(train, _start_config(examples / "skab.toml"), tmp)
        cfg = com["calibrations"][1.0][1]
        files = []
        for folder in ("valve1", "valve2", "other"):
            for src in sorted((skab / folder).glob("*.csv"), key=lambda p: int(p.stem)):
                df = pd.read_csv(src, dtype=str, keep_default_na=False).rename(columns=SKAB_RENAME)
                path = tmp / f"{folder}-{src.name}"
                df.to_csv(path, index=False)
                flags = pd.to_numeric(df["anomaly"]).to_numpy() > 0.5
                spans = _spans(flags)
                first = spans[0][0] if spans else len(df)
                lead = df.iloc[: max(first, 2)]
                names = [cfg.model.output, *(i.name for i in cfg.model.inputs)]
                offsets = {k: float(pd.to_numeric(lead[k]).mean()) for k in names}
                d = cfg.to_dict()
                d["model"]["offsets"] = offsets
                diag = Diagnoser(load_config(d))
                run = load_run_data(path, diag)
                ev = _first_reports(diag.process_run(run).events)
                inside = [e for e in ev if any(a <= e.detected_at <= b for a, b in spans)]
                files.append(
                    {
                        "file": f"{folder}/{src.name}",
                        "detected": bool(inside),
                        "false": len(ev) - len(inside),
                        "normal_hours": (~flags).sum() * run.timebase.period / 3600.0,
                    }
                )
    return {**com, "files": files}


SKAB_PLANT_RENAME = {"Accelerometer1RMS": "acc1", "Accelerometer2RMS": "acc2"}


def newuser_skab_plant(root: Path, examples: Path) -> dict:
    """SKAB as a plant of MISO subsystems (module docstring, item 10): ``arxfdi identify`` on
    the plant config ``examples/real/skab-plant.toml`` with the first half of
    ``anomaly-free.csv`` (structure by BIC per subsystem, offsets, covariance, noise),
    ``arxfdi calibrate`` of the plant on the same half (``[fusion] threshold`` at 1 false alarm
    per 10^6 samples per subsystem); ``arxfdi diagnose`` on the second half and on every
    labelled file (offsets = the means of its leading normal part, as for the single
    subsystem).  First reports are the alarms."""
    import tomllib

    from arxfdi.bench.realdata import SKAB_RENAME, _spans
    from arxfdi.plant import PlantDiagnoser, load_plant_data
    from arxfdi.plant.config import load_plant_config
    from arxfdi.tune.identify import identify_plant_file, plant_toml

    ren = {**SKAB_RENAME, **SKAB_PLANT_RENAME}
    skab = root / "skab"

    def read(path: Path) -> pd.DataFrame:
        return pd.read_csv(path, dtype=str, keep_default_na=False).rename(columns=ren)

    with tempfile.TemporaryDirectory() as tmpd:
        tmp = Path(tmpd)
        free = read(skab / "anomaly-free" / "anomaly-free.csv")
        n_est = len(free) // 2
        free.iloc[:n_est].to_csv(tmp / "train.csv", index=False)
        free.iloc[n_est:].to_csv(tmp / "test.csv", index=False)
        d, results, _ = identify_plant_file(tmp / "train.csv", examples / "skab-plant.toml")
        (tmp / "plant.toml").write_text(plant_toml(d, results, source="train.csv"))
        cal, path = calibrate_config(tmp / "train.csv", tmp / "plant.toml", 1.0,
                                     out=tmp / "plant-cal.toml")  # fmt: skip
        raw = tomllib.loads(path.read_text(encoding="utf-8"))

        def first_reports(path: Path, offsets: dict | None = None, scales: list | None = None):
            cfg = dict(raw) if offsets is None else {**raw, "offsets": offsets}
            if scales is not None:
                cfg["subsystems"] = [
                    {**sub, "noise": {**sub["noise"], "scale": sc, "samples": n}}
                    for sub, (sc, n) in zip(raw["subsystems"], scales, strict=True)
                ]
            plant = PlantDiagnoser(load_plant_config(cfg))
            run = load_plant_data(path, plant)
            res = plant.process_run(run)
            return [e for e in res.events if e.revision == 0], run, res.threshold, plant

        def lead_scales(path: Path, offsets: dict, n_lead: int) -> list:
            """Every subsystem's robust noise scale on the file's leading normal part (the
            residual of the commissioned model; ``[subsystems.noise] scale`` is of the raw
            residual: the whitened one's times ``sqrt(sum psi^2)``)."""
            from arxfdi.tune.noise import robust_scale

            plant = PlantDiagnoser(load_plant_config({**raw, "offsets": offsets}))
            run = load_plant_data(path, plant)
            tr = plant.process_run(run).trace
            tr = tr[tr["sample"] < n_lead]
            out = []
            for k, name in enumerate(plant.names):
                z = tr[f"z:{name}"].to_numpy(dtype=float)
                z = z[np.isfinite(z)]
                law = plant._laws[k]
                psi = math.sqrt(law.psi2()) if law is not None else 1.0
                out.append((float(robust_scale(z)) * psi, int(z.size)))
            return out

        ev, run, threshold, plant = first_reports(tmp / "test.csv")
        free_rec = {"alarms": len(ev), "hours": len(run.y) * run.timebase.period / 3600.0}
        files = []
        for folder in ("valve1", "valve2", "other"):
            for src in sorted((skab / folder).glob("*.csv"), key=lambda q: int(q.stem)):
                df = read(src)
                path = tmp / f"{folder}-{src.name}"
                df.to_csv(path, index=False)
                flags = pd.to_numeric(df["anomaly"]).to_numpy() > 0.5
                spans = _spans(flags)
                lead = df.iloc[: max(spans[0][0] if spans else len(df), 2)]
                offsets = {k: float(pd.to_numeric(lead[k]).mean()) for k in plant.signals}
                variants = {}
                scales = lead_scales(path, offsets, len(lead))
                for name, kw in (("as trained", {}), ("centred", {"offsets": offsets}),
                                 ("centred, noise scales", {"offsets": offsets,
                                                            "scales": scales})):  # fmt: skip
                    ev_v, _, _, _ = first_reports(path, **kw)
                    ins = [e for e in ev_v if any(a <= e.detected_at <= b for a, b in spans)]
                    variants[name] = {"detected": bool(ins), "false": len(ev_v) - len(ins)}
                ev, run, _, _ = first_reports(path, offsets)
                inside = [e for e in ev if any(a <= e.detected_at <= b for a, b in spans)]
                files.append(
                    {
                        "file": f"{folder}/{src.name}",
                        "detected": bool(inside),
                        "false": len(ev) - len(inside),
                        "normal_hours": (~flags).sum() * run.timebase.period / 3600.0,
                        "locations": sorted({e.location for e in inside}),
                        "flow": offsets["flow"],
                        "acc1": offsets["acc1"],
                        "variants": variants,
                        "scale_ratio": [
                            sc / float(sub["noise"]["scale"])
                            for (sc, _), sub in zip(scales, raw["subsystems"], strict=True)
                        ],
                        "false_at": sorted(
                            {f"{e.location}/{e.shape}" for e in ev if e not in inside}
                        ),
                    }
                )
    subs = [f"{sub['output']}: {res.describe()}" for sub, res in
            zip(d["subsystems"], results, strict=True)]  # fmt: skip
    laws = [
        f"{sub['output']}: "
        + (f"t {res.noise.dof:.3g} dof" if res.noise.dof else "Gaussian")
        + (f", AR({len(res.noise.ar)})" if res.noise.ar else ", white")
        for sub, res in zip(d["subsystems"], results, strict=True)
        if res.noise is not None
    ]
    return {"threshold": threshold, "free": free_rec, "files": files, "subsystems": subs,
            "calibration": cal, "laws": laws, "names": list(plant.names),
            "train_flow": float(raw["offsets"]["flow"]),
            "train_acc1": float(raw["offsets"]["acc1"])}  # fmt: skip


def skab_plant_lines(rec: dict) -> list[str]:
    """The page's lines for :func:`newuser_skab_plant`."""
    files = rec["files"]
    hours = sum(f["normal_hours"] for f in files)
    n_false = sum(f["false"] for f in files)
    fr = rec["free"]
    cal = rec["calibration"]
    near = [abs(f["flow"] - rec["train_flow"]) <= 0.1 * rec["train_flow"] for f in files]
    near_fa = sum(f["false"] for f, n in zip(files, near, strict=True) if n)
    far_fa = sum(f["false"] for f, n in zip(files, near, strict=True) if not n)
    near_h = sum(f["normal_hours"] for f, n in zip(files, near, strict=True) if n)
    far_h = sum(f["normal_hours"] for f, n in zip(files, near, strict=True) if not n)
    law = ""
    if np.isfinite(getattr(cal, "law_threshold", np.nan)):
        lo, hi = cal.law_interval
        law = (f", tail fit {cal.tail_threshold:.3f} against {cal.law_threshold:.3f} "
               f"(90 %: {lo:.3f} .. {hi:.3f}) on records of the fitted laws")  # fmt: skip
    out = [
        "",
        "SKAB as a plant of seven MISO subsystems (`examples/real/skab-plant.toml`: every "
        "measured signal explained by the others, `arxfdi identify` on the plant config with "
        "the first half of anomaly-free.csv, `arxfdi calibrate` of the plant on the same "
        f"half at 1 per 1e6 per subsystem: fusion threshold {rec['threshold']:.3f}, "
        f"{cal.method}, derived {cal.derived:.3f}{law}; "
        f"{'; '.join(rec['subsystems'])}; noise laws {'; '.join(rec.get('laws', []))}): "
        f"{fr['alarms']} alarms on the second half of anomaly-free.csv ({fr['hours']:.2f} h, "
        f"{fr['alarms'] / fr['hours']:.1f} per hour); on the labelled files "
        f"{sum(f['detected'] for f in files)} of {len(files)} detected, {n_false} false "
        f"alarms in {hours:.2f} hours of normal operation ({n_false / hours:.1f} per hour).",
        "",
        "The labelled files three ways: *as trained* (the commissioned config on the raw "
        "file), *centred* (offsets = the means of the file's leading normal part: the "
        "numbers above and in the targets), *centred, noise scales* (also every subsystem's "
        "`[subsystems.noise] scale` measured on that leading part, `samples` = its length):",
        "",
        "| labelled files | detected (of 22) | false alarms | per hour of normal operation |",
        "|---|---|---|---|",
    ]
    for name in files[0]["variants"]:
        det = sum(f["variants"][name]["detected"] for f in files)
        fa = sum(f["variants"][name]["false"] for f in files)
        out.append(f"| {name} | {det} | {fa} | {fa / hours:.1f} |")
    out += [
        "",
        "The fusion uses every subsystem's fitted noise law (`[subsystems.noise] ar, dof`: "
        "whitened residuals and signatures, Student-t tail factors; `src/arxfdi/plant/fusion.py`, "
        "*Noise law*) and `arxfdi calibrate` reads the scan's tail against records of those "
        "laws (`src/arxfdi/tune/calibrate.py`, `plant_law_reference`). Each labelled file is "
        "centred on the means of its own leading normal part (the page does the same for the "
        "single model): a user commissioning a monitor for a new operating point measures "
        "its level first; without that, every file at another operating point alarms at once. "
        "Whether a linear model identified at one operating point holds at another: "
        f"anomaly-free.csv runs at flow {rec['train_flow']:.0f} L/min (acc1 "
        f"{rec['train_acc1']:.3f} g); {near_fa} false alarms in {near_h:.2f} h of the files "
        f"within 10 % of that flow, {far_fa} in {far_h:.2f} h of the others. Per file, the "
        "leading normal part's level and the false alarms there:",
        "",
        "| file | flow (L/min), leading normal part | acc1 (g) | noise scale there / "
        "commissioned (" + ", ".join(rec["names"]) + ") | detected | false alarms | "
        "normal hours | false alarms at |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for f in files:
        out.append(
            f"| {f['file']} | {f['flow']:.1f} | {f['acc1']:.4f} | "
            + " ".join(f"{r:.2f}" for r in f["scale_ratio"])
            + " "
            f"| {'yes' if f['detected'] else 'no'} | {f['false']} | {f['normal_hours']:.2f} | "
            f"{', '.join(f.get('false_at', [])) or '-'} |"
        )
    return out


# ----------------------------------------------------------------------------- page
def _fmt_targets(rec: dict) -> list[str]:
    out = []
    for t, (cal, _) in rec["calibrations"].items():
        law = ""
        if np.isfinite(cal.law_threshold):
            law = (
                f"; tail fit {cal.tail_threshold:.3f} against {cal.law_threshold:.3f} (90 %: "
                f"{cal.law_interval[0]:.3f} .. {cal.law_interval[1]:.3f}) on records of the "
                f"fitted law, inflation k = {cal.inflation:.2f} against {cal.law_inflation:.2f}"
            )
        out.append(
            f"{t:g} per 1e6: threshold {cal.threshold:.3f} ({cal.method}; derived "
            f"{cal.derived:.3f}{law}; expected {cal.expected_per_million:.3g} per 1e6, 90 % "
            f"interval {cal.expected_interval[0]:.3g} .. {cal.expected_interval[1]:.3g})"
        )
    return out


def _by_type(rec: dict) -> list[str]:
    """Detected / type right per fault type at SNR 10 for each config of the trials."""
    labels = list(rec["trials"])
    out = [
        "| fault type | " + " | ".join(f"{lab}: detected, type right" for lab in labels) + " |",
        "|---|" + "---|" * len(labels),
    ]
    frames = {lab: t.groupby("type")[["detected", "type_right"]].mean() for lab, t in
              rec["trials"].items()}  # fmt: skip
    for typ in frames[labels[0]].index:
        cells = [f"{frames[lab].loc[typ, 'detected']:.2f}, {frames[lab].loc[typ, 'type_right']:.2f}"
                 for lab in labels]  # fmt: skip
        out.append(f"| {typ} | " + " | ".join(cells) + " |")
    for shape in SHAPES:
        cells = []
        for lab in labels:
            t = rec["trials"][lab]
            t = t[t["shape"] == shape]
            cells.append(f"{t['detected'].mean():.2f}, {t['type_right'].mean():.2f}")
        out.append(f"| all {shape}s | " + " | ".join(cells) + " |")
    return out


def _winding_section(rec: dict) -> list[str]:
    """Why the winding's faults at SNR 10 are missed (module docstring, item 7)."""
    cal = rec["calibrations"][1.0][0]
    nm = rec["selection"].noise
    out = [
        "### Winding at SNR 10: what is missed, and why",
        "",
        "Per fault type (12 onsets each; detected, type right):",
        "",
        *_by_type(rec),
        "",
    ]
    if "levels" in rec:
        out += [
            "Outliers against the fitted law (t with "
            f"{nm.dof:.3g} degrees of freedom): the statistic an outlier at SNR 10 makes without "
            "noise (`SNR sigma_e / s`, robust scales of the residual), the level its statistic "
            "must reach (threshold x its tail factor `f`: the fitted law's quantile at the "
            "target, docs in `arxfdi.engine.noise`), and the largest the normal noise of the "
            "training half reached:",
            "",
            "| location | outlier at SNR 10 | tail factor f | level, derived threshold | "
            "level, calibrated | largest normal, training half |",
            "|---|---|---|---|---|---|",
        ]
        for r in rec["levels"]:
            out.append(
                f"| {r['location']} | {r['injected']:.1f} | {r['factor']:.2f} | "
                f"{r['level:derived']:.1f} | {r['level:calibrated']:.1f} | {r['normal']:.1f} |"
            )
        out.append("")
    if "steps" in rec:
        out += [
            "Steps against the fitted law: the default mode's statistics of the step signature "
            "without noise (raw: divided by its tail factor; winsorised: the residual clipped "
            "at 3 robust scales per sample, divided by its own factor; the larger of the spans "
            "`m + 1` and `3m + 1`), the median over the 12 onsets of the largest that "
            "statistic reached within `[d, d + 2m]` on the real second half (the engine "
            "identifying on, detection off, before the parameter-uncertainty factor), the "
            "fraction of onsets where that crossed each threshold, and `h(3m) / max |h|` "
            "(0: the signature returns to zero, a step there is a pulse) "
            "(`step_levels` in `src/arxfdi/bench/realdata_newuser.py`):",
            "",
            "| location | raw, no noise | winsorised, no noise | reached (median) | "
            "crossed derived | crossed calibrated | h(3m) / max h |",
            "|---|---|---|---|---|---|---|",
        ]
        for r in rec["steps"]:
            out.append(
                f"| {r['location']} | {r['raw']:.1f} | {r['winsorised']:.1f} | "
                f"{r['reached']:.1f} | {r['crossed:derived']:.2f} "
                f"({r['threshold:derived']:.2f}) | {r['crossed:calibrated']:.2f} "
                f"({r['threshold:calibrated']:.2f}) | {r['settles']:.2f} |"
            )
        out += [
            "",
            "Under the fitted t law the raw statistic of a step pays a tail factor of 11-21 "
            "(one spike of the plant's normal noise can make as much), so only the winsorised "
            "statistic can find a step at SNR 10; its evidence is capped at 3 scales per "
            "sample, and a step scaled to SNR 10 over `m + 1` samples puts most of it in "
            "the first samples, above the cap. On the real second half the statistic "
            "reached is well below its noise-free value (compare the columns). Not because "
            "the identification or the noise scale adapt during the fault (the same values "
            "came out with the on-line estimate frozen, session 7), but by the scoring "
            "window: the statistics completed at `d .. d + 2m` are scored, and the long "
            "span's (`3m + 1` samples) then holds at most `2m + 1` samples of the step, while "
            "the noise-free column fills the span; and the plant's own noise adds to or "
            "takes from each trial: it crosses the derived "
            "threshold at the fractions shown and the calibrated one (7.9, raised by the "
            "training half's tail) almost never. Where `h(3m) / max h` is about 0 (the "
            "input's `B(q)` sums to about zero) a step is a pulse "
            "of a few samples and meets the outlier's levels. Nothing here is changed: a "
            "larger clip would let the plant's normal spikes in again, and the calibrated "
            "threshold is what the training half's tail asks for.",
            "",
        ]
    if "null" in rec:
        nl = rec["null"]
        out += [
            f"The fitted law itself: on {nl['n']:,} samples drawn from the identified model "
            f"and its noise law (the training half's inputs repeated), the derived threshold "
            f"{nl['threshold']:.3f} raised {nl['alarms']} alarm(s)"
            + (f" ({', '.join(nl['by_type'])})" if nl["by_type"] else "")
            + " (target 1 per 1e6). `arxfdi calibrate` reads its Gumbel extrapolation "
            "against the same procedure on records of that law as long as the training half "
            f"(threshold {cal.law_threshold:.3f}, 90 % of them {cal.law_interval[0]:.3f} .. "
            f"{cal.law_interval[1]:.3f}): the training half's tail fit "
            f"{cal.tail_threshold:.3f} lies "
            + ("above" if cal.tail_threshold > cal.law_interval[1] else "within")
            + f" that range, and its variance inflation k = {cal.inflation:.2f} against the "
            f"law's {cal.law_inflation:.2f} sets the calibrated threshold {cal.threshold:.3f} "
            f"(derived {cal.derived:.3f}; `src/arxfdi/tune/calibrate.py`, *Under the fitted "
            "law*).",
            "",
        ]
    return out


def _variance_section(daisy: list[dict]) -> list[str]:
    """The variance test beside the calibrated config (module docstring, item 8)."""
    out = [
        "### Bursts of raised noise: the variance test",
        "",
        'The calibrated config (1 per 1e6) with `"variance"` added to `[faults] shapes` '
        "and `[stochastic] commission` = the training rows less `10 m`; the diagnoser runs from "
        "the training half on into the second half (the variance test commissions on the first "
        "samples it sees), alarms counted on the second half (`src/arxfdi/bench/"
        "realdata_newuser.py`, item 8). *Increases only*: `[stochastic.variance] ratios` = the "
        "default design ratios above 1.",
        "",
        "| data set | config | first reports, second half | reports (detection row of the "
        "second half (winding: of the file), onset: location/shape, ratio) |",
        "|---|---|---|---|",
    ]
    for rec in daisy:
        for k, (label, v) in enumerate(rec.get("variance", {}).items()):
            extra = ""
            if "outside" in v:
                extra = f" ({v['outside']} outside rows 1300-1420; {v['inside_ids']} id(s) in)"
            off = rec["n_test"] if rec["spec"].key == "winding" else 0
            evs = "; ".join(f"{r + off} (onset {o + off}): {loc}/{sh} {mag:.3g}"
                            for r, o, loc, sh, mag in v["events"])  # fmt: skip
            out.append(
                f"| {rec['spec'].title if k == 0 else ''} | {label} | {v['n']}{extra} | "
                f"{evs or '-'} |"
            )
    for rec in daisy:
        ctx = rec.get("variance_context")
        if ctx:
            cells = "; ".join(
                f"{c['row']} (onset {c['onset']}, ratio {c['ratio']:.3g}): largest `|z| / s` "
                f"{c['peak']:.1f} at onset .. onset + 2, mean square `{c['ms']:.2f} s^2` over "
                "onset .. detection"
                + (
                    f" (`{c['ms_after_previous']:.2f} s^2` over {c['previous']} .. "
                    f"{c['onset'] - 1}, after the report at {c['previous']})"
                    if c["ms_after_previous"] is not None
                    else ""
                )
                for c in ctx["alarms"]
            )
            out += [
                "",
                "What the winding's variance-test reports are (the commissioned model's "
                "residual `z` over the whole file, `s` = `[noise] scale`; "
                f"`variance_context` in `src/arxfdi/bench/realdata_newuser.py`): {cells}. The "
                "variance test's reference `sigma_0^2` is the residual's mean square over its "
                "commissioning rows (the commissioned model's on the training half: "
                f"{ctx['ms_train']:.2f} `s^2`), of which "
                f"the plant's normal spikes carry a large part: without the residuals above 5 "
                f"`s` it is {ctx['ms_trimmed']:.2f} `s^2`, and one large spike starts an "
                "increase (its square is clipped at `5 sigma_0`, so raised samples after it "
                "finish it). After a report the monitor re-commissions its reference on the "
                "rows that follow (module `arxfdi.engine.monitor`, *Accommodation*): after "
                "the report at the burst's start those rows are the burst itself, and the "
                "plant's normal noise after it reads as a decrease (compare the mean squares "
                "above; the "
                f"downward design ratio is {ctx['down']:.3f}). So: the first report is the "
                "start of the real disturbance (its first spike, "
                f"{WINDING_DISTURBANCE[0] - ctx['alarms'][0]['onset']} rows before the marked "
                "window), the decrease is its consequence (the reference learned on the "
                "burst), and the report at the largest spike of the second half is the "
                "plant's heavy tails (excess kurtosis about 60): the variance test assumes "
                "Gaussian equation noise and makes no use of the fitted Student-t law. Not "
                "changed here (engine/monitor.py, engine/variance.py: a re-commissioning that "
                "does not learn the burst it reported, or the t law's likelihood ratio, would "
                "be the change).",
            ]
    for rec in daisy:
        if rec.get("spikes"):
            cells = ", ".join(f"{a}-{a + 9}: {top:.1f}" for a, top in rec["spikes"])
            out += [
                "",
                "Where the winding's burst lies: 10-row windows of rows 1200-1479 in which the "
                "commissioned model's residual exceeds 5 robust scales (largest `|z| / s`): "
                f"{cells}. An event detected just before row 1300 can belong to the burst; "
                "the targets below count the marked window 1300-1420 literally.",
            ]
    return [*out, ""]


def newuser_section(daisy: list[dict], skab: dict | None) -> list[str]:
    """Markdown of the section (module docstring), with the issue-15 targets measured."""
    out = [
        "## The new user's path: identify -> calibrate -> diagnose (issue 15)",
        "",
        "Everything a new user does, through the functions the commands call "
        "(`src/arxfdi/bench/realdata_newuser.py` has the details): a start config with the "
        "names only; `arxfdi identify` on the raw first half (operating point, covariance of "
        "theta, noise model: `[model] offsets`, `[identification] p0`, `[noise]`); `arxfdi "
        "calibrate` on the same half at 1 and at 1000 false alarms per 10^6; `arxfdi "
        "diagnose` on the raw second half, never seen before, with a fresh diagnoser (no "
        "warm-up: the model is commissioned). Alarms are first reports (revision 0, raised at "
        "the detection; counted also when the isolation later withdraws them).",
        "",
        "| data set | structure | noise (kurtosis, tails, colour) | config | threshold | "
        "false alarms, second half | per 1e6 |",
        "|---|---|---|---|---|---|---|",
    ]
    for rec in daisy:
        sel = rec["selection"]
        nm = sel.noise
        noise = (
            f"{nm.excess_kurtosis:.1f}, "
            + (f"t {nm.dof:.3g} dof" if nm.dof else "Gaussian")
            + ", "
            + (f"AR({len(nm.ar)})" if nm.ar else "white")
        )
        for k, (label, fa) in enumerate(rec["fa"].items()):
            extra = ""
            if "outside" in fa:
                extra = f" ({fa['outside']} outside rows 1300-1420; {fa['inside_ids']} id(s) in)"
            out.append(
                f"| {rec['spec'].title if k == 0 else ''} | "
                f"{sel.describe() if k == 0 else ''} | {noise if k == 0 else ''} | {label} | "
                f"{fa['threshold']:.3f} | {fa['n']}{extra} | "
                f"{1e6 * fa['n'] / rec['n_test']:,.0f} |"
            )
    out += ["", "Calibration on the first half (`arxfdi calibrate`'s report):", ""]
    for rec in daisy:
        out.append(f"- {rec['spec'].title}: " + "; ".join(_fmt_targets(rec)))
    out += [
        "",
        "Faults at SNR 10 in the raw second half (detected = a first report with "
        "`detected_at` in `[d - m, d + 2m]` that its isolation did not withdraw, type right = "
        "the fault's last revision names the true location and shape, delay = first report's "
        "`reported_at - d`: the alarm, raised at the detection):",
        "",
        "| data set | config | trials | detected | type right | median delay of the first report |",
        "|---|---|---|---|---|---|",
    ]
    for rec in daisy:
        for k, (label, t) in enumerate(rec["trials"].items()):
            out.append(
                f"| {rec['spec'].title if k == 0 else ''} | {label} | {len(t)} | "
                f"{t['detected'].mean():.2f} | {t['type_right'].mean():.2f} | "
                f"{np.nanmedian(t['delay']):.0f} |"
            )
    for rec in daisy:
        if rec["spec"].key == "winding":
            out += ["", *_winding_section(rec)]
    out += ["", *_variance_section(daisy)]
    if skab is not None:
        files = skab["files"]
        hours = sum(f["normal_hours"] for f in files)
        n_false = sum(f["false"] for f in files)
        out += [
            "",
            f"SKAB (identified and calibrated at 1 per 1e6 on the first half of "
            f"anomaly-free.csv, threshold {skab['calibrations'][1.0][0].threshold:.3f}; each "
            "file's offsets = the means of its leading normal part): "
            f"{sum(f['detected'] for f in files)} of {len(files)} files detected, {n_false} "
            f"false alarms in {hours:.2f} hours of normal operation "
            f"({n_false / hours:.1f} per hour).",
        ]
        if "plant" in skab:
            out += skab_plant_lines(skab["plant"])
    out += ["", *_targets(daisy, skab), ""]
    return out


def _targets(daisy: list[dict], skab: dict | None) -> list[str]:
    """The issue-15 targets against this section's numbers."""
    rows = [
        "### Issue 15 targets, measured here",
        "",
        "| target | measured | met |",
        "|---|---|---|",
    ]
    by = {r["spec"].key: r for r in daisy}
    for key in ("evaporator", "dryer2", "glassfurnace"):
        if key not in by:
            continue
        rec = by[key]
        fa1 = rec["fa"]["calibrated, 1 per 1e6"]["n"]
        rows.append(
            f"| {rec['spec'].title}: <= 1 false alarm on the second half at 1 per 1e6 | {fa1} | "
            f"{'yes' if fa1 <= 1 else 'no'} |"
        )
        n = rec["fa"]["calibrated, 1000 per 1e6"]["n"]
        rate = 1e6 * n / rec["n_test"]
        ok = 1000 / 3 <= rate <= 3000
        lo, hi = (1e6 * x for x in poisson_interval(n, rec["n_test"], 0.9))
        inside = "contains" if lo <= 1000 <= hi else "excludes"
        rows.append(
            f"| {rec['spec'].title}: at 1000 per 1e6 the rate within 3x | {rate:,.0f} per 1e6 "
            f"({n} alarms on {rec['n_test']:,} samples; exact Poisson 90 % interval "
            f"{lo:,.0f} .. {hi:,.0f}: {inside} the target) | {'yes' if ok else 'no'} |"
        )
    if "winding" in by:
        rec = by["winding"]
        fa = rec["fa"]["calibrated, 1 per 1e6"]
        rows.append(
            f"| winding: <= 1 alarm outside rows 1300-1420, the disturbance at most one event | "
            f"{fa['outside']} outside, {fa['inside_ids']} event(s) inside | "
            f"{'yes' if fa['outside'] <= 1 and fa['inside_ids'] <= 1 else 'no'} |"
        )
        for label, v in rec.get("variance", {}).items():
            rows.append(
                f"| winding, {label}: <= 1 alarm outside rows 1300-1420, the disturbance "
                f"reported as one event | {v['outside']} outside, {v['inside_ids']} event(s) "
                f"inside | {'yes' if v['outside'] <= 1 and v['inside_ids'] == 1 else 'no'} |"
            )
        t = rec["trials"]["calibrated, 1 per 1e6"]
        det, right = float(t["detected"].mean()), float(t["type_right"].mean())
        rows.append(
            f"| winding at SNR 10: detected >= 0.9, type right >= 0.6 | {det:.2f}, {right:.2f} | "
            f"{'yes' if det >= 0.9 and right >= 0.6 else 'no'} |"
        )
    if skab is not None:
        files = skab["files"]
        hours = sum(f["normal_hours"] for f in files)
        per_h = sum(f["false"] for f in files) / hours
        k = sum(f["detected"] for f in files)
        rows.append(
            f"| SKAB: <= 1 false alarm per hour while detecting >= 15 of 22 files | "
            f"{per_h:.1f} per hour, {k} of {len(files)} | "
            f"{'yes' if per_h <= 1 and k >= 15 else 'no'} |"
        )
        if "plant" in skab:
            files = skab["plant"]["files"]
            per_h = sum(f["false"] for f in files) / sum(f["normal_hours"] for f in files)
            k = sum(f["detected"] for f in files)
            rows.append(
                f"| SKAB as a plant of 7 subsystems: the same | {per_h:.1f} per hour, {k} of "
                f"{len(files)} | {'yes' if per_h <= 1 and k >= 15 else 'no'} |"
            )
        rows.append(SKAB_REFERENCE_ROW)
    return rows


#: where the SKAB target stands for the field's standard monitor (its own study and page)
SKAB_REFERENCE_ROW = (
    "| SKAB, for reference: the field's PCA T2/Q monitor on the same files, scored the same "
    "way | [skab-baseline.md](skab-baseline.md) (`arxfdi bench skab-baseline`) | - |"
)


def write_configs(rec: dict, folder: Path, name: str) -> None:
    """The configs of the new user's path, as the commands wrote them (examples/real/identified)."""
    folder.mkdir(parents=True, exist_ok=True)
    cal, cfg = rec["calibrations"][1.0]
    header = (
        f"# commissioned by `arxfdi bench real-data` on the first half, as a new user does "
        f"(identify, then calibrate at 1 per 1e6: threshold {cal.threshold:g}, {cal.method})\n"
    )
    (folder / f"{name}-commissioned.toml").write_text(
        header + config_to_toml(cfg), encoding="utf-8"
    )
