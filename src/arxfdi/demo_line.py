"""``arxfdi demo line``: the built-in 4-zone tension line, three faults, fused diagnosis.

The plant is :mod:`arxfdi.line` (4 zones, each the paper's T2 subsystem, tension couplings
scaled by 0.5 so that the coupled line is stable; white zone noises of std ``sigma_e``; PRBS
speed set points).  The scenario adds to the *recorded* signals:

* a tension-sensor bias: step ``omega = 1.0`` on T2 from sample 1200;
* a speed set-point drift: ``omega = 0.5`` per sample on df2 from sample 2000;
* an outlier ``omega = 3.0`` on T3 at sample 2600,

and diagnoses them on-line (robust identification of every zone from ``theta(0) = 0``) with
:class:`arxfdi.plant.PlantDiagnoser`.  The output folder holds ``data.csv``, ``config.toml``
(the plant configuration), ``events.jsonl``, ``trace.csv`` and ``report.html`` with figures; the
diagnosis is run from the written files, so ``PlantDiagnoser.from_config("config.toml")``
on ``data.csv`` reproduces ``events.jsonl``.

Scoring: a fault is diagnosed *right* when the first event (revision 0) reported after its onset
names its signal and shape, with the onset within +-1 sample (+-3 for the drift); any other
first report is a false alarm.
"""

from __future__ import annotations

import html
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from arxfdi.errors import ArxfdiError
from arxfdi.fusion import FusedEvent
from arxfdi.line import DEFAULT_COUPLING, LineFault, line_config, line_stability, simulate_line

__all__ = ["LINE_FAULTS", "LINE_N", "LINE_SEED", "LINE_SIGMA_E", "run_line", "score_line"]

LINE_SEED = 0  # the first seed, not chosen among others (docs/mimo.md has the statistics)
LINE_SIGMA_E = 0.2
LINE_N = 3000
LINE_ZONES = 4
LINE_FAULTS = (
    LineFault("T2", "step", 1200, 1.0),
    LineFault("df2", "drift", 2000, 0.5),
    LineFault("T3", "outlier", 2600, 3.0),
)
ONSET_TOL = {"outlier": 1, "step": 1, "drift": 3}
UNITS = {f"T{i}": "t.u." for i in range(1, LINE_ZONES + 1)} | {
    f"df{i}": "s.u." for i in range(LINE_ZONES + 1)
}


@dataclass(frozen=True)
class LineScore:
    fault: LineFault
    event: FusedEvent | None

    @property
    def right(self) -> bool:
        ev, f = self.event, self.fault
        return (
            ev is not None
            and ev.location == f.location
            and ev.shape == f.shape
            and abs(ev.occurred_at - f.onset) <= ONSET_TOL[str(f.shape)]
        )


def score_line(
    events: list[FusedEvent], faults=LINE_FAULTS
) -> tuple[list[LineScore], list[FusedEvent]]:
    """Match each fault with the first new event reported after its onset; the rest are false."""
    firsts = [e for e in events if e.revision == 0]
    scores, used = [], set()
    for f in sorted(faults, key=lambda f: f.onset):
        ev = next((e for e in firsts if e.reported_at >= f.onset and e.id not in used), None)
        if ev is not None:
            used.add(ev.id)
        scores.append(LineScore(f, ev))
    return scores, [e for e in firsts if e.id not in used]


