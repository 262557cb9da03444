"""Variance, parameter and stuck faults in the diagnoser (arxfdi.engine.monitor, issue 19)."""

from __future__ import annotations

import numpy as np
import pytest

from arxfdi import Diagnoser
from arxfdi.errors import ConfigError

N_C = 1500  # commissioning samples (small: fast tests; the benchmark uses the default 5000)
NEW = ("variance", "parameter", "parameter_drift", "stuck")


def _cfg(shapes=("outlier", "step", "drift", *NEW), **stochastic):
    sto = {"commission": N_C, "recommission": N_C, "parameter": {"locations": ["a1", "b_u_1"]}}
    sto.update(stochastic)
    return {
        "model": {"output": "y", "na": 1, "inputs": [{"name": "u", "nb": 1, "delay": 1}]},
        "identification": {"method": "fixed", "theta": [0.8, 1.0]},
        "faults": {"locations": ["y", "u", "noise"], "shapes": list(shapes)},
        "stochastic": sto,
    }


def _plant(n, seed, *, a=0.8, b=1.0, k=1.0, q=None):
    """``y(t) = a(t) y(t-1) + b(t) u(t-1) + sqrt(k(t)) e(t)``, unit white ``u`` and ``e``
    (``u`` quantised to ``q`` if given); ``a``, ``b``, ``k`` scalars or arrays."""
    rng = np.random.default_rng(seed)
    u = rng.standard_normal(n)
    if q is not None:
        u = np.round(u / q) * q
    e = rng.standard_normal(n) * np.sqrt(np.broadcast_to(k, n))
    a, b = np.broadcast_to(a, n), np.broadcast_to(b, n)
    y = np.zeros(n)
    for t in range(1, n):
        y[t] = a[t] * y[t - 1] + b[t] * u[t - 1] + e[t]
    return y, u


def _side(events):
    return [e for e in events if e.shape in NEW]


def test_configuration_errors_name_the_key_and_the_allowed_values():
    bad = _cfg()
    bad["stochastic"]["variance"] = {"locations": ["z"]}
    with pytest.raises(ConfigError, match=r"\[stochastic.variance\] location.*'z'.*allowed"):
        Diagnoser.from_config(bad)
    with pytest.raises(ConfigError, match="none of"):
        Diagnoser.from_config(_cfg(shapes=("outlier",)))
    with pytest.raises(ConfigError, match="at least one additive shape"):
        Diagnoser.from_config(_cfg(shapes=("variance",)))
    bad = _cfg()
    bad["stochastic"]["parameter"] = {"locations": ["a2"]}
    with pytest.raises(ConfigError, match=r"unknown parameter location.*allowed"):
        Diagnoser.from_config(bad)
    bad = _cfg()
    bad["stochastic"]["parameter"]["changes"] = {"gain:u": 0.1}
    with pytest.raises(ConfigError, match=r"changes names \['gain:u'\]"):
        Diagnoser.from_config(bad)
    bad = _cfg()
    bad["faults"]["custom"] = {"variance": {"num": [1.0], "den": [1.0, -0.5]}}
    with pytest.raises(ConfigError, match="clash with stochastic shapes"):
        Diagnoser.from_config(bad)
    bad = _cfg()
    bad["stochastic"]["stuck"] = {"locations": ["noise"]}
    with pytest.raises(ConfigError, match=r"\[stochastic.stuck\].*allowed"):
        Diagnoser.from_config(bad)


def test_variance_increase_of_the_equation_noise():
    n = 4000
    k = np.where(np.arange(n) >= 3000, 4.0, 1.0)
    y, u = _plant(n, 1, k=k)
    diag = Diagnoser.from_config(_cfg())
    ev = _side(diag.process(y, u, trace=False).events)
    first = ev[0]
    assert (first.location, first.shape, first.revision) == ("noise", "variance", 0)
    assert 3000 <= first.detected_at < 3060
    assert 2990 <= first.occurred_at <= first.detected_at
    assert first.reported_at == first.detected_at + 5 * 10 + 1
    assert first.magnitude == pytest.approx(4.0, rel=0.15)  # estimated at the report
    assert first.candidates[0]["location"] == "noise"
    assert first.to_dict()["scale"] == pytest.approx(2.0, rel=0.1)


