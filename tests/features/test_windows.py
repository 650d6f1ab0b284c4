import numpy as np
import pytest
from feature_fixtures import coded_recording
from hypothesis import given, settings
from hypothesis import strategies as st

from pipelines.features import (
    FeatureError,
    all_windows,
    decimation_mask,
    input_features,
    input_features_block,
    samples_since_segment_start,
    training_window_ends,
    valid_window_mask,
    window_chunks,
    window_spacing,
    windows_at,
    windows_feature_major,
)


def test_spacing_follows_the_rate():
    assert window_spacing(1000.0) == 10
    assert window_spacing(100.0) == 1
    assert window_spacing(500.0) == 5
    with pytest.raises(FeatureError, match="250.0 Hz has no whole number of samples"):
        window_spacing(250.0)
    with pytest.raises(FeatureError):
        window_spacing(50.0)


def test_window_layout_is_pinned(coded):
    """Window at k = 45, joint 2, Ver3: steps oldest first, features (τ_MOB, q̇) inside each step."""
    x = input_features(coded, "ver3")
    w = windows_at(x, np.array([45, 119]), spacing=10)
    assert w.shape == (2, 6, 10) and w.dtype == np.float32
    np.testing.assert_array_equal(w[0, 2], [502, -502, 1502, -1502, 2502, -2502, 3502, -3502, 4502, -4502])
    np.testing.assert_array_equal(w[1, 5, 0::2], [7905, 8905, 9905, 10905, 11905])


def test_100hz_recording_uses_consecutive_samples():
    rec = coded_recording(n=10, rate_hz=100.0)
    windows, valid = all_windows(input_features(rec, "ver2"), rec.segment_start, window_spacing(100.0))
    np.testing.assert_array_equal(valid, [False] * 4 + [True] * 6)
    np.testing.assert_array_equal(windows[4, 0], [0, 100, 200, 300, 400])
    np.testing.assert_array_equal(windows[9, 1], [501, 601, 701, 801, 901])


def test_windows_never_straddle_a_segment_break():
    rec = coded_recording(n=120, breaks=(63,))
    windows, valid = all_windows(input_features(rec, "ver2"), rec.segment_start, 10)
    expected = np.zeros(120, dtype=bool)
    expected[40:63] = True
    expected[103:] = True
    np.testing.assert_array_equal(valid, expected)
    assert not windows[~valid].any()  # masked rows carry no samples of another segment
    np.testing.assert_array_equal(windows[103, 0], [6300, 7300, 8300, 9300, 10300])


def test_decimation_is_aligned_per_segment():
    seg = np.zeros(130, dtype=bool)
    seg[[0, 53]] = True
    np.testing.assert_array_equal(np.flatnonzero(decimation_mask(seg, 10)),
                                  [0, 10, 20, 30, 40, 50, 53, 63, 73, 83, 93, 103, 113, 123])
    np.testing.assert_array_equal(training_window_ends(seg, 10), [40, 50, 93, 103, 113, 123])
    np.testing.assert_array_equal(samples_since_segment_start(seg)[[0, 52, 53, 54]], [0, 52, 0, 1])


def test_first_sample_is_a_boundary_even_unflagged():
    seg = np.zeros(50, dtype=bool)
    assert valid_window_mask(seg, 10).sum() == 10


def test_windows_at_refuses_short_history(coded):
    with pytest.raises(FeatureError, match="full history"):
        windows_at(input_features(coded, "ver2"), np.array([39]), 10)


def test_chunks_cover_every_end_sample(coded):
    x = input_features(coded, "ver4")
    chunks = list(window_chunks(x, 10, chunk=32))
    assert [first for first, _ in chunks] == [40, 72, 104]
    stacked = np.concatenate([block for _, block in chunks])
    np.testing.assert_array_equal(stacked, windows_at(x, np.arange(40, 120), 10))


def _brute_force(features, segment_start, spacing):
    n = len(features)
    span = 4 * spacing
    starts = segment_start.copy()
    starts[0] = True
    valid = np.zeros(n, dtype=bool)
    windows = np.zeros((n, features.shape[1], 5 * features.shape[2]), dtype=np.float32)
    for k in range(n):
        if k - span < 0 or starts[k - span + 1:k + 1].any():
            continue
        valid[k] = True
        for s in range(5):
            windows[k, :, s * features.shape[2]:(s + 1) * features.shape[2]] = features[k - (4 - s) * spacing]
    return windows, valid


@settings(max_examples=60, deadline=None)
@given(n=st.integers(1, 140), spacing=st.sampled_from([1, 5, 10]), width=st.integers(1, 5),
       breaks=st.lists(st.integers(0, 139), max_size=6), seed=st.integers(0, 2**16))
def test_windows_match_the_definition(n, spacing, width, breaks, seed):
    rng = np.random.default_rng(seed)
    features = rng.standard_normal((n, 6, width)).astype(np.float32)
    seg = np.zeros(n, dtype=bool)
    seg[[b for b in breaks if b < n]] = True
    windows, valid = all_windows(features, seg, spacing)
    want_windows, want_valid = _brute_force(features, seg, spacing)
    assert windows.shape == (n, 6, 5 * width) and windows.dtype == np.float32
    np.testing.assert_array_equal(valid, want_valid)
    np.testing.assert_array_equal(windows, want_windows)
    ends = training_window_ends(seg, spacing)
    assert valid[ends].all()
    assert (samples_since_segment_start(seg)[ends] % spacing == 0).all()


def test_feature_major_windows_match_the_contract_layout(coded):
    block = input_features_block(coded, "ver4", 5, 120)
    assert block.shape == (6, 4, 115)
    np.testing.assert_array_equal(block.transpose(2, 0, 1), input_features(coded, "ver4")[5:120])
    fm = windows_feature_major(block, 10)
    assert fm.shape == (6, 20, 75) and fm.flags.c_contiguous
    np.testing.assert_array_equal(fm.transpose(2, 0, 1), windows_at(input_features(coded, "ver4"),
                                                                    np.arange(45, 120), 10))
    buffer = np.full(6 * 20 * 100, np.nan, dtype=np.float32)
    np.testing.assert_array_equal(windows_feature_major(block, 10, out=buffer), fm)
    with pytest.raises(FeatureError, match="cannot hold"):
        input_features_block(coded, "ver4", 0, 120, out=np.empty(10, dtype=np.float32))
