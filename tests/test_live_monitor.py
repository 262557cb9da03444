"""The monitor's core (aligner, monitor, restart) on a replayed file: live equals offline."""

from __future__ import annotations

import json
import math
import queue
import sqlite3

import numpy as np
import pandas as pd
import pytest
import tomli_w

from arxfdi import Diagnoser
from arxfdi.errors import ConfigError
from arxfdi.io.timebase import load_run_data
from arxfdi.live.align import Aligner
from arxfdi.live.config import load_monitor_config
from arxfdi.live.monitor import Monitor, checkpoint_bytes
from arxfdi.live.service import run_monitor
from arxfdi.live.store import Store
from arxfdi.model.annealing import ANNEALING_STRUCTURE as S
from arxfdi.model.annealing import annealing_config, simulate_annealing
from arxfdi.model.faults import inject_fault

T0 = 1.7e9
#: Keys the store adds to the event schema of docs/events.md.
STORE_KEYS = {"row_id", "subsystem", "sample", "sample_time", "committed_at", "alarm_state"}


FAULTS = [("T3", "step", 500, 2.0), ("T1", "outlier", 1100, 3.0), ("T2", "drift", 1200, 0.02)]


def faulty_frame(n=1500, seed=11):
    """Annealing T2 with a step (revised), an outlier and a drift (re-isolated)."""
    y, u = simulate_annealing(n, sigma_e=0.2, rng=seed)
    for loc, shape, onset, omega in FAULTS:
        if onset < n:
            y, u = inject_fault(S, y, u, location=loc, shape=shape, onset=onset, omega=omega)
    df = pd.DataFrame(np.column_stack([y, u]), columns=[S.output, *S.input_names])
    df.insert(0, "time", T0 + np.arange(n) * 1.0)
    return df


def base_config():
    cfg = annealing_config(sigma1=0.2)
    cfg["detection"] = {"mode": "default", "half_window": 10, "warmup": 100}
    cfg["data"] = {"time": "time", "period": 1.0}
    return cfg


def write_case(tmp_path, frame, live=None, cfg=None):
    cfg = base_config() if cfg is None else cfg
    frame.to_csv(tmp_path / "data.csv", index=False)
    (tmp_path / "offline.toml").write_text(tomli_w.dumps(cfg))
    cfg = dict(cfg)
    cfg["live"] = {"source": "replay", "file": "data.csv", "speed": 0.0, **(live or {})}
    (tmp_path / "live.toml").write_text(tomli_w.dumps(cfg))
    return tmp_path / "live.toml"


def offline_events(tmp_path):
    diag = Diagnoser.from_config(tmp_path / "offline.toml")
    run = load_run_data(tmp_path / "data.csv", diag)
    return [json.loads(json.dumps(e.to_dict())) for e in diag.process_run(run).events]


def stored_events(store_path):
    with Store.open(store_path, readonly=True) as s:
        return [{k: v for k, v in e.items() if k not in STORE_KEYS} for e in s.events(limit=10**6)]


def assert_store_consistent(store_path) -> int:
    """What a crash must leave (the kill tests): SQLite's integrity check ok and no (subsystem,
    id, revision) stored twice; returns the number of stored samples."""
    con = sqlite3.connect(store_path)
    try:
        assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        twice = con.execute(
            "SELECT COUNT(*) FROM (SELECT subsystem, id, revision FROM events "
            "GROUP BY subsystem, id, revision HAVING COUNT(*) > 1)"
        ).fetchone()[0]
        assert twice == 0
        return con.execute("SELECT COUNT(*) FROM samples").fetchone()[0]
    finally:
        con.close()


