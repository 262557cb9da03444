"""Time column, missing samples and gaps ([data] policy, docs/data.md)."""

import numpy as np
import pandas as pd
import pytest

from arxfdi import DataError, Diagnoser
from arxfdi.io.timebase import build_timebase, load_run_data
from arxfdi.model.annealing import ANNEALING_STRUCTURE as S
from arxfdi.model.annealing import annealing_config, simulate_annealing
from arxfdi.model.faults import inject_fault


def test_timebase_classifies_jitter_missing_and_gaps():
    t = np.array([0.0, 1.1, 1.9, 4.0, 5.0, 30.0, 31.0])
    tb = build_timebase(t, len(t), period=1.0, jitter=0.25, interpolate=0, max_missing=5)
    np.testing.assert_array_equal(tb.grid_of_row, [0, 1, 2, 4, 5, 30, 31])
    assert tb.missing == 1 and tb.segment_starts == [0, 30] and tb.irregular == 0
    tb = build_timebase(t, len(t), period=1.0, jitter=0.05, interpolate=1, max_missing=30)
    assert tb.irregular == 3 and tb.filled == 1 and tb.segment_starts == [0]
    assert tb.row_of_grid(3) == 3  # a missing grid sample maps to the next data row
    with pytest.raises(DataError, match=r"row 2: time does not increase"):
        build_timebase(
            np.array([0.0, 1.0, 1.0]), 3, period=None, jitter=0.2, interpolate=0, max_missing=5
        )


def _timed_frame(seed=4):
    y, u = simulate_annealing(900, sigma_e=0.1, rng=seed)
    y, u = inject_fault(S, y, u, location="T2", shape="step", onset=600, omega=2.0)
    df = pd.DataFrame(np.column_stack([y, u]), columns=[S.output, *S.input_names])
    df.insert(0, "time", pd.Timestamp("2026-01-01") + pd.to_timedelta(np.arange(900), unit="s"))
    return df


def test_gaps_and_missing_rows_map_back_to_data_rows(tmp_path):
    df = _timed_frame()
    # drop 2 rows (short missing run) and 40 rows (a gap longer than max_missing = 10)
    df = df.drop(index=[100, 101, *range(300, 340)]).reset_index(drop=True)
    path = tmp_path / "d.csv"
    df.to_csv(path, index=False)
    cfg = annealing_config(warmup=50)
    cfg["data"] = {"time": "time"}
    diag = Diagnoser.from_config(cfg)
    run = load_run_data(path, diag)
    assert run.timebase.period == 1.0 and run.timebase.missing == 2
    assert run.timebase.segment_starts == [0, 340]
    assert any("1 gap(s)" in m for m in run.messages)
    res = diag.process_run(run)
    assert res.n_skipped == 0  # missing grid samples and gaps are not skipped data rows
    assert len(res.trace) == len(df)
    np.testing.assert_array_equal(res.trace["sample"], np.arange(len(df)))
    ev = next(e for e in res.events if e.location == "T2" and e.shape == "step")
    # onset 600 in the original timeline is data row 600 - 42 after the dropped rows
    assert ev.occurred_at == 558
    assert ev.extra["occurred_time"] == "2026-01-01T00:10:00"
    # the regressors that need the missing samples are incomplete; the gap restarts them
    tr = res.trace.set_index("sample")
    assert tr.loc[100:101, "z"].isna().all()  # rows 100, 101 are the first after the missing pair
    assert tr.loc[298:299, "z"].isna().all()  # first two rows of the new segment
    assert np.isfinite(tr.loc[300, "z"])


def test_short_data_and_bad_time_are_named(tmp_path):
    df = _timed_frame().iloc[:100]
    df.to_csv(tmp_path / "d.csv", index=False)
    cfg = annealing_config()
    cfg["data"] = {"time": "clock"}
    with pytest.raises(DataError, match="time column 'clock' not found"):
        load_run_data(tmp_path / "d.csv", Diagnoser.from_config(cfg))
    cfg["data"] = {"time": "time"}
    with pytest.raises(DataError, match="at least 123 consecutive samples"):
        load_run_data(tmp_path / "d.csv", Diagnoser.from_config(cfg))
    df = df.astype({"time": str})
    df.loc[5, "time"] = "yesterday"
    df.to_csv(tmp_path / "d.csv", index=False)
    with pytest.raises(DataError, match=r"row 5, column 'time': 'yesterday' is not a time"):
        load_run_data(tmp_path / "d.csv", Diagnoser.from_config(cfg))


def test_column_names_with_spaces_are_allowed():
    from arxfdi.model.structure import ARXStructure

    s = ARXStructure("Volume Flow RateRMS", 1, [{"name": "Current", "nb": 1}])
    assert s.param_names == ("a1", "b_Current_0")


