"""Input versions Ver1–Ver4 of the learned detectors (reference/003 §II-A3, DESIGN §3.2).

Each version is a tuple of per-joint signals; `input_features` stacks them into float32
[n, 6 joints, F features] in the order listed. The errors are q_err = q_d − q (rad) and
q̇_err = q̇_d − q̇ (rad/s).
"""

from __future__ import annotations

import numpy as np

from pipelines.data.recording import N_JOINTS, Recording


class FeatureError(ValueError):
    """An input version, rate or recording the feature pipeline cannot turn into network inputs."""


#: Input versions by name: the per-joint features in layout order.
INPUT_VERSIONS: dict[str, tuple[str, ...]] = {
    "ver1": ("tau_m", "q", "dq", "q_d", "dq_d"),
    "ver2": ("tau_mob",),
    "ver3": ("tau_mob", "dq"),
    "ver4": ("tau_mob", "dq", "q_err", "dq_err"),
}
DEFAULT_INPUT_VERSION = "ver4"
#: Units of every feature, for configs and reports.
FEATURE_UNITS = {"tau_m": "Nm", "tau_mob": "Nm", "q": "rad", "q_d": "rad", "dq": "rad/s", "dq_d": "rad/s",
                 "q_err": "rad", "dq_err": "rad/s"}


def feature_names(version: str) -> tuple[str, ...]:
    """Return the per-joint feature names of an input version ('ver1' … 'ver4'), in layout order."""
    key = version.lower()
    if key not in INPUT_VERSIONS:
        raise FeatureError(f"unknown input version {version!r}; known: {sorted(INPUT_VERSIONS)}")
    return INPUT_VERSIONS[key]


def n_features(version: str) -> int:
    """Return F, the number of features per joint and time step of an input version."""
    return len(feature_names(version))


_ERRORS = {"q_err": ("q_d", "q"), "dq_err": ("dq_d", "dq")}


def _signal(recording: Recording, name: str) -> np.ndarray:
    if name in _ERRORS:
        reference, measured = _ERRORS[name]
        return recording.signals[reference] - recording.signals[measured]
    return recording.signals[name]


def input_features(recording: Recording, version: str = DEFAULT_INPUT_VERSION) -> np.ndarray:
    """Return the raw (unscaled) per-sample inputs of `version`: float32 [n, 6 joints, F]."""
    names = feature_names(version)
    n = len(recording)
    out = np.empty((n, N_JOINTS, len(names)), dtype=np.float32)
    for f, name in enumerate(names):
        values = _signal(recording, name)
        if values.shape != (n, N_JOINTS):
            raise FeatureError(f"signal {name!r} has shape {values.shape}, expected ({n}, {N_JOINTS})")
        out[:, :, f] = values
    return out


def input_features_block(recording: Recording, version: str, start: int, stop: int,
                         out: np.ndarray | None = None) -> np.ndarray:
    """Return raw inputs of samples [start, stop) joint- and feature-major: float32 [6, F, stop − start].

    The layout scoring uses: each (joint, feature) row is contiguous in time. `out`, when given,
    is a reusable float32 buffer of at least 6·F·(stop − start) elements.
    """
    names = feature_names(version)
    shape = (N_JOINTS, len(names), stop - start)
    out = np.empty(shape, dtype=np.float32) if out is None else buffer_view(out, shape)
    for f, name in enumerate(names):
        if name in _ERRORS:
            reference, measured = _ERRORS[name]
            np.subtract(recording.signals[reference][start:stop].T, recording.signals[measured][start:stop].T,
                        out=out[:, f, :])
        else:
            out[:, f, :] = recording.signals[name][start:stop].T
    return out


def buffer_view(buffer: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """Return the first prod(shape) elements of a flat float32 buffer, viewed with `shape`."""
    size = int(np.prod(shape))
    if buffer.dtype != np.float32 or buffer.size < size:
        raise FeatureError(f"buffer of {buffer.size} {buffer.dtype} elements cannot hold float32 {shape}")
    return buffer.reshape(-1)[:size].reshape(shape)
