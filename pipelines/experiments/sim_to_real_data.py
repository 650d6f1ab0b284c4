"""The data of the sim-to-real experiment: twin M0609 source units at 100 Hz and the real arm's free motion.

- **Twin sources** (`twin_sources`): the fleet TOML's sessions (pipelines/sim/fleets/sim_to_real.toml:
  two M0609 source units with the real logs' 5 kg tool) simulated at 1 kHz, cached by the same key as
  the experiment datasets (pipelines.experiments.datasets.cache_path), then resampled to the real
  arm's 100 Hz with the observer recomputed at k0 = 20 /s (pipelines.data.resample), cached beside.
- **The real unit's upload** (`real_free_motion`): what a new unit gives the product, free motion
  only. From the real train split (pipelines.experiments.real_logs): every collision-free stretch of
  tool5kg_log1 … 6 that keeps `before_s` = 0.2 s clear of every labelled onset and `after_s` = 0.5 s
  clear of every labelled end (the hand approaches before the switch closes; the residual is back
  at its free-motion level about 0.2 s after it opens), at least `min_s` = 1 s long, plus the whole
  joint_free_log3 (no labels). A stretch is a recording slice, so no window straddles a cut.
- **The free-motion residual** (`fitted_residual_std`): per joint, the std of τ_MOB after a
  least-squares Coulomb + viscous fit (tanh(q̇/0.02), q̇, 1) over free samples, per recording: the
  computation of ../shared/tools/twin_vs_real.py, so the figures compare with DESIGN §4.
- **The drive** (`reference_lag`): per joint, the delay by which the arm follows its logged
  reference (least squares of q_d − q on q̇_d over free motion) and what is left of q_d − q after
  it, in collisions and in free motion: how far a contact pushes the arm off its path.
- **The contacts** (`contact_events`): labelled runs per minute, their median length, and per joint
  the median over events of the largest |τ_MOB − friction fit| from onset to 0.2 s after the end.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipelines.data.recording import Recording, RecordingError, read_header, read_recording, write_recording
from pipelines.data.resample import resample_recording
from pipelines.dynamics.robot import Tool, file_sha256
from pipelines.evaluate.events import runs_of
from pipelines.experiments.datasets import _is_cached, _run_jobs, cache_path
from pipelines.sim.fleet import FleetConfig, plan_fleet
from pipelines.sim.runner import nominal_model

__all__ = ["FREE_AFTER_S", "FREE_BEFORE_S", "MIN_FREE_S", "ContactEvents", "DriveLag", "TwinSource", "contact_events",
           "fitted_residual_std", "free_motion_mask", "free_motion_parts", "real_free_motion", "reference_lag",
           "twin_sources"]

FREE_BEFORE_S = 0.2
FREE_AFTER_S = 0.5
MIN_FREE_S = 1.0
RATE_HZ = 100.0
GAIN = 20.0
Log = Callable[[str], None]


@dataclass(frozen=True)
class TwinSource:
    """One twin source recording at 100 Hz: path, unit, split, scenario, tool (kg), seconds, sha256."""

    path: Path
    serial: str
    split: str
    scenario: str
    tool_kg: float
    duration_s: float
    sha256: str


def _resampled(source: Path, config: FleetConfig, tool_kg: float) -> Path:
    """Return the 100 Hz copy of a 1 kHz twin recording (made once, beside it)."""
    out = source.with_name(f"{source.stem}-{RATE_HZ:g}hz-k{GAIN:g}.parquet")
    try:
        if read_header(out).rate_hz == RATE_HZ:
            return out
    except (OSError, RecordingError):
        pass
    twin = config.twin_config()
    robot = nominal_model(twin, Tool(float(tool_kg), twin.robot.tool_com_m))
    write_recording(resample_recording(read_recording(source), robot, RATE_HZ, GAIN), out)
    return out


def twin_sources(config: FleetConfig, root: str | Path, workers: int = 1,
                 log: Log = lambda _: None) -> list[TwinSource]:
    """Simulate (or reuse) every session of `config` under `root` and return its 100 Hz recordings."""
    twin = config.twin_config()
    jobs = plan_fleet(config)
    paths = [cache_path(Path(root), twin, job) for job in jobs]
    missing = [(twin.model_dump(mode="json"), job.session, str(p)) for job, p in zip(jobs, paths, strict=True)
               if not _is_cached(p, twin, job.session)]
    if missing:
        minutes = sum(m[1].duration_s for m in missing) / 60
        log(f"simulating {len(missing)} twin recording(s) at 1 kHz ({minutes:.0f} min)")
        _run_jobs(missing, workers)
    out = []
    for job, path in zip(jobs, paths, strict=True):
        low = _resampled(path, config, job.session.tool_kg)
        out.append(TwinSource(low, job.serial, job.split, job.session.scenario, job.session.tool_kg,
                              read_recording(low).duration_s, file_sha256(low)))
    return out


def _dilate(mask: np.ndarray, before: int, after: int) -> np.ndarray:
    """Return True where a True of `mask` lies within `before` samples ahead or `after` samples behind."""
    n = len(mask)
    total = np.concatenate([[0], np.cumsum(mask.astype(np.int64))])
    index = np.arange(n)
    lo, hi = np.clip(index - after, 0, n), np.clip(index + before + 1, 0, n)
    return (total[hi] - total[lo]) > 0


def free_motion_mask(collision: np.ndarray, rate_hz: float, before_s: float = FREE_BEFORE_S,
                     after_s: float = FREE_AFTER_S) -> np.ndarray:
    """Return bool [n]: samples at least `before_s` before every labelled onset and `after_s` after every end."""
    if before_s < 0 or after_s < 0:
        raise ValueError(f"margins must be >= 0 s, got {before_s}, {after_s}")
    label = np.asarray(collision, dtype=bool)
    return ~_dilate(label, int(round(before_s * rate_hz)), int(round(after_s * rate_hz)))


def free_motion_parts(recording: Recording, before_s: float = FREE_BEFORE_S, after_s: float = FREE_AFTER_S,
                      min_s: float = MIN_FREE_S) -> list[Recording]:
    """Return the recording's collision-free stretches (margins kept clear), each at least `min_s` long."""
    rate = recording.header.rate_hz
    keep = free_motion_mask(recording.collision, rate, before_s, after_s)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], keep.astype(np.int8), [0]])))
    shortest = max(2, int(round(min_s * rate)))
    return [recording.slice(a, b) for a, b in zip(edges[::2], edges[1::2], strict=True) if b - a >= shortest]


