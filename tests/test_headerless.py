"""Whitespace-aligned numbers without a header row (the Braatz TEP ``.dat`` files, DaISy):
read, their columns named by position, and said (docs/data.md)."""

from __future__ import annotations

import numpy as np
import pytest

from arxfdi.errors import DataError
from arxfdi.io.data import read_table, signals_from_frame


def _write_dat(path, x: np.ndarray) -> None:
    with open(path, "w") as fh:
        for row in x:
            fh.write("  " + "  ".join(f"{v:.4e}" for v in row) + "\n")


def test_a_dat_file_of_numbers_is_read_with_its_columns_named_by_position(tmp_path):
    x = np.random.default_rng(3).normal(size=(40, 5)) * [1, 10, 100, 0.1, 1] + 94.6
    _write_dat(tmp_path / "d01_te.dat", x)
    df = read_table(tmp_path / "d01_te.dat")
    assert list(df.columns) == ["1", "2", "3", "4", "5"] and len(df) == 40  # no row lost
    y, u = signals_from_frame(df, "3", ("1", "5"))
    np.testing.assert_allclose(y, x[:, 2], rtol=1e-4)
    np.testing.assert_allclose(u, x[:, [0, 4]], rtol=1e-4)
    (msg,) = df.attrs["messages"]
    assert "no header row" in msg and '"1" .. "5"' in msg and "transpose" not in msg


def test_missing_names_and_bad_cells_say_what_a_headerless_file_holds(tmp_path):
    x = np.ones((6, 3))
    _write_dat(tmp_path / "a.dat", x)
    with pytest.raises(DataError, match=r'no header row .* "1" \.\. "3"'):
        signals_from_frame(read_table(tmp_path / "a.dat"), "XMEAS_21", ("XMV_10",))
    (tmp_path / "b.dat").write_text("  1.0  2.0\n  3.0  x\n", encoding="utf-8")
    with pytest.raises(DataError, match=r"row 1 \(file line 2\), column '2': 'x'"):
        signals_from_frame(read_table(tmp_path / "b.dat"), "1", ("2",))


def test_samples_as_columns_get_the_transpose_hint(tmp_path):
    _write_dat(tmp_path / "d00.dat", np.ones((4, 30)))  # 4 signals x 30 samples
    (msg,) = read_table(tmp_path / "d00.dat").attrs["messages"]
    assert "more columns than rows (30 x 4)" in msg and "transpose" in msg


def test_a_headed_whitespace_file_and_a_csv_keep_their_names(tmp_path):
    (tmp_path / "w.txt").write_text("u   y\n1.0  2.0\n3.0  4.5\n", encoding="utf-8")
    df = read_table(tmp_path / "w.txt")
    assert list(df.columns) == ["u", "y"] and "messages" not in df.attrs
    np.testing.assert_allclose(signals_from_frame(df, "y", ("u",))[0], [2.0, 4.5])
    (tmp_path / "c.csv").write_text("a,b\n1,2\n", encoding="utf-8")
    assert list(read_table(tmp_path / "c.csv").columns) == ["a", "b"]


def test_identify_and_diagnose_run_on_a_dat_file(tmp_path):
    """The newcomer's path on a headerless .dat: positional names in the config."""
    from typer.testing import CliRunner

    from arxfdi.cli import app

    rng = np.random.default_rng(8)
    n = 600
    u = 40.0 + rng.normal(size=n)
    y = np.zeros(n)
    for t in range(1, n):
        y[t] = 0.5 * y[t - 1] + 0.8 * (u[t - 1] - 40.0) + 0.1 * rng.normal()
    _write_dat(tmp_path / "train.dat", np.column_stack([u, 94.6 + y]))
    (tmp_path / "start.toml").write_text('[model]\noutput = "2"\ninputs = ["1"]\n')
    runner = CliRunner()
    train, start, model = (str(tmp_path / f) for f in ("train.dat", "start.toml", "m.toml"))
    res = runner.invoke(app, ["identify", train, "--config", start, "--out", model])
    assert res.exit_code == 0, res.output
    assert "no header row" in res.output
    res = runner.invoke(app, ["diagnose", train, "--config", model])
    assert res.exit_code == 0, res.output
