"""Command-line interface: ``arxfdi diagnose | identify | calibrate | monitor | events | alarms |
serve | fleet | demo | bench``.

A user mistake (bad config key, missing column, non-numeric cell, existing output file)
prints one line ``error: ...`` on stderr and exits with status 2; no traceback.  Heavy modules
(numba, matplotlib) are imported inside the commands so that ``--help`` stays fast.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.markup import escape

from arxfdi.errors import ArxfdiError

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="On-line fault diagnosis of ARX plants (detection, isolation, identification).",
    pretty_exceptions_enable=False,
)
demo_app = typer.Typer(no_args_is_help=True, help="Built-in examples.")
bench_app = typer.Typer(no_args_is_help=True, help="Benchmarks that regenerate docs/ pages.")
app.add_typer(demo_app, name="demo")
app.add_typer(bench_app, name="bench")
fleet_app = typer.Typer(no_args_is_help=True, help="Many loops on a Dask cluster (docs/fleet.md).")
app.add_typer(fleet_app, name="fleet")

console = Console()
err_console = Console(stderr=True)


def fail(message: str, code: int = 2) -> None:
    """Print a one-line error and exit non-zero."""
    err_console.print(f"[bold red]error:[/] {escape(message)}", highlight=False, soft_wrap=True)
    raise typer.Exit(code)


def say(line: str) -> None:
    """One diagnostic line on stderr, as written (no markup, no wrapping)."""
    err_console.print(escape(line), highlight=False, soft_wrap=True)


def guarded(fn, *args, **kwargs):
    """Run ``fn``; turn a user mistake (:class:`ArxfdiError`, missing file) into :func:`fail`."""
    try:
        return fn(*args, **kwargs)
    except ArxfdiError as exc:
        fail(str(exc))
    except FileNotFoundError as exc:
        fail(f"{exc.filename}: file not found")


# ------------------------------------------------------------------ diagnose
def _diagnose(
    data: Path,
    config: Path,
    events: Path | None,
    trace: Path | None,
    report: Path | None,
    force: bool,
) -> None:
    from arxfdi.diagnoser import Diagnoser
    from arxfdi.io.timebase import load_run_data
    from arxfdi.report.writers import events_table, write_events, write_trace

    for target in (events, trace):
        if target is not None and target.exists() and not force:
            raise ArxfdiError(f"{target}: already exists; pass --force to overwrite it")
    if report is not None:  # fail before a long run (the writers check their figures too)
        if report.exists() and not report.is_dir():
            raise ArxfdiError(f"{report}: exists and is not a folder")
        if (report / "report.html").exists() and not force:
            raise ArxfdiError(
                f"{report / 'report.html'}: already exists; pass --force to overwrite it"
            )
    if _is_plant_config(config):
        _diagnose_plant(data, config, events, trace, report, force)
        return
    from arxfdi.tune.noise import level_messages, scale_message

    diag = Diagnoser.from_config(config)
    run = load_run_data(data, diag)
    for line in run.messages:
        say(line)
    s = diag.structure
    ic, nc = diag.config.identification, diag.config.noise
    for line in level_messages(
        [s.output, *s.input_names],
        [run.y, *run.u.T],
        diag.config.model.offsets,
        data.name,
        structure=s,
        theta=ic.theta,
        scale=nc.scale if nc.scale is not None else ic.sigma1,
    ):
        say(line)
    result = diag.process_run(run)
    say(_threshold_line(diag))
    if diag.mode == "default":
        nc = diag.config.noise
        expected = nc.scale if nc.scale is not None else diag.config.identification.sigma1
        warn = scale_message(diag.noise_scale, expected, data.name)
        if warn:
            say(warn)
    if result.n_skipped:
        err_console.print(
            f"{data}: {result.n_skipped} row(s) with non-finite values were skipped "
            "(identification and windows resume when the regressor is complete again)",
            highlight=False,
        )
    if events is not None:
        write_events(events, result.events, overwrite=force)
        err_console.print(f"wrote {len(result.events)} event(s) to {events}", highlight=False)
    else:
        console.print(events_table(result.events, title=f"Fault events in {data.name}"))
    if trace is not None:
        write_trace(trace, result.trace, overwrite=force)
        err_console.print(f"wrote trace ({len(result.trace)} rows) to {trace}", highlight=False)
    if report is not None:
        from arxfdi.report.html import write_report

        path = write_report(
            result,
            report,
            y=run.y,
            u=run.u,
            title=f"arxfdi diagnosis of {data.name}",
            overwrite=force,
        )
        err_console.print(f"wrote report to {path}", highlight=False)


def _configured_target(config: Path) -> float:
    """The false-alarm target a config states (``[detection]``, or ``[fusion]`` of a plant)."""
    from arxfdi.io.config import read_toml

    raw = read_toml(config)
    section = raw.get("fusion" if "subsystems" in raw else "detection", {})
    value = section.get("false_alarms_per_million", 1.0) if isinstance(section, dict) else 1.0
    if not isinstance(value, (int, float)) or isinstance(value, bool):
        raise ArxfdiError(f"{config}: false_alarms_per_million = {value!r} is not a number")
    return float(value)


def _is_plant_config(config: Path) -> bool:
    """A configuration with ``[[subsystems]]`` describes a plant of several MISO subsystems."""
    import tomllib

    try:
        return "subsystems" in tomllib.loads(config.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return False  # the single-subsystem loader reports the problem in one line


def _diagnose_plant(data, config, events, trace, report, force) -> None:
    from arxfdi.plant import PlantDiagnoser, load_plant_data
    from arxfdi.report.writers import events_table, write_events, write_trace
    from arxfdi.tune.noise import level_messages

    plant = PlantDiagnoser.from_config(config)
    run = load_plant_data(data, plant)
    for msg in run.messages:
        say(msg)
    for msg in level_messages(list(plant.signals), list(run.y.T), plant.config.offsets, data.name):
        say(msg)
    result = plant.process_run(run, trace=trace is not None or report is not None)
    fc = plant.config.fusion
    how = (
        "as configured"
        if fc.warmup is not None
        else (
            "derived: every subsystem commissioned, its noise scale from the training data"
            if plant.fusion_warmup == 0
            else "derived from the fusion threshold: the Student tail of the scale within twice "
            "the Gaussian one"
        )
    )
    say(
        f"plant of {len(plant.config.subsystems)} subsystems; fusion threshold "
        f"{result.threshold:.3f}; warm-up {plant.fusion_warmup} noise-scale updates ({how})"
    )
    if events is not None:
        write_events(events, result.events, overwrite=force)
        err_console.print(f"wrote {len(result.events)} event(s) to {events}", highlight=False)
    else:
        console.print(events_table(result.events, title=f"Fault events in {data.name}"))
    if trace is not None:
        write_trace(trace, result.trace, overwrite=force)
        err_console.print(f"wrote trace ({len(result.trace)} rows) to {trace}", highlight=False)
    if report is not None:
        from arxfdi.report.plant import write_plant_report

        # the trace and the events are on data rows: the report draws the rows as read
        path = write_plant_report(
            result,
            report,
            plant=plant,
            measurements=run.frame,
            title=f"arxfdi diagnosis of {data.name} (plant {plant.config.name})",
            overwrite=force,
        )
        err_console.print(f"wrote report to {path}", highlight=False)


def _threshold_line(diag) -> str:
    dc = diag.config.detection
    warm = f"warm-up {diag.warmup}" + (
        "" if dc.warmup is not None else
        (" (derived: commissioned model)" if diag.warmup == 0 else " (derived)")
    )  # fmt: skip
    if diag.mode == "default" and dc.threshold is None:
        return (
            f"detection threshold {diag.detection_threshold:.3f} for "
            f"{dc.false_alarms_per_million:g} false alarm(s) per 1e6 samples; "
            f"robust noise scale {diag.noise_scale:.4g}; {warm}"
        )
    if diag.mode == "default":
        return (
            f"detection threshold {diag.detection_threshold:g} (default mode, explicit); "
            f"robust noise scale {diag.noise_scale:.4g}; {warm}"
        )
    return f"detection threshold {diag.detection_threshold:g} ({dc.mode} mode); {warm}"


@app.command()
def diagnose(
    data: Path = typer.Argument(..., help="Measured data: CSV or Parquet with named columns."),
    config: Path = typer.Option(..., "--config", "-c", help="TOML configuration."),
    events: Optional[Path] = typer.Option(None, "--events", help="Write events as JSON Lines."),  # noqa: UP045
    trace: Optional[Path] = typer.Option(None, "--trace", help="Write the per-sample trace (CSV)."),  # noqa: UP045
    report: Optional[Path] = typer.Option(None, "--report", help="Write an HTML report into DIR."),  # noqa: UP045
    force: bool = typer.Option(False, "--force", help="Overwrite existing output files."),
) -> None:
    """Diagnose faults in DATA with the model and settings of CONFIG.

    CONFIG is one subsystem ([model]) or a plant of several ([[subsystems]]).
    """
    guarded(_diagnose, data, config, events, trace, report, force)


# ------------------------------------------------------------------ serve (operator view)
def _serve(store: str, http: str, title: str) -> None:
    from arxfdi.live.web.server import WebServer, describe, web_settings

    web = WebServer(web_settings(store, http, readonly=True, title=title), log_level="warning")
    web.serve_forever(on_started=lambda w: console.print(describe(w), highlight=False))


@app.command()
def serve(
    store: str = typer.Option(..., "--store", help="SQLite path or postgresql:// URL."),
    http: str = typer.Option(
        "127.0.0.1:8050", "--http", help="HOST:PORT to listen on (another host on purpose only)."
    ),
    title: str = typer.Option("arxfdi live", "--title", help="Shown in the page header."),
) -> None:
    """Serve the operator view (REST, live page, /metrics) of a monitor's STORE, read-only.

    Stops on Ctrl-C or SIGTERM.  Alarm actions are refused here: run the monitor with --http
    for a view that acknowledges and shelves (docs/operator-view.md).
    """
    guarded(_serve, store, http, title)


# ------------------------------------------------------------------ identify
def _identify(
    data: Path,
    config: Path,
    out: Path | None,
    force: bool,
    criterion: str,
    max_order: int,
    max_delay: int,
    report: Path | None = None,
) -> None:
    if out is not None and out.exists() and not force:
        raise ArxfdiError(f"{out}: already exists; pass --force to overwrite it")
    if report is not None:
        if report.exists() and not report.is_dir():
            raise ArxfdiError(f"{report}: exists and is not a folder")
        if (report / "commissioning.html").exists() and not force:
            raise ArxfdiError(
                f"{report / 'commissioning.html'}: already exists; pass --force to overwrite it"
            )
    if _is_plant_config(config):
        _identify_plant(data, config, out, criterion, max_order, max_delay, report, force)
        return
    if report is not None:
        from arxfdi.tune.commission import commission_file

        com, base, messages = commission_file(
            data, config, criterion=criterion, max_order=max_order, max_delay=max_delay
        )
        result = com.selection
    else:
        from arxfdi.tune.identify import identify_file

        result, base, messages = identify_file(
            data, config, criterion=criterion, max_order=max_order, max_delay=max_delay
        )
    for line in messages:
        say(line)
    for line in result.summary_lines():
        say(line)
    if base.detection.warmup is not None:
        say(
            f"note: [detection] warmup = {base.detection.warmup} kept from {config.name}; a "
            "commissioned model needs none (without the key the diagnoser uses 0)"
        )
    if report is not None:
        from arxfdi.report.commission import write_commissioning_report

        for line in com.assessment.summary_lines()[1:]:
            say(line)
        page = write_commissioning_report(
            com, report, title=f"arxfdi commissioning on {data.name}", overwrite=force
        )
        say(f"wrote commissioning report {page}")
    text = result.to_toml(base, source=data.name)
    if out is None:
        sys.stdout.write(text)
    else:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text, encoding="utf-8")
        say(f"wrote {out}")


def _identify_plant(
    data, config, out, criterion, max_order, max_delay, report, force=False
) -> None:
    from arxfdi.tune.identify import identify_plant_file, plant_toml

    kw = {"criterion": criterion, "max_order": max_order, "max_delay": max_delay}
    if report is not None:
        from arxfdi.tune.plant_commission import commission_plant_file

        com, d, results, messages = commission_plant_file(data, config, **kw)
    else:
        d, results, messages = identify_plant_file(data, config, **kw)
    for line in messages:
        say(line)
    for sub, res in zip(d["subsystems"], results, strict=True):
        for line in res.summary_lines():
            say(f"subsystem {sub.get('name', sub['output'])!r}: {line}")
    if report is not None:
        from arxfdi.report.commission import write_plant_commissioning_report

        a = com.assessment
        expected = (
            f"expected {a.expected_per_million:.3g} false alarms per 1e6 subsystem samples "
            f"(90 % interval {a.expected_interval[0]:.3g} .. {a.expected_interval[1]:.3g})"
            if a.expected_per_million == a.expected_per_million
            else "too few samples for a tail fit of the scan statistic"
        )
        say(
            f"fusion threshold {com.threshold:.3f}: {expected}; {a.n_alarms} alarm(s) in "
            f"{a.n_monitored} subsystem samples of the training data"
        )
        page = write_plant_commissioning_report(
            com, report, title=f"arxfdi commissioning on {data.name}", overwrite=force
        )
        say(f"wrote commissioning report {page}")
    text = plant_toml(d, results, source=data.name)
    if out is None:
        sys.stdout.write(text)
    else:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text, encoding="utf-8")
        say(f"wrote {out}")


@app.command()
def identify(
    data: Path = typer.Argument(..., help="Fault-free measured data: CSV or Parquet."),
    config: Path = typer.Option(
        ..., "--config", "-c", help="TOML config naming output, inputs and [data] time."
    ),
    out: Optional[Path] = typer.Option(None, "--out", help="Write the new config here."),  # noqa: UP045
    force: bool = typer.Option(False, "--force", help="Overwrite an existing --out file."),
    criterion: str = typer.Option("bic", "--criterion", help="bic | aic | fpe"),
    max_order: int = typer.Option(4, "--max-order", help="Largest na and nb_j of the grid."),
    max_delay: int = typer.Option(3, "--max-delay", help="Largest delay nd_j of the grid."),
    report: Optional[Path] = typer.Option(  # noqa: UP045
        None, "--report", help="Write the commissioning report (HTML) into DIR."
    ),
) -> None:
    """Commission a monitor on fault-free DATA: structure, operating point, covariance, noise.

    Chooses na, nb_j, nd_j by BIC (or AIC, FPE).  CONFIG's [model] gives the output and input
    names; its orders and delays are only the starting point of the coordinate search used
    when the full grid is too large.  The new config (CONFIG with [model] replaced, the
    operating point as [model] offsets, [identification] theta, sigma1 and p0 = the covariance
    of theta, and the measured [noise]) goes to --out, or to stdout; the diagnostics go to
    stderr.  --report DIR adds the commissioning report: fit, residual whiteness and
    distribution, expected false-alarm rate, which faults are detectable at what size and
    which can be told apart (docs/commissioning.md).  A plant config ([[subsystems]]) is
    identified subsystem by subsystem, with the operating point as top-level offsets.
    """
    guarded(_identify, data, config, out, force, criterion, max_order, max_delay, report)


# ------------------------------------------------------------------ demo
@demo_app.command("annealing")
def demo_annealing(
    out: Path = typer.Option(Path("out/annealing"), "--out", help="Output folder."),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing output folder."),
) -> None:
    """The paper's annealing-line application (section 4): both experiments and a report."""
    from arxfdi.demo.annealing import run_annealing

    code = guarded(run_annealing, out, force=force, console=console)
    raise typer.Exit(code or 0)