def test_parameter_step_is_named_by_its_direction_and_revised():
    n = 4000
    b = np.where(np.arange(n) >= 2000, 0.5, 1.0)
    y, u = _plant(n, 2, b=b)
    ev = _side(Diagnoser.from_config(_cfg()).process(y, u, trace=False).events)
    first = ev[0]
    assert (first.location, first.shape, first.revision) == ("b_u_1", "parameter", 0)
    assert 2000 <= first.detected_at < 2250
    assert -0.8 < first.magnitude < -0.2
    assert first.to_dict()["change"] == {"b_u_1": pytest.approx(first.magnitude)}
    last = [e for e in ev if e.id == first.id][-1]  # revised only if it moved by 3 SE
    assert last.magnitude == pytest.approx(-0.5, abs=0.08)
    assert abs(last.occurred_at - 2000) <= 30


def test_stuck_input_is_reported_and_released():
    n = 2600
    y, u = _plant(n, 3, q=np.sqrt(2.0) / 3)  # u varies by 3 quantisation steps
    u[2000:2200] = u[1999]
    ev = [e for e in Diagnoser.from_config(_cfg()).process(y, u, trace=False).events
          if e.shape == "stuck"]  # fmt: skip
    stuck = [e for e in ev if e.location == "u"]
    assert stuck[0].revision == 0 and stuck[0].occurred_at == 2000
    assert stuck[0].detected_at - 2000 < 20
    assert stuck[0].magnitude == u[1999]
    assert stuck[1].revision == 1 and stuck[1].id == stuck[0].id
    assert stuck[1].to_dict()["ended_at"] == 2200


def test_a_bias_stays_a_bias_and_outliers_stay_outliers():
    n = 4000
    y, u = _plant(n, 4)
    y[2500:] += 8.0  # a bias on the output sensor (about 10 sigma in the residual window)
    for t in (3000, 3300, 3600):
        y[t] += 20.0  # isolated 20-sigma outliers
    with_new = Diagnoser.from_config(_cfg()).process(y, u, trace=False).events
    additive_only = _cfg(shapes=("outlier", "step", "drift"))
    del additive_only["stochastic"]
    ref = Diagnoser.from_config(additive_only).process(y, u, trace=False).events
    assert not _side(with_new)

    def strip(events):
        return [{k: v for k, v in e.to_dict().items() if k != "id"} for e in events]

    assert strip(with_new) == strip(ref)  # the additive diagnosis is unchanged
    assert any(e.location == "y" and e.shape == "step" and e.occurred_at == 2500 for e in ref)
    assert sum(e.shape == "outlier" for e in ref) >= 3


@pytest.mark.parametrize("mode", ["default", "paper"])
def test_the_monitor_never_changes_the_additive_events_or_the_trace(mode):
    """A stream with additive and stochastic faults: configured or not, the additive events
    (but their ids, which the stochastic events share) and the trace are the same."""
    y, u = _scenario()
    cfg = _cfg()
    cfg["detection"] = {"mode": mode, "half_window": 10}
    base = _cfg(shapes=("outlier", "step", "drift"))
    base["detection"] = cfg["detection"]
    del base["stochastic"]
    with_new = Diagnoser.from_config(cfg).process(y, u)
    ref = Diagnoser.from_config(base).process(y, u)
    assert _side(with_new.events)  # the stochastic tests did report

    def additive(events):
        return [{k: v for k, v in e.to_dict().items() if k != "id"}
                for e in events if e.shape not in NEW]  # fmt: skip

    assert additive(with_new.events) == additive(ref.events) and ref.events
    assert with_new.trace.equals(ref.trace)


def _scenario():
    """A bias, a variance change, a stuck input, in one stream."""
    n = 7000
    k = np.where(np.arange(n) >= 3500, 3.0, 1.0)
    y, u = _plant(n, 5, k=k, q=np.sqrt(2.0) / 3)
    y[2500:] += 8.0
    u[5000:5100] = u[4999]
    return y, u


