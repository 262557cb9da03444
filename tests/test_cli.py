"""End-to-end tests of `arxfdi diagnose` on CSV and Parquet, including every bad-input case."""

import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from arxfdi.cli import app
from arxfdi.io.config import config_to_toml, load_config
from arxfdi.model.annealing import ANNEALING_STRUCTURE as S
from arxfdi.model.annealing import annealing_config, simulate_annealing
from arxfdi.model.faults import inject_fault
from arxfdi.report.writers import read_events

runner = CliRunner()


@pytest.fixture
def case(tmp_path):
    y, u = simulate_annealing(600, sigma_e=0.1, rng=2)
    y, u = inject_fault(S, y, u, location="T2", shape="step", onset=350, omega=2.0)
    df = pd.DataFrame(np.column_stack([y, u]), columns=[S.output, *S.input_names])
    cfg = tmp_path / "config.toml"
    cfg.write_text(config_to_toml(load_config(annealing_config())))
    return tmp_path, df, cfg


def _run(*args):
    return runner.invoke(app, [str(a) for a in args])


@pytest.mark.parametrize("fmt", ["csv", "parquet"])
def test_diagnose_writes_events_and_trace(case, fmt):
    tmp, df, cfg = case
    data = tmp / f"data.{fmt}"
    df.to_csv(data, index=False) if fmt == "csv" else df.to_parquet(data)
    res = _run(
        "diagnose", data, "--config", cfg, "--events", tmp / "ev.jsonl", "--trace", tmp / "tr.csv"
    )
    assert res.exit_code == 0, res.output
    events = read_events(tmp / "ev.jsonl")
    assert (events[0].location, events[0].shape, events[0].occurred_at) == ("T2", "step", 350)
    first = json.loads((tmp / "ev.jsonl").read_text().splitlines()[0])
    assert {
        "output",
        "detected_at",
        "occurred_at",
        "location",
        "shape",
        "magnitude",
        "t_statistic",
    } <= set(first)
    trace = pd.read_csv(tmp / "tr.csv")
    assert len(trace) == len(df)
    assert list(trace.columns[:4]) == ["sample", "z", "max_abs_t", "best"]
    assert list(trace.columns[4 : 4 + S.n_params]) == list(S.param_names)
    assert trace["z"].iloc[:2].isna().all() and trace["max_abs_t"].iloc[-10:].isna().all()
    # printed table without --events
    res = _run("diagnose", data, "--config", cfg)
    assert res.exit_code == 0 and "T2" in res.stdout and "step" in res.stdout


def _expect_error(res, *fragments):
    assert res.exit_code == 2, res.output
    text = " ".join(res.stderr.split())
    assert "Traceback" not in res.output
    assert len(res.stderr.strip().splitlines()) >= 1
    for frag in fragments:
        assert frag in text, (frag, text)


def test_missing_column(case):
    tmp, df, cfg = case
    df.drop(columns="df2").to_csv(tmp / "d.csv", index=False)
    _expect_error(_run("diagnose", tmp / "d.csv", "-c", cfg), "d.csv", "missing column(s) ['df2']")


def test_non_numeric_cell_names_row_and_column(case):
    tmp, df, cfg = case
    df = df.astype(object)
    df.loc[123, "T3"] = "1.2.3"
    df.to_csv(tmp / "d.csv", index=False)
    _expect_error(
        _run("diagnose", tmp / "d.csv", "-c", cfg), "row 123", "file line 125", "'T3'", "'1.2.3'"
    )


def test_non_finite_values_are_skipped_and_reported(case):
    tmp, df, cfg = case
    df.loc[100, "T1"] = np.nan
    df.loc[101, "T2"] = np.inf
    df.to_csv(tmp / "d.csv", index=False)
    res = _run("diagnose", tmp / "d.csv", "-c", cfg, "--events", tmp / "e.jsonl")
    assert res.exit_code == 0, res.output
    assert "2 row(s) with non-finite values were skipped" in " ".join(res.stderr.split())
    assert read_events(tmp / "e.jsonl")[0].occurred_at == 350