@demo_app.command("line")
def demo_line(
    out: Path = typer.Option(Path("out/line"), "--out", help="Output folder."),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing output folder."),
) -> None:
    """A 4-zone strip-tension line (MIMO): sensor bias, set-point drift, outlier; fused report."""
    from arxfdi.demo.line import run_line

    code = guarded(run_line, out, force=force, console=console)
    raise typer.Exit(code or 0)


@bench_app.command("reproduction")
def bench_reproduction(
    seeds: int = typer.Option(100, "--seeds", help="Seeds per noise level."),
    workers: int = typer.Option(2, "--workers", help="Worker processes."),
    docs: Optional[Path] = typer.Option(None, "--docs", help="Docs folder (default: repo docs/)."),  # noqa: UP045
) -> None:
    """Regenerate docs/reproduction.md: the annealing-line sensitivity study."""

    def run() -> int:
        from arxfdi.bench.reproduction import regenerate

        return regenerate(seeds, workers=workers, docs=docs, console=console)

    raise typer.Exit(guarded(run) or 0)


@bench_app.command("default-mode")
def bench_default_mode(
    quick: bool = typer.Option(False, "--quick", help="Small sizes (a smoke run)."),
    docs: Optional[Path] = typer.Option(None, "--docs", help="Docs folder (default: repo docs/)."),  # noqa: UP045
    workers: Optional[int] = typer.Option(None, "--workers", help="Worker processes."),  # noqa: UP045
) -> None:
    """The default detection mode beside the paper's procedure: regenerate docs/default-mode.md."""
    from arxfdi.bench.default_mode import main as bench_main

    def run() -> None:
        _, path = bench_main(
            quick=quick, docs=docs, workers=workers, progress=lambda msg: console.print(msg)
        )
        console.print(f"wrote {path}")

    guarded(run)


