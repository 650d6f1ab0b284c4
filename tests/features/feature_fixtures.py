"""Hand-built recordings whose sample values encode (sample, joint): 100·k + j."""

from __future__ import annotations

import numpy as np

from pipelines.data.recording import SIGNALS, Recording, RecordingHeader


def coded_recording(n: int = 120, rate_hz: float = 1000.0, breaks: tuple[int, ...] = ()) -> Recording:
    """Recording with tau_mob[k, j] = 100 k + j, dq = −tau_mob, q = 0, q_d = 1, dq_d = 2 (exact floats)."""
    k = np.arange(n, dtype=np.float32)[:, None]
    j = np.arange(6, dtype=np.float32)[None, :]
    code = 100 * k + j
    signals = {name: np.zeros((n, 6), dtype=np.float32) for name in SIGNALS}
    signals["tau_mob"] = code.astype(np.float32)
    signals["dq"] = (-code).astype(np.float32)
    signals["q_d"] = np.ones((n, 6), dtype=np.float32)
    signals["dq_d"] = np.full((n, 6), 2.0, dtype=np.float32)
    signals["tau_m"] = (code + 0.5).astype(np.float32)
    segment_start = np.zeros(n, dtype=bool)
    segment_start[[0, *breaks]] = True
    header = RecordingHeader(serial="HAND-1", robot_model="ur5", urdf_sha256="0" * 64, tool_mass_kg=0.0,
                             rate_hz=rate_hz, scenario="free", source="sim", observer_gain=(20.0,) * 6)
    return Recording(header, np.arange(n) / rate_hz, signals, np.zeros(n, dtype=bool), segment_start)
