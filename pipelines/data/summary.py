"""Summary statistics of a recording: what `fleet inspect` prints and calibration compares.

Free motion is every sample whose collision label is 0, except the first sample of each segment
(where the observer restarts at zero). Tracking errors are mean absolute values over all samples.
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from pipelines.data.recording import N_JOINTS, Recording


class JointSummary(BaseModel):
    """Per-joint figures: tracking errors in mrad and mrad/s, observer residual spread in Nm."""

    model_config = ConfigDict(frozen=True)

    joint: int = Field(ge=1, le=N_JOINTS, description="joint number 1..6")
    tracking_error_mrad: float = Field(description="mean |q_d − q|")
    velocity_error_mrad_s: float = Field(description="mean |q̇_d − q̇|")
    tau_mob_std_free_nm: float | None = Field(description="std of τ_MOB in free motion")
    tau_mob_p95_collision_nm: float | None = Field(description="p95 of |τ_MOB| while labelled collision")


class RecordingSummary(BaseModel):
    """Whole-recording figures: size, time, labelled collision events and per-joint statistics."""

    model_config = ConfigDict(frozen=True)

    samples: int
    duration_s: float = Field(description="samples / rate")
    time_span_s: float = Field(description="last − first time stamp")
    rate_hz: float
    segments: int
    events: int = Field(description="collision events: maximal runs of label 1 within a segment")
    label_fraction: float = Field(description="fraction of samples labelled collision")
    free_motion_s: float
    joints: list[JointSummary]


def collision_event_count(collision: np.ndarray, segment_start: np.ndarray) -> int:
    """Return the number of collision events: runs of label 1, a segment start always ends a run."""
    y = np.asarray(collision, dtype=bool)
    if len(y) == 0:
        return 0
    rises = y.copy()
    rises[1:] &= ~y[:-1] | np.asarray(segment_start, dtype=bool)[1:]
    return int(np.count_nonzero(rises))


def free_motion_mask(recording: Recording) -> np.ndarray:
    """Return True on free-motion samples: label 0 and not the first sample of a segment."""
    return ~np.asarray(recording.collision, dtype=bool) & ~np.asarray(recording.segment_start, dtype=bool)


def _std_or_none(values: np.ndarray) -> list[float | None]:
    if len(values) < 2:
        return [None] * N_JOINTS
    return [float(v) for v in values.astype(np.float64).std(axis=0)]


def _p95_or_none(values: np.ndarray) -> list[float | None]:
    if len(values) == 0:
        return [None] * N_JOINTS
    return [float(v) for v in np.percentile(np.abs(values.astype(np.float64)), 95, axis=0)]


def summarize(recording: Recording) -> RecordingSummary:
    """Return the summary of a recording (duration, rate, events, label fraction, per-joint errors)."""
    n = len(recording)
    free = free_motion_mask(recording)
    pos_err = np.mean(np.abs(recording.q_d.astype(np.float64) - recording.q), axis=0) * 1e3
    vel_err = np.mean(np.abs(recording.dq_d.astype(np.float64) - recording.dq), axis=0) * 1e3
    std_free = _std_or_none(recording.tau_mob[free])
    p95_coll = _p95_or_none(recording.tau_mob[np.asarray(recording.collision, dtype=bool)])
    joints = [JointSummary(joint=j + 1, tracking_error_mrad=float(pos_err[j]),
                           velocity_error_mrad_s=float(vel_err[j]), tau_mob_std_free_nm=std_free[j],
                           tau_mob_p95_collision_nm=p95_coll[j]) for j in range(N_JOINTS)]
    rate = recording.header.rate_hz
    return RecordingSummary(
        samples=n, duration_s=n / rate, time_span_s=float(recording.t[-1] - recording.t[0]) if n else 0.0,
        rate_hz=rate, segments=int(np.count_nonzero(recording.segment_start)),
        events=collision_event_count(recording.collision, recording.segment_start),
        label_fraction=float(np.mean(recording.collision)) if n else 0.0,
        free_motion_s=float(np.count_nonzero(free)) / rate, joints=joints)