@bench_app.command("quality")
def bench_quality(
    quick: bool = typer.Option(False, "--quick", help="Small sizes (CI; under 2 minutes)."),
    out: Optional[Path] = typer.Option(  # noqa: UP045
        None,
        "--out",
        help="Folder for benchmarks.md (default: docs/, --quick: out/benchmarks-quick).",
    ),
    workers: Optional[int] = typer.Option(None, "--workers", help="Worker processes."),  # noqa: UP045
) -> None:
    """Regenerate docs/benchmarks.md: detection quality of the paper's procedure and baselines."""

    def run() -> None:
        from arxfdi.bench.quality import bench_quality as run_bench

        target = out
        if target is None and not quick:
            from arxfdi.bench import docs_dir

            target = docs_dir()
        path, res = run_bench(
            target,
            quick=quick,
            workers=workers,
            progress=lambda msg: err_console.print(escape(msg), highlight=False),
        )
        err_console.print(f"wrote {path} ({res.runtime_s:.0f} s)", highlight=False)

    guarded(run)


@bench_app.command("speed")
def bench_speed(
    quick: bool = typer.Option(False, "--quick", help="Small sizes (a smoke run, ~1 minute)."),
    out: Optional[Path] = typer.Option(  # noqa: UP045
        None,
        "--out",
        help="Folder for performance.md (default: docs/, --quick: out/performance-quick).",
    ),
) -> None:
    """Regenerate docs/performance.md: throughput, memory and scaling of the compiled kernel."""

    def run() -> None:
        from arxfdi.bench.speed import bench_speed as run_bench

        target = out
        if target is None and not quick:
            from arxfdi.bench import docs_dir

            target = docs_dir()

        def progress(msg: str) -> None:
            err_console.print(escape(msg), highlight=False)

        path, res = run_bench(target, quick=quick, progress=progress)
        err_console.print(f"wrote {path} ({res.runtime_s:.0f} s)", highlight=False)

    guarded(run)


