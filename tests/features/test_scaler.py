import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from pipelines.features import FeatureError, MinMaxScaler, windows_at


def _samples(seed=0, m=200, f=4):
    rng = np.random.default_rng(seed)
    return (rng.standard_normal((m, 6, f)) * rng.uniform(0.01, 50, (1, 6, f)) + rng.uniform(-5, 5, (1, 6, f))
            ).astype(np.float32)


def test_training_extremes_map_to_minus_one_and_one():
    x = _samples()
    scaler = MinMaxScaler.fit("ver4", x)
    y = scaler.transform(x)
    assert y.dtype == np.float32 and y.shape == x.shape
    np.testing.assert_array_equal(y.min(axis=0), -1.0)
    np.testing.assert_array_equal(y.max(axis=0), 1.0)
    np.testing.assert_allclose(scaler.inverse_transform(y), x, rtol=1e-5, atol=1e-4)


def test_literal_values():
    x = np.zeros((2, 6, 1), dtype=np.float32)
    x[1] = 4.0
    x[:, 0, 0] = [-2.0, 6.0]
    scaler = MinMaxScaler.fit("ver2", x)
    np.testing.assert_array_equal(scaler.transform(np.full((1, 6, 1), 2.0, dtype=np.float32))[0, :, 0],
                                  [0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    np.testing.assert_array_equal(scaler.transform(np.full((1, 6, 1), 8.0, dtype=np.float32))[0, :, 0],
                                  [1.5, 3.0, 3.0, 3.0, 3.0, 3.0])  # not clipped outside the training range


def test_constant_feature_maps_to_zero_without_nan():
    x = _samples(f=2)
    x[:, 3, 1] = 7.25
    scaler = MinMaxScaler.fit("ver3", x)
    y = scaler.transform(x)
    assert np.isfinite(y).all()
    np.testing.assert_array_equal(y[:, 3, 1], 0.0)
    assert scaler.transform(np.full((1, 6, 2), 8.25, dtype=np.float32))[0, 3, 1] == 1.0
    assert scaler.half_range[3, 1] == 1.0


def test_windows_scale_like_their_samples():
    x = _samples(m=80)
    scaler = MinMaxScaler.fit("ver4", x)
    ends = np.arange(40, 80, 7)
    np.testing.assert_array_equal(scaler.transform_windows(windows_at(x, ends, 10)),
                                  windows_at(scaler.transform(x), ends, 10))


def test_save_load_round_trip(tmp_path):
    scaler = MinMaxScaler.fit("ver4", _samples(seed=3))
    path = scaler.save(tmp_path / "scaler.json")
    loaded = MinMaxScaler.load(path)
    np.testing.assert_array_equal(loaded.minimum, scaler.minimum)
    np.testing.assert_array_equal(loaded.maximum, scaler.maximum)
    x = _samples(seed=4)
    np.testing.assert_array_equal(loaded.transform(x), scaler.transform(x))
    payload = json.loads(path.read_text())
    assert payload["features"] == ["tau_mob", "dq", "q_err", "dq_err"] and payload["input_version"] == "ver4"
    assert not list(tmp_path.glob(".*tmp"))


def test_bad_inputs_are_refused(tmp_path):
    with pytest.raises(FeatureError, match="needs minimum/maximum of shape"):
        MinMaxScaler("ver4", np.zeros((6, 2)), np.ones((6, 2)))
    with pytest.raises(FeatureError, match="NaN/inf"):
        MinMaxScaler.fit("ver2", np.full((3, 6, 1), np.nan, dtype=np.float32))
    scaler = MinMaxScaler.fit("ver2", _samples(f=1))
    with pytest.raises(FeatureError, match="do not match"):
        scaler.transform(np.zeros((3, 6, 4), dtype=np.float32))
    (tmp_path / "s.json").write_text(json.dumps({**scaler.to_json(), "format": 99}))
    with pytest.raises(FeatureError, match="unknown scaler format 99"):
        MinMaxScaler.load(tmp_path / "s.json")
    with pytest.raises(FeatureError, match="no scaler file"):
        MinMaxScaler.load(tmp_path / "absent.json")


finite32 = st.floats(allow_nan=False, allow_infinity=False, width=32)


@settings(max_examples=80, deadline=None)
@given(x=hnp.arrays(np.float32, hnp.array_shapes(min_dims=1, max_dims=1, min_side=1, max_side=30).map(
    lambda s: (s[0], 6, 2)), elements=finite32))
def test_training_data_always_lands_in_unit_interval(x):
    y = MinMaxScaler.fit("ver3", x).transform(x)
    assert np.isfinite(y).all()
    assert y.min() >= -1.0 and y.max() <= 1.0