def test_process_equals_a_loop_of_updates_with_one_id_sequence():
    y, u = _scenario()
    batch = Diagnoser.from_config(_cfg()).process(y, u, trace=False).events
    loop = Diagnoser.from_config(_cfg())
    events = [e for t in range(len(y)) for e in loop.update(y[t], [u[t]])]
    assert [e.to_dict() for e in events] == [e.to_dict() for e in batch]
    shapes = {e.shape for e in batch}
    assert {"step", "variance", "stuck"} <= shapes
    firsts = [e.id for e in batch if e.revision == 0]
    assert firsts == list(range(len(firsts)))  # additive and stochastic share the sequence
    assert [e.reported_at for e in batch] == sorted(e.reported_at for e in batch)


@pytest.mark.parametrize("split", [900, 2600, 3600, 5050])
def test_checkpoint_continues_exactly(split, tmp_path):
    """Splits during commissioning, testing, re-commissioning and an open stuck fault."""
    y, u = _scenario()
    whole = Diagnoser.from_config(_cfg()).process(y, u, trace=False).events
    first = Diagnoser.from_config(_cfg())
    part = first.process(y[:split], u[:split], trace=False).events
    first.save(tmp_path / "ck.npz")
    rest = Diagnoser.load(tmp_path / "ck.npz").process(y[split:], u[split:], trace=False).events
    assert [e.to_dict() for e in part + rest] == [e.to_dict() for e in whole]


def test_a_checkpoint_written_before_the_re_test_stream_still_loads(tmp_path):
    """Checkpoints written before the re-test's stream (no ``side_raw_yU`` .. ``side_pSU``)
    load, the stream starting as the corrected one; with no lasting additive fault open at the
    split (split 2000 of the scenario: before its bias) the events are those of one pass."""
    y, u = _scenario()
    whole = Diagnoser.from_config(_cfg()).process(y, u, trace=False).events
    first = Diagnoser.from_config(_cfg())
    part = first.process(y[:2000], u[:2000], trace=False).events
    first.save(tmp_path / "ck.npz")
    with np.load(tmp_path / "ck.npz", allow_pickle=False) as z:
        old = {k: z[k] for k in z.files if not k.endswith("U")}
    assert len(old) < len(np.load(tmp_path / "ck.npz").files)  # the new keys were there
    np.savez(tmp_path / "old.npz", **old)
    rest = Diagnoser.load(tmp_path / "old.npz").process(y[2000:], u[2000:], trace=False).events
    assert [e.to_dict() for e in part + rest] == [e.to_dict() for e in whole]


def test_gaps_restart_the_regressors_only():
    y, u = _scenario()
    diag = Diagnoser.from_config(_cfg())
    a = diag.process(y[:3000], u[:3000], trace=False).events
    diag.new_segment()
    b = diag.process(y[3000:], u[3000:], trace=False).events
    assert any(e.shape == "variance" for e in b)
    assert not _side(a)


def test_the_html_report_lists_stochastic_events(tmp_path):
    """The events table lists a variance event beside an outlier; only the additive event
    gets the window figures (a stochastic event has no signature)."""
    import re

    from arxfdi.report.html import write_report

    n = 2600
    y, u = _plant(n, 6, k=np.where(np.arange(n) >= 2000, 4.0, 1.0))
    y[1800] += 25.0  # an outlier before the variance change
    result = Diagnoser.from_config(_cfg()).process(y, u)
    var_ev = [e for e in result.events if e.shape == "variance"]
    out_ev = [e for e in result.events if e.shape == "outlier" and e.occurred_at == 1800]
    assert var_ev and out_ev
    path = write_report(result, tmp_path / "rep", y=y, u=u.reshape(-1, 1), title="t")
    page = path.read_text(encoding="utf-8")
    rows = re.findall(r"<tr[^>]*>(.*?)</tr>", page)
    cells = [re.findall(r"<td[^>]*>(.*?)</td>", r) for r in rows]
    v = var_ev[0]
    row = next(c for c in cells if c[:1] == [str(v.id)])
    assert row[1:5] == [str(v.detected_at), str(v.occurred_at), "noise", "variance"]
    assert float(row[5]) == pytest.approx(v.magnitude, rel=1e-3)
    assert "Stochastic events" in page
    figures = tmp_path / "rep" / "figures"
    # the outlier's figure is that of its isolation (alarm first: a revision of its alarm)
    assert list(figures.glob(f"run_event{out_ev[0].id}*_window.png"))
    assert not list(figures.glob(f"run_event{v.id}_*.png"))
    assert not list(figures.glob(f"run_event{v.id}r*_*.png"))