_PASSTHROUGH = {"allow_extra_args": True, "ignore_unknown_options": True}


def _study(module: str, ctx: typer.Context) -> None:
    """Run ``arxfdi.bench.<module>.main(argv)`` with the command's own arguments."""
    from importlib import import_module

    def run() -> int:
        return import_module(f"arxfdi.bench.{module}").main(list(ctx.args)) or 0

    raise typer.Exit(guarded(run) or 0)


@bench_app.command("mimo", context_settings=_PASSTHROUGH, add_help_option=False)
def bench_mimo(ctx: typer.Context) -> None:
    """Regenerate docs/mimo.md: plants of several subsystems, fusion, cost (--help: options)."""
    _study("mimo", ctx)


@bench_app.command("winding", context_settings=_PASSTHROUGH, add_help_option=False)
def bench_winding(ctx: typer.Context) -> None:
    """Print the DaISy winding section of docs/mimo.md (--help: options)."""
    _study("winding", ctx)


@bench_app.command("heldout", context_settings=_PASSTHROUGH, add_help_option=False)
def bench_heldout(ctx: typer.Context) -> None:
    """Regenerate docs/heldout.md: both modes on held-out plants and inputs (--help: options)."""
    _study("heldout", ctx)


@bench_app.command("fleet", context_settings=_PASSTHROUGH, add_help_option=False)
def bench_fleet(ctx: typer.Context) -> None:
    """Regenerate docs/fleet.md: 1,000 loops on 1 and 2 Dask workers beside serial (--help)."""
    _study("fleet", ctx)


