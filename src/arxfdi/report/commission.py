"""The commissioning report: ``arxfdi identify --report DIR`` (docs/commissioning.md).

Renders a :class:`arxfdi.tune.commission.Commissioning` (computed in the tune wing; this module
only draws and writes) as ``DIR/commissioning.html`` with three figures in ``DIR/figures/``:
the fit (measured output, one-step prediction, free-run simulation), the residual's
autocorrelations against the white-noise band, and its distribution on a log scale beside the
Gaussian and the Student-t of the noise model.  Same look, overwrite and escaping rules as the
diagnosis reports (:mod:`arxfdi.report.html`).
"""

from __future__ import annotations

import html
import math
from pathlib import Path
from typing import Any

import numpy as np

from arxfdi.errors import ArxfdiError
from arxfdi.report.html import FIGURE_DIR, RC, html_page, html_table

__all__ = ["FIGURES", "write_commissioning_report", "write_plant_commissioning_report"]

FIGURES = ("commission-fit.png", "commission-acf.png", "commission-residual.png")
PAGE = "commissioning.html"


def _fmt(x: float, spec: str = ".4g") -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "–"
    if isinstance(x, float) and math.isinf(x):
        return "never"
    return format(x, spec)


def _figure(width: float, height: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _fig_fit(com, path: Path) -> None:
    fig = _figure(10, 3.6)
    ax = fig.add_subplot()
    rows = com.rows
    n = min(rows.size, 600)  # the first stretch: readable, the fits are numbers above
    x = rows[:n]
    ax.plot(x, com.y[:n], color="black", lw=1.0, label="measured (minus operating point)")
    ax.plot(x, com.one_step[:n], color="tab:blue", lw=0.9, label="one-step prediction")
    ax.plot(x, com.free_run[:n], color="tab:orange", lw=0.9, label="free-run simulation")
    ax.set_xlabel("data row")
    ax.set_ylabel(com.selection.structure.output)
    ax.legend(loc="upper right")
    fig.savefig(path)


def _fig_acf(com, path: Path) -> None:
    fig = _figure(7, 3.2)
    ax = fig.add_subplot()
    lags = np.arange(1, com.acf.size + 1)
    ax.bar(lags, com.acf, color="tab:blue", width=0.6)
    ax.axhline(com.acf_band, color="tab:red", ls="--", lw=1)
    ax.axhline(-com.acf_band, color="tab:red", ls="--", lw=1, label="white noise, 95 %")
    ax.axhline(0, color="black", lw=0.8)
    ax.set_xlabel("lag (samples)")
    ax.set_ylabel("autocorrelation of e")
    ax.legend(loc="upper right")
    fig.savefig(path)


def _fig_residual(com, path: Path) -> None:
    from scipy import stats

    e = com.selection.residuals
    e = e[np.isfinite(e)]
    nm = com.selection.noise
    s = nm.scale
    x = e / s
    fig = _figure(7, 3.6)
    ax = fig.add_subplot()
    lim = max(4.0, float(np.max(np.abs(x))) * 1.05)
    bins = np.linspace(-lim, lim, 81)
    ax.hist(x, bins=bins, density=True, color="tab:blue", alpha=0.6, label="residual / scale")
    grid = np.linspace(-lim, lim, 400)
    ax.plot(grid, stats.norm.pdf(grid, 0, nm.sd / s), color="black", lw=1, label="Gaussian")
    if nm.dof is not None:
        scale_t = nm.sd / s / math.sqrt(nm.dof / (nm.dof - 2))
        ax.plot(
            grid,
            stats.t.pdf(grid, nm.dof, 0, scale_t),
            color="tab:red",
            lw=1,
            label=f"Student-t, {nm.dof:.3g} dof",
        )
    ax.set_yscale("log")
    ax.set_ylim(0.5 / (x.size * (bins[1] - bins[0])), None)
    ax.set_xlabel("e / robust scale")
    ax.set_ylabel("density")
    ax.legend(loc="upper right")
    fig.savefig(path)


def _p(text: str) -> str:
    return f"<p>{html.escape(text)}</p>"


def _fit_parts(com, figures: tuple[str, str, str] = FIGURES, h: int = 2) -> list[str]:
    """The fit and residual sections of one (sub)system: ``com`` has the fields of
    :class:`arxfdi.tune.plant_commission.SubsystemFit`; headings at level ``h``."""
    sel = com.selection
    nm = sel.noise
    parts: list[str] = []
    parts.append(f"<h{h}>Fit</h{h}>")
    parts.append(
        html_table(
            ["quantity", "value"],
            [
                ["structure", f"{sel.describe()} ({sel.structure.n_params} parameters)"],
                [
                    "criterion",
                    f"{sel.criterion.upper()} = {sel.criterion_value:.6g}, "
                    f"{sel.n_evaluated} candidates ({sel.search} search)",
                ],
                ["estimation rows", f"N = {sel.n_rows} from row {sel.first_row}"],
                ["noise level sigma_e", f"{sel.sigma_e:.6g}"],
                [
                    "fit one-step / free-run (NRMSE %)",
                    f"{sel.fit_one_step:.1f} / {sel.fit_free_run:.1f}",
                ],
                [
                    "hold-out one-step / free-run",
                    f"{sel.holdout_fit_one_step:.1f} / {sel.holdout_fit_free_run:.1f}",
                ],
                ["stability of A(q)", "stable" if sel.stable else "UNSTABLE"],
            ],
        )
    )
    if sel.offsets:
        parts.append(f"<h{h + 1}>Operating point ([model] offsets)</h{h + 1}>")
        parts.append(
            html_table(
                ["signal", "operating point", "SD in the training data"],
                [
                    [k, f"{v:.6g}", _fmt(sel.signal_sd.get(k, math.nan))]
                    for k, v in sel.offsets.items()
                ],
                left={"signal"},
            )
        )
    parts.append(
        f'<figure><img src="{FIGURE_DIR}/{figures[0]}" alt="fit"><figcaption>The first '
        "rows of the estimation sample: measured output, one-step prediction and free-run "
        "simulation (deviations from the operating point).</figcaption></figure>"
    )
    parts.append(f"<h{h}>Residual: whiteness and distribution (the noise model)</h{h}>")
    white = "white" if sel.white else "NOT white"
    tails = f"Student-t with {nm.dof:.3g} degrees of freedom" if nm.dof else "Gaussian"
    colour = (", ".join(f"{c:+.3f}" for c in nm.ar)) if nm.ar else "none (AR order 0 by BIC)"
    parts.append(
        html_table(
            ["quantity", "value"],
            [
                [
                    "Ljung-Box",
                    f"Q = {sel.ljung_box_q:.1f} over {sel.ljung_box_lags} lags, "
                    f"p = {sel.ljung_box_p:.3g} ({white})",
                ],
                ["[noise] scale (robust) / SD", f"{nm.scale:.6g} / {nm.sd:.6g}"],
                ["[noise] samples", str(nm.n)],
                [
                    "skewness / excess kurtosis",
                    f"{nm.skewness:.2f} / {nm.excess_kurtosis:.2f} (Gaussian: 0 / 0)",
                ],
                [
                    "|e| / scale: quantile 0.99, 0.999, largest",
                    f"{nm.q99:.2f}, {nm.q999:.2f}, {nm.max_abs:.1f} (Gaussian: 2.58, 3.29)",
                ],
                ["tails ([noise] dof)", f"{tails} (likelihood ratio {nm.loglik_ratio:.1f})"],
                ["colour ([noise] ar)", colour],
                ["long-run variance / variance", f"{nm.long_run_ratio:.2f} (white: 1)"],
                *(
                    [
                        [
                            f"variance ratio of {nm.span} innovations (the longest window)",
                            f"{nm.variance_ratio:.2f} (white: 1 +- {nm.variance_ratio_se:.2f})"
                            + (
                                ": colour at low frequencies the AR model misses"
                                if nm.low_frequency_colour
                                else ""
                            ),
                        ]
                    ]
                    if nm.span
                    else []
                ),
            ],
        )
    )
    parts.append(
        f'<figure><img src="{FIGURE_DIR}/{figures[1]}" alt="acf"><figcaption>Autocorrelations '
        "of the one-step residual; outside the dashed band the residual is not white at the "
        "5 % level (each lag on its own).</figcaption></figure>"
    )
    parts.append(
        f'<figure><img src="{FIGURE_DIR}/{figures[2]}" alt="residual"><figcaption>Distribution '
        "of the residual over its robust scale (log density): heavy tails show as mass far "
        "above the Gaussian curve.</figcaption></figure>"
    )
    return parts


def _tail_rows(a, samples: str) -> list[list[str]]:
    """The false-alarm table's rows of the tail fit (rates per 1e6 ``samples``)."""
    lo, hi = a.expected_interval
    return [
        [
            f"expected false alarms per 1e6 {samples} (tail fit, 90 % interval)",
            f"{_fmt(a.expected_per_million, '.3g')} ({_fmt(lo, '.3g')} .. {_fmt(hi, '.3g')}); "
            f"{a.n_blocks} block maxima, confirmed fraction {a.confirmed:.2f}",
        ],
        [
            "threshold the tail fit gives the target (90 % interval)",
            f"{_fmt(a.tail_threshold, '.3f')} ({_fmt(a.tail_interval[0], '.3f')} .. "
            f"{_fmt(a.tail_interval[1], '.3f')})",
        ],
    ]


def _separation_table(com) -> str:
    """Per fault its three most alike explanations and those it is never told apart from."""
    rows: list[list[Any]] = []
    for d in com.detectability:
        alike = com.separation[d["label"]][:3]
        text = "; ".join(
            f"{x['other']} (rho {x['rho']:.3f}, from {_fmt(x['omega_sep'])})" for x in alike
        )
        never = [x["other"] for x in com.separation[d["label"]] if math.isinf(x["omega_sep"])]
        rows.append([d["label"], text, ", ".join(never) or "–"])
    head = ["fault", "most alike (rho, told apart from size)", "never told apart from"]
    return html_table(head, rows, left=set(head))


def _sections(com) -> list[str]:
    cfg = com.config
    a = com.assessment
    parts = _fit_parts(com)
    parts.append("<h2>False alarms</h2>")
    if math.isfinite(a.expected_per_million) or a.n_monitored:
        olo, ohi = a.observed_interval
        parts.append(
            html_table(
                ["quantity", "value"],
                [
                    [
                        "detection threshold",
                        f"{a.threshold:.3f} ("
                        + (
                            "explicit"
                            if cfg.detection.threshold
                            else f"derived for {cfg.detection.false_alarms_per_million:g} per 1e6"
                        )
                        + ")",
                    ],
                    *_tail_rows(a, "samples"),
                    [
                        "alarms on the training data",
                        f"{a.n_alarms} in {a.n_monitored} monitored "
                        f"samples (90 % interval {1e6 * olo:.3g} .. {1e6 * ohi:.3g} per 1e6)",
                    ],
                    ["variance inflation of the statistics k", _fmt(a.inflation, ".3f")],
                    *(
                        [
                            [
                                "the same extrapolation on records of the fitted noise law "
                                "(threshold, 90 % of the records; k)",
                                f"{a.law_threshold:.3f} ({a.law_interval[0]:.3f} .. "
                                f"{a.law_interval[1]:.3f}); k = {a.law_inflation:.3f}: the "
                                "expected rate reads the data's tail fit at threshold x "
                                "this / derived",
                            ]
                        ]
                        if math.isfinite(a.law_threshold)
                        else []
                    ),
                    [
                        "fault-free samples to count the target",
                        f"{a.samples_needed} (the target then means 5 alarms)",
                    ],
                ],
            )
        )
        parts.append(
            _p(
                "arxfdi calibrate chooses the threshold for a target from such data: counting "
                "where the target means 5 alarms or more, the tail fit otherwise, never below "
                "the derived threshold without the data to show it (docs/commissioning.md)."
            )
        )
    else:
        parts.append(_p(f"Paper mode: threshold {a.threshold:g} on max |t_i| (not assessed)."))
    parts.append("<h2>Which faults can be detected, and at what size</h2>")
    parts.append(
        _p(
            "The smallest magnitude detected with probability 0.9 by the statistic of the "
            "longest span the default mode uses for that shape (one test; docs/commissioning.md "
            "gives the formula), in the signal's units, in training SDs of the signal, and as "
            "the benchmark's SNR; earliest = samples after the onset at which that statistic is "
            "complete."
        )
    )
    parts.append(
        html_table(
            ["fault", "span", "detectable size", "in SDs of the signal", "SNR", "earliest"],
            [
                [
                    d["label"],
                    d["span"],
                    _fmt(d["omega_90"]),
                    _fmt(d["in_sd"], ".3g"),
                    _fmt(d["snr"], ".3g"),
                    d["earliest"],
                ]
                for d in com.detectability
            ],
            left={"fault"},
        )
    )
    parts.append("<h2>Which faults can be told apart</h2>")
    parts.append(
        _p(
            "For each fault, the other explanations most alike on the default mode's common "
            "span (correlation rho, onsets within m samples), and the magnitude of the fault "
            "from which each leaves its candidate set; 'never' means the two cannot be told "
            "apart on this subsystem at any size."
        )
    )
    parts.append(_separation_table(com))
    if com.classes:
        parts.append(
            _p(
                "The paper window's isolability classes (rho >= 0.99 on 2m + 1 samples, "
                "arxfdi.model.isolability): "
                + "; ".join("{" + ", ".join(c) + "}" for c in com.classes)
            )
        )
    else:
        parts.append(_p("The paper window (2m + 1 samples) tells every pair apart (rho < 0.99)."))
    if com.messages:
        parts.append("<h2>Notes</h2>" + "".join(_p(m) for m in com.messages))
    return parts


def write_commissioning_report(
    com, out_dir: str | Path, *, title: str, overwrite: bool = False
) -> Path:
    """Write ``out_dir/commissioning.html`` and its figures; returns the page's path."""
    import matplotlib

    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise ArxfdiError(f"{out_dir}: exists and is not a folder")
    page = out_dir / PAGE
    fig_dir = out_dir / FIGURE_DIR
    if not overwrite:
        for target in [page, *(fig_dir / f for f in FIGURES)]:
            if target.exists():
                raise ArxfdiError(f"{target}: already exists; pass --force to overwrite it")
    fig_dir.mkdir(parents=True, exist_ok=True)
    with matplotlib.rc_context(RC):
        _fig_fit(com, fig_dir / FIGURES[0])
        _fig_acf(com, fig_dir / FIGURES[1])
        _fig_residual(com, fig_dir / FIGURES[2])
    parts = [f"<h1>{html.escape(title)}</h1>", _p(f"Fault-free training data: {com.source}.")]
    parts += _sections(com)
    page.write_text(html_page(title, parts), encoding="utf-8")
    return page


def _plant_figures(k: int) -> tuple[str, str, str]:
    return tuple(f.replace("commission-", f"commission-{k}-") for f in FIGURES)  # type: ignore[return-value]


def _plant_sections(com) -> list[str]:
    a = com.assessment
    cfg = com.config
    fc = cfg.fusion
    parts: list[str] = ["<h2>Plant</h2>"]
    parts.append(
        html_table(
            ["subsystem", "output", "inputs", "structure"],
            [
                [
                    f.name,
                    f.selection.structure.output,
                    ", ".join(f.selection.structure.input_names),
                    f.selection.describe(),
                ]
                for f in com.subsystems
            ],
            left={"subsystem", "output", "inputs", "structure"},
        )
    )
    olo, ohi = a.observed_interval
    how = "explicit" if fc.threshold else f"derived for {fc.false_alarms_per_million:g} per 1e6"
    parts.append("<h2>False alarms of the fusion</h2>")
    parts.append(
        html_table(
            ["quantity", "value"],
            [
                ["scan threshold on |chi|", f"{com.threshold:.3f} ({how})"],
                ["warm-up (noise-scale updates before the scan)", str(com.warmup)],
                *_tail_rows(a, "subsystem samples"),
                [
                    "alarms on the training data",
                    f"{a.n_alarms} in {a.n_monitored} subsystem samples (90 % interval "
                    f"{1e6 * olo:.3g} .. {1e6 * ohi:.3g} per 1e6)",
                ],
                [
                    "fault-free samples to count the target",
                    f"{a.samples_needed} subsystem samples (the target then means 5 alarms)",
                ],
            ],
        )
    )
    parts.append(
        _p(
            "The target counts per subsystem ([fusion] false_alarms_per_million). arxfdi "
            "calibrate on this plant config chooses [fusion] threshold from such data "
            "(docs/commissioning.md)."
        )
    )
    parts.append("<h2>Which faults can be detected, and at what size</h2>")
    parts.append(
        _p(
            "The smallest magnitude the fusion's scan detects with probability 0.9 by one scan "
            "length (the best of [fusion] spans), with every subsystem the fault enters; in the "
            "signal's units and in training SDs of the signal; earliest = samples after the "
            "onset at which that scan length is complete (arxfdi.tune.plant_commission)."
        )
    )
    parts.append(
        html_table(
            ["fault", "seen by", "span", "detectable size", "in SDs of the signal", "earliest"],
            [
                [
                    d["label"],
                    ", ".join(d["subsystems"]),
                    d["span"],
                    _fmt(d["omega_90"]),
                    _fmt(d["in_sd"], ".3g"),
                    d["earliest"],
                ]
                for d in com.detectability
            ],
            left={"fault", "seen by"},
        )
    )
    parts.append("<h2>Which faults can be told apart</h2>")
    parts.append(
        _p(
            "For each fault, the other explanations most alike on the fusion's common span "
            "(every subsystem's residual over its scale, onsets within m samples), and the "
            "magnitude from which each leaves the candidate set; 'never' means the plant "
            "cannot tell the two apart at any size."
        )
    )
    parts.append(_separation_table(com))
    for k, f in enumerate(com.subsystems):
        parts.append(f"<h2>Subsystem {html.escape(f.name)}</h2>")
        parts += _fit_parts(f, _plant_figures(k), h=3)
    if com.messages:
        parts.append("<h2>Notes</h2>" + "".join(_p(m) for m in com.messages))
    return parts


def write_plant_commissioning_report(
    com, out_dir: str | Path, *, title: str, overwrite: bool = False
) -> Path:
    """Write ``out_dir/commissioning.html`` for a plant
    (:class:`arxfdi.tune.plant_commission.PlantCommissioning`) with three figures per
    subsystem in ``out_dir/figures/``; returns the page's path."""
    import matplotlib

    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise ArxfdiError(f"{out_dir}: exists and is not a folder")
    page = out_dir / PAGE
    fig_dir = out_dir / FIGURE_DIR
    names = [_plant_figures(k) for k in range(len(com.subsystems))]
    if not overwrite:
        for target in [page, *(fig_dir / f for fs in names for f in fs)]:
            if target.exists():
                raise ArxfdiError(f"{target}: already exists; pass --force to overwrite it")
    fig_dir.mkdir(parents=True, exist_ok=True)
    with matplotlib.rc_context(RC):
        for f, fs in zip(com.subsystems, names, strict=True):
            _fig_fit(f, fig_dir / fs[0])
            _fig_acf(f, fig_dir / fs[1])
            _fig_residual(f, fig_dir / fs[2])
    parts = [f"<h1>{html.escape(title)}</h1>", _p(f"Fault-free training data: {com.source}.")]
    parts += _plant_sections(com)
    page.write_text(html_page(title, parts), encoding="utf-8")
    return page
