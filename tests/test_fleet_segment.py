"""The fleet's core without Dask: chained segments equal one process(), idempotent pieces,
deterministic checkpoints, dataset layouts and per-loop configurations (docs/fleet.md)."""

from __future__ import annotations

import shutil
from itertools import pairwise
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import tomli_w
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import arxfdi
from arxfdi.bench.scenarios import fault_scenario, random_plant
from arxfdi.errors import ConfigError, DataError
from arxfdi.fleet import diagnose_serial, read_events
from arxfdi.fleet.configs import loop_configs, make_loop_config
from arxfdi.fleet.dataset import open_dataset
from arxfdi.fleet.segment import ChainState, SegmentData, run_segment
from arxfdi.fleet.store import Store, events_table
from arxfdi.fleet.worker import Piece, new_diagnoser, read_segment, run_piece
from arxfdi.io.timebase import build_timebase
from arxfdi.model.line import line_config, simulate_line

SHAPES = ("outlier", "step", "drift")


def loop_data(i: int, n: int):
    """A random stable plant of the benchmark's scenarios with one fault; ``(config, frame)``."""
    plant = random_plant(i)
    loc = plant.locations[i % len(plant.locations)]
    sc = fault_scenario(plant, loc, SHAPES[i % 3], 10.0, i, onset_range=(300, 400), tail=n - 400)
    s = plant.structure
    frame = pd.DataFrame({s.output: sc.y, **{nm: sc.u[:, j] for j, nm in enumerate(s.input_names)}})
    return plant.config("robust"), frame


def write_fleet(root: Path, n_loops: int, n: int, *, days: int = 2) -> tuple[Path, Path]:
    """A hive dataset ``loop=L000k/day=.../part-0.parquet`` and a folder of ``NAME.toml``."""
    data, configs = root / "data", root / "configs"
    configs.mkdir(parents=True)
    for i in range(n_loops):
        cfg, frame = loop_data(i, n)
        bounds = np.linspace(0, len(frame), days + 1).astype(int)
        for k in range(days):
            d = data / f"loop=L{i:04d}" / f"day=2024-01-{k + 1:02d}"
            d.mkdir(parents=True)
            part = frame.iloc[bounds[k] : bounds[k + 1]]
            part.to_parquet(d / "part-0.parquet", index=False, row_group_size=300)
        (configs / f"L{i:04d}.toml").write_text(tomli_w.dumps(cfg), encoding="utf-8")
    return data, configs


def chain(cfg, frame_values, cuts, tmp: Path, *, times=None, kind="numeric", trace=False):
    """Run segments ``[cuts[k], cuts[k + 1])`` through fleet checkpoints; events and the last
    checkpoint's path."""
    lc = make_loop_config(cfg, "test")
    store = Store(tmp)
    diag, state = new_diagnoser(lc), ChainState(lc.sha)
    events, traces = [], []
    for a, b in pairwise(cuts):
        if a > 0:
            diag, state = store.read_checkpoint("x", a, lc.kind)
        lo = a - 1 if (times is not None and a > 0) else a
        seg = SegmentData(
            frame_values[lo:b],
            None if times is None else times[lo:b],
            kind if times is not None else "rows",
            overlap=times is not None and a > 0,
            head_times=None if times is None else times[:10_001],
        )
        out = run_segment(diag, lc, seg, state, trace=trace)
        events.extend(out.events)
        traces.append(out.trace)
        store.write_checkpoint("x", diag, out.state)
        state = out.state
    return events, store.checkpoint_path("x", cuts[-1]), traces


def split_points(n: int, data) -> list[int]:
    k = data.draw(st.integers(0, 6), label="number of cuts")
    cuts = data.draw(st.lists(st.integers(1, n - 1), min_size=k, max_size=k, unique=True))
    return [0, *sorted(cuts), n]