@bench_app.command("stochastic", context_settings=_PASSTHROUGH, add_help_option=False)
def bench_stochastic(ctx: typer.Context) -> None:
    """Regenerate docs/stochastic.md: variance, parameter, stuck faults; Kalman (--help)."""
    _study("stochastic", ctx)


@bench_app.command("skab-baseline", context_settings=_PASSTHROUGH, add_help_option=False)
def bench_skab_baseline(ctx: typer.Context) -> None:
    """Regenerate docs/skab-baseline.md: a PCA T2/Q monitor on SKAB's labelled files (--help)."""
    _study("skab_baseline", ctx)


@bench_app.command("tep", context_settings=_PASSTHROUGH, add_help_option=False)
def bench_tep(ctx: typer.Context) -> None:
    """Regenerate docs/tep.md: the Tennessee Eastman process, newcomer path and PCA (--data DIR)."""
    _study("tep", ctx)


@bench_app.command("real-data", context_settings=_PASSTHROUGH, add_help_option=False)
def bench_real_data(ctx: typer.Context) -> None:
    """Regenerate docs/real-data.md: DaISy and SKAB measurements (--help: options)."""
    _study("realdata", ctx)


# ------------------------------------------------------------------ fleet
def _fleet_diagnose(
    dataset: Path, config: Path, out: Path, scheduler: str | None, workers: int | None,
    trace: bool, unit_seconds: float, fsync: bool, max_rows: int | None = None,
) -> int:  # fmt: skip
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

    from arxfdi.fleet import diagnose as fleet_diagnose
    from arxfdi.fleet.report import summary_lines, summary_table

    if scheduler is not None and workers is not None:
        raise ArxfdiError("give --scheduler ADDRESS or --workers N, not both")
    if workers is not None and workers < 1:
        raise ArxfdiError(f"--workers {workers}: give a number of worker processes >= 1")
    client = None
    if scheduler is not None:
        from distributed import Client

        try:
            client = Client(scheduler, timeout="20s")
        except (OSError, TimeoutError) as exc:
            raise ArxfdiError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
    bar = Progress(
        "[progress.description]{task.description}", BarColumn(), MofNCompleteColumn(),
        "units", TimeRemainingColumn(), console=err_console, transient=False,
    )  # fmt: skip
    task = None

    def progress(p) -> None:
        nonlocal task
        if task is None:
            task = bar.add_task(f"{p.rows:,} rows", total=p.units)
        bar.update(task, completed=p.units_done)

    try:
        with bar:
            result = fleet_diagnose(
                dataset, config, out, client=client, workers=workers, trace=trace,
                unit_seconds=unit_seconds, max_rows=max_rows, durable=fsync, progress=progress,
            )  # fmt: skip
    finally:
        if client is not None:
            client.close()
    console.print(summary_table(result.summary))
    for line in summary_lines(result):
        err_console.print(escape(line), highlight=False)
    return 0 if result.ok else 1


@fleet_app.command("diagnose")
def fleet_diagnose_cmd(
    dataset: Path = typer.Argument(..., help="Parquet: loop=NAME/ partitions or a loop column."),
    config: Path = typer.Option(
        ..., "--config", "-c", help="TOML, a folder of NAME.toml, or a table of overrides."
    ),
    out: Path = typer.Option(..., "--out", help="Output folder (events, checkpoints, summary)."),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", help="Dask scheduler address."),  # noqa: UP045
    workers: Optional[int] = typer.Option(None, "--workers", help="Local workers (or cores)."),  # noqa: UP045
    trace: bool = typer.Option(False, "--trace", help="Also write every loop's per-sample trace."),
    unit_seconds: float = typer.Option(1.0, "--unit-seconds", help="Planned seconds per unit."),
    fsync: bool = typer.Option(False, "--fsync", help="Flush every file to disk (power loss)."),
    max_rows: Optional[int] = typer.Option(  # noqa: UP045
        None, "--max-rows", min=1, help="Cut loops into pieces of at most this many rows."
    ),
) -> None:
    """Diagnose every loop of DATASET into OUT on Dask; a rerun resumes an interrupted run.

    Without --scheduler a local cluster of --workers processes runs the units.  Exit status:
    0 every loop complete, 1 some loop failed (see the summary), 2 a mistake in the input.
    """
    args = (dataset, config, out, scheduler, workers, trace, unit_seconds, fsync, max_rows)
    raise typer.Exit(guarded(_fleet_diagnose, *args) or 0)


def _fleet_convert(src: Path, dest: Path) -> None:
    from arxfdi.fleet.convert import tables_to_dataset

    result = tables_to_dataset(src, dest)
    for line in result.messages:
        err_console.print(escape(line), highlight=False)
    err_console.print(escape(result.summary()), highlight=False, soft_wrap=True)