def test_a_time_column_maps_the_release_of_a_stuck_signal_to_data_rows(tmp_path):
    import pandas as pd

    from arxfdi.io.timebase import load_run_data

    n = 2400
    y, u = _plant(n, 7, q=np.sqrt(2.0) / 3)
    u[2000:2100] = u[1999]
    keep = np.ones(n, bool)
    keep[500:510] = False  # ten missing rows: grid index = row + 10 after them
    df = pd.DataFrame({"t": np.arange(n)[keep] * 1.0, "y": y[keep], "u": u[keep]})
    path = tmp_path / "d.csv"
    df.to_csv(path, index=False)
    cfg = _cfg()
    cfg["data"] = {"time": "t", "max_missing": 20}
    diag = Diagnoser.from_config(cfg)
    res = diag.process_run(load_run_data(path, diag))
    stuck = [e for e in res.events if e.shape == "stuck" and e.location == "u"]
    assert stuck[0].occurred_at == 2000 - 10  # data rows
    assert stuck[1].to_dict()["ended_at"] == 2100 - 10
    assert stuck[1].to_dict()["ended_time"] == 2100.0


def test_the_monitor_runs_beside_the_paper_mode_too():
    n = 3200
    y, u = _plant(n, 8, k=np.where(np.arange(n) >= 2600, 4.0, 1.0))
    y[2200] += 15.0
    cfg = _cfg()
    cfg["detection"] = {"mode": "paper", "threshold": 6.0}
    batch = Diagnoser.from_config(cfg).process(y, u, trace=False).events
    assert any(e.shape == "variance" and e.location == "noise" for e in batch)
    assert any(e.location == "y" and e.occurred_at == 2200 for e in batch)
    loop = Diagnoser.from_config(cfg)
    events = [e for t in range(n) for e in loop.update(y[t], [u[t]])]
    assert [e.to_dict() for e in events] == [e.to_dict() for e in batch]
    firsts = [e.id for e in batch if e.revision == 0]
    assert firsts == list(range(len(firsts)))


def test_offsets_a_stuck_value_is_reported_as_measured():
    n = 2400
    y, u = _plant(n, 9, q=np.sqrt(2.0) / 3)
    u[2000:2100] = u[1999]
    cfg = _cfg()
    cfg["model"]["offsets"] = {"y": 50.0, "u": 10.0}
    ev = Diagnoser.from_config(cfg).process(y + 50.0, u + 10.0, trace=False).events
    stuck = [e for e in ev if e.shape == "stuck" and e.location == "u"]
    assert stuck and stuck[0].magnitude == pytest.approx(u[1999] + 10.0)
    assert stuck[0].occurred_at == 2000


def test_a_plant_refuses_stochastic_shapes_with_a_one_line_error():
    from arxfdi import PlantDiagnoser
    from arxfdi.model.line import line_config

    cfg = line_config(2)
    cfg["faults"]["shapes"] = ["outlier", "step", "variance"]
    msg = r"subsystem .*stochastic shapes \['variance'\].*Diagnoser"
    with pytest.raises(ConfigError, match=msg):
        PlantDiagnoser.from_config(cfg)