# ---------------------------------------------------------------------- chained == one pass
@settings(max_examples=25, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])  # fmt: skip
@given(data=st.data())
def test_chained_segments_equal_one_process(tmp_path_factory, data):
    i = data.draw(st.integers(0, 40), label="plant")
    cfg, frame = loop_data(i, 2500)
    values = frame.to_numpy()
    one = arxfdi.Diagnoser.from_config(cfg)
    ref = one.process(values[:, 0], values[:, 1:], trace=False)
    cuts = split_points(len(values), data)
    tmp = tmp_path_factory.mktemp("chain")
    events, last, _ = chain(cfg, values, cuts, tmp)
    assert events == ref.events
    assert [e.id for e in events] == [e.id for e in ref.events]
    # the final state: byte for byte what one process() leaves (checkpoint of the one pass)
    lc = make_loop_config(cfg, "test")
    Store(tmp / "one").write_checkpoint("x", one, ChainState(lc.sha, len(values), len(values),
                                                              len(ref.events)))  # fmt: skip
    assert last.read_bytes() == Store(tmp / "one").checkpoint_path("x", len(values)).read_bytes()


def test_chained_default_mode_and_trace_equal_one_process(tmp_path):
    cfg, frame = loop_data(5, 3000)
    cfg["detection"] = {"mode": "default", "half_window": 10, "warmup": 100}
    values = frame.to_numpy()
    one = arxfdi.Diagnoser.from_config(cfg)
    ref = one.process(values[:, 0], values[:, 1:], trace=True)
    events, _, traces = chain(cfg, values, [0, 700, 701, 1999, 3000], tmp_path, trace=True)
    assert events == ref.events and len(events) > 0
    joined = pd.concat(traces, ignore_index=True).drop_duplicates("sample", keep="last")
    pd.testing.assert_frame_equal(joined.reset_index(drop=True), ref.trace)


def test_chained_plant_equals_one_process(tmp_path):
    cfg = line_config(2, warmup=100, fusion={"warmup": 200})
    meas, _ = simulate_line(1800, n_zones=2, rng=3)
    values = meas[list(arxfdi.PlantDiagnoser.from_config(cfg).signals)].to_numpy().copy()
    values[1200:, 0] += 1.5  # a sensor bias on T1
    one = arxfdi.PlantDiagnoser.from_config(cfg)
    ref = one.process(values, trace=False)
    events, last, _ = chain(cfg, values, [0, 555, 1250, 1800], tmp_path)
    assert events == ref.events and len(events) > 0
    assert arxfdi.PlantDiagnoser.load(last).n_samples == one.n_samples


