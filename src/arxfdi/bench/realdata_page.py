"""The page of the real-data study: sections, tables, figures and verdicts of docs/real-data.md.

Formats the records computed by :mod:`arxfdi.bench.realdata` (DaISy semi-synthetic study,
default mode, SKAB); no number is computed here that the records do not hold.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from arxfdi.bench.metrics import summarise
from arxfdi.bench.realdata import (
    FA_BUDGET,
    FIGURE,
    P0,
    SHORT_ESTIMATE,
    THRESHOLD_GRID,
    repo_root,
)
from arxfdi.tune.identify import SelectionResult


# ----------------------------------------------------------------------------- report
def _pct(x: float) -> str:
    return "–" if not np.isfinite(x) else f"{100 * x:.0f} %"


def _num(x: float, fmt: str = ".2f") -> str:
    return "–" if x is None or not np.isfinite(x) else format(x, fmt)


def _selection_block(sel: SelectionResult) -> list[str]:
    return [
        "| | |",
        "|---|---|",
        f"| structure (BIC, {sel.search} search, {sel.n_evaluated} candidates) | "
        f"{sel.describe()} ({sel.structure.n_params} parameters) |",
        f"| common estimation sample | N = {sel.n_rows} |",
        f"| noise level sigma_e | {sel.sigma_e:.4g} |",
        f"| fit one-step / free-run (NRMSE %, estimation part) | "
        f"{sel.fit_one_step:.1f} / {sel.fit_free_run:.1f} |",
        f"| hold-out fit one-step / free-run (last 30 % of it) | "
        f"{sel.holdout_fit_one_step:.1f} / {sel.holdout_fit_free_run:.1f} |",
        f"| Ljung-Box ({sel.ljung_box_lags} lags) | Q = {sel.ljung_box_q:.1f}, "
        f"p = {sel.ljung_box_p:.2g} ({'white' if sel.white else 'not white'}) |",
        *[f"| note | {line} |" for line in sel.messages],
    ]


def _daisy_section(rec: dict) -> list[str]:
    spec, sel, df = rec["spec"], rec["selection"], rec["outcomes"]
    out = [f"### {spec.title}", ""]
    out += [
        f"`{spec.folder}/{spec.file}`, {rec['n']} rows; output `{sel.structure.output}`; "
        f"config `examples/real/{spec.config}.toml`, identified config "
        f"`examples/real/identified/{spec.config}.toml`.",
        "",
    ]
    out += _selection_block(sel)
    per_k = 1000.0 / max(rec["n_test"], 1)
    out += [
        f"| SD of the on-line residual z, untouched test part | {rec['z_sd']:.4g} "
        f"({rec['z_sd'] / sel.sigma_e:.2f} sigma_e) |",
        f"| threshold (calibrated on the estimation part) | {rec['threshold']:.2f} |",
        f"| false alarms, untouched test part ({rec['n_test']} samples) | "
        f"{rec['fa_test']} ({rec['fa_test'] * per_k:.2f} per 1000 samples); at threshold 6: "
        f"{rec['fa_test_6']} |",
        f"| chance of an alarm in a scoring window of the untouched data | {_pct(rec['chance'])} |",
        f"| trials | {len(df)} ({len(rec['onsets'])} onsets x {df['type'].nunique()} fault "
        f"types x {df['snr'].nunique()} SNR) |",
        "",
    ]
    by_snr = summarise(df, ["snr"])
    out += ["By SNR (all fault types):", ""]
    out += [
        "| SNR | detected | type right | isolated (onset ±1) | median magnitude error |",
        "|---|---|---|---|---|",
    ]
    for snr, row in by_snr.iterrows():
        out.append(
            f"| {snr:g} | {_pct(row.detection_rate)} | {_pct(row.type_accuracy)} | "
            f"{_pct(row.isolation_accuracy)} | {_pct(row.magnitude_error_median)} |"
        )
    out += ["", "By fault type at SNR 10:", ""]
    sub = df[df["snr"] == 10.0]
    by_type = summarise(sub, ["type"])
    out += [
        "| fault (location/shape) | detected | type right | isolated | median magnitude error |",
        "|---|---|---|---|---|",
    ]
    for typ, row in by_type.iterrows():
        out.append(
            f"| {typ} | {_pct(row.detection_rate)} | {_pct(row.type_accuracy)} | "
            f"{_pct(row.isolation_accuracy)} | {_pct(row.magnitude_error_median)} |"
        )
    out.append("")
    return out


def _skab_section(rec: dict) -> list[str]:
    sel = rec["selection"]
    out = ["## SKAB pump testbed (labelled real faults)", ""]
    out += [f"- {line}" for line in rec["messages"]]
    out += [""]
    out += _selection_block(sel)
    rate = rec["free_fa"] / rec["free_hours"] if rec["free_hours"] else math.nan
    out += [
        f"| threshold (calibrated on the first half of anomaly-free) | {rec['threshold']:.2f} |",
        f"| false alarms, second half of anomaly-free ({rec['free_rows_test']} rows, "
        f"{rec['free_hours']:.2f} h) | {rec['free_fa']} ({rate:.1f} per hour); at threshold 6: "
        f"{rec['free_fa_6']} |",
        "",
    ]
    for variant, text in (
        ("A", "theta(0) from anomaly-free, adapted on-line"),
        ("B", "theta(0) re-estimated on each file's leading normal part"),
    ):
        files = rec["files"]
        det = [f for f in files if f[variant]["detected"]]
        n_false = sum(f[variant]["false"] for f in files)
        hours = sum(f[variant]["normal_hours"] for f in files)
        n_before = sum(f[variant]["false_before"] for f in files)
        h_before = sum(f[variant]["before_hours"] for f in files)
        rate_before = n_before / h_before if h_before else math.nan
        n_inside = sum(f[variant]["n_inside"] for f in files)
        h_inside = sum(f[variant]["span_hours"] for f in files)
        chance = [1.0 - math.exp(-rate_before * f[variant]["span_hours"]) for f in files]
        delays = [f[variant]["delay_detect"] for f in det]
        delays_r = [f[variant]["delay_report"] for f in det]
        out += [f"### Variant {variant}: {text}", ""]
        out += [
            f"Detected {len(det)} of {len(files)} files; {n_false} false alarms in "
            f"{hours:.2f} h of normal data ({n_false / hours:.1f} per hour); median delay "
            f"{_num(float(np.median(delays)) if delays else math.nan, '.0f')} s to the "
            f"detection (window centre), "
            f"{_num(float(np.median(delays_r)) if delays_r else math.nan, '.0f')} s to the "
            "complete event.",
            f"Before the anomalies (monitored rows only) there are {n_before} alarms in "
            f"{h_before:.2f} h ({rate_before:.1f} per hour): at that rate an alarm would fall "
            f"into a labelled span by chance in {100 * float(np.mean(chance)):.0f} % of the "
            "files (mean over files of 1 - exp(-rate x span length)). Detection rates near "
            "that figure mean little. Inside the labelled spans the alarm rate is "
            f"{n_inside / h_inside:.1f} per hour ({n_inside} events in {h_inside:.2f} h).",
            "",
            "| file | rows | anomaly rows | detected | events in span | false alarms | delay "
            "(detect / report, s) | first diagnosis in span |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for f in files:
            v = f[variant]
            span = ", ".join(f"{a}-{b}" for a, b in f["spans"])
            first = "/".join(v["first"]) if v["first"] else "–"
            out.append(
                f"| {f['file']} | {f['rows']} | {span} | {'yes' if v['detected'] else 'no'} | "
                f"{v['n_inside']} | {v['false']} | {_num(v['delay_detect'], '.0f')} / "
                f"{_num(v['delay_report'], '.0f')} | {first} |"
            )
        out.append("")
    return out


def _rates(count: int, n: int) -> str:
    if count < 0:
        return "–"
    return f"{count} ({1e6 * count / n:,.0f} per 1e6; {1000 * count / n:.2f} per 1000)"


KIND_TEXT = {
    "derived": "derived (out of the box)",
    "derived x factor": "derived x inflation factor (prototype)",
    "calibrated": "calibrated on the estimation part (`calibrate_default_run`)",
    "normalised": "each g_i divided by sqrt(max(k_i, 1)) (prototype, reference engine)",
    "reference": "derived, reference engine (control for the prototype above)",
}


def _default_section(rec: dict, dr: dict) -> list[str]:
    """The default-mode subsection of one DaISy data set."""
    n_est, n_test = dr["n_est"], dr["n_test"]
    out = [
        "#### Default mode beside the paper mode",
        "",
        f"False alarms (first reports, by `detected_at`) on the untouched data: estimation part "
        f"({n_est} samples) and test part ({n_test} samples, not used for any choice).",
        "",
        "| mode | target (per 1e6) | threshold | false alarms, estimation part | "
        "false alarms, test part |",
        "|---|---|---|---|---|",
        f"| paper, calibrated on the estimation part | {1000 * FA_BUDGET:g} | "
        f"{rec['threshold']:.2f} | – | {_rates(rec['fa_test'], n_test)} |",
    ]
    for _, r in dr["fa"].iterrows():
        thr = "not calibratable" if not np.isfinite(r.threshold) else f"{r.threshold:.2f}"
        out.append(
            f"| default, {KIND_TEXT[r.threshold_kind]} | {r.target:g} | {thr} | "
            f"{_rates(int(r.fa_est), n_est)} | {_rates(int(r.fa_test), n_test)} |"
        )
    out += ["", *_inflation_table(dr), ""]
    out += [
        "Semi-synthetic faults (same onsets, faults and magnitudes as above, scored as in "
        "`arxfdi bench default-mode`: *exact* = best location and shape right and onset within "
        "±1 sample, ±3 for drifts; *coverage* = the true fault among the candidates with its "
        "onset range; *set size* = mean number of candidates of the detections; paper mode: one "
        "candidate, coverage = exact). *Chance* = onsets at which the untouched data already "
        "give a report in the scoring window.",
        "",
        "| configuration | chance | SNR | detected | type right | exact | coverage | set size | "
        "median magnitude error |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    t = dr["trials"]
    for cfg_name in t["config"].unique():
        sub = t[t["config"] == cfg_name]
        for snr in sorted(sub["snr"].unique()):
            x = sub[sub["snr"] == snr]
            det = x[x["detected"]]
            out.append(
                f"| {cfg_name} | {_pct(dr['chance'][cfg_name])} | {snr:g} | "
                f"{_pct(x['detected'].mean())} | {_pct(x['type_right'].mean())} | "
                f"{_pct(x['exact'].mean())} | {_pct(x['coverage'].mean())} | "
                f"{_num(det['size'].mean() if len(det) else math.nan, '.1f')} | "
                f"{_pct(x['mag_err'].median())} |"
            )
    out.append("")
    return out


def _inflation_table(dr: dict) -> list[str]:
    out = [
        "Residual analysis (default-mode engine with detection disabled; "
        "`residual_inflation` in `src/arxfdi/bench/realdata.py`): `s` the engine's noise scale at "
        "the "
        "end of the part, `k` the variance of the detection statistic implied by the residuals' "
        "clipped autocovariance (1 for white residuals of variance `s^2`), `measured` the robust "
        "variance of the short-span statistics `g_i(d, m + 1)` of the trace (the largest over the "
        "signatures), `max abs g` the largest of those statistics.",
        "",
        "| part | s | SD z (robust) | r(0) / s^2 | autocorrelation lags 1..5 | Ljung-Box p | "
        "max k, m + 1 samples | measured | max k, 3m + 1 samples | factor sqrt(max k) | "
        "max abs g |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, i in (("estimation", dr["inflation"]), ("test", dr["inflation_test"])):
        out.append(_inflation_row(name, i))
    return out


def _inflation_row(name: str, i: dict) -> str:
    acf = " ".join(f"{a:+.2f}" for a in i["acf"])
    return (
        f"| {name} | {i['scale']:.4g} | {i['sd_z']:.4g} ({i['robust_sd_z']:.4g}) | "
        f"{i['var_ratio']:.2f} | {acf} | {i['ljung_box_p']:.2g} | {np.nanmax(i['k_short']):.2f} "
        f"| {np.nanmax(i['g_sd'] ** 2):.2f} | {np.nanmax(i['k_long']):.2f} | {i['factor']:.2f} | "
        f"{i['max_abs_g']:.1f} |"
    )


def _skab_default_section(rec: dict) -> list[str]:
    files = rec["files"]
    out = [
        "### Default mode beside the paper mode (SKAB)",
        "",
        "Thresholds from the first half of anomaly-free (as for DaISy); false alarms on its "
        "second half; then both variants on the 22 labelled files. *Inside / before*: first "
        "reports per hour inside the labelled spans and in the monitored rows before them (the "
        "faults raise alarms when the first is well above the second). The default mode's "
        "`detected_at` is the onset hypothesis, so only the delay to the complete report is "
        "given.",
        "",
        "| configuration | threshold | false alarms, 2nd half of anomaly-free | variant | files "
        "detected | false alarms per hour (normal rows) | inside / before (per hour) | median "
        "delay to the report (s) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    labels = list(files[0]["modes"])
    for label in labels:
        if label == "paper":
            thr, fa = rec["threshold"], rec["free_fa"]
            name = "paper, calibrated (1000 per 1e6)"
        else:
            d = rec["default"][label]
            thr, fa = d["threshold"], d["fa_test"]
            name = label
        for v in ("A", "B"):
            fs = [f["modes"][label][v] for f in files]
            det = [f for f in fs if f["detected"]]
            n_false = sum(f["false"] for f in fs)
            hours = sum(f["normal_hours"] for f in fs)
            n_in = sum(f["n_inside"] for f in fs)
            h_in = sum(f["span_hours"] for f in fs)
            n_bf = sum(f["false_before"] for f in fs)
            h_bf = sum(f["before_hours"] for f in fs)
            delays = [f["delay_report"] for f in det]
            med = float(np.median(delays)) if delays else math.nan
            out.append(
                f"| {name} | {thr:.2f} | {fa} | {v} | {len(det)} of {len(fs)} | "
                f"{n_false / hours:.1f} | {n_in / h_in:.1f} / {n_bf / h_bf:.1f} | "
                f"{_num(med, '.0f')} |"
            )
    infl = next(iter(rec["default"].values()))["inflation"]
    out += [
        "",
        "Residual analysis on the first half of anomaly-free (as for DaISy):",
        "",
        "| part | s | SD z (robust) | r(0) / s^2 | autocorrelation lags 1..5 | Ljung-Box p | "
        "max k, m + 1 samples | measured | max k, 3m + 1 samples | factor sqrt(max k) | "
        "max abs g |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
        _inflation_row("anomaly-free, first half", infl),
        "",
    ]
    return out


CAVEATS = [
    "## Caveats (read before quoting a number)",
    "",
    "- The DaISy signals are real, the faults are not: they are added to the measured "
    "signals at known onsets. The real plants are not exactly ARX (see the free-run fits and "
    "Ljung-Box p-values), so the residual is neither white nor of SD `sigma_e`; the injected "
    "SNR refers to the identified `sigma_e` and the row *SD of the on-line residual* gives "
    "the factor by which the effective SNR differs.",
    "- The signature used for the magnitude is rebuilt from the diagnoser's on-line `theta` "
    "at the onset (the effect the fault really has on its residual), not from the batch "
    "estimate.",
    "- All trials of a data set share one untouched record: 12 onsets give a resolution of "
    "about 8 % per fault type, and the noise at each onset is the same for every fault type.",
    "- The thresholds are calibrated on a few hundred to 3000 samples, and the false-alarm "
    "counts of the test parts are small numbers: treat them as orders of magnitude.",
    "- Drifts are slow by construction (`omega` is a slope); within `3m` samples they are "
    "often taken for a step on another location, as on simulated data (PAPER-NOTES).",
    "- SKAB: the testbed runs at a constant set point, so the inputs barely excite the flow "
    "(free-run fit near zero); the centring on each file's leading normal part is needed "
    "because the ARX model has no constant and the operating point changes between days. "
    "The valve faults change the operating point; the robust identification partly absorbs "
    "that change. The labelled files' normal parts raise many more alarms than the second "
    "half of the anomaly-free file on which the threshold was calibrated.",
    "- Default mode: each trial continues the diagnoser from its state at the onset, so a "
    "false alarm just before it may still be open or accommodated; *chance* gives how often "
    "the untouched data already report in the scoring window. Detection rates near it mean "
    "little (winding with the derived threshold).",
    "- The inflation prototypes use `k` estimated on the estimation part (a few hundred to "
    "3000 samples); from its first 500 samples the factor differs (summary table), so an engine "
    "would need a running estimate over a long warm-up. The *normalised g* prototype runs on "
    "the readable reference engine, the other default-mode rows on the compiled kernel.",
    "",
]


def _revision() -> str:
    """``git describe --always`` of the repository, ``-dirty`` when ``src/`` differs from it
    (engines change; the page says which; the study's own outputs, this page and the
    identified configs, do not count)."""
    import subprocess

    try:
        out = subprocess.run(
            ["git", "describe", "--always"],
            cwd=repo_root(), capture_output=True, text=True, timeout=10,
        )  # fmt: skip
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no", "src"],
            cwd=repo_root(), capture_output=True, text=True, timeout=10,
        )  # fmt: skip
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    if out.returncode != 0 or not out.stdout.strip():
        return "unknown"
    return f"`{out.stdout.strip()}{'-dirty' if dirty.stdout.strip() else ''}`"


def write_page(daisy: list[dict], skab: dict | None, out: Path, elapsed: float) -> None:
    lines = [
        "# Validation on real measurements",
        "",
        "<!-- generated by `arxfdi bench real-data`; do not edit by hand -->",
        "",
        "Regenerate with `arxfdi bench real-data` (reads `../shared/data/`; "
        f"this run took {elapsed:.0f} s, source revision {_revision()}). The method, "
        "definitions and choices are in the docstring of `src/arxfdi/bench/realdata.py`; the short "
        "version:",
        "",
        "- **DaISy (semi-synthetic):** structure by BIC on the first half of the file, "
        "threshold calibrated on the untouched first half (at most 1 alarm per 1000 samples), "
        "faults of every shape at every location injected into the real second half at known "
        "onsets, with `omega = SNR sigma_e / ||h_i(0..m)||` (identified `theta` and `sigma_e`). "
        "Detected = an alarm (`t_D + m`) within `3m` samples of the onset; type right = true "
        "location and shape; isolated = type right and onset within one sample.",
        "- **SKAB (real labelled faults):** flow from current, voltage and pressure; every file "
        "centred on the means of its leading normal part; detection and false alarms against "
        "the `anomaly` labels.",
        '- **Both detection modes.** The tables first give the paper mode (`mode = "paper"`, '
        "threshold calibrated by replaying its statistic); each data set then has a *Default "
        'mode beside the paper mode* part for the configuration default (`mode = "default"`): '
        "its derived threshold out of the box, the same after `arxfdi calibrate`'s procedure on "
        "the first half, false alarms on the held-out half, a residual analysis, and the fault "
        "trials with candidate sets. The summary is [below](#the-default-mode-on-real-data-why-"
        "the-derived-threshold-misses-what-to-do).",
        "",
        "## On your own data",
        "",
        "```sh",
        "arxfdi identify normal.csv --config start.toml --out model.toml   # na, nb, nd by BIC",
        "arxfdi calibrate normal.csv --config model.toml --false-alarms-per-million 1 \\",
        "    --out tuned.toml                                              # both modes",
        "arxfdi diagnose new.csv --config tuned.toml --events events.jsonl",
        "```",
        "",
        "`start.toml` names the output and inputs (and `[data] time` if there is a time "
        "column); its orders are only the starting point of the search. `identify` prints the "
        "fits, the Ljung-Box test and the noise level, and writes them as comments into the "
        "new config. The configs used below are in `examples/real/` (starting points) and "
        "`examples/real/identified/` (results; `*-default.toml` in the default detection mode "
        "with its calibrated threshold; `*-commissioned.toml` from the new user's path "
        "below). `identify` writes the operating point (`[model] offsets`), the covariance of "
        "theta as `[identification] p0` and the noise model (`[noise]`), so the on-line "
        "estimate continues from the training data (the paper-mode tables below keep the "
        "earlier study's `p0 = 0.01 I`; see *Sensitivity to P(0)*).",
        "",
    ]
    if any("newuser" in r for r in daisy):
        from arxfdi.bench.realdata_newuser import newuser_section

        lines += newuser_section(
            [r["newuser"] for r in daisy if "newuser" in r],
            skab.get("newuser") if skab is not None else None,
        )
    lines += [
        "## DaISy data sets",
        "",
    ]
    for rec in daisy:
        lines += _daisy_section(rec)
        if "default" in rec:
            lines += _default_section(rec, rec["default"])
    if daisy:
        lines += [
            "### DaISy power plant: not studied",
            "",
            "`daisy-powerplant/powerplant.csv` has 200 samples: its first half (100 samples) is "
            "shorter than the warm-up (100 identification updates) plus the default mode's "
            "identification lag (`5m + 1` = 51) plus one window, so nothing could be calibrated "
            "or tested on it (its SOURCE.md also finds ARX worse than persistence for two of "
            "the three outputs).",
            "",
        ]
    if skab is not None:
        lines += _skab_section(skab)
        if skab.get("default"):
            lines += _skab_default_section(skab)
    if daisy and all("sensitivity" in r for r in daisy):
        lines += _sensitivity(daisy)
    lines += _verdict(daisy, skab)
    if any("default" in r for r in daisy):
        lines += _default_verdict(daisy, skab)
        _draw_curves(daisy, skab, out.parent / "figures" / FIGURE)
    lines += CAVEATS
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines) + "\n", encoding="utf-8")


def _sensitivity(daisy: list[dict]) -> list[str]:
    out = [
        "## Sensitivity to P(0)",
        "",
        f"The study starts the robust identification from the batch estimate with "
        f"`P(0) = {P0:g} I`. With the default `p0 = 1e4` (meant for an unknown `theta(0)`) the "
        "first samples pull the estimate away from the batch fit. The first row of each data set "
        "is the main study above; the second the same study with `p0 = 1e4` and half the onsets:",
        "",
        "| data set | p0 | threshold | false alarms (test part) | detected at SNR 10 | "
        "type right at SNR 10 |",
        "|---|---|---|---|---|---|",
    ]
    for rec in daisy:
        for r in (rec, rec["sensitivity"]):
            s10 = r["outcomes"][r["outcomes"]["snr"] == 10.0]
            out.append(
                f"| {rec['spec'].title} | {r['p0']:g} ({len(r['onsets'])} onsets) | "
                f"{r['threshold']:.2f} | {r['fa_test']} | "
                f"{_pct(s10['detected'].mean())} | {_pct(s10['type_right'].mean())} |"
            )
    out.append("")
    return out


def _verdict(daisy: list[dict], skab: dict | None) -> list[str]:
    out = ["## What works and what does not", ""]
    for rec in daisy:
        df = rec["outcomes"]
        s10 = df[df["snr"] == 10.0]
        s20 = df[df["snr"] == 20.0]
        out.append(
            f"- {rec['spec'].title}: threshold {rec['threshold']:.1f} (paper: 6); at SNR 10 "
            f"{_pct(s10['detected'].mean())} detected, {_pct(s10['type_right'].mean())} type "
            f"right; at SNR 20 {_pct(s20['detected'].mean())} / "
            f"{_pct(s20['type_right'].mean())}; residuals "
            f"{'white' if rec['selection'].white else 'not white'} (Ljung-Box p = "
            f"{rec['selection'].ljung_box_p:.2g})."
        )
        by_type = summarise(s20, ["type"])
        good = [t for t, r in by_type.iterrows() if r.type_accuracy >= 0.75]
        bad = [t for t, r in by_type.iterrows() if r.type_accuracy < 0.25]
        out.append(f"  - isolated right in >= 75 % at SNR 20: {', '.join(good) or 'none'}")
        out.append(f"  - isolated right in < 25 % at SNR 20: {', '.join(bad) or 'none'}")
    if skab is not None:
        a = skab["files"]
        out.append(
            f"- SKAB: variant A detects {sum(f['A']['detected'] for f in a)} of {len(a)} "
            f"files, variant B {sum(f['B']['detected'] for f in a)}; false alarms: "
            f"{sum(f['A']['false'] for f in a)} (A) and {sum(f['B']['false'] for f in a)} (B) "
            "outside the labelled spans."
        )
        for v in ("A", "B"):
            n_in = sum(f[v]["n_inside"] for f in a)
            h_in = sum(f[v]["span_hours"] for f in a)
            n_bf = sum(f[v]["false_before"] for f in a)
            h_bf = sum(f[v]["before_hours"] for f in a)
            r_in, r_bf = n_in / h_in, n_bf / h_bf
            verdict = (
                "clearly above" if r_in > 2 * r_bf else "not clearly above"
            )  # a factor 2 is the bar we set for "the faults raise alarms"
            out.append(
                f"  - variant {v}: alarm rate inside the labelled spans {r_in:.1f} per hour, "
                f"before them {r_bf:.1f} per hour: {verdict} the background; most "
                "'detections' are then the background alarm rate, not the faults."
                if verdict.startswith("not")
                else f"  - variant {v}: alarm rate inside the labelled spans {r_in:.1f} per "
                f"hour, before them {r_bf:.1f} per hour: {verdict} the background."
            )
    out.append("")
    return out


def _draw_curves(daisy: list[dict], skab: dict | None, path: Path) -> None:
    """False alarms per 1e6 samples of the held-out parts against the threshold (default mode)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from scipy import stats

    panels = []
    for rec in daisy:
        dr = rec["default"]
        cal = _fa_row(dr, 1000.0 * FA_BUDGET, "calibrated")
        panels.append(
            (rec["spec"].title, dr["curve"], dr["n_test"], dr["n_statistics"],
             _fa_row(dr, 1.0, "derived").threshold, None if cal is None else cal.threshold)
        )  # fmt: skip
    if skab is not None and skab.get("default"):
        sd = skab["default"]
        d0 = sd["default, derived (1 per 1e6)"]
        cal = sd.get("default, calibrated (1000 per 1e6)")
        panels.append(
            ("SKAB anomaly-free", d0["curve"], d0["n_test"], d0["n_statistics"], d0["threshold"],
             None if cal is None else cal["threshold"])
        )  # fmt: skip
    if not panels:
        return
    ncol = 3
    nrow = -(-(len(panels) + 1) // ncol)  # one cell for the legend
    fig = Figure(figsize=(3.6 * ncol, 3.0 * nrow), layout="constrained")
    FigureCanvasAgg(fig)
    grid = fig.subplots(nrow, ncol, sharey=True, squeeze=False).ravel()
    axes, spare = grid[: len(panels)], grid[len(panels) :]
    h = np.asarray(THRESHOLD_GRID)
    fine = np.linspace(h.min(), h.max(), 200)
    for ax, (title, curve, n, n_h, derived, cal) in zip(axes, panels, strict=True):
        rate = 1e6 * np.asarray(curve, dtype=float) / n
        floor = 1e6 / n / 3.0
        pos = rate > 0
        ax.semilogy(h[pos], rate[pos], "o-", color="C0", label="measured (test part)")
        ax.semilogy(h[~pos], np.full((~pos).sum(), floor), "o", mfc="none", color="C0",
                    label="none in the test part")  # fmt: skip
        ax.semilogy(fine, 1e6 * 2 * n_h * stats.norm.sf(fine), "--", color="0.4",
                    label="white Gaussian (Bonferroni bound)")  # fmt: skip
        ax.axhline(1e6 / n, color="0.6", lw=0.8, ls=":", label="one alarm in the test part")
        ax.axvline(derived, color="C1", lw=1.2, label="derived (target 1 per 1e6)")
        if cal is not None and np.isfinite(cal):
            ax.axvline(cal, color="C2", lw=1.2, ls="-.", label="calibrated (1000 per 1e6)")
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("threshold")
        ax.set_ylim(floor / 2.0, 1e6 / 5.0)
        ax.grid(True, alpha=0.3)
    for ax in grid[::ncol]:
        ax.set_ylabel("false alarms per 1e6 samples")
    handles, labels = axes[0].get_legend_handles_labels()
    for ax in spare:
        ax.axis("off")
    (spare[0] if len(spare) else axes[-1]).legend(handles, labels, fontsize=9, loc="center")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)