def test_coarse_clock_rows_are_samples_and_keep_their_times(tmp_path):
    """A 1.06 s sampler stamped in whole seconds: its 2 s steps are evenly spread, so the rows
    are read as consecutive samples (said), and events keep each row's own time; forced onto
    the time grid (``consecutive = false``) one sample in 17 is missing and almost no window
    can be tested (said)."""
    df = _timed_frame()
    true = np.arange(len(df)) * 1.06
    df["time"] = pd.Timestamp("2026-01-01") + pd.to_timedelta(np.floor(true), unit="s")
    path = tmp_path / "d.csv"
    df.to_csv(path, index=False)
    cfg = annealing_config(warmup=50)
    for setting in ({}, {"consecutive": True}):
        cfg["data"] = {"time": "time", **setting}
        diag = Diagnoser.from_config(cfg)
        run = load_run_data(path, diag)
        assert run.timebase.missing == 0 and run.timebase.n_grid == len(df)
        assert run.timebase.period == pytest.approx(1.06, abs=0.01)
        text = " ".join(run.messages)
        assert ("evenly spread" in text) == (setting == {}) and "can be tested" not in text
        res = diag.process_run(run)
        ev = next(e for e in res.events if e.location == "T2" and e.shape == "step")
        assert ev.occurred_at == 600
        assert ev.extra["occurred_time"] == df["time"][600].isoformat()
    cfg["data"] = {"time": "time", "consecutive": False}
    run = load_run_data(path, Diagnoser.from_config(cfg))
    assert run.timebase.missing > 40 and "samples can be tested" in " ".join(run.messages)


def test_dropouts_of_a_regular_clock_stay_missing_samples():
    """Seeded random dropouts of a 1 s sampler write the same 1 s and 2 s steps, unevenly:
    they stay missing samples, with the remedy named (the user knows the logger)."""
    rng = np.random.default_rng(5)
    t = np.flatnonzero(rng.random(2400) > 0.05).astype(float)
    tb = build_timebase(t, t.size, period=None, jitter=0.25, interpolate=0, max_missing=5)
    assert tb.missing == 2400 - t.size - (2399 - int(t[-1])) - int(t[0])
    assert any("consecutive = true" in m for m in tb.messages)
    t = np.floor(np.arange(2400) * 1.06 + 0.4)  # the same steps, evenly: a coarse clock
    tb = build_timebase(t, t.size, period=None, jitter=0.25, interpolate=0, max_missing=5)
    assert tb.missing == 0 and tb.n_grid == t.size
    t = np.arange(200, dtype=float)
    tb = build_timebase(t, t.size, period=None, jitter=0.25, interpolate=0, max_missing=5)
    assert tb.missing == 0 and not any("whole multiples" in m for m in tb.messages)
    t = np.delete(np.arange(200, dtype=float) * 1.5 + 0.3, [50])  # stamps off a clock of the step
    tb = build_timebase(t, t.size, period=None, jitter=0.25, interpolate=0, max_missing=5)
    assert tb.missing == 1 and not any("whole multiples" in m for m in tb.messages)


@pytest.mark.parametrize("rate", [0.05, 0.2])
def test_random_dropouts_are_rarely_taken_for_a_coarse_clock(rate):
    """The figure of ``coarse_clock``'s docstring: 200 seeded records of 1,200 rows of a 1 s
    sampler with independent dropouts; at most 1 % are read as a slower sampler, while evenly
    spread long steps (a 1 + rate s sampler stamped in whole seconds) always are."""
    from arxfdi.io.timebase import coarse_clock

    rng = np.random.default_rng(17)
    taken = sum(
        coarse_clock(np.flatnonzero(rng.random(1200) > rate).astype(float), 1.0) is not None
        for _ in range(200)
    )
    assert taken <= 2
    for phase in (0.0, 0.3, 0.7):
        t = np.floor(np.arange(1200) * (1 + rate) + phase)
        assert coarse_clock(t, 1.0) is not None


def test_plant_data_say_when_few_samples_can_be_tested(tmp_path):
    """The plant path names the subsystems that are left blind as the single path does: the
    same 1.06 s sampler in whole seconds, forced onto the time grid, misses one sample in 17."""
    from arxfdi.model.line import line_config, simulate_line
    from arxfdi.plant import PlantDiagnoser, load_plant_data

    X, _ = simulate_line(1200, n_zones=2, sigma_e=0.2, rng=7)
    df = pd.DataFrame(X.to_numpy(), columns=X.columns)
    df.insert(0, "time", pd.Timestamp("2026-01-01")
              + pd.to_timedelta(np.floor(np.arange(len(df)) * 1.06), unit="s"))  # fmt: skip
    path = tmp_path / "plant.csv"
    df.to_csv(path, index=False)
    cfg = line_config(2, warmup=50)
    outputs = [s["output"] for s in cfg["subsystems"]]
    for consecutive, blind in ((None, False), (False, True)):
        cfg["data"] = {"time": "time"} | ({} if consecutive is None else {"consecutive": False})
        plant = PlantDiagnoser.from_config(cfg)
        text = " ".join(load_plant_data(path, plant).messages)
        assert ("samples can be tested" in text) == blind, text
        for out in outputs:
            assert (f"(subsystem {out!r}): only" in text) == blind