def _timed(frame: pd.DataFrame, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Datetime seconds at 1 s with missing rows, short and long gaps, and jitter."""
    n = len(frame)
    steps = np.ones(n - 1)
    steps[rng.choice(n - 1, 12, replace=False)] = 3  # 2 missing samples each
    steps[[500, 1400]] = 40  # gaps: a new data segment
    t = 1.7e9 + np.concatenate(([0.0], np.cumsum(steps))) + rng.uniform(-0.1, 0.1, n)
    return frame.to_numpy(), t


@settings(max_examples=15, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])  # fmt: skip
@given(data=st.data())
def test_chained_segments_with_time_gaps_equal_one_pass(tmp_path_factory, data):
    cfg, frame = loop_data(3, 2200)
    cfg["data"] = {"time": "t", "interpolate": 2, "max_missing": 10}
    values, t = _timed(frame, np.random.default_rng(7))
    tmp = tmp_path_factory.mktemp("timed")
    ref, _, _ = chain(cfg, values, [0, len(values)], tmp / "one", times=t, kind="datetime")
    cuts = split_points(len(values), data)
    events, _, _ = chain(cfg, values, cuts, tmp / "chain", times=t, kind="datetime")
    assert events == ref and len(ref) > 0


def test_one_pass_with_regular_time_equals_process(tmp_path):
    cfg, frame = loop_data(8, 2000)
    values = frame.to_numpy()
    ref = arxfdi.Diagnoser.from_config(cfg).process(values[:, 0], values[:, 1:], trace=False)
    cfg["data"] = {"time": "t"}
    t = np.arange(len(values)) * 0.5
    events, _, _ = chain(cfg, values, [0, 900, 2000], tmp_path, times=t)
    assert events == ref.events
    st_ = Store(tmp_path).read_state("x", 2000)
    assert (st_.period, st_.t0, st_.time_kind) == (0.5, 0.0, "numeric")
    table = events_table(events, "single", st_)
    assert table.column("reported_time").to_pylist() == [0.5 * e.reported_at for e in events]


@pytest.mark.parametrize("setting", [None, True, False])
def test_a_coarse_clock_is_decided_as_diagnose_decides_it(tmp_path, setting):
    """A 1.06 s sampler stamped in whole seconds (2 s steps evenly spread): with ``[data]
    consecutive`` absent the fleet reads the rows as consecutive samples, as ``arxfdi
    diagnose`` does (its events equal ``process()`` on the rows, in one pass and chained, where
    a chained segment's overlap row is not processed twice); ``false`` keeps the time grid,
    on which one sample in 17 is missing."""
    cfg, frame = loop_data(5, 2500)
    values = frame.to_numpy()
    ref = arxfdi.Diagnoser.from_config(cfg).process(values[:, 0], values[:, 1:], trace=False)
    assert len(ref.events) > 0
    cfg["data"] = {"time": "t"} | ({} if setting is None else {"consecutive": setting})
    t = 1.7e9 + np.floor(np.arange(len(values)) * 1.06)
    one, _, _ = chain(cfg, values, [0, len(values)], tmp_path / "one", times=t)
    cut, _, _ = chain(cfg, values, [0, 800, 801, 1900, len(values)], tmp_path / "cut", times=t)
    assert one == cut
    assert (one == ref.events) == (setting is not False)
    state = Store(tmp_path / "cut").read_state("x", len(values))
    assert state.consecutive == (setting is not False) and state.rows == len(values)
    # the decision is diagnose's: build_timebase on the same stamps
    from arxfdi.fleet.segment import rows_are_samples
    from arxfdi.io.config import load_config

    dc = load_config(cfg).data
    tb = build_timebase(t, t.size, period=None, jitter=dc.jitter, interpolate=0,
                        max_missing=dc.max_missing, consecutive=dc.consecutive)  # fmt: skip
    assert rows_are_samples(t, dc) == (tb.row_seconds is not None)


# ---------------------------------------------------------------------- checkpoints, pieces
def test_checkpoints_are_deterministic_bytes(tmp_path):
    """Saving the same state twice gives the same bytes (zip members dated 1980, numpy.savez),
    for a diagnoser, a plant and a fleet checkpoint; so a retried unit rewrites the same file."""
    cfg, frame = loop_data(2, 1500)
    d = arxfdi.Diagnoser.from_config(cfg)
    d.process(frame.to_numpy()[:, 0], frame.to_numpy()[:, 1:], trace=False)
    pc = line_config(2, warmup=50, fusion={"warmup": 100})
    p = arxfdi.PlantDiagnoser.from_config(pc)
    p.process(simulate_line(400, n_zones=2, rng=1)[0][list(p.signals)].to_numpy(), trace=False)
    for obj, name in ((d, "d"), (p, "p")):
        obj.save(tmp_path / f"{name}1.npz")
        obj.save(tmp_path / f"{name}2.npz")
        assert (tmp_path / f"{name}1.npz").read_bytes() == (tmp_path / f"{name}2.npz").read_bytes()
        again = type(obj).load(tmp_path / f"{name}1.npz")
        again.save(tmp_path / f"{name}3.npz")
        assert (tmp_path / f"{name}3.npz").read_bytes() == (tmp_path / f"{name}1.npz").read_bytes()
    state = ChainState("abc", 1500, 1500, 3)
    Store(tmp_path / "a").write_checkpoint("x", d, state)
    Store(tmp_path / "b").write_checkpoint("x", d, state)
    a = Store(tmp_path / "a").checkpoint_path("x", 1500).read_bytes()
    assert a == Store(tmp_path / "b").checkpoint_path("x", 1500).read_bytes()
    # and the diagnoser reads a fleet checkpoint as its own
    assert arxfdi.Diagnoser.load(Store(tmp_path / "a").checkpoint_path("x", 1500)).n_samples == 1500


def _pieces(data: Path, configs: Path, name: str, cuts: list[int]) -> list[Piece]:
    ds = open_dataset(data)
    lc = loop_configs(configs, [name])[name]
    return [Piece(name, a, b, lc, ds.loops[name], 0, ds.root) for a, b in pairwise(cuts)]


def test_a_retried_piece_rewrites_identical_bytes(tmp_path):
    data, configs = write_fleet(tmp_path, 1, 2400)
    out = tmp_path / "out"
    p1, p2 = _pieces(data, configs, "L0000", [0, 1300, 2400])
    assert run_piece(p1, str(out))["status"] == "done"
    store = Store(out)
    ev = store.events_path("L0000", 0).read_bytes()
    ck = store.checkpoint_path("L0000", 1300).read_bytes()
    # a repeat of a committed piece does nothing
    assert run_piece(p1, str(out))["status"] == "committed before"
    # the worker died after the events, before the checkpoint: the retry writes the same bytes
    store.checkpoint_path("L0000", 1300).unlink()
    again = run_piece(p1, str(out))
    assert again["status"] == "done"
    assert store.events_path("L0000", 0).read_bytes() == ev
    assert store.checkpoint_path("L0000", 1300).read_bytes() == ck
    assert run_piece(p2, str(out))["status"] == "done"
    assert store.checkpoints("L0000") == [2400]  # the one it started from is removed
    serial, _ = diagnose_serial(data, configs)
    pd.testing.assert_frame_equal(read_events(out), serial)


def test_a_piece_counts_attempts_that_died(tmp_path):
    data, configs = write_fleet(tmp_path, 1, 1200)
    out = tmp_path / "out"
    (p,) = _pieces(data, configs, "L0000", [0, 1200])
    Store(out).write_json(Store(out).attempt_path("L0000", 0), {"attempt": 2, "pid": 1})
    res = run_piece(p, str(out))
    assert (res["status"], res["failures"]) == ("done", 2)
    assert not Store(out).attempt_path("L0000", 0).exists()


def test_bad_cell_fails_its_loop_with_a_one_line_message(tmp_path):
    data, configs = write_fleet(tmp_path, 2, 1200, days=1)
    f = next((data / "loop=L0001").rglob("*.parquet"))
    frame = pd.read_parquet(f)
    col = frame.columns[1]
    frame[col] = frame[col].astype(str)
    frame.loc[700, col] = "1.2.3"
    frame.to_parquet(f, index=False)
    out = tmp_path / "out"
    (bad,) = _pieces(data, configs, "L0001", [0, 1200])
    (good,) = _pieces(data, configs, "L0000", [0, 1200])
    res = run_piece(bad, str(out))
    assert res["status"] == "failed"
    assert "loop 'L0001'" in res["error"] and "row 700" in res["error"] and col in res["error"]
    assert "\n" not in res["error"]
    assert run_piece(good, str(out))["status"] == "done"
    assert res["failures"] == 1 and not Store(out).attempt_path("L0001", 0).exists()


# ---------------------------------------------------------------------- layouts and configs
def test_loop_column_layout_equals_partitions(tmp_path):
    data, configs = write_fleet(tmp_path, 3, 1000, days=1)
    frames = []
    for i in range(3):
        f = pd.read_parquet(next((data / f"loop=L{i:04d}").rglob("*.parquet")))
        f.insert(0, "loop", f"L{i:04d}")
        frames.append(f)
    flat = pd.concat(frames, ignore_index=True)
    # interleave the loops' rows (order within a loop kept) and split into two day files
    flat = flat.iloc[np.argsort(np.tile(np.arange(1000), 3), kind="stable")]
    col_ds = tmp_path / "flat"
    for k, part in enumerate((flat.iloc[:1400], flat.iloc[1400:])):
        (col_ds / f"day=2024-01-0{k + 1}").mkdir(parents=True)
        part.to_parquet(col_ds / f"day=2024-01-0{k + 1}" / "p.parquet", index=False)
    ds = open_dataset(col_ds)
    assert ds.layout == "column" and {n: lp.n_rows for n, lp in ds.loops.items()} == {
        "L0000": 1000, "L0001": 1000, "L0002": 1000}  # fmt: skip
    a, _ = diagnose_serial(data, configs)
    b, _ = diagnose_serial(col_ds, configs)
    pd.testing.assert_frame_equal(a, b)
    assert len(a) > 0


def test_dataset_errors_name_the_file(tmp_path):
    with pytest.raises(DataError, match="dataset not found"):
        open_dataset(tmp_path / "nothing")
    pd.DataFrame({"y": [1.0]}).to_parquet(tmp_path / "a.parquet")
    with pytest.raises(DataError, match=r"a.parquet: no 'loop' column .* columns \['y'\]"):
        open_dataset(tmp_path / "a.parquet")


def test_override_table_and_folder(tmp_path):
    cfg, _ = loop_data(4, 1000)
    base = tmp_path / "base.toml"
    base.write_text(tomli_w.dumps(cfg), encoding="utf-8")
    table = pd.DataFrame({
        "loop": ["A", "B"], "config": ["base.toml", "base.toml"],
        "identification.sigma1": ["", "0.5"], "detection.threshold": ["7.5", ""],
        "faults.shapes": ['["step"]', ""],
    })  # fmt: skip
    table.to_csv(tmp_path / "loops.csv", index=False)
    got = loop_configs(tmp_path / "loops.csv", ["A", "B"])
    assert got["A"].config.detection.threshold == 7.5 and got["A"].config.faults.shapes == ["step"]
    assert got["B"].config.identification.sigma1 == 0.5
    assert got["B"].config.detection.threshold == cfg["detection"]["threshold"]
    assert got["A"].sha != got["B"].sha
    table.to_parquet(tmp_path / "loops.parquet", index=False)
    assert loop_configs(tmp_path / "loops.parquet", ["A"])["A"].sha == got["A"].sha
    with pytest.raises(ConfigError, match=r"no row for 1 loop\(s\) of the dataset: 'C'"):
        loop_configs(tmp_path / "loops.csv", ["A", "C"])
    table["detection.thresold"] = ["1", ""]
    table.to_csv(tmp_path / "bad.csv", index=False)
    bad = r"row 0 \(loop 'A'\).*unknown key \[detection\] 'thresold'"
    with pytest.raises(ConfigError, match=bad):
        loop_configs(tmp_path / "bad.csv", ["A", "B"])
    folder = tmp_path / "configs"
    folder.mkdir()
    shutil.copy(base, folder / "A.toml")
    with pytest.raises(ConfigError, match=r"no NAME.toml for 1 loop\(s\) of the dataset: 'B'"):
        loop_configs(folder, ["A", "B"])
    assert loop_configs(folder, ["A"])["A"].kind == "single"
    cfg["identification"] = {"method": "fixed", "theta": [0.5]}
    with pytest.raises(ConfigError, match=r"^bad: \[identification\] theta has 1 values"):
        make_loop_config(cfg, "bad")
    plant = make_loop_config(line_config(2), "plant")
    assert plant.kind == "plant" and plant.signals[0] == "T1"


def test_serial_reads_days_in_order(tmp_path):
    data, configs = write_fleet(tmp_path, 1, 1500, days=3)
    ds = open_dataset(data)
    lc = loop_configs(configs, ["L0000"])["L0000"]
    piece = Piece("L0000", 0, 1500, lc, ds.loops["L0000"], 0, ds.root)
    got = read_segment(piece, ChainState(lc.sha)).values
    _, frame = loop_data(0, 1500)
    np.testing.assert_array_equal(got, frame.to_numpy())


def test_a_loop_whose_data_grew_continues_where_it_stopped(tmp_path):
    """Day 1 processed, then day 2 appended: the next piece starts at the checkpoint and the
    events equal one pass over both days (with a time column, across the day boundary)."""
    cfg, frame = loop_data(6, 2000)
    cfg["data"] = {"time": "t", "period": 1.0}
    frame.insert(0, "t", pd.date_range("2024-03-01 23:40", periods=len(frame), freq="s"))
    (tmp_path / "configs").mkdir()
    (tmp_path / "configs" / "A.toml").write_text(tomli_w.dumps(cfg), encoding="utf-8")
    full = tmp_path / "full" / "loop=A"
    full.mkdir(parents=True)
    frame.to_parquet(full / "part.parquet", index=False)
    grow = tmp_path / "grow" / "loop=A"
    for day, part in frame.groupby(frame["t"].dt.date):
        (grow / f"day={day}").mkdir(parents=True)
        part.to_parquet(grow / f"day={day}" / "part.parquet", index=False)
    day2 = next(p for p in grow.iterdir() if p.name.endswith("03-02"))
    day2.rename(tmp_path / "later")  # day 2 is not there yet
    out = tmp_path / "out"
    (first,) = _pieces(tmp_path / "grow", tmp_path / "configs", "A", [0, 1200])  # day 1
    assert run_piece(first, str(out))["status"] == "done"
    (tmp_path / "later").rename(day2)
    n1 = first.stop
    (second,) = _pieces(tmp_path / "grow", tmp_path / "configs", "A", [n1, len(frame)])
    assert run_piece(second, str(out))["status"] == "done"
    serial, _ = diagnose_serial(tmp_path / "full", tmp_path / "configs")
    assert len(serial) > 0 and serial["detected_time"].notna().all()
    pd.testing.assert_frame_equal(read_events(out), serial)


def test_plant_loop_pieces_equal_serial(tmp_path):
    """A plant configuration for a loop: fused events through pieces and files equal serial."""
    cfg = line_config(2, warmup=100, fusion={"warmup": 200})
    meas, _ = simulate_line(1800, n_zones=2, rng=4)
    meas = meas.copy()
    meas.loc[1100:, "T2"] += 1.5  # a sensor bias
    d = tmp_path / "data" / "loop=line%2F2"  # a loop name with a '/', percent-encoded
    d.mkdir(parents=True)
    meas.to_parquet(d / "part.parquet", index=False, row_group_size=500)
    (tmp_path / "plant.toml").write_text(tomli_w.dumps(cfg), encoding="utf-8")
    pieces = _pieces(tmp_path / "data", tmp_path / "plant.toml", "line/2", [0, 777, 1800])
    for p in pieces:
        assert run_piece(p, str(tmp_path / "out"))["status"] == "done"
    got = read_events(tmp_path / "out")
    serial, _ = diagnose_serial(tmp_path / "data", tmp_path / "plant.toml")
    assert len(serial) > 0 and (serial["loop"] == "line/2").all()
    assert serial["kind"].notna().all() and serial["details"].str.contains("subsystems").all()
    # alarm first (docs/events.md): the bias's alarm, then its isolation as a revision
    assert serial["isolation"].iloc[0] == "pending" and "final" in set(serial["isolation"])
    pd.testing.assert_frame_equal(got, serial)


@pytest.mark.parametrize(
    ("per_row", "max_rows", "pieces"),
    [
        (1e-7, None, 1),  # cheap loops are packed whole, several per unit
        (1e-7, 700, 4),  # max_rows cuts them whatever the speed: ceil(2400 / 700)
        (1e-3, None, 240),  # 2.4 s of work per loop in units of about 10 ms: round(2.4 / 0.01)
        (1e-3, 100_000, 240),  # a large max_rows does not merge what the speed cuts
    ],
)
def test_plan_cuts_by_speed_and_by_max_rows(tmp_path, per_row, max_rows, pieces):
    from arxfdi.fleet.plan import plan_units
    from arxfdi.fleet.worker import PIECE_COST

    data, configs = write_fleet(tmp_path, 3, 2400)
    ds = open_dataset(data)
    cfgs = loop_configs(configs, list(ds.loops))
    cost = {c.cost_key(): per_row for c in cfgs.values()} | {PIECE_COST: 0.0}
    units = plan_units(ds, cfgs, {}, cost, unit_seconds=0.01, n_workers=2, max_rows=max_rows)
    for name in ds.loops:
        mine = [(i, p) for i, u in enumerate(units) for p in u.pieces if p.loop == name]
        assert len(mine) == pieces
        assert mine[0][1].start == 0 and mine[-1][1].stop == 2400
        for (_, a), (_, b) in pairwise(mine):
            assert a.stop == b.start  # contiguous, nothing lost or repeated
        if max_rows is not None:
            assert max(p.stop - p.start for _, p in mine) <= max_rows
        if pieces > 1:  # a chain: each piece its own unit, run after the previous one
            for (i, _), (j, _) in pairwise(mine):
                assert units[j].after == (i,)
    if pieces == 1:
        assert len(units) < 3  # packed
