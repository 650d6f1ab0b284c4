import numpy as np
import pytest
from feature_fixtures import coded_recording

from pipelines.features import INPUT_VERSIONS, FeatureError, feature_names, input_features, n_features


def test_versions_are_the_papers():
    assert INPUT_VERSIONS == {
        "ver1": ("tau_m", "q", "dq", "q_d", "dq_d"),
        "ver2": ("tau_mob",),
        "ver3": ("tau_mob", "dq"),
        "ver4": ("tau_mob", "dq", "q_err", "dq_err"),
    }
    assert [n_features(v) for v in ("ver1", "ver2", "ver3", "ver4")] == [5, 1, 2, 4]
    assert feature_names("VER4") == INPUT_VERSIONS["ver4"]


def test_ver4_errors_are_reference_minus_measured():
    rec = coded_recording(n=3)
    x = input_features(rec, "ver4")
    assert x.shape == (3, 6, 4) and x.dtype == np.float32
    np.testing.assert_array_equal(x[2, 1], [201.0, -201.0, 1.0, 2.0 + 201.0])


def test_ver1_is_raw_signals_in_order():
    x = input_features(coded_recording(n=2), "ver1")
    np.testing.assert_array_equal(x[1, 3], [103.5, 0.0, -103.0, 1.0, 2.0])


def test_unknown_version_is_refused():
    with pytest.raises(FeatureError, match="unknown input version 'ver9'"):
        input_features(coded_recording(n=2), "ver9")