def run_line(
    out: str | Path = Path("out/line"),
    *,
    force: bool = False,
    console=None,
    seed: int = LINE_SEED,
    report: bool = True,
    engine: str = "auto",
) -> int:
    """Run the scenario; write ``out/``; return 0 when every fault is right and none is false."""
    from arxfdi.output import write_events, write_trace
    from arxfdi.plant import PlantDiagnoser, load_plant_config, plant_config_to_toml

    out = Path(out)
    if out.exists():
        if not out.is_dir():
            raise ArxfdiError(f"{out}: exists and is not a folder")
        if any(out.iterdir()) and not force:
            raise ArxfdiError(f"{out}: folder is not empty; pass --force to overwrite it")
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()

    def say(text: str) -> None:
        if console is not None:
            console.print(f"[dim]{time.perf_counter() - t0:5.1f} s[/]  {text}", highlight=False)

    stab = line_stability(LINE_ZONES, DEFAULT_COUPLING)
    paper = line_stability(LINE_ZONES, 1.0)
    say(f"{stab}; at the paper's gains: {paper}")
    meas, _ = simulate_line(
        LINE_N, n_zones=LINE_ZONES, sigma_e=LINE_SIGMA_E, rng=seed, faults=list(LINE_FAULTS)
    )
    data_path, cfg_path = out / "data.csv", out / "config.toml"
    cfg = dict(line_config(LINE_ZONES), name="tension-line", units=UNITS)
    data_path.write_text(meas.to_csv(index=False, float_format="%.10g"), encoding="utf-8")
    cfg_path.write_text(plant_config_to_toml(load_plant_config(cfg)), encoding="utf-8")
    say(f"simulated {LINE_N} samples (seed {seed}, sigma_e {LINE_SIGMA_E:g}); faults:")
    for f in LINE_FAULTS:
        say(f"   {f.shape} {f.omega:g} on {f.location} at {f.onset}")
    say(f"diagnosing {data_path.name} with {cfg_path.name} (4 subsystems + fusion) ...")
    diag = PlantDiagnoser.from_config(cfg_path, engine=engine)
    result = diag.process(pd.read_csv(data_path))
    write_events(out / "events.jsonl", result.events, overwrite=True)
    write_trace(out / "trace.csv", result.trace, overwrite=True)
    scores, false = score_line(result.events)
    say(f"done: {len(result.events)} fused event(s), threshold |chi| >= {diag.threshold:.3f}")
    if report:
        path = _write_report(out, meas, result, diag, scores, false, stab, paper, seed)
        say(f"report: {path}")
    ok = all(s.right for s in scores) and not false
    if console is not None:
        _print(console, result, scores, false, diag)
        console.print(
            "[green]all three faults diagnosed right, no false alarm[/]"
            if ok
            else "[red]not all faults diagnosed right: see the table[/]"
        )
    return 0 if ok else 1


def _event_rows(events: list[FusedEvent]) -> list[list[str]]:
    rows = []
    for e in events:
        rows.append(
            [
                f"{e.id}" + (f".{e.revision}" if e.revision else ""),
                str(e.detected_at),
                str(e.occurred_at),
                e.location,
                e.shape,
                f"{e.magnitude:.4g} {e.unit}".strip(),
                f"{e.t_statistic:.3g}",
                ", ".join(f"{s['name']} {s['statistic']:.1f}" for s in e.subsystems),
                ", ".join(e.other_signals) or "-",
                str(e.reported_at),
            ]
        )
    return rows


_EVENT_HEADER = [
    "id",
    "detected",
    "onset",
    "signal",
    "shape",
    "magnitude",
    "chi",
    "subsystems (chi_k)",
    "other candidates",
    "reported",
]


def _score_rows(scores: list[LineScore]) -> list[list[str]]:
    rows = []
    for s in scores:
        f, e = s.fault, s.event
        rows.append(
            [
                f"{f.shape} {f.omega:g} on {f.location} at {f.onset}",
                "-" if e is None else f"{e.shape} on {e.location} at {e.occurred_at}",
                "-" if e is None else f"{e.magnitude:.4g}",
                "-" if e is None else str(e.reported_at - f.onset),
                "right" if s.right else "WRONG",
            ]
        )
    return rows


_SCORE_HEADER = ["injected", "diagnosed (first report)", "magnitude", "delay", "verdict"]


def _print(console, result, scores, false, diag) -> None:
    from rich.table import Table

    t = Table(title="Fused fault events (4-zone tension line)")
    for col in _EVENT_HEADER:
        t.add_column(col)
    for row in _event_rows(result.events):
        t.add_row(*row)
    console.print(t)
    s = Table(title="Injected against diagnosed")
    for col in _SCORE_HEADER:
        s.add_column(col)
    for row in _score_rows(scores):
        s.add_row(*row)
    console.print(s)
    n_paper = {}
    for ev in result.subsystem_events:
        n_paper[ev.output] = n_paper.get(ev.output, 0) + 1
    console.print(
        "per-subsystem paper procedure (threshold 6), events per zone: "
        + ", ".join(f"{k} {n_paper.get(k, 0)}" for k in diag.names),
        highlight=False,
    )
    if false:
        console.print(f"[red]{len(false)} false alarm(s)[/]")