def real_free_motion(train: Sequence[Recording], before_s: float = FREE_BEFORE_S, after_s: float = FREE_AFTER_S,
                     min_s: float = MIN_FREE_S) -> list[Recording]:
    """Return the real unit's free-motion upload: the free stretches of every train-split recording."""
    parts = [p for rec in train for p in free_motion_parts(rec, before_s, after_s, min_s)]
    if not parts:
        raise ValueError("the real train split holds no collision-free stretch of free motion")
    return parts


def _fit_errors(recordings: Sequence[Recording]) -> tuple[np.ndarray, np.ndarray]:
    """Return (τ_MOB minus one Coulomb + viscous fit over the label-0 samples [n, 6] in Nm, label [n])."""
    label = np.concatenate([np.asarray(r.collision, dtype=bool) for r in recordings])
    r = np.concatenate([rec.tau_mob for rec in recordings]).astype(float)
    v = np.concatenate([rec.dq for rec in recordings]).astype(float)
    errors = np.empty_like(r)
    for j in range(r.shape[1]):
        a = np.c_[np.tanh(v[:, j] / 0.02), v[:, j], np.ones(len(v))]
        coef = np.linalg.lstsq(a[~label], r[~label, j], rcond=None)[0]
        errors[:, j] = r[:, j] - a @ coef
    return errors, label


def collision_contrast(recordings: Sequence[Recording]) -> tuple[list[float], list[float]]:
    """Return per joint the p95 of |τ_MOB − friction fit| (Nm) in collisions and in free motion (label 0)."""
    errors, label = _fit_errors(recordings)
    if not label.any():
        raise ValueError("no labelled collision sample to contrast with free motion")
    return ([float(x) for x in np.percentile(np.abs(errors[label]), 95, axis=0)],
            [float(x) for x in np.percentile(np.abs(errors[~label]), 95, axis=0)])


