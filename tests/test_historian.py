"""Historian exports read as they come (issue 15, the new user's path): time stamps as ISO
strings with a zone, epoch seconds or day-first dotted dates; ``;``-separated files with
decimal commas; a units row and repeated header rows; Parquet with zoned date-times.  Every
form gives the same signals and the same time base as the plain CSV."""

from __future__ import annotations

import warnings

import numpy as np
import pandas as pd
import pytest

from arxfdi import DataError
from arxfdi.io.data import read_table, signals_from_frame
from arxfdi.io.timebase import build_timebase, time_seconds

N = 400


def _frame(seed: int = 15) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    # 0.5 s sampling across the end of daylight-saving time in Berlin (01:00 UTC: 03:00 CEST
    # -> 02:00 CET), where the zone's offset changes from +02:00 to +01:00
    t = pd.Timestamp("2026-10-25 00:58:20", tz="UTC") + pd.to_timedelta(np.arange(N) * 0.5, "s")
    return pd.DataFrame(
        {
            "time": t,
            "Flow rate.PV": 126.0 + rng.standard_normal(N),
            "T 2": 94.6 + 0.12 * rng.standard_normal(N),
        }
    )


def _read(path, col="time"):
    df = read_table(path)
    y, u = signals_from_frame(df, "T 2", ("Flow rate.PV",))
    seconds, kind, utc = time_seconds(df[col], col, str(path))
    return df, y, u[:, 0], seconds, kind, utc


def test_every_export_form_gives_the_same_signals_and_times(tmp_path):
    df = _frame()
    ref_s = df["time"].astype("int64").to_numpy() / 1e9
    local = df["time"].dt.tz_convert("Europe/Berlin")
    forms = {}
    # ISO 8601 with the zone (the offset changes at the DST end; the first row has no
    # fraction, the next ones do: a format inferred from the first row alone fails)
    a = df.copy()
    a["time"] = local.map(lambda x: x.isoformat())
    forms["iso.csv"] = a
    a = df.copy()
    a["time"] = ref_s
    forms["epoch.csv"] = a
    b = df.copy()
    b["time"] = df["time"].dt.strftime("%d.%m.%Y %H:%M:%S.%f").str[:-3]  # UTC, day first
    forms["dotted.csv"] = b
    for name, frame in forms.items():
        frame.to_csv(tmp_path / name, index=False)
    b.to_csv(tmp_path / "semicolon.csv", index=False, sep=";", decimal=",")
    with open(tmp_path / "units.csv", "w") as fh:  # a units row and an appended export
        cols = ",".join(df.columns)
        fh.write(cols + "\n" + "UTC,l/min,degC\n")
        for k, chunk in enumerate(np.array_split(np.arange(N), 2)):
            if k:
                fh.write(cols + "\n")
            b.iloc[chunk].to_csv(fh, index=False, header=False)
    df.to_parquet(tmp_path / "zoned.parquet")
    y0, u0 = df["T 2"].to_numpy(), df["Flow rate.PV"].to_numpy()
    for name in [*forms, "semicolon.csv", "units.csv", "zoned.parquet"]:
        frame, y, u, s, kind, utc = _read(tmp_path / name)
        assert len(frame) == N, name
        np.testing.assert_allclose(y, y0, rtol=1e-12, err_msg=name)
        np.testing.assert_allclose(u, u0, rtol=1e-12, err_msg=name)
        np.testing.assert_allclose(s, ref_s, atol=1e-6, err_msg=name)
        assert kind == ("numeric" if name == "epoch.csv" else "datetime"), name
        assert utc == (name in ("iso.csv", "zoned.parquet")), name
        tb = build_timebase(s, N, period=None, jitter=0.2, interpolate=0, max_missing=5)
        assert tb.period == pytest.approx(0.5) and tb.missing == 0 and tb.n_grid == N, name
    assert {x[-6:] for x in local.map(lambda x: x.isoformat())} == {"+02:00", "+01:00"}
    # dotted dates are day first even where the day could be a month
    days = pd.Series(["01.11.2026 23:59:59", "02.11.2026 00:00:00", "02.11.2026 00:00:01"])
    s, _, _ = time_seconds(days, "time", "d.csv")
    assert s[1] - s[0] == 1.0 and s[0] == pd.Timestamp("2026-11-01 23:59:59").value / 1e9
    # a decimal comma in the seconds, and no pandas warning on the way
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        s, _, _ = time_seconds(pd.Series(["17.12.2026 08:00:01,123", "17.12.2026 08:00:01,223"]),
                               "time", "d.csv")  # fmt: skip
    assert s[1] - s[0] == pytest.approx(0.1, abs=1e-6)
    # names with commas in a ;-separated file with decimal commas (',' splits every line alike)
    rows = "".join(f"{a:.3f};{b:.3f}\n".replace(".", ",") for a, b in zip(u0, y0, strict=True))
    (tmp_path / "commas.csv").write_text("Flow, l/min;T, degC\n" + rows)
    frame = read_table(tmp_path / "commas.csv")
    y, u = signals_from_frame(frame, "T, degC", ("Flow, l/min",))
    np.testing.assert_allclose(y, y0, atol=5e-4)
    np.testing.assert_allclose(u[:, 0], u0, atol=5e-4)
    msgs = read_table(tmp_path / "units.csv").attrs["messages"]
    assert "1 repeated header row(s) skipped (file line(s) 203)" in msgs[0]
    assert "file line 2 read as units" in msgs[1] and "T 2 [degC]" in msgs[1]
    # a first data row whose values are all missing ("NaN", "null") is data, not units
    (tmp_path / "nans.csv").write_text("time,y,u\n2026-12-17 08:00:00,NaN,null\n"
                                       "2026-12-17 08:00:01,1.5,2.5\n")  # fmt: skip
    nans = read_table(tmp_path / "nans.csv")
    assert len(nans) == 2 and not nans.attrs.get("messages")
    # a units row above decimal-comma numbers of a ';' export is units too ("2,5" is a number)
    (tmp_path / "units_comma.csv").write_text("y;u\ndegC;l/min\n2,5;-1,25\n3,5;1,0\n")
    uc = read_table(tmp_path / "units_comma.csv")
    assert "file line 2 read as units" in uc.attrs["messages"][0]
    np.testing.assert_allclose(signals_from_frame(uc, "y", ("u",))[0], [2.5, 3.5])


