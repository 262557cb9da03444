"""`arxfdi fleet convert`: a folder of historian tables, one per loop, as a fleet dataset whose
events equal `arxfdi diagnose` of each file (src/arxfdi/fleet/convert.py)."""

from __future__ import annotations

from urllib.parse import quote

import numpy as np
import pandas as pd
import pytest
import tomli_w
from typer.testing import CliRunner

from arxfdi.bench.scenarios import fault_scenario, random_plant
from arxfdi.cli import app
from arxfdi.diagnoser import Diagnoser
from arxfdi.errors import DataError
from arxfdi.fleet import diagnose_serial
from arxfdi.fleet.convert import tables_to_dataset
from arxfdi.io.timebase import load_run_data

KEYS = ["id", "revision", "detected_at", "occurred_at", "location", "shape"]


def _loop(i: int, n: int = 900):
    plant = random_plant(i)
    loc = plant.locations[i % len(plant.locations)]
    sc = fault_scenario(plant, loc, ("step", "drift")[i % 2], 10.0, i, onset_range=(400, 500))
    s = plant.structure
    frame = pd.DataFrame({s.output: sc.y, **{nm: sc.u[:, j] for j, nm in enumerate(s.input_names)}})
    frame = frame.iloc[:n].reset_index(drop=True)
    cfg = plant.config("robust")
    return cfg, frame


def _write_exports(root):
    """Two loops as historians export them: ISO stamps with a zone and an empty cell; a
    `;` file with decimal commas and a units row."""
    root.mkdir()
    cfgs = {}
    cfg, frame = _loop(1)
    t = pd.date_range("2026-12-17 08:00", periods=len(frame), freq="s", tz="Europe/Vienna")
    a = frame.copy()
    a.insert(0, "time", t.strftime("%Y-%m-%dT%H:%M:%S%z"))
    a.iloc[200, 1] = np.nan
    a.to_csv(root / "FIC 101.csv", index=False)
    cfgs["FIC 101"] = {**cfg, "data": {"time": "time"}}
    cfg, frame = _loop(2)
    b = frame.map(lambda v: f"{v:.6f}".replace(".", ","))
    units = pd.DataFrame([dict.fromkeys(b.columns, "degC")])
    pd.concat([units, b]).to_csv(root / "TIC.7.txt", sep=";", index=False)
    cfgs["TIC.7"] = cfg
    return cfgs


def _events(df: pd.DataFrame) -> list[tuple]:
    return [tuple(r) for r in df[KEYS].itertuples(index=False)]


def test_converted_dataset_gives_the_events_of_diagnose(tmp_path):
    cfgs = _write_exports(tmp_path / "exports")
    configs = tmp_path / "configs"
    configs.mkdir()
    for name, cfg in cfgs.items():
        (configs / f"{quote(name, safe='')}.toml").write_text(tomli_w.dumps(cfg), encoding="utf-8")
    res = tables_to_dataset(tmp_path / "exports", tmp_path / "ds")
    assert set(res.loops) == {"FIC 101", "TIC.7"}
    assert any("units" in m for m in res.messages)  # the units row was skipped and said
    fleet, _ = diagnose_serial(tmp_path / "ds", configs)
    for name, file in (("FIC 101", "FIC 101.csv"), ("TIC.7", "TIC.7.txt")):
        diag = Diagnoser.from_config(cfgs[name])
        evs = diag.process_run(load_run_data(tmp_path / "exports" / file, diag)).events
        want = [(e.id, e.revision, e.detected_at, e.occurred_at, e.location, e.shape) for e in evs]
        got = _events(fleet[fleet["loop"] == name])
        assert want, name  # each loop has its fault's events
        assert got == want, name
        mags = fleet.loc[fleet["loop"] == name, "magnitude"].to_numpy(dtype=float)
        np.testing.assert_allclose(mags, [e.magnitude for e in evs], rtol=0, atol=0)


def test_convert_refuses_what_it_would_overwrite_or_confuse(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    pd.DataFrame({"y": [1.0, 2.0], "u": [0.0, 1.0]}).to_csv(src / "a.csv", index=False)
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "x").write_text("keep", encoding="utf-8")
    with pytest.raises(DataError, match="not an empty folder"):
        tables_to_dataset(src, tmp_path / "busy")
    assert (tmp_path / "busy" / "x").read_text(encoding="utf-8") == "keep"
    pd.DataFrame({"y": [1.0], "u": [0.0]}).to_csv(src / "a.tsv", sep="\t", index=False)
    with pytest.raises(DataError, match="'a' also comes from"):
        tables_to_dataset(src, tmp_path / "new")
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(DataError, match="no tables to convert"):
        tables_to_dataset(empty, tmp_path / "new2")


def test_fleet_on_a_folder_of_csv_names_the_conversion(tmp_path):
    src = tmp_path / "src"
    src.mkdir()
    pd.DataFrame({"y": [1.0, 2.0], "u": [0.0, 1.0]}).to_csv(src / "a.csv", index=False)
    cfg = tmp_path / "c.toml"
    cfg.write_text(tomli_w.dumps(random_plant(0).config("robust")), encoding="utf-8")
    r = CliRunner().invoke(app, ["fleet", "diagnose", str(src), "-c", str(cfg), "--out",
                                 str(tmp_path / "out")])  # fmt: skip
    assert r.exit_code == 2
    assert "arxfdi fleet convert" in r.output and "a.csv" in r.output
    r = CliRunner().invoke(app, ["fleet", "convert", str(src), str(tmp_path / "ds")])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "ds" / "loop=a" / "part-0.parquet").is_file()