def test_aligner_counts_late_duplicate_out_of_order_and_closes_in_order():
    a = Aligner(2, 1.0, lag=2)
    assert a.add(0, 100.0, 1.0) == "ok"
    assert a.add(1, 100.1, 2.0) == "ok"  # within jitter of slot 0
    (s0,) = a.pop_ready()
    assert (s0.k, s0.time, s0.values.tolist(), s0.missing_before) == (0, 100.0, [1.0, 2.0], 0)
    assert a.add(0, 100.0, 9.0) == "late"  # slot 0 is closed
    assert a.add(0, 102.0, 3.0) == "ok"
    assert a.add(0, 102.0, 4.0) == "duplicate"
    assert a.add(0, 101.0, 5.0) == "out_of_order"  # slot 1 is still open: used
    assert a.pop_ready() == []  # signal 1 has neither slot 1 nor slot 2 yet
    assert a.add(0, 103.0, 6.0) == "ok"  # now signal 0 is lag = 2 slots past slot 1
    ready = a.pop_ready()
    assert [s.k for s in ready] == [1]
    assert ready[0].values[0] == 5.0 and math.isnan(ready[0].values[1])
    assert a.add(1, 106.0, 7.0) == "ok"  # slots 2 and 3 close (lag); 4 and 5 have nothing
    assert a.add(0, 106.0, 8.0) == "ok"
    ks = [(s.k, s.missing_before) for s in a.pop_ready()]
    assert ks == [(2, 0), (3, 0), (6, 2)]
    assert a.counts == {
        "values": 7,
        "duplicates": 1,
        "out_of_order": 1,
        "late": 1,
        "redelivered": 0,
        "irregular": 0,
        "missing": 2,
    }


def test_replayed_file_gives_the_offline_events_and_trace(tmp_path):
    cfg = write_case(tmp_path, faulty_frame())
    out = run_monitor(cfg, str(tmp_path / "s.db"), print_event=None, install_signals=False)
    expected = offline_events(tmp_path)
    assert len(expected) == 11 and max(e["revision"] for e in expected) == 4
    # alarm first (docs/events.md): the bias and the outlier alarm at their detection; the
    # step that begins within the outlier's burst is reported at its isolation
    assert [(e["id"], e["isolation"]) for e in expected if e["revision"] == 0] == [
        (0, "pending"), (1, "pending"), (2, "final"),
    ]  # fmt: skip
    assert stored_events(tmp_path / "s.db") == expected
    assert out["metrics"]["samples"] == 1500 and out["metrics"]["late"] == 0
    with Store.open(tmp_path / "s.db", readonly=True) as s:
        rec = s.recent("T2", T0, T0 + 1499, max_points=5000)
        assert len(rec["time"]) == 1500
        diag = Diagnoser.from_config(tmp_path / "offline.toml")
        trace = diag.process_run(load_run_data(tmp_path / "data.csv", diag)).trace
        np.testing.assert_array_equal(np.array(rec["residual"], dtype=float), trace["z"].to_numpy())
        assert rec["signals"]["T3"][:5] == pytest.approx(list(faulty_frame()["T3"][:5]))
        (sub,) = s.subsystems()
        assert sub["samples"] == 1500 and sub["theta"] == pytest.approx(diag.theta.tolist())
        assert s.integrity_check() == "ok"


@pytest.mark.parametrize("stops", [[300], [527, 528, 529], [731, 1240, 1300]])
def test_restart_at_any_sample_continues_exactly(tmp_path, stops):
    """Stop after a given number of rows (checkpoints rare: restarts re-run stored samples)."""
    frame = faulty_frame()
    cfg_path = write_case(tmp_path, frame, {"checkpoint_interval": 3600.0})
    store_path = str(tmp_path / "s.db")
    for stop in [*stops, None]:
        cfg = load_monitor_config(cfg_path)
        with Store.open(store_path) as store:
            mon = Monitor(cfg, store)
            start = mon.resume()["resume_after"]
            q: queue.Queue = queue.Queue()
            for row in frame.itertuples(index=False):
                t = float(row.time)
                if (start is not None and t <= start) or (stop is not None and t >= T0 + stop):
                    continue
                for sig in ("T2", "T1", "T3", "df1", "df2"):
                    q.put(("v", sig, t, float(getattr(row, sig)), None))
            q.put(("eof",))
            mon.run(q, should_stop=lambda: False)
            # a crash right after the last commit: no final checkpoint beyond the first one
    assert stored_events(store_path) == offline_events(tmp_path)


def test_missing_rows_and_a_long_gap_are_handled_as_for_files(tmp_path):
    frame = faulty_frame()
    drop = list(range(200, 203)) + list(range(900, 930))  # 3 missing, then a gap of 30
    frame = frame.drop(index=drop).reset_index(drop=True)
    cfg = base_config()
    cfg["data"] = {"time": "time", "period": 1.0, "max_missing": 10, "interpolate": 2}
    frame.loc[400, "T1"] = np.nan  # a missing value
    path = write_case(tmp_path, frame, cfg=cfg)
    run_monitor(path, str(tmp_path / "s.db"), print_event=None, install_signals=False)
    live = stored_events(tmp_path / "s.db")
    off = offline_events(tmp_path)
    # offline maps sample indices to data rows; live keeps grid indices: compare on times
    key = ["id", "revision", "location", "shape", "magnitude", "t_statistic", "occurred_time",
           "detected_time", "reported_time"]  # fmt: skip
    assert [{k: e[k] for k in key} for e in live] == [{k: e[k] for k in key} for e in off]
    assert len(live) >= 5
    with Store.open(tmp_path / "s.db", readonly=True) as s:
        (gap,) = s.gaps()
        assert gap["samples"] == 30 and gap["start_time"] == T0 + 900
        assert s.metrics()["missing"] == 33


