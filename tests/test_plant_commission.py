"""The plant commissioning report (issue 15, item 5, for ``[[subsystems]]``): ``arxfdi identify
PLANT --report DIR`` writes the fusion's false-alarm assessment, detectable sizes and
separations, and every subsystem's fit; the detectable size means what it says."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import tomli_w
from typer.testing import CliRunner

from arxfdi.cli import app
from arxfdi.model.line import line_config, simulate_line
from arxfdi.plant.diagnoser import PlantDiagnoser
from arxfdi.tune.plant_commission import commission_plant_file, plant_detectability

runner = CliRunner()
OFF = 100.0


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("plant")
    cfg = line_config(3, warmup=50)
    cols = cfg["signals"]
    X, _ = simulate_line(3000, n_zones=3, sigma_e=0.2, rng=11)
    pd.DataFrame(X.to_numpy() + OFF, columns=cols).to_csv(tmp / "train.csv", index=False)
    start = {k: v for k, v in cfg.items() if k != "detection"}
    (tmp / "start.toml").write_text(tomli_w.dumps(start))
    return tmp, cols


def test_identify_report_on_a_plant(trained):
    tmp, _ = trained
    out, rep = tmp / "plant.toml", tmp / "rep"
    res = runner.invoke(
        app,
        ["identify", str(tmp / "train.csv"), "-c", str(tmp / "start.toml"), "--out", str(out),
         "--max-order", "2", "--max-delay", "1", "--report", str(rep)],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "fusion threshold" in res.output and "expected" in res.output
    page = (rep / "commissioning.html").read_text()
    for name in ("T1", "T2", "T3"):
        assert f"Subsystem {name}" in page
    assert "False alarms of the fusion" in page and "never told apart from" in page
    assert len(list((rep / "figures").glob("commission-*-*.png"))) == 9
    PlantDiagnoser.from_config(out)  # the config is written as without --report
    again = runner.invoke(
        app,
        ["identify", str(tmp / "train.csv"), "-c", str(tmp / "start.toml"), "--out",
         str(tmp / "other.toml"), "--report", str(rep)],
    )  # fmt: skip
    assert again.exit_code != 0 and "commissioning.html: already exists" in again.output
    assert not (tmp / "other.toml").exists()  # refused before the identification


def test_the_detectable_size_is_detected(trained):
    """A T1 sensor step of twice the 0.9-power size is found in (almost) every seeded trial,
    one of a quarter of it rarely (the formula of arxfdi.tune.plant_commission)."""
    tmp, cols = trained
    com, *_ = commission_plant_file(tmp / "train.csv", tmp / "start.toml", max_order=2, max_delay=1)
    diag = PlantDiagnoser(com.config)
    row = next(r for r in plant_detectability(diag, {}) if r["label"] == "T1/step")
    assert row["omega_90"] == pytest.approx(
        next(r for r in com.detectability if r["label"] == "T1/step")["omega_90"]
    )
    onset, n = 300, 420

    def found(size: float, seed: int) -> bool:
        Y, _ = simulate_line(n, n_zones=3, sigma_e=0.2, rng=seed)
        Y = Y.to_numpy() + OFF
        Y[onset:, 0] += size
        ev = PlantDiagnoser(com.config).process(pd.DataFrame(Y, columns=cols)).events
        return any(e.revision == 0 and onset - 10 <= e.detected_at <= onset + 60 for e in ev)

    big = sum(found(2.0 * row["omega_90"], 100 + s) for s in range(8))
    small = sum(found(0.25 * row["omega_90"], 200 + s) for s in range(8))
    assert big >= 7 and small <= 2, (big, small)
    # separations: a sensor step against its own drift is told apart at a finite size
    sep = {x["other"]: x for x in com.separation["T1/step"]}
    assert 0 < sep["T1/drift"]["rho"] < 1 and np.isfinite(sep["T1/drift"]["omega_sep"])
