"""Bad input to the evaluation contract gets a specific EvaluationInputError, never a deep stack."""

import numpy as np
import pytest

from pipelines.evaluate import (
    EvaluationInputError,
    alarms_from_probability,
    clopper_pearson_upper,
    collision_events,
    ensemble_probability,
    evaluate_detection,
    evaluate_many,
    poisson_rate_upper,
    segment_start_mask,
)

P = np.zeros(100, dtype=np.float32)
Y = np.zeros(100, dtype=bool)


@pytest.mark.parametrize(
    ("probability", "label", "kwargs", "message"),
    [
        (np.full(100, np.nan, np.float32), Y, {}, "non-finite value at sample 0"),
        (np.full(100, 1.5), Y, {}, r"must lie in \[0, 1\]"),
        (np.zeros((2, 3, 4)), Y, {}, r"\[K, n\] array"),
        (np.array([], np.float32), np.array([], bool), {}, "is empty"),
        (np.array(["a"] * 100), Y, {}, "must be numeric"),
        (P, Y[:50], {}, "label must be 1-D with 100 samples"),
        (P, np.full(100, 2), {}, "only 0 and 1"),
        (P, Y, {"cf_ms": 0}, "cf_ms = 0 ms is below the minimum of 1 sample"),
        (P, Y, {"cf_ms": 1.5}, "not a whole number of samples at dt_s = 0.001"),
        (P, Y, {"grace_ms": -5}, "grace_ms = -5 ms is below the minimum"),
        (P, Y, {"onset_tolerance_ms": float("inf")}, "onset_tolerance_ms must be a finite number"),
        (P, Y, {"dt_s": -1e-3}, "dt_s .* must be a positive number"),
        (P, Y, {"threshold": 1.2}, r"threshold must be a probability in \[0, 1\]"),
        (P, Y, {"segments": [50, 10]}, "strictly increasing"),
        (P, Y, {"segments": [0, 100]}, "strictly increasing within"),
        (P, Y, {"segments": np.zeros(7, bool)}, r"shape \(100,\)"),
        (P, Y, {"segments": [0.5]}, "integer sample offsets"),
        (P, Y, {"tool_kg": -1.0}, "tool_kg must be a mass >= 0 kg"),
    ],
)
def test_evaluate_detection_rejects_bad_input(probability, label, kwargs, message):
    with pytest.raises(EvaluationInputError, match=message):
        evaluate_detection(probability, label, **kwargs)


def test_ragged_and_mismatched_ensembles_are_rejected():
    with pytest.raises(EvaluationInputError, match="same length"):
        ensemble_probability([np.zeros(10), np.zeros(11)])
    with pytest.raises(EvaluationInputError, match="ensemble member 1 has a non-finite value at sample 3"):
        ensemble_probability([np.zeros(10), np.array([0, 0, 0, np.inf, 0, 0, 0, 0, 0, 0.0])])
    with pytest.raises(EvaluationInputError, match=r"different ensemble sizes \[1, 2\]"):
        evaluate_many([(P, Y, 0.0), ([P, P], Y, 0.0)])


def test_evaluate_many_names_the_bad_recording():
    with pytest.raises(EvaluationInputError, match="recording 1: label must be 1-D with 100 samples"):
        evaluate_many([(P, Y, 0.0), (P, Y[:10], 2.0)])
    with pytest.raises(EvaluationInputError, match="at least one recording"):
        evaluate_many([])
    with pytest.raises(EvaluationInputError, match=r"recording 0 must be \(probability, label, tool_kg"):
        evaluate_many([(P, Y)])
    with pytest.raises(EvaluationInputError, match="recording 0 must be"):
        evaluate_many([P])


def test_streaming_helpers_validate_too():
    with pytest.raises(EvaluationInputError, match="cf_ms"):
        alarms_from_probability(P, cf_ms=0.5)
    with pytest.raises(EvaluationInputError, match="non-empty 1-D"):
        collision_events(np.zeros((2, 2), bool))
    with pytest.raises(EvaluationInputError, match="0 <= failures <= trials"):
        clopper_pearson_upper(3, 2)
    with pytest.raises(EvaluationInputError, match="confidence must be in"):
        poisson_rate_upper(1, 1.0, confidence=1.0)


def test_accepted_input_forms():
    mask = segment_start_mask(np.array([0, 40]), 100)
    assert np.flatnonzero(mask).tolist() == [0, 40]
    assert np.flatnonzero(segment_start_mask([], 100)).tolist() == [0]
    events = collision_events(np.r_[np.zeros(10, int), np.ones(5, int), np.zeros(5, int)])
    assert (events.start.tolist(), events.stop.tolist(), events.size) == ([10], [15], 1)
    r = evaluate_detection(np.zeros(100, np.float64), np.zeros(100, np.int8), dt_s=0.01, grace_ms=50,
                           cf_ms=30)
    assert (r.samples, r.dt_s, r.free_motion_hours) == (100, 0.01, pytest.approx(1.0 / 3600, rel=1e-12))