# ---------------------------------------------------------------------- report
def _write_report(out, meas, result, diag, scores, false, stab, paper, seed) -> Path:
    from matplotlib.figure import Figure  # Agg canvas on savefig; no global backend switched

    fig_dir = out / "figures"
    fig_dir.mkdir(exist_ok=True)
    tr = result.trace
    figs: list[tuple[str, str]] = []
    onsets = [(f.onset, f"{f.shape} on {f.location}") for f in LINE_FAULTS]

    def marks(ax) -> None:
        for t, _ in onsets:
            ax.axvline(t, color="tab:red", lw=0.8, ls="--")
        for e in result.events:
            if e.revision == 0:
                ax.axvline(e.reported_at, color="tab:green", lw=0.8, ls=":")

    # 1. measured tensions
    f = Figure(figsize=(10, 6), layout="constrained")
    axes = f.subplots(LINE_ZONES, 1, sharex=True)
    for k, ax in enumerate(axes):
        name = f"T{k + 1}"
        ax.plot(meas.index, meas[name], lw=0.6)
        ax.set_ylabel(f"{name} [t.u.]")
        marks(ax)
    axes[0].set_title("Recorded tensions (red dashed: fault onsets; green dotted: fused reports)")
    axes[-1].set_xlabel("sample")
    f.savefig(fig_dir / "tensions.png")
    figs.append(("tensions.png", "Recorded zone tensions with the injected fault onsets."))
    # 2. residuals per zone
    f = Figure(figsize=(10, 6), layout="constrained")
    axes = f.subplots(LINE_ZONES, 1, sharex=True)
    for k, (ax, name) in enumerate(zip(axes, diag.names, strict=True)):
        ax.plot(
            tr["sample"], tr[f"z:{name}"], lw=0.5, label="z (faults removed after their report)"
        )
        s = tr[f"sigma:{name}"]
        ax.plot(tr["sample"], 3 * s, color="k", lw=0.6, label="+-3 sigma_k")
        ax.plot(tr["sample"], -3 * s, color="k", lw=0.6)
        ax.set_ylabel(f"z {name} [t.u.]")
        ax.set_ylim(-2, 2)
        marks(ax)
        if k == 0:
            ax.legend(loc="upper right", fontsize=8)
    axes[0].set_title("Residuals z_k of the zones (a-priori prediction errors, eq. 12)")
    axes[-1].set_xlabel("sample")
    f.savefig(fig_dir / "residuals.png")
    figs.append(("residuals.png", "Residuals of the four zone diagnosers and 3 sigma_k."))
    # 3. fused statistic against the per-subsystem paper statistic
    f = Figure(figsize=(10, 4.5), layout="constrained")
    ax = f.subplots()
    for name in diag.names:
        ax.plot(
            tr["sample"], tr[f"paper_t:{name}"], lw=0.4, alpha=0.6, label=f"paper max|t| {name}"
        )
    ax.plot(tr["sample"], tr["stat"], color="k", lw=0.8, label="fused scan max|chi|")
    ax.axhline(
        diag.threshold, color="k", ls="--", lw=0.8, label=f"fused threshold {diag.threshold:.2f}"
    )
    ax.axhline(6.0, color="tab:gray", ls=":", lw=0.8, label="paper threshold 6")
    ax.set_yscale("log")
    ax.set_ylim(0.3, None)
    ax.set_xlabel("sample")
    ax.set_ylabel("statistic (dimensionless)")
    ax.set_title("Detection statistics: fused scan (noise-scale chi) and per-subsystem t")
    marks(ax)
    ax.legend(loc="upper left", fontsize=8, ncol=3)
    f.savefig(fig_dir / "statistics.png")
    figs.append(
        (
            "statistics.png",
            "Fused scan statistic (black; blank while an isolation is open) against the "
            "paper's per-subsystem window t statistics.",
        )
    )
    # 4. parameters a1 of every zone
    f = Figure(figsize=(10, 3.5), layout="constrained")
    ax = f.subplots()
    for name in diag.names:
        ax.plot(tr["sample"], tr[f"{name}:a1"], lw=0.7, label=f"a1 {name}")
    ax.axhline(0.9461, color="k", ls="--", lw=0.8, label="true a1")
    ax.set_ylim(0.5, 1.3)
    ax.set_xlabel("sample")
    ax.set_ylabel("a1 (dimensionless)")
    ax.set_title("On-line robust identification: a1 of every zone")
    marks(ax)
    ax.legend(fontsize=8, ncol=5)
    f.savefig(fig_dir / "parameters.png")
    figs.append(("parameters.png", "Identified a1 of each zone (true value dashed)."))
    # 5. per event: residuals of the subsystems the signal enters, with the fitted signature
    for e in [e for e in result.events if e.revision == 0][:4]:
        name = f"event{e.id}.png"
        _fig_event(Figure, fig_dir / name, tr, e, diag)
        figs.append(
            (
                name,
                f"Event {e.id}: residuals of the subsystems that {e.location} enters around the "
                f"onset {e.occurred_at}, with the jointly fitted {e.shape} (one magnitude "
                f"{e.magnitude:.3g}) through each subsystem's P_L.",
            )
        )
    parts = [
        "<h1>arxfdi: 4-zone strip-tension line, fused diagnosis</h1>",
        f"<p>{html.escape(str(stab))}. At the paper's gains: {html.escape(str(paper))}.</p>",
        "<p>"
        + html.escape(
            f"Each zone is the paper's T2 subsystem (tension couplings x{DEFAULT_COUPLING:g}); "
            f"{LINE_N} samples, seed {seed}, zone noise std {LINE_SIGMA_E:g}; on-line robust "
            "identification from theta(0) = 0; fused detection |chi| >= "
            f"{diag.threshold:.3f} (false_alarms_per_million = 1 per subsystem); candidate "
            "sets by the likelihood-ratio test at level 0.05. Units: t.u. tension units, s.u. "
            "speed set-point units."
        )
        + "</p>",
        "<h2>Injected against diagnosed</h2>",
        _html_table(_SCORE_HEADER, _score_rows(scores)),
        f"<p>False alarms: {len(false)}.</p>",
        "<h2>Fused events</h2>",
        _html_table(_EVENT_HEADER, _event_rows(result.events)),
        "<h2>Figures</h2>",
    ]
    for fn, cap in figs:
        parts.append(
            f'<figure><img src="figures/{fn}" alt="{fn}"><figcaption>{html.escape(cap)}'
            "</figcaption></figure>"
        )
    parts.append(
        "<h2>Candidates of each event</h2><pre>"
        + html.escape(
            "\n".join(
                json.dumps({"id": e.id, "revision": e.revision, "candidates": list(e.candidates)})
                for e in result.events
            )
        )
        + "</pre>"
    )
    page = (
        '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8"><title>arxfdi demo line'
        "</title><style>body{font-family:sans-serif;max-width:1100px;margin:auto}"
        "table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:2px 6px}"
        "img{max-width:100%}</style></head><body>\n" + "\n".join(parts) + "\n</body></html>\n"
    )
    path = out / "report.html"
    path.write_text(page, encoding="utf-8")
    return path