@fleet_app.command("convert")
def fleet_convert_cmd(
    src: Path = typer.Argument(..., help="Folder of tables (CSV, TSV, TXT, DAT), one per loop."),
    dest: Path = typer.Argument(..., help="New folder: the Parquet dataset, loop=NAME/ per file."),
) -> None:
    """Write a folder of tables, one per loop, as a fleet dataset (docs/fleet.md).

    Each file is read as arxfdi diagnose reads it (docs/data.md) and written to
    DEST/loop=NAME/part-0.parquet, NAME its file name without the suffix.
    """
    raise typer.Exit(guarded(_fleet_convert, src, dest) or 0)


# ------------------------------------------------------------------ live monitoring
alarms_app = typer.Typer(
    no_args_is_help=False,
    invoke_without_command=True,
    help="Alarms of a monitor's store (ISA-18.2 lifecycle): list, ack, shelve, unshelve.",
)
app.add_typer(alarms_app, name="alarms")


@app.command()
def monitor(
    config: Path = typer.Argument(..., help="TOML: a subsystem or plant config with [live]."),
    store: str = typer.Option(..., "--store", help="SQLite file or postgresql:// URL."),
    commits: bool = typer.Option(
        False, "--commits", help="Print 'commit sample=K ...' after each commit (for scripts)."
    ),
    quiet: bool = typer.Option(False, "--quiet", help="Do not print events as they arrive."),
    duration: Optional[str] = typer.Option(  # noqa: UP045
        None, "--for", help="Stop after this long (e.g. 90s, 10m); default: until stopped."
    ),
    verbose: bool = typer.Option(False, "--verbose", help="Log connections and resumes."),
    http: Optional[str] = typer.Option(  # noqa: UP045
        None,
        "--http",
        help="Serve the operator view (page, REST, /metrics) on HOST:PORT, e.g. 127.0.0.1:8050.",
    ),
    timings: Optional[Path] = typer.Option(  # noqa: UP045
        None,
        "--timings",
        help="Append a JSON line per stored event: its times from source to durable commit.",
    ),
) -> None:
    """Monitor a running plant: MQTT, OPC UA or a replayed file, into a durable store.

    Runs until SIGINT/SIGTERM (the current sample is finished and committed; exit 0), the end
    of a replayed file, or --for.  A restart on the same store resumes exactly where the last
    commit left off.  See docs/live.md; --http: docs/operator-view.md.
    """
    import logging

    logging.basicConfig(
        level=logging.INFO if verbose else logging.WARNING,
        format="%(asctime)s %(levelname)s %(message)s",
        stream=sys.stderr,
    )

    def run() -> None:
        from arxfdi.live.commands import parse_duration
        from arxfdi.live.service import run_monitor

        seconds = parse_duration(duration) if duration is not None else None
        web = None
        if http is not None:
            from arxfdi.live.web.server import start_beside_monitor

            web = start_beside_monitor(config, store, http)
            err_console.print(web.description, highlight=False)
        try:
            out = run_monitor(
                config,
                store,
                print_event=None if quiet else (lambda line: print(line, flush=True)),
                commits=commits,
                duration=seconds,
                timings=timings,
            )
        finally:
            if web is not None:
                web.stop()
        m = out["metrics"]
        err_console.print(
            f"stopped: {m['samples']} sample(s), {m['events']} event(s) in {store}; "
            f"bad inputs {m['bad_payloads']}, late {m['late']}, redelivered {m['redelivered']}, "
            f"duplicates {m['duplicates']}, "
            f"out of order {m['out_of_order']}, gaps {m['gaps']}",
            highlight=False,
        )

    guarded(run)


@app.command()
def events(
    store: str = typer.Option(..., "--store", help="SQLite file or postgresql:// URL."),
    since: Optional[str] = typer.Option(  # noqa: UP045
        None, "--since", help="Sample time: epoch seconds, ISO date-time, or 10m / 2h back."
    ),
    as_json: bool = typer.Option(False, "--json", help="JSON Lines (docs/events.md schema)."),
) -> None:
    """Print the events of a monitor's store (every revision), oldest first."""

    def run() -> None:
        from arxfdi.live.commands import event_lines, parse_since
        from arxfdi.live.store import Store

        t = parse_since(since) if since is not None else None
        with Store.open(store, readonly=not store.startswith("postgres")) as s:
            lines = event_lines(s, since=t, as_json=as_json)
        if as_json:
            for line in lines:
                sys.stdout.write(line + "\n")
            return
        from rich.table import Table

        table = Table(title=f"Fault events in {store}")
        for col in ("subsystem", "id", "sample time", "onset", "location", "shape", "magnitude",
                    "alarm"):  # fmt: skip
            table.add_column(col)
        for row in lines:
            table.add_row(*row)
        console.print(table)

    guarded(run)


def _open_existing_store(where: str):
    """A monitor's store for the alarm commands: written to (acknowledgements), but never
    created: a mistyped path names itself instead of becoming an empty store."""
    from arxfdi.live.store import Store

    return Store.open(where, create=False)


def _alarm_store(ctx: typer.Context):
    return _open_existing_store(ctx.obj["store"])


@alarms_app.callback()
def alarms_main(
    ctx: typer.Context,
    store: str = typer.Option(..., "--store", help="SQLite file or postgresql:// URL."),
) -> None:
    """Alarms of a monitor's store; without a command: list them."""
    ctx.obj = {"store": store}
    if ctx.invoked_subcommand is None:
        guarded(_alarms_list, store, None)