def velocity_error_contrast(recordings: Sequence[Recording]) -> tuple[list[float], list[float]]:
    """Return per joint the p95 of |q̇_d − q̇| (rad/s) in collisions and in free motion (label 0)."""
    label = np.concatenate([np.asarray(r.collision, dtype=bool) for r in recordings])
    error = np.abs(np.concatenate([r.dq_d.astype(float) - r.dq.astype(float) for r in recordings]))
    if not label.any():
        raise ValueError("no labelled collision sample to contrast with free motion")
    return ([float(x) for x in np.percentile(error[label], 95, axis=0)],
            [float(x) for x in np.percentile(error[~label], 95, axis=0)])


def fitted_residual_std(recordings: Sequence[Recording]) -> list[float]:
    """Return per joint the std (Nm) of τ_MOB after one Coulomb + viscous fit over their label-0 samples."""
    free = np.concatenate([~np.asarray(r.collision, dtype=bool) for r in recordings])
    r = np.concatenate([rec.tau_mob for rec in recordings]).astype(float)[free]
    v = np.concatenate([rec.dq for rec in recordings]).astype(float)[free]
    out = []
    for j in range(r.shape[1]):
        a = np.c_[np.tanh(v[:, j] / 0.02), v[:, j], np.ones(len(v))]
        coef = np.linalg.lstsq(a, r[:, j], rcond=None)[0]
        out.append(float((r[:, j] - a @ coef).std()))
    return out


@dataclass(frozen=True)
class DriveLag:
    """Per joint: the arm's delay behind its logged reference (s), p95 |q_d − q − fit| (rad) in and out of contact."""

    lag_s: list[float]
    p95_collision_rad: list[float] | None
    p95_free_rad: list[float]


def reference_lag(recordings: Sequence[Recording]) -> DriveLag:
    """Fit q_d − q = lag · q̇_d + c per joint over free motion (margins clear of every label); return the figures."""
    error = np.concatenate([(r.q_d - r.q).astype(float) for r in recordings])
    dq_d = np.concatenate([r.dq_d.astype(float) for r in recordings])
    label = np.concatenate([np.asarray(r.collision, dtype=bool) for r in recordings])
    free = np.concatenate([free_motion_mask(r.collision, r.header.rate_hz) for r in recordings])
    if not free.any():
        raise ValueError("no free-motion sample to fit the reference lag on")
    lags, left = [], np.empty_like(error)
    for j in range(error.shape[1]):
        a = np.c_[dq_d[:, j], np.ones(len(dq_d))]
        coef = np.linalg.lstsq(a[free], error[free, j], rcond=None)[0]
        lags.append(float(coef[0]))
        left[:, j] = np.abs(error[:, j] - a @ coef)
    collision = [float(x) for x in np.percentile(left[label], 95, axis=0)] if label.any() else None
    return DriveLag(lags, collision, [float(x) for x in np.percentile(left[free], 95, axis=0)])


@dataclass(frozen=True)
class ContactEvents:
    """Labelled runs per minute, their median length (s), and per joint the median per-event peak residual (Nm)."""

    per_minute: float
    median_s: float
    peak_median_nm: list[float]


def contact_events(recordings: Sequence[Recording], after_s: float = 0.2) -> ContactEvents | None:
    """Return the contact statistics of labelled recordings (None when none holds a label)."""
    peaks, lengths, minutes = [], [], 0.0
    for rec in recordings:
        errors, label = _fit_errors([rec])
        rate = rec.header.rate_hz
        runs = runs_of(label, np.zeros(len(label), dtype=bool))  # an observer restart does not split an event
        tail = int(round(after_s * rate))
        for a, b in zip(runs.start, runs.stop, strict=True):
            peaks.append(np.abs(errors[a:min(b + tail, len(errors))]).max(axis=0))
            lengths.append((b - a) / rate)
        minutes += rec.duration_s / 60.0
    if not peaks:
        return None
    return ContactEvents(len(peaks) / minutes, float(np.median(lengths)),
                         [float(x) for x in np.median(np.array(peaks), axis=0)])
