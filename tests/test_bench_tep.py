"""`arxfdi bench tep` (docs/tep.md) on a small simulated stand-in of the TEP files (not TEP)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from arxfdi.bench import tep

N_TRAIN, N_TEST, ONSET = 600, 320, 120


def _record(rng: np.random.Generator, n: int, fault: int = 0) -> pd.DataFrame:
    """52 signals: each loop's output an ARX(1) of its inputs, the inputs AR(1) processes
    about an operating point far from zero; ``fault`` = 1 adds a step of 12 noise SDs to the
    first loop's output from ``ONSET`` on, ``fault`` = 2 a sensor step on the fourth loop's
    input whose effect on that loop's equation is 12 noise SDs."""
    x = {name: 50.0 + rng.normal(size=n) for name in tep.NAMES}
    for name in tep.NAMES:  # coloured, as process signals are
        e = rng.normal(size=n)
        v = np.empty(n)
        v[0] = e[0]
        for t in range(1, n):
            v[t] = 0.6 * v[t - 1] + e[t]
        x[name] = 50.0 + v
    outputs = {y for y, _, _ in tep.LOOPS}
    # loops whose inputs are other loops' outputs last (XMEAS_9 drives XMEAS_21)
    for y, us, _ in sorted(tep.LOOPS, key=lambda lp: any(u in outputs for u in lp[1])):
        out = np.zeros(n)
        e = 0.05 * rng.normal(size=n)
        for t in range(1, n):
            out[t] = 0.5 * out[t - 1] + sum(0.3 * (x[u][t] - 50.0) for u in us) + e[t]
        x[y] = 100.0 + out
    if fault == 1:
        x[tep.LOOPS[0][0]][ONSET:] += 12.0 * 0.05
    if fault == 2:  # a sensor step: the loop's output does not follow it
        x[tep.LOOPS[3][1][0]][ONSET:] += 12.0 * 0.05 / 0.3
    frame = pd.DataFrame(x)
    frame.insert(0, "time", 180.0 * np.arange(1, n + 1))
    return frame


@pytest.fixture(scope="module")
def standin(tmp_path_factory):
    folder = tmp_path_factory.mktemp("tep-standin")
    rng = np.random.default_rng(20261218)
    _record(rng, N_TRAIN).to_csv(folder / "train.csv", index=False)
    _record(rng, N_TEST).to_csv(folder / "test00.csv", index=False)
    _record(rng, N_TEST, fault=1).to_csv(folder / "test01.csv", index=False)
    _record(rng, N_TEST, fault=2).to_csv(folder / "test02.csv", index=False)
    return folder


def test_without_data_it_says_where_to_get_them(capsys, tmp_path):
    assert tep.main([]) == 2
    assert "d00.dat" in capsys.readouterr().err
    assert tep.main(["--data", str(tmp_path / "absent")]) == 2
    assert tep.main(["--data", str(tmp_path)]) == 2  # no training record in it
    assert "train.csv or d00.dat" in capsys.readouterr().err


def test_braatz_dat_is_read_either_way_round(tmp_path):
    x = np.arange(52 * 7, dtype=float).reshape(7, 52)
    np.savetxt(tmp_path / "d01_te.dat", x)
    np.savetxt(tmp_path / "d00.dat", x.T)  # d00.dat is stored transposed
    a, b = tep.read_record(tmp_path / "d01_te.dat"), tep.read_record(tmp_path / "d00.dat")
    pd.testing.assert_frame_equal(a, b)
    assert list(a.columns) == ["time", *tep.NAMES]
    assert a["XMV_11"].iloc[0] == 51.0 and a["time"].iloc[1] == 360.0
    np.savetxt(tmp_path / "bad.dat", x[:, :50])
    with pytest.raises(ValueError, match="52 columns"):
        tep.read_record(tmp_path / "bad.dat")


def test_study_finds_the_steps_and_counts_like_the_page(standin, tmp_path):
    rec = tep.run_study(standin, onset=ONSET)
    mons = {m["name"]: m for m in rec["monitors"]}
    singles = mons["arxfdi, eight single loops"]
    # the output step of the first loop: found at once, named there
    f1 = singles["faults"]["1"]
    assert f1["detected"] and f1["delay"] <= 3
    assert f1["named"].startswith(tep.LOOPS[0][0])
    # the input step of the fourth loop: found
    assert singles["faults"]["2"]["detected"]
    assert singles["free_alarms"]["test00"] == 0
    assert singles["free_samples"]["test00"] == N_TEST * len(tep.LOOPS)
    s = tep.summary(singles)
    assert s["detected"] == 2 and s["n_faults"] == 2
    # PCA (c) is held to arxfdi's false-alarm count on the fault-free records
    (pca_c,) = [m for m in rec["monitors"] if "arxfdi's false-alarm count" in m["name"]]
    assert sum(pca_c["free_alarms"].values()) <= sum(singles["free_alarms"].values())
    page = tep.write_page(rec, tmp_path / "tep.md", "arxfdi bench tep --data X")
    assert "| arxfdi, eight single loops | 2 |" in page
    assert "not in the repository" in page