def _fa_row(dr: dict, target: float, kind: str) -> pd.Series | None:
    fa = dr["fa"]
    x = fa[(fa["target"] == target) & (fa["threshold_kind"] == kind)]
    return None if x.empty else x.iloc[0]


def _default_verdict(daisy: list[dict], skab: dict | None) -> list[str]:
    """Summary of the default mode on real data, the analysis and the advice (numbers: this run)."""
    big = 1000.0 * FA_BUDGET
    n_lo = min(r["default"]["n_test"] for r in daisy if "default" in r)
    n_hi = max(r["default"]["n_test"] for r in daisy if "default" in r)
    out = [
        "## The default mode on real data: why the derived threshold misses, what to do",
        "",
        "The default mode derives its threshold from `false_alarms_per_million` assuming that "
        "the residual is white and Gaussian with the variance `s^2` of its robust long-run "
        "scale (Bonferroni over the statistics: conservative on white data, see "
        "[default-mode.md](default-mode.md)). Measured on the held-out test parts (false "
        f"alarms per 1e6 samples; the test parts hold {n_lo} to {n_hi} samples, so one alarm is "
        f"{1e6 / n_hi:,.0f} to {1e6 / n_lo:,.0f} per 1e6):",
        "",
        "| data set | derived, target 1 | derived, target 1000 | calibrated at 1000 | "
        f"inflation factor (estimation part; first {SHORT_ESTIMATE} samples) | "
        "derived x factor, target 1 / 1000 | normalised g, target 1 / 1000 |",
        "|---|---|---|---|---|---|---|",
    ]

    def cell(r, n):
        if r is None or r.fa_test < 0:
            return "–"
        return f"{1e6 * r.fa_test / n:,.0f} (threshold {r.threshold:.2f})"

    for rec in daisy:
        dr = rec["default"]
        n = dr["n_test"]
        a, b = _fa_row(dr, 1.0, "derived"), _fa_row(dr, big, "derived")
        c = _fa_row(dr, big, "calibrated")
        f1, f2 = _fa_row(dr, 1.0, "derived x factor"), _fa_row(dr, big, "derived x factor")
        g1, g2 = _fa_row(dr, 1.0, "normalised"), _fa_row(dr, big, "normalised")
        out.append(
            f"| {rec['spec'].title} | {cell(a, n)} | {cell(b, n)} | {cell(c, n)} | "
            f"{dr['inflation']['factor']:.2f}; {dr['inflation_short']['factor']:.2f} | "
            f"{1e6 * f1.fa_test / n:,.0f} / {1e6 * f2.fa_test / n:,.0f} | "
            f"{1e6 * g1.fa_test / n:,.0f} / {1e6 * g2.fa_test / n:,.0f} |"
        )
    outl = [
        float(k)
        for r in daisy
        for lab, k in zip(r["default"]["inflation"]["labels"], r["default"]["inflation"]["k_short"],
                          strict=True)
        if lab.endswith("/outlier")
    ]  # fmt: skip
    k_out = (min(outl), max(outl))
    k_pers = max(float(np.nanmax(r["default"]["inflation"]["k_long"])) for r in daisy)
    out += [
        "",
        f"![false alarms against the threshold](figures/{FIGURE})",
        "",
        "*False alarms per 1e6 samples of the held-out half against an explicit threshold "
        "(default mode; hollow circles: none in the held-out half, drawn below the one-alarm "
        "line), with the white-Gaussian Bonferroni bound `2 N_h Q(c)` the derivation assumes, "
        "the derived and the calibrated thresholds.*",
        "",
        "**Why.** The statistic `g_i = h_i' Z / (s ||h_i||)` has variance "
        "`k_i = h_i' R h_i / (s^2 ||h_i||^2)` when the residuals have autocovariance `R` (the "
        "tables *Residual analysis* above); the derived threshold assumes `k_i = 1`. What moves "
        "`k_i` or the tail on these data:",
        "",
    ]
    for rec in daisy:
        dr = rec["default"]
        e, t = dr["inflation"], dr["inflation_test"]
        a = _fa_row(dr, 1.0, "derived")
        why = []
        if abs(t["var_ratio"] - 1.0) > 0.1:
            why.append(
                f"the scale `s` = {t['scale']:.3g} is {'above' if t['var_ratio'] < 1 else 'below'}"
                f" the level of the test part's residuals (`r(0) / s^2` = {t['var_ratio']:.2f}; "
                f"estimation part {e['var_ratio']:.2f})"
            )
        if t["ljung_box_p"] < 0.05 or e["ljung_box_p"] < 0.05:
            why.append(
                f"the residuals are correlated (Ljung-Box p = {e['ljung_box_p']:.2g} / "
                f"{t['ljung_box_p']:.2g}, estimation / test), so `k` of the persistent signatures "
                f"reaches {np.nanmax(e['k_long']):.2f} / {np.nanmax(t['k_long']):.2f} over "
                "`3m + 1` samples"
            )
        if np.isfinite(t["max_abs_g"]) and t["max_abs_g"] > 2.0 * a.threshold:
            why.append(
                f"the 'fault-free' test part holds an event with `|g|` = {t['max_abs_g']:.0f}, "
                "more than twice the derived threshold: a real disturbance, counted as a "
                "false alarm"
            )
        outcome = (
            "no false alarm on the test part" if a.fa_test == 0 else f"{a.fa_test} false alarm(s)"
        )
        out.append(
            f"- {rec['spec'].title}: derived threshold {a.threshold:.2f} (target 1 per 1e6), "
            f"{outcome}; " + ("; ".join(why) if why else "residuals close to the assumption") + "."
        )
    out += [
        "",
        "So the derived threshold under-shoots (too many alarms) where residuals are correlated "
        "or heavier-tailed than Gaussian, and over-shoots where the scale was learnt on noisier "
        "data than those monitored; correlation enters through `k`, which for steps and drifts "
        "sums the autocorrelations over many lags (`k` over `3m + 1` samples up to "
        f"{k_pers:.2f} on the estimation parts), while `k` of the outlier signatures stays "
        f"between {k_out[0]:.2f} and {k_out[1]:.2f}.",
        "",
        "**What to do on your own data.** (1) `arxfdi identify` on normal data for the orders "
        "(its Ljung-Box line: *not white* means the derived threshold will be too low for steps "
        "and drifts); (2) `arxfdi calibrate` on normal data (in the default mode it bisects over "
        "full runs of the real decision) with a target the data can check: with `n` samples the "
        "smallest meaningful target is about `1e6 / n` per 1e6 (a few alarms must be allowed), "
        "for example 1000 per 1e6 on a few thousand samples; (3) count the false alarms on a "
        "second normal record that calibration did not see, as above, since a threshold "
        "calibrated on a few thousand samples is uncertain.",
        "",
        "**Prototypes of an engine fix (not in the engine).** Estimate `k_i` on fault-free "
        "data before monitoring (here the estimation part; the column also gives the estimate "
        f"from its first {SHORT_ESTIMATE} samples, about what an engine would have after a "
        "longer warm-up) from the clipped residual autocovariance, then either (a) multiply the "
        "derived threshold by `sqrt(max_i k_i)` (*derived x factor*), or (b) divide each `g_i` by "
        "its own `sqrt(max(k_i, 1))` and keep the derived threshold (*normalised g*, "
        "`normalised_diagnoser`: a subclass of the reference engine in "
        "`arxfdi/bench/realdata.py`). Both "
        "address correlation only, not a scale that changes after the estimation or genuine "
        "events in the data; (a) raises the threshold of every signature, outliers included, "
        "which also suppresses heavy-tailed events, (b) keeps the outlier signatures' power. "
        "Their effect on the faults at SNR 10 (from the trial tables; chance = onsets whose "
        "scoring window already holds a report of the untouched data):",
        "",
        "| data set | configuration | chance | detected | exact | coverage | set size |",
        "|---|---|---|---|---|---|---|",
    ]
    for rec in daisy:
        dr = rec["default"]
        t = dr["trials"]
        t10 = t[t["snr"] == 10.0]
        for cfg_name in t10["config"].unique():
            x = t10[t10["config"] == cfg_name]
            det = x[x["detected"]]
            out.append(
                f"| {rec['spec'].title} | {cfg_name} | {_pct(dr['chance'][cfg_name])} | "
                f"{_pct(x['detected'].mean())} | {_pct(x['exact'].mean())} | "
                f"{_pct(x['coverage'].mean())} | "
                f"{_num(det['size'].mean() if len(det) else math.nan, '.1f')} |"
            )
    out += [""]
    if skab is not None and skab.get("default"):
        sd = skab["default"]
        files = skab["files"]

        def rates(label: str, v: str) -> tuple[float, float, float]:
            fs = [f["modes"][label][v] for f in files]
            hours = sum(f["normal_hours"] for f in fs)
            r_in = sum(f["n_inside"] for f in fs) / sum(f["span_hours"] for f in fs)
            r_bf = sum(f["false_before"] for f in fs) / sum(f["before_hours"] for f in fs)
            return sum(f["false"] for f in fs) / hours, r_in, r_bf

        lab = "default, derived (1 per 1e6)"
        if lab in sd:
            fa_p, in_p, bf_p = rates("paper", "A")
            fa_d, in_d, bf_d = rates(lab, "A")
            infl = sd[lab]["inflation"]
            out += [
                f"- SKAB (variant A): the derived threshold {sd[lab]['threshold']:.2f} gives "
                f"{fa_d:.1f} false alarms per hour in the labelled files' normal rows against "
                f"{fa_p:.1f} for the calibrated paper mode; inside the labelled spans "
                f"{in_d:.1f} reports per hour against {bf_d:.1f} before them (paper mode: "
                f"{in_p:.1f} against {bf_p:.1f}). Inflation factor {infl['factor']:.2f} "
                f"(lag-1..5 autocorrelations {' '.join(f'{x:+.2f}' for x in infl['acf'])}).",
                "",
            ]
    return out