def _alarms_list(store: str, state: str | None) -> None:
    from rich.table import Table

    from arxfdi.live.commands import alarm_rows

    with _open_existing_store(store) as s:
        s.expire_shelves()
        rows = alarm_rows(s, state)
    table = Table(title=f"Alarms in {store}")
    for col in ("alarm", "state", "location", "shape", "raised", "shelved until"):
        table.add_column(col)
    for row in rows:
        table.add_row(*row)
    console.print(table)


@alarms_app.command("list")
def alarms_list(
    ctx: typer.Context,
    state: Optional[str] = typer.Option(None, "--state", help="Only alarms in this state."),  # noqa: UP045
) -> None:
    """List the alarms, newest raised first."""
    guarded(_alarms_list, ctx.obj["store"], state)


def _alarm_do(ctx, alarm_id: str, action: str, user: str, comment: str, until=None) -> None:
    s = _alarm_store(ctx)
    try:
        a = s.alarm_action(alarm_id, action, user=user, comment=comment, until=until)
    finally:
        s.close()
    console.print(f"{a['alarm_id']}: {a['state']}", highlight=False)


_USER = typer.Option(..., "--user", help="Who does it (stored with the state change).")
_COMMENT = typer.Option("", "--comment", help="Why (stored with the state change).")


@alarms_app.command("ack")
def alarms_ack(ctx: typer.Context, alarm_id: str, user: str = _USER, comment: str = _COMMENT):
    """Acknowledge an alarm (active_unack -> active_ack, rtn_unack -> normal)."""
    guarded(_alarm_do, ctx, alarm_id, "ack", user, comment)


@alarms_app.command("shelve")
def alarms_shelve(
    ctx: typer.Context,
    alarm_id: str,
    duration: str = typer.Option(..., "--for", help="How long: 90s, 30m, 2h, 1d."),
    user: str = _USER,
    comment: str = _COMMENT,
):
    """Shelve an alarm until the time given by --for (then it returns by itself)."""
    import time

    def run() -> None:
        from arxfdi.live.commands import parse_duration

        until = time.time() + parse_duration(duration)
        _alarm_do(ctx, alarm_id, "shelve", user, comment, until)

    guarded(run)


@alarms_app.command("unshelve")
def alarms_unshelve(ctx: typer.Context, alarm_id: str, user: str = _USER, comment: str = _COMMENT):
    """Lift a shelf before its expiry."""
    guarded(_alarm_do, ctx, alarm_id, "unshelve", user, comment)


@alarms_app.command("out-of-service")
def alarms_oos(ctx: typer.Context, alarm_id: str, user: str = _USER, comment: str = _COMMENT):
    """Take an alarm out of service."""
    guarded(_alarm_do, ctx, alarm_id, "out_of_service", user, comment)


@alarms_app.command("in-service")
def alarms_in_service(
    ctx: typer.Context, alarm_id: str, user: str = _USER, comment: str = _COMMENT
):
    """Return an out-of-service alarm to service."""
    guarded(_alarm_do, ctx, alarm_id, "in_service", user, comment)


@alarms_app.command("history")
def alarms_history(ctx: typer.Context, alarm_id: str) -> None:
    """Every state change of one alarm: time, from, to, user, comment."""
    from datetime import datetime

    def run() -> None:
        s = _alarm_store(ctx)
        try:
            rows = s.alarm_history(alarm_id)
        finally:
            s.close()
        for h in rows:
            when = datetime.fromtimestamp(h["time"]).isoformat(timespec="seconds")
            console.print(
                f"{when} {h['from_state']} -> {h['to_state']} by {h['user']}: {h['comment']}",
                highlight=False,
            )

    guarded(run)


@alarms_app.command("kpi")
def alarms_kpi(ctx: typer.Context) -> None:
    """ISA-18.2 key figures: alarms per 10 min, floods, chattering, stale alarms."""

    def run() -> None:
        s = _alarm_store(ctx)
        try:
            k = s.alarm_kpis()
        finally:
            s.close()
        console.print(
            f"{k['alarms']} alarm(s) raised; {k['alarms_per_10min']:.2f} per 10 min on average "
            f"(max {k['max_per_10min']}; ISA-18.2 target ~1, <= 2 manageable); floods (> 10 in "
            f"10 min): {k['floods']} of {k['windows']} window(s) ({k['flood_percent']:.1f} %); "
            f"chattering: {len(k['chattering'])}; stale (active > 24 h): {len(k['stale'])}",
            highlight=False,
        )
        for c in k["chattering"]:
            console.print(f"  chattering: {c['subsystem']} {c['location']} {c['shape']}")
        for a in k["stale"]:
            console.print(f"  stale: {a}")

    guarded(run)


@demo_app.command("live")
def demo_live(
    duration: str = typer.Option("60s", "--for", help="How long to run (e.g. 30s, 2m)."),
    store: Optional[str] = typer.Option(  # noqa: UP045
        None, "--store", help="Keep the store here (default: a temporary file)."
    ),
    speed: float = typer.Option(
        20.0, "--speed", help="Simulated samples per second (the line's clock runs this fast)."
    ),
    http: str = typer.Option(
        "127.0.0.1:8050",
        "--http",
        help="Serve the live page here (HOST:PORT; port 0: a free one; 'off': no page).",
    ),
) -> None:
    """A simulated annealing line on a local OPC UA server, faults on a schedule, the monitor
    on it; events are printed as they arrive, and the live page's address."""

    def run() -> None:
        from arxfdi.demo.live import run_demo
        from arxfdi.live.commands import parse_duration

        run_demo(
            duration=parse_duration(duration),
            store=store,
            rate=speed,
            print_line=lambda line: console.print(line, highlight=False),
            http=None if http.strip().lower() == "off" else http,
        )

    guarded(run)