def _fig_event(Figure, path: Path, tr: pd.DataFrame, ev: FusedEvent, diag) -> None:
    from arxfdi.fusion import local_signatures, shape_matrix

    subs = [s["name"] for s in ev.subsystems]
    f = Figure(figsize=(10, 2.2 * len(subs) + 0.6), layout="constrained")
    axes = np.atleast_1d(f.subplots(len(subs), 1, sharex=True))
    a, b = ev.occurred_at - diag.m, ev.reported_at + 1
    rows = tr[(tr["sample"] >= a) & (tr["sample"] < b)]
    shape_i = [s.name for s in diag.cmap.shapes].index(ev.shape)
    for ax, sname, info in zip(axes, subs, ev.subsystems, strict=True):
        k = diag.names.index(sname)
        d = diag.subsystems[k]
        local = d.structure.output if info["role"] == "output" else ev.location
        if info["role"] == "noise":
            local = "noise"
        theta = rows[[f"{sname}:{p}" for p in d.structure.param_names]].to_numpy()[-1]
        S = shape_matrix(diag.cmap.shapes, diag._S.shape[1], b - ev.occurred_at)
        g = local_signatures(d.structure, theta, [local], S)[0, shape_i]
        smp = rows["sample"].to_numpy()
        fit = np.zeros(len(rows))
        post = smp >= ev.occurred_at
        fit[post] = ev.magnitude * g[smp[post] - ev.occurred_at]
        # the trace holds each residual as it arrived: up to the report it still has the fault
        ax.plot(smp, rows[f"z:{sname}"], ".-", lw=0.6, ms=3, label="residual z_k")
        ax.plot(rows["sample"], fit, color="tab:red", lw=1.2, label="omega g_k (joint fit)")
        ax.axvline(ev.occurred_at, color="tab:red", ls="--", lw=0.8)
        ax.set_ylabel(f"z {sname} [t.u.]")
        ax.set_title(f"{sname}: {ev.location} as {info['role']}, chi_k = {info['statistic']:.1f}")
        ax.legend(fontsize=8, loc="upper left")
    axes[-1].set_xlabel("sample")
    f.savefig(path)


def _html_table(header: list[str], rows: list[list[Any]]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in r) + "</tr>" for r in rows
    )
    return f"<table><tr>{head}</tr>{body}</table>"