def test_a_pending_alarm_is_replaced_by_its_isolation_and_a_withdrawn_one_removed():
    """The monitor corrects its samples for the default mode's pending alarm, replaces that by
    the isolation (same id) and removes it when the alarm is withdrawn."""
    from dataclasses import replace

    from arxfdi.diagnoser import FaultEvent

    diag = Diagnoser.from_config(_cfg(("outlier", "step", "drift", "variance")))
    y, u = _plant(400, 3)
    diag.process(y, u, trace=False)
    side = diag._side
    held = side.raw_y.copy()
    t = side.t
    ev = FaultEvent(id=7, output="y", detected_at=t - 5, occurred_at=t - 20, location="y",
                    shape="step", magnitude=2.0, t_statistic=9.0, reported_at=t,
                    isolation="pending")  # fmt: skip
    idx = [k % side.W for k in range(t - 20, t)]
    side.note_additive(ev)
    np.testing.assert_allclose(side.raw_y[idx], held[idx] - 2.0)
    side.note_additive(replace(ev, revision=1, magnitude=3.0, isolation="final"))
    np.testing.assert_allclose(side.raw_y[idx], held[idx] - 3.0)
    side.note_additive(replace(ev, revision=2, isolation="withdrawn"))
    np.testing.assert_allclose(side.raw_y[idx], held[idx])
    assert 7 not in side.additive


def test_the_new_reference_is_learnt_after_the_detection():
    """After a parameter event the reference is re-estimated from the ``recommission``
    samples that follow the detection (not from the onset: the excursion that crossed the
    threshold is selected for being large), then the tests restart on it."""
    n = 6000
    b = np.where(np.arange(n) >= 2000, 0.5, 1.0)
    y, u = _plant(n, 2, b=b)
    diag = Diagnoser.from_config(_cfg(("outlier", "step", "parameter")))
    lag = 5 * diag.config.detection.half_window + 1
    side = diag._side
    ev = _side(diag.process(y[:2600], u[:2600], trace=False).events)
    first = ev[0]
    assert side.phase == "recommission"
    assert side.active.count == 2600 - lag - 1 - first.detected_at  # samples after it
    diag.process(y[2600:], u[2600:], trace=False)
    assert side.phase == "test"
    np.testing.assert_allclose(side.base, [0.8, 0.5], atol=0.04)
    assert side.n_ref == N_C  # the thresholds of a reference learnt from those samples


def test_an_additive_events_exclusions_follow_its_revisions():
    """The samples an additive event leaves out of the lagged tests belong to it: its
    isolation replaces those of the pending alarm, a withdrawal gives them back."""
    from dataclasses import replace

    from arxfdi.diagnoser import FaultEvent

    diag = Diagnoser.from_config(_cfg(("outlier", "step", "drift", "variance")))
    y, u = _plant(400, 3)
    diag.process(y, u, trace=False)
    side = diag._side
    m = diag.config.detection.half_window
    d = side.t - 20
    ev = FaultEvent(id=7, output="y", detected_at=d, occurred_at=d, location="y", shape="step",
                    magnitude=2.0, t_statistic=9.0, reported_at=d + 10,
                    isolation="pending")  # fmt: skip
    side.note_additive(ev)
    assert all(side._excluded(k) for k in range(d - m, d + m + 1))
    side.note_additive(replace(ev, revision=1, shape="outlier", isolation="final"))
    assert not side._excluded(d - m) and not side._excluded(d + m)
    assert side._flagged(d) and side._excluded(d - 1) and side._excluded(d + 1)
    side.note_additive(replace(ev, revision=2, isolation="withdrawn"))
    assert not any(side._excluded(k) or side._flagged(k) for k in range(d - m, d + m + 1))