@bench_app.command("live")
def bench_live(
    quick: bool = typer.Option(False, "--quick", help="Small sizes (a smoke run)."),
    out: Optional[Path] = typer.Option(  # noqa: UP045
        None, "--out", help="Folder for live.md (default: docs/, --quick: out/live-quick)."
    ),
    baseline: Optional[Path] = typer.Option(  # noqa: UP045
        None,
        "--baseline",
        help="The src/ folder of another arxfdi version: each scenario also runs with its "
        "monitor, just before this one's (a before/after in the same conditions).",
    ),
) -> None:
    """Regenerate docs/live.md: latency and CPU of the monitor over a real Mosquitto broker."""

    def run() -> None:
        from arxfdi.bench.live import bench_live as run_bench

        target = out
        if target is None and not quick:
            from arxfdi.bench import docs_dir

            target = docs_dir()
        if baseline is not None and not (baseline / "arxfdi" / "__init__.py").is_file():
            raise ArxfdiError(f"--baseline {baseline}: not a source folder holding arxfdi/")
        path = run_bench(
            target,
            quick=quick,
            progress=lambda m: err_console.print(escape(m), highlight=False),
            baseline=baseline,
        )
        err_console.print(f"wrote {path}", highlight=False)

    guarded(run)


# ------------------------------------------------------------------ calibrate
@app.command()
def calibrate(
    data: Path = typer.Argument(..., help="Fault-free training data (CSV or Parquet)."),
    config: Path = typer.Option(..., "--config", "-c", help="TOML configuration."),
    false_alarms_per_million: Optional[float] = typer.Option(  # noqa: UP045
        None,
        "--false-alarms-per-million",
        help="Target false alarms per 1e6 samples (per subsystem in a plant); default: the "
        "config's false_alarms_per_million ([detection], or [fusion] for a plant), else 1.",
    ),
    out: Optional[Path] = typer.Option(  # noqa: UP045
        None, "--out", help="Write the calibrated config here (default: CONFIG, needs --force)."
    ),
    force: bool = typer.Option(False, "--force", help="Overwrite an existing file."),
) -> None:
    """Choose the threshold giving a target false-alarm rate on fault-free DATA."""

    def run() -> None:
        from arxfdi.tune.calibrate import calibrate_config

        target = false_alarms_per_million
        if target is None:
            target = _configured_target(config)
            say(f"target: {target:g} false alarms per 1e6 samples (the config's)")
        found: list[str] = []
        cal, path = calibrate_config(data, config, target, out=out, force=force, messages=found)
        for line in found:
            say(line)
        lines = cal.summary_lines()
        console.print(escape(lines[0]), highlight=False, soft_wrap=True)
        for line in lines[1:]:
            err_console.print(escape(line), highlight=False, soft_wrap=True)
        if cal.exceedance_per_million == cal.exceedance_per_million:  # paper mode: not NaN
            say(f"windows with max|t| >= threshold: {cal.exceedance_per_million:.3g} per 1e6")
        if cal.expected_alarms < 5:
            say(
                f"warning: the target means only {cal.expected_alarms:.2g} alarm(s) on these "
                "data, too few to count it: the threshold is chosen as said above"
            )
        say(f"wrote {path}")

    guarded(run)


def _literal_help(*apps: typer.Typer) -> None:
    """Help texts are plain text: escape rich markup, so ``[model]`` and ``[[subsystems]]`` in
    a docstring reach ``--help`` as written (typer renders help as rich markup by default)."""
    import inspect

    for a in apps:
        for info in [*a.registered_commands, *a.registered_groups]:
            text = info.help
            if text is None and getattr(info, "callback", None) is not None:
                text = inspect.getdoc(info.callback)
            if text is None and getattr(info, "typer_instance", None) is not None:
                text = info.typer_instance.info.help
            if text and not isinstance(text, _Escaped):
                # paragraphs as flowing text (rich keeps the docstring's line breaks)
                flowing = "\n\n".join(" ".join(p.split()) for p in text.split("\n\n"))
                info.help = _Escaped(escape(flowing))
            callback = getattr(info, "callback", None)
            if not callable(callback):
                continue
            for param in inspect.signature(callback).parameters.values():
                # the options' and arguments' help ("[data] time", "[live]") alike
                opt = param.default
                if isinstance(getattr(opt, "help", None), str) and not isinstance(
                    opt.help, _Escaped
                ):
                    opt.help = _Escaped(escape(opt.help))


class _Escaped(str):
    """A help text already escaped by :func:`_literal_help`."""


_literal_help(app, demo_app, bench_app, fleet_app, alarms_app)


def main() -> None:  # console-script entry point
    try:
        app()
    except KeyboardInterrupt:  # pragma: no cover
        err_console.print("interrupted")
        sys.exit(130)