def test_checkpoint_bytes_round_trip_exactly():
    """Diagnoser.to_bytes / from_bytes (additive to save/load): the same continuation."""
    frame = faulty_frame()
    y, u = frame["T2"].to_numpy(), frame[["T1", "T3", "df1", "df2"]].to_numpy()
    cfg = base_config()
    full = Diagnoser.from_config(cfg).process(y, u, trace=False).events
    d = Diagnoser.from_config(cfg)
    first = d.process(y[:520], u[:520], trace=False).events
    blob = checkpoint_bytes(d)
    assert blob == d.to_bytes()
    d2 = Diagnoser.from_bytes(blob)
    assert first + d2.process(y[520:], u[520:], trace=False).events == full
    with pytest.raises(ConfigError, match="not an arxfdi checkpoint"):
        Diagnoser.from_bytes(b"garbage")


def test_monitor_config_errors_are_one_line(tmp_path):
    frame = faulty_frame(n=300)
    path = write_case(tmp_path, frame)
    text = path.read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace('source = "replay"', 'source = "kafka"'))
    with pytest.raises(ConfigError, match=r"bad.toml: \[live\] key 'source'"):
        load_monitor_config(bad)
    bad.write_text(text.replace("speed = 0.0", "sped = 0.0"))
    with pytest.raises(ConfigError, match=r"unknown key \[live\] 'sped'; allowed"):
        load_monitor_config(bad)
    bad.write_text(text.replace('source = "replay"', 'source = "opcua"'))
    with pytest.raises(ConfigError, match=r"opc\.tcp://HOST:PORT"):
        load_monitor_config(bad)
    cfg = base_config()
    cfg["data"] = {"time": "time"}
    cfg["live"] = {"source": "replay", "file": "data.csv"}
    bad.write_text(tomli_w.dumps(cfg))
    with pytest.raises(ConfigError, match="needs a sampling period"):
        load_monitor_config(bad)
    cfg["live"]["period"] = 1.0
    cfg["detection"]["half_wndow"] = 3
    bad.write_text(tomli_w.dumps(cfg))
    with pytest.raises(ConfigError, match=r"bad.toml: unknown key \[detection\] 'half_wndow'"):
        load_monitor_config(bad)


def test_a_store_of_another_configuration_is_refused(tmp_path):
    path = write_case(tmp_path, faulty_frame(n=400), {"checkpoint_interval": 0.0})
    run_monitor(path, str(tmp_path / "s.db"), print_event=None, install_signals=False)
    path.write_text(path.read_text().replace("warmup = 100", "warmup = 90"))
    with pytest.raises(ConfigError, match="another configuration"):
        run_monitor(path, str(tmp_path / "s.db"), print_event=None, install_signals=False)


def test_a_plant_configuration_gives_the_offline_fused_events(tmp_path):
    from arxfdi.model.line import LineFault, line_config, simulate_line
    from arxfdi.plant import PlantDiagnoser, load_plant_data

    faults = [LineFault("T2", "step", 700, 1.5), LineFault("T3", "outlier", 1000, 8.0)]
    measured, _ = simulate_line(1300, n_zones=3, rng=4, faults=faults)
    measured.insert(0, "time", T0 + np.arange(len(measured)) * 0.5)
    cfg = line_config(3, warmup=100)
    cfg["fusion"] = {"warmup": 200}
    cfg["data"] = {"time": "time", "period": 0.5}
    path = write_case(tmp_path, measured, {"checkpoint_interval": 0.0}, cfg=cfg)
    store = tmp_path / "s.db"
    frame = measured
    # a restart in the middle: the plant's checkpoint (fusion state included) continues exactly
    write_case(tmp_path, frame.iloc[:900], {"checkpoint_interval": 0.0}, cfg=cfg)
    run_monitor(path, str(store), print_event=None, install_signals=False)
    write_case(tmp_path, frame, {"checkpoint_interval": 0.0}, cfg=cfg)
    run_monitor(path, str(store), print_event=None, install_signals=False)
    plant = PlantDiagnoser.from_config(tmp_path / "offline.toml")
    res = plant.process_run(load_plant_data(tmp_path / "data.csv", plant), trace=False)
    expected = [json.loads(json.dumps(e.to_dict())) for e in res.events]
    assert len(expected) >= 2
    assert stored_events(store) == expected
    with Store.open(store, readonly=True) as s:
        subs = {x["name"]: x for x in s.subsystems()}
        assert list(subs) == ["plant", "plant.T1", "plant.T2", "plant.T3"]
        rec = s.recent("plant.T2", T0, T0 + 1e4, max_points=10000)
        assert len(rec["time"]) == 1300 and list(rec["signals"]) == subs["plant.T2"]["signals"]
        assert subs["plant.T2"]["output"] == "T2" and subs["plant"]["kind"] == "plant"
        assert s.alarms()[0]["alarm_id"].startswith("plant/")