def test_local_stamps_without_a_zone_name_the_row_where_time_repeats(tmp_path):
    """Wall-clock stamps without a zone repeat an hour at the end of daylight-saving time:
    an error naming the row (never a silent reordering)."""
    df = _frame()
    t = pd.Timestamp("2026-10-25 02:59:00") + pd.to_timedelta(np.arange(N), "s")
    t = t.where(t < pd.Timestamp("2026-10-25 03:00:00"), t - pd.Timedelta(hours=1))
    df["time"] = t.strftime("%d.%m.%Y %H:%M:%S")
    s, _, _ = time_seconds(df["time"], "time", "d.csv")
    with pytest.raises(DataError, match=r"d.csv: row 60: time does not increase"):
        build_timebase(s, N, period=None, jitter=0.2, interpolate=0, max_missing=5, source="d.csv")


def test_bad_cells_name_their_file_line_after_skipped_rows(tmp_path):
    df = _frame()
    df["time"] = df["time"].dt.strftime("%Y-%m-%d %H:%M:%S.%f")
    df = df.astype(str)
    df.loc[250, "T 2"] = "Bad Input"
    path = tmp_path / "d.csv"
    with open(path, "w") as fh:
        fh.write(",".join(df.columns) + "\n" + "UTC,l/min,degC\n")
        df.to_csv(fh, index=False, header=False)
    frame = read_table(path)
    with pytest.raises(DataError, match=r"row 250 \(file line 253\), column 'T 2': 'Bad Input'"):
        signals_from_frame(frame, "T 2", ("Flow rate.PV",))
    frame.loc[7, "time"] = "soon"
    with pytest.raises(DataError, match=r"row 7, column 'time': 'soon' is not a time"):
        time_seconds(frame["time"], "time", "d.csv")
    frame.loc[7, "time"] = ""
    with pytest.raises(DataError, match=r"row 7, column 'time': empty time"):
        time_seconds(frame["time"], "time", "d.csv")


def test_events_of_zoned_stamps_carry_utc_times(tmp_path):
    """A fault found on data stamped with a zone (local time, +01:00) carries its onset's
    time in UTC, said as such (+00:00)."""
    from arxfdi import Diagnoser
    from arxfdi.io.timebase import load_run_data
    from arxfdi.model.annealing import ANNEALING_STRUCTURE as S
    from arxfdi.model.annealing import annealing_config, simulate_annealing
    from arxfdi.model.faults import inject_fault

    y, u = simulate_annealing(900, sigma_e=0.1, rng=4)
    y, u = inject_fault(S, y, u, location="T2", shape="step", onset=600, omega=2.0)
    df = pd.DataFrame(np.column_stack([y, u]), columns=[S.output, *S.input_names])
    utc = pd.Timestamp("2026-12-17 07:00:00", tz="UTC") + pd.to_timedelta(np.arange(900), "s")
    df.insert(0, "stamp", utc.tz_convert("Europe/Berlin").map(lambda x: x.isoformat()))
    path = tmp_path / "d.csv"
    df.to_csv(path, index=False, sep=";", decimal=",")
    cfg = annealing_config(warmup=50)
    cfg["data"] = {"time": "stamp"}
    diag = Diagnoser.from_config(cfg)
    res = diag.process_run(load_run_data(path, diag))
    ev = next(e for e in res.events if e.location == "T2" and e.shape == "step")
    assert ev.occurred_at == 600
    assert ev.extra["occurred_time"] == "2026-12-17T07:10:00+00:00"


def test_a_period_inferred_from_date_times_is_exact(tmp_path):
    """0.1 s stamps of 2026 as seconds since 1970 resolve 2.4e-7 s only: the median step was
    0.0999999 s, and the grid's times drifted by one sample in 10^6; taken on the exact
    nanoseconds it is 0.1."""
    from arxfdi.io.config import load_config
    from arxfdi.io.timebase import frame_timebase

    t = pd.Timestamp("2026-12-17 08:00:00", tz="UTC") + pd.to_timedelta(np.arange(2000) * 0.1, "s")
    df = pd.DataFrame({"time": t.map(lambda x: x.isoformat()), "y": 1.0, "u": 2.0})
    df.to_csv(tmp_path / "d.csv", index=False)
    dc = load_config({"model": {"output": "y", "na": 1, "inputs": [{"name": "u", "nb": 1}]},
                      "data": {"time": "time"}}).data  # fmt: skip
    tb = frame_timebase(read_table(tmp_path / "d.csv"), dc, "d.csv")
    assert tb.period == 0.1 and tb.missing == 0 and tb.irregular == 0
    late = pd.Timestamp(tb.time_of_grid(10**6))
    assert late == pd.Timestamp("2026-12-18 11:46:40", tz="UTC")
