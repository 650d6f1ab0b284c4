"""Synthetic labelled recordings for training tests: collisions are a big τ_MOB bump on one joint."""

from __future__ import annotations

import numpy as np

from pipelines.data.recording import SIGNALS, Recording, RecordingHeader


def synthetic_recording(seconds: float = 20.0, rate_hz: float = 1000.0, seed: int = 0, events: int = 12,
                        bump_nm: float = 6.0, serial: str = "SYN-1", tool_mass_kg: float = 0.0) -> Recording:
    """Return a recording of smooth random motion with `events` collisions (τ_MOB bump, label 1)."""
    rng = np.random.default_rng(seed)
    n = int(seconds * rate_hz)
    t = np.arange(n) / rate_hz
    phase = rng.uniform(0, 2 * np.pi, (len(SIGNALS), 6))
    freq = rng.uniform(0.1, 0.6, (len(SIGNALS), 6))
    signals = {}
    for i, name in enumerate(SIGNALS):
        wave = np.sin(2 * np.pi * freq[i] * t[:, None] + phase[i])
        signals[name] = (wave + 0.05 * rng.standard_normal((n, 6))).astype(np.float32)
    collision = np.zeros(n, dtype=bool)
    starts = np.sort(rng.choice(np.arange(int(0.5 * rate_hz), n - int(0.5 * rate_hz)), events, replace=False))
    for start in starts:
        length = int(rng.uniform(0.08, 0.25) * rate_hz)
        joint = rng.integers(0, 6)
        collision[start:start + length] = True
        signals["tau_mob"][start:start + length, joint] += np.float32(bump_nm)
    segment_start = np.zeros(n, dtype=bool)
    segment_start[0] = True
    header = RecordingHeader(serial=serial, robot_model="ur5", urdf_sha256="0" * 64,
                             tool_mass_kg=tool_mass_kg, rate_hz=rate_hz, scenario="collision", source="sim",
                             observer_gain=(20.0,) * 6, seed=seed)
    return Recording(header, t, signals, collision, segment_start)
