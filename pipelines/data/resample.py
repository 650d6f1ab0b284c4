"""Resample a recording to a lower rate, as a slower controller log of the same motion would hold it.

`resample_recording(recording, robot, rate_hz=100)` turns a 1 kHz twin recording into the 100 Hz
recording a real M0609 controller log gives (DESIGN §3.1, §5):

- q, q̇, q_d, q̇_d and τ_m are **picked** at every `factor`-th sample, counted from each segment's
  first sample (1 kHz → 100 Hz: factor 10). A controller log samples its state; it does not
  average it, so picking keeps the sensor noise and the quantization a real log shows (an average
  would low-pass the twin's noise away and make it look cleaner than it is).
- τ_MOB is **recomputed** at the new rate with the nominal model `robot` and gain k0 (default the
  recording's own), restarting at every segment start, exactly as `fleet import` computes it for a
  real log. Picking the 1 kHz residual instead would keep the finer discretization and the smoothing
  of a faster observer that a 100 Hz log cannot have.
- The collision label of a kept sample is 1 when the switch was closed at any source sample since
  the previous kept sample, so even a contact shorter than one new period stays labelled; its onset
  is the first kept sample at or after the true onset (what sampling the switch would give).

Simulator ground truth (`truth_*`) is dropped: it has no meaning at the new rate and no training or
gate code reads it. The header records the new rate, the observer gain and the source rate.
"""

from __future__ import annotations

import numpy as np

from pipelines.data.recording import SIGNAL_DTYPE, SIGNALS, Recording, RecordingError, RecordingHeader
from pipelines.dynamics.observer import momentum_observer, observer_gain
from pipelines.dynamics.robot import RobotModel

__all__ = ["ResampleError", "resample_factor", "resample_recording"]

PICKED = tuple(s for s in SIGNALS if s != "tau_mob")


class ResampleError(RecordingError):
    """A resampling request that cannot be met (no whole factor, wrong nominal model, too short)."""


def resample_factor(source_hz: float, rate_hz: float) -> int:
    """Return the whole number of source samples per new sample (10 for 1 kHz → 100 Hz)."""
    if not rate_hz > 0:
        raise ResampleError(f"target rate must be > 0 Hz, got {rate_hz}")
    exact = source_hz / rate_hz
    factor = int(round(exact))
    if factor < 1 or abs(exact - factor) > 1e-9 * exact:
        raise ResampleError(f"cannot resample {source_hz:g} Hz to {rate_hz:g} Hz: the ratio {exact:g} is not a "
                            "whole number >= 1")
    return factor


def _kept(segment_start: np.ndarray, factor: int) -> np.ndarray:
    """Return the indices kept: every `factor`-th sample counted from each segment's first sample."""
    starts = np.asarray(segment_start, dtype=bool).copy()
    starts[0] = True
    index = np.arange(len(starts))
    first = np.maximum.accumulate(np.where(starts, index, 0))
    return np.flatnonzero((index - first) % factor == 0)


def _labels(collision: np.ndarray, kept: np.ndarray) -> np.ndarray:
    """Return, per kept sample, whether the label was 1 at any source sample since the previous kept one."""
    closed = np.concatenate([[0], np.cumsum(np.asarray(collision, dtype=np.int64))])
    previous = np.concatenate([[kept[0] - 1], kept[:-1]])
    return (closed[kept + 1] - closed[previous + 1]) > 0


def _check_model(header: RecordingHeader, robot: RobotModel) -> None:
    if robot.urdf_sha256 != header.urdf_sha256:
        raise ResampleError(f"the nominal model's URDF (sha256 {robot.urdf_sha256[:12]}) is not the recording's "
                            f"({header.urdf_sha256[:12]}); resample with the model the recording was made with")
    if abs(robot.tool.mass_kg - header.tool_mass_kg) > 1e-9:
        raise ResampleError(f"the nominal model carries a {robot.tool.mass_kg:g} kg tool, the recording declares "
                            f"{header.tool_mass_kg:g} kg")


def resample_recording(recording: Recording, robot: RobotModel, rate_hz: float = 100.0,
                       gain: float | tuple[float, ...] | None = None) -> Recording:
    """Return `recording` at `rate_hz`: signals picked, τ_MOB recomputed with `robot` and k0 = `gain` (1/s).

    `robot` is the nominal model (URDF + declared tool + rotor inertia) the recording was made with;
    `gain` defaults to the recording's observer gain. The source rate must be a whole multiple of
    `rate_hz`; the result has at least two samples.
    """
    header = recording.header
    factor = resample_factor(header.rate_hz, rate_hz)
    _check_model(header, robot)
    kept = _kept(recording.segment_start, factor)
    if len(kept) < 2:
        raise ResampleError(f"{len(recording)} samples at {header.rate_hz:g} Hz give fewer than 2 at {rate_hz:g} Hz")
    k0 = observer_gain(header.observer_gain if gain is None else gain)
    segment_start = np.asarray(recording.segment_start, dtype=bool)[kept].copy()
    segment_start[0] = True
    signals = {s: np.ascontiguousarray(recording.signals[s][kept], dtype=np.float64) for s in PICKED}
    signals["tau_mob"] = momentum_observer(robot, signals["q"], signals["dq"], signals["tau_m"], 1.0 / rate_hz,
                                           k0, segment_start)
    extra = dict(header.extra) | {"resampled_from_hz": float(header.rate_hz), "resampling": "pick"}
    new_header = header.model_copy(update={"rate_hz": float(rate_hz), "extra": extra,
                                           "observer_gain": tuple(float(g) for g in k0)})
    return Recording(new_header, np.asarray(recording.t[kept], dtype=np.float64),
                     {s: v.astype(SIGNAL_DTYPE) for s, v in signals.items()},
                     _labels(recording.collision, kept), segment_start)