def test_an_isolated_step_leaves_out_only_the_samples_its_onsets_cannot_tell():
    """A confirmed lasting fault leaves out of the lagged tests only the samples its correction
    may get wrong: its candidates' onset ranges and the signature's transient (``max_lag``);
    the rest of ``d +- m`` is tested on the corrected residual.  A pending alarm, or an event
    without candidates (paper mode), still leaves out ``d +- m``."""
    from dataclasses import replace

    from arxfdi.diagnoser import FaultEvent

    diag = Diagnoser.from_config(_cfg(("outlier", "step", "drift", "variance")))
    y, u = _plant(400, 3)
    diag.process(y, u, trace=False)
    side = diag._side
    m, L = diag.config.detection.half_window, side.L
    d = side.t - 20
    cand = {"location": "y", "shape": "step", "occurred_at": d, "onset_range": [d - 2, d],
            "magnitude": 2.0, "statistic": 9.0, "delta_chi2": 0.0}  # fmt: skip
    ev = FaultEvent(id=3, output="y", detected_at=d, occurred_at=d, location="y", shape="step",
                    magnitude=2.0, t_statistic=9.0, reported_at=d + 10, candidates=(cand,),
                    isolation="pending")  # fmt: skip
    side.note_additive(ev)
    assert all(side._excluded(k) for k in range(d - m, d + m + 1))
    side.note_additive(replace(ev, revision=1, isolation="final"))
    left_out = [k for k in range(d - m - 1, d + m + 2) if side._excluded(k)]
    assert left_out == list(range(d - 2, d + L + 1))
    other = {**cand, "location": "u", "occurred_at": d + 4, "onset_range": [d + 3, d + 30]}
    side.note_additive(replace(ev, revision=2, isolation="final", candidates=(cand, other)))
    left_out = [k for k in range(d - m - 1, d + m + 2) if side._excluded(k)]
    assert left_out == list(range(d - 2, d + m + 1))  # never more than d +- m
    side.note_additive(replace(ev, revision=3, isolation="final", candidates=()))
    assert all(side._excluded(k) for k in range(d - m, d + m + 1))


def test_a_parameter_change_taken_for_a_step_is_re_tested_against_the_parameters():
    """With a fixed theta an a1 change leaves ``0.1 y(t-1)`` in the residual, which the additive
    engine may read as a step or drift; corrected for it, the parameter test loses that
    evidence.  The parameter CUSUMs also run on the residual not corrected for lasting additive
    faults, and when they cross, the faults refitted on the samples since their onset are
    compared with the best parameter change there: here the change fits better by the
    candidate margin, so the fault's samples go to the parameter test (seed chosen among 40 as
    one where the engine reported an additive fault first: 2265 without the re-test)."""
    n = 3500
    y, u = _plant(n, 116, a=np.where(np.arange(n) >= 2000, 0.9, 0.8))
    diag = Diagnoser.from_config(_cfg(("outlier", "step", "drift", "parameter")))
    events = diag.process(y, u, trace=False).events
    firsts = [e for e in _side(events) if e.revision == 0]
    assert firsts[0].location == "a1" and 2000 <= firsts[0].detected_at < 2200
    released = diag._side.released
    assert released and all(
        any(e.id == k and e.shape in ("step", "drift") for e in events) for k in released
    )


def test_a_drift_is_frozen_at_the_value_it_reached():
    """After a drift event the new reference is the drift's value at the end of the
    re-commissioning, with no slope (a continued slope extrapolates its estimation error), and
    its thresholds are those of a reference as uncertain as that value (fewer samples)."""
    n = 4800
    t = np.arange(n)
    b = 1.0 - 0.5 * np.clip((t - 2000) / 3000, 0.0, 1.0)  # -1.7e-4 per sample from 2000 on
    y, u = _plant(n, 4, b=b)
    diag = Diagnoser.from_config(_cfg(("outlier", "step", "parameter_drift")))
    side = diag._side
    ev = _side(diag.process(y, u, trace=False).events)
    assert [(e.shape, e.location) for e in ev if e.revision == 0] == [("parameter_drift", "b_u_1")]
    assert side.phase == "test" and not np.any(side.slope)
    frozen = side.theta_ref(side.t - 3000)
    np.testing.assert_array_equal(frozen, side.theta_ref(side.t))
    reached = b[side.origin]  # the plant's b at the last re-commissioning sample
    assert abs(frozen[1] - reached) < 0.06 < 1.0 - reached  # the value reached, not the onset's
    assert side.n_ref < N_C