@pytest.mark.parametrize("setting", [{"consecutive": True}, {}])
def test_date_time_strings_and_a_coarse_clock_replay_as_offline(tmp_path, setting):
    """Date-time strings are read as seconds (pandas parses them at microsecond resolution),
    and a file stamped in whole seconds of a 1.06 s sampler (``[data] consecutive``, or decided
    from the stamps) is replayed row by row: the stored events are those of ``arxfdi
    diagnose`` (times apart)."""
    frame = faulty_frame()
    stamps = pd.Timestamp(T0, unit="s") + pd.to_timedelta(
        np.floor(np.arange(len(frame)) * 1.06), unit="s"
    )
    frame["time"] = stamps.strftime("%Y-%m-%d %H:%M:%S")
    cfg = base_config()
    cfg["data"] = {"time": "time", "period": 1.06, **setting}
    path = write_case(tmp_path, frame, cfg=cfg)
    out = run_monitor(path, str(tmp_path / "s.db"), print_event=None, install_signals=False)

    def untimed(events):  # offline: each row's stamp; live: the grid time t0 + k * period
        return [{k: v for k, v in e.items() if not k.endswith("_time")} for e in events]

    expected = offline_events(tmp_path)
    assert len(expected) >= 3
    assert untimed(stored_events(tmp_path / "s.db")) == untimed(expected)
    assert out["metrics"]["samples"] == len(frame) and out["metrics"]["late"] == 0
    with Store.open(tmp_path / "s.db", readonly=True) as s:
        first = s.events(limit=1)[0]
        assert first["sample_time"] == pytest.approx(T0 + 1.06 * first["sample"], abs=1e-6)


def test_source_lag_of_a_replay_is_on_the_replays_own_clock(tmp_path):
    """``source_lag_s`` (``/api/health``) of a replay: the file's sample times are not the wall
    clock (this file is of 2023: wall clock minus them is years), so the lag is taken on the
    replay's clock; a replay as fast as possible has none (null)."""
    from arxfdi.live.sources import ReplaySource

    frame = faulty_frame(n=120)
    frame.to_csv(tmp_path / "lag.csv", index=False)
    src = ReplaySource(tmp_path / "lag.csv", list(frame.columns[1:]), time_column="time",
                       period=1.0, speed=10.0)  # fmt: skip
    assert src.lag(5.0, 1.0) is None  # nothing played yet
    src._clock = (1000.0, T0)  # (wall time, sample time) of the first row played
    assert src.lag(1002.0, T0 + 15.0) == pytest.approx(5.0)  # 20 s of the file played, at 15
    src.speed = 0.0
    assert src.lag(1002.0, T0 + 15.0) is None
    lags = {}
    for speed in (0.0, 400.0):
        cfg = write_case(_folder(tmp_path, speed), frame, live={"speed": speed})
        out = run_monitor(cfg, str(cfg.parent / "s.db"), print_event=None, install_signals=False)
        assert out["metrics"]["samples"] == 120
        with Store.open(cfg.parent / "s.db", readonly=True) as s:
            lags[speed] = s.metrics()["source_lag_s"]
    assert lags[0.0] is None
    assert -1.0 < lags[400.0] < 1e5  # file seconds behind; wall clock minus 2023 is ~1e8


def _folder(tmp_path, speed: float):
    folder = tmp_path / f"speed{speed:g}"
    folder.mkdir()
    return folder
