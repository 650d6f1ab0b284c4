"""Windows built one sample at a time equal the offline windows, for every input version and rate."""

from __future__ import annotations

import numpy as np
import pytest

from pipelines.data.recording import Recording, RecordingHeader
from pipelines.features import (
    INPUT_VERSIONS,
    FeatureError,
    input_features,
    valid_window_mask,
    window_spacing,
    windows_at,
)
from pipelines.features.streaming import StreamingWindow


def _signals(n: int, seed: int) -> dict[str, np.ndarray]:
    """float64 signals as a unit measures them (the recording keeps them as float32)."""
    rng = np.random.default_rng(seed)
    return {name: rng.normal(size=(n, 6)) * 3 for name in ("q", "dq", "q_d", "dq_d", "tau_m", "tau_mob")}


def _recording(signals: dict[str, np.ndarray], starts: np.ndarray, rate_hz: float) -> Recording:
    header = RecordingHeader(serial="STREAM-1", robot_model="ur5", urdf_sha256="0" * 64, tool_mass_kg=0.0,
                             rate_hz=rate_hz, scenario="free", source="sim", observer_gain=(20.0,) * 6)
    n = len(starts)
    return Recording(header, np.arange(n) / rate_hz, {k: v.astype(np.float32) for k, v in signals.items()},
                     np.zeros(n, dtype=bool), starts)


@pytest.mark.parametrize("version", sorted(INPUT_VERSIONS))
@pytest.mark.parametrize("rate_hz", [1000.0, 100.0])
def test_streamed_windows_equal_the_offline_windows(version, rate_hz):
    signals = _signals(300, seed=3)
    starts = np.zeros(300, dtype=bool)
    starts[[0, 170]] = True
    rec = _recording(signals, starts, rate_hz)
    spacing = window_spacing(rate_hz)
    valid = valid_window_mask(starts, spacing)
    expected = windows_at(input_features(rec, version), np.flatnonzero(valid), spacing)
    stream = StreamingWindow(version, rate_hz)
    got, full = [], []
    for k in range(300):
        if starts[k]:
            stream.reset()
        stream.stage(*(signals[name][k] for name in ("q", "dq", "q_d", "dq_d", "tau_m")))
        full.append(stream.push(signals["tau_mob"][k]))
        if full[-1]:
            got.append(stream.window.copy())
    assert np.array_equal(np.array(full), valid)
    assert np.array_equal(np.array(got), expected)


def test_a_window_buffer_of_the_wrong_shape_is_refused():
    with pytest.raises(FeatureError, match=r"contiguous float32 \[6, 20\]"):
        StreamingWindow("ver4", 1000.0, out=np.zeros((6, 15), dtype=np.float32))