def test_too_few_rows(case):
    tmp, df, cfg = case
    df.iloc[:50].to_csv(tmp / "d.csv", index=False)
    _expect_error(_run("diagnose", tmp / "d.csv", "-c", cfg), "50 rows", "at least 123")


@pytest.mark.parametrize(
    ("edit", "fragments"),
    [
        (lambda t: t.replace("threshold = 6.0", "threshold = -6.0"), ["detection.threshold"]),
        (lambda t: t + "\n[extra]\nx = 1\n", ["unknown key 'extra'", "allowed"]),
        (
            lambda t: t.replace("warmup = 100", "warmup = 100\nwarm_up = 3"),
            ["unknown key [detection] 'warm_up'", "allowed: ['candidate_level'", "'warmup'"],
        ),
        (
            lambda t: t.replace('method = "robust"', 'method = "lms"'),
            ["identification.method", "'lms'"],
        ),
        (lambda t: t.replace("[model]", "[model\n"), ["not valid TOML"]),
    ],
)
def test_bad_config(case, edit, fragments):
    tmp, df, cfg = case
    df.to_csv(tmp / "d.csv", index=False)
    cfg.write_text(edit(cfg.read_text()))
    _expect_error(_run("diagnose", tmp / "d.csv", "-c", cfg), str(cfg), *fragments)


def test_existing_output_is_not_overwritten(case):
    tmp, df, cfg = case
    df.to_csv(tmp / "d.csv", index=False)
    (tmp / "e.jsonl").write_text("mine\n")
    _expect_error(
        _run("diagnose", tmp / "d.csv", "-c", cfg, "--events", tmp / "e.jsonl"),
        "already exists",
        "--force",
    )
    assert (tmp / "e.jsonl").read_text() == "mine\n"
    assert (
        _run("diagnose", tmp / "d.csv", "-c", cfg, "--events", tmp / "e.jsonl", "--force").exit_code
        == 0
    )


def test_missing_files_and_console_script(case):
    tmp, df, cfg = case
    _expect_error(_run("diagnose", tmp / "nope.csv", "-c", cfg), "nope.csv", "not found")
    df.to_csv(tmp / "d.csv", index=False)
    _expect_error(
        _run("diagnose", tmp / "d.csv", "-c", tmp / "none.toml"), "none.toml", "not found"
    )
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "arxfdi",
            "diagnose",
            str(tmp / "d.csv"),
            "-c",
            str(tmp / "none.toml"),
        ],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2 and "Traceback" not in proc.stderr and "not found" in proc.stderr


def test_diagnose_accepts_a_plant_configuration(tmp_path):
    out = tmp_path / "line"
    assert _run("demo", "line", "--out", out).exit_code == 0
    res = _run(
        "diagnose", out / "data.csv", "-c", out / "config.toml", "--events", tmp_path / "e.jsonl"
    )
    assert res.exit_code == 0, res.output
    assert (tmp_path / "e.jsonl").read_text() == (out / "events.jsonl").read_text()
    # the demo folder holds its own report: --report refuses it without --force
    _expect_error(
        _run("diagnose", out / "data.csv", "-c", out / "config.toml", "--report", out),
        "report.html: already exists",
        "--force",
    )


@pytest.mark.parametrize("args", [["list"], ["kpi"], ["ack", "s/1", "--user", "me"], []])
def test_alarm_commands_never_create_a_store(tmp_path, args):
    """A mistyped --store names itself (exit 2) instead of becoming an empty store."""
    path = tmp_path / "typo.db"
    res = runner.invoke(app, ["alarms", "--store", str(path), *args])
    assert res.exit_code == 2, res.output
    assert f"{path}: store not found" in res.output
    assert not path.exists()
