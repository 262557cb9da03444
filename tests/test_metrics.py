"""Metrics: matching rule, isolation criteria, summaries and the confusion matrix."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from arxfdi.errors import ConfigError
from arxfdi.metrics import (
    MISSED,
    Alarm,
    alarms_from_events,
    confusion_matrix,
    false_alarms_per_million,
    score,
    summarise,
)
from arxfdi.scenarios import FaultTruth

TRUTH = FaultTruth("T2", "step", 500, 2.0, 10.0, "output")


def test_first_alarm_at_or_after_onset_is_the_match():
    alarms = [
        Alarm(450, "T1", "step", 440, 1.0),
        Alarm(507, "T2", "step", 501, 2.2),
        Alarm(560, "T2", "step", 550, 1.0),
    ]
    o = score(alarms, TRUTH, horizon=100)
    assert o.detected and o.delay == 7.0
    assert o.false_before == 1 and o.repeats == 1
    assert o.type_right and o.isolated and o.onset_error == 1.0
    assert o.magnitude_error == pytest.approx(0.1)
    assert o.diagnosed == "T2/step"


def test_onset_two_samples_off_is_type_right_but_not_isolated():
    o = score([Alarm(510, "T2", "step", 498, -2.0)], TRUTH, horizon=100)
    assert o.type_right and not o.isolated and o.onset_error == -2.0
    assert o.magnitude_error == pytest.approx(2.0)


def test_wrong_type_has_no_onset_or_magnitude_error():
    o = score([Alarm(505, "T1", "step", 500, 2.0)], TRUTH, horizon=100)
    assert o.detected and not o.type_right and not o.isolated
    assert math.isnan(o.onset_error) and math.isnan(o.magnitude_error)
    assert o.diagnosed == "T1/step"


def test_alarm_after_the_horizon_or_only_before_onset_is_a_miss():
    o = score([Alarm(499), Alarm(601)], TRUTH, horizon=100)
    assert not o.detected and o.diagnosed == MISSED and o.false_before == 1
    assert math.isnan(o.delay)


def test_detection_only_alarm_is_detected_not_isolated():
    o = score([Alarm(503)], TRUTH, horizon=10)
    assert o.detected and o.delay == 3.0 and o.diagnosed == "detected" and not o.isolated


def test_unordered_alarms_and_bad_horizon_are_refused():
    with pytest.raises(ConfigError, match="time order"):
        score([Alarm(510), Alarm(505)], TRUTH, horizon=10)
    with pytest.raises(ConfigError, match="horizon"):
        score([], TRUTH, horizon=-1)


def test_alarm_time_of_an_event_is_the_detection_centre_plus_m():
    ev = SimpleNamespace(
        detected_at=497, occurred_at=500, location="T2", shape="step", magnitude=2.0
    )
    (a,) = alarms_from_events([ev], m=10)
    assert a.time == 507 and a.onset == 500 and a.label == "T2/step"


def test_summary_matches_numpy_on_random_outcomes(rng):
    outs = []
    for k in range(200):
        truth = FaultTruth("T2", ["step", "drift"][k % 2], 100, 1.0, 5.0, "output")
        d = int(rng.integers(0, 30))
        alarms = [] if rng.random() < 0.3 else [Alarm(100 + d, "T2", "step", 100, 1.1)]
        outs.append(score(alarms, truth, horizon=20))
    delays = np.array([o.delay for o in outs])
    det = ~np.isnan(delays)
    s = summarise(outs).iloc[0]
    assert s["n"] == 200
    assert s["detection_rate"] == pytest.approx(det.mean())
    assert s["delay_mean"] == pytest.approx(delays[det].mean())
    assert s["delay_p95"] == pytest.approx(np.quantile(delays[det], 0.95))
    by = summarise(outs, ["type"])
    assert set(by.index) == {"T2/step", "T2/drift"}
    assert by.loc["T2/drift", "type_accuracy"] == 0.0
    assert by.loc["T2/step", "isolation_accuracy"] == pytest.approx(
        np.mean([o.isolated for o in outs if o.type == "T2/step"])
    )


def test_confusion_rows_sum_to_one_with_a_missed_column():
    outs = [
        score([Alarm(505, "T2", "step", 500, 2.0)], TRUTH, horizon=50),
        score([Alarm(505, "T1", "step", 500, 2.0)], TRUTH, horizon=50),
        score([], TRUTH, horizon=50),
        score([], TRUTH, horizon=50),
    ]
    cm = confusion_matrix(outs, ["T2/step", "T1/step"])
    assert list(cm.columns) == ["T2/step", "T1/step", MISSED]
    assert cm.loc["T2/step"].tolist() == [0.25, 0.25, 0.5]
    assert np.isnan(cm.loc["T1/step"]).all()  # no scenario of that type


def test_false_alarm_rate():
    assert false_alarms_per_million(5, 100_000) == 50.0
    with pytest.raises(ConfigError):
        false_alarms_per_million(1, 0)
