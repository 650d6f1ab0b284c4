"""Content checks of a free-motion upload (DESIGN.md §5 "Bad input"): each problem its own rejection.

An EOL upload must be an unlabelled hour of collision-free motion of the right robot model from a
known unit, with finite signals and a steady 1 kHz clock. `validate_upload` returns one
`UploadRejection(code, reason)` per problem found (an empty list: valid). Problems the recording
contract already refuses at read time (unreadable file, bad header or columns, NaN/inf, time not
increasing) come from `pipelines.data.recording` with its code; this module adds what is specific to
an upload: gaps, length, robot model, serial, labels and collision-like spikes.

A collision-like spike is found on τ_MOB after a least-squares friction fit (reference/003 eq. 18,
the model-based detector's regressors): on each joint, the residual's distance from its median,
in units of its MAD, must exceed `spike_mad_k` and `spike_floor_nm` for at least `spike_min_ms`.
On the twin's clean free motion the largest such run stays far below these (about 12 MAD for 20 ms
at most), while contacts reach 20 MAD or more for hundreds of milliseconds.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from pipelines.data.recording import Recording, RecordingError, read_recording, validate_arrays
from pipelines.dynamics.friction import fit_friction, friction_regressors

RejectionCode = Literal["non_finite", "time_not_monotonic", "gap", "too_short", "wrong_robot_model",
                        "unknown_serial", "labels_in_free_motion", "collision_spike", "bad_schema", "checksum"]
REJECTION_CODES: tuple[str, ...] = RejectionCode.__args__  # type: ignore[attr-defined]
_CHUNK_ROWS = 1 << 18


class UploadRejection(BaseModel):
    """Why an upload is refused: a code from REJECTION_CODES and a sentence naming what and where."""

    model_config = ConfigDict(frozen=True)
    code: RejectionCode
    reason: str


class ValidationSettings(BaseModel):
    """Tolerances of the content checks (times in ms, torques in Nm)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    max_step_factor: float = Field(1.5, gt=1, description="a time step above this many sample periods is a gap")
    spike_mad_k: float = Field(12.0, gt=0, description="spike: |residual − median| above k × 1.4826 MAD")
    spike_floor_nm: float = Field(2.0, ge=0, description="... and above this absolute deviation")
    spike_min_ms: float = Field(40.0, gt=0, description="... for at least this long")
    mad_floor_nm: float = Field(0.2, gt=0, description="lower bound on the robust scale per joint")
    velocity_eps_rad_s: float = Field(0.01, gt=0, description="friction fit: |q̇| below is standstill")
    settle_time_constants: float = Field(3.0, ge=0, description="observer settling after a segment start, 1/k0")


class Spike(BaseModel):
    """One collision-like excursion of the friction-fit residual on one joint."""

    joint: int = Field(ge=1, le=6, description="joint number 1..6")
    row: int
    t_s: float
    duration_ms: float
    peak_nm: float
    peak_mad: float


def min_free_motion_s(gate_min_free_motion_minutes: float, holdout_minutes: float, train_minutes: float) -> float:
    """Return the shortest acceptable upload, s: the held-out slice the gates need plus training data."""
    return 60.0 * (max(gate_min_free_motion_minutes, holdout_minutes) + train_minutes)


def validate_upload(recording: Recording | str | Path, *, expected_robot_model: str, min_free_motion_s: float,
                    known_serials: Iterable[str] | None = None,
                    settings: ValidationSettings | None = None) -> list[UploadRejection]:
    """Check an EOL free-motion upload; return every problem as a specific rejection (empty: valid).

    `min_free_motion_s` is the shortest upload the fine-tune job and its gates can use (see
    `min_free_motion_s()`); `known_serials`, when given, are the units the fleet expects.
    """
    settings = settings or ValidationSettings()
    try:
        rec = read_recording(recording) if isinstance(recording, str | Path) else _checked(recording)
    except RecordingError as exc:
        return [UploadRejection(code=exc.code, reason=str(exc))]  # type: ignore[arg-type]
    problems = _header_problems(rec, expected_robot_model, known_serials)
    problems += _gap_problems(rec, settings)
    problems += _length_problems(rec, min_free_motion_s)
    problems += _label_problems(rec)
    if not any(p.code == "too_short" for p in problems):
        problems += _spike_problems(rec, settings)
    return problems


def _checked(recording: Recording) -> Recording:
    validate_arrays(recording, where=f"upload of {recording.header.serial}")
    return recording


def _header_problems(rec: Recording, robot_model: str, known: Iterable[str] | None) -> list[UploadRejection]:
    out = []
    if rec.header.robot_model.lower() != robot_model.lower():
        out.append(UploadRejection(code="wrong_robot_model", reason=(
            f"the upload is from a {rec.header.robot_model!r} robot; this service fine-tunes {robot_model!r} units")))
    if known is not None and rec.header.serial not in set(known):
        out.append(UploadRejection(code="unknown_serial", reason=(
            f"serial {rec.header.serial!r} is not a unit this fleet knows")))
    return out


def _gap_problems(rec: Recording, settings: ValidationSettings) -> list[UploadRejection]:
    period = 1.0 / rec.header.rate_hz
    steps = np.diff(rec.t)
    gaps = np.flatnonzero(steps > settings.max_step_factor * period)
    if len(gaps) == 0:
        return []
    k = int(gaps[0]) + 1
    missing = float(np.sum(steps[gaps] - period))
    return [UploadRejection(code="gap", reason=(
        f"{len(gaps)} gap(s) in time, {missing:.3f} s missing in all; the first at row {k} "
        f"(t={rec.t[k - 1]:.4f} s then {rec.t[k]:.4f} s, {steps[k - 1] * 1e3:.1f} ms for a "
        f"{period * 1e3:.3g} ms sample period)"))]


def _length_problems(rec: Recording, min_s: float) -> list[UploadRejection]:
    if rec.duration_s >= min_s:
        return []
    return [UploadRejection(code="too_short", reason=(
        f"{rec.duration_s / 60:.2f} min of free motion; the fine-tune job and its gates need at least "
        f"{min_s / 60:.2f} min"))]


def _label_problems(rec: Recording) -> list[UploadRejection]:
    labels = np.asarray(rec.collision, dtype=bool)
    if not labels.any():
        return []
    first = int(np.argmax(labels))
    return [UploadRejection(code="labels_in_free_motion", reason=(
        f"{int(labels.sum())} samples are labelled collision, the first at row {first} "
        f"(t={rec.t[first]:.3f} s); an EOL upload must be collision-free motion"))]


def _spike_problems(rec: Recording, settings: ValidationSettings) -> list[UploadRejection]:
    spikes = collision_spikes(rec, settings)
    if not spikes:
        return []
    worst = max(spikes, key=lambda s: s.peak_mad)
    joints = sorted({s.joint for s in spikes})
    return [UploadRejection(code="collision_spike", reason=(
        f"{len(spikes)} collision-like spike(s) in τ_MOB on joint(s) {', '.join(map(str, joints))}; the largest on "
        f"joint {worst.joint} at row {worst.row} (t={worst.t_s:.3f} s): {worst.peak_nm:.1f} Nm off the friction "
        f"fit ({worst.peak_mad:.0f} MAD) for {worst.duration_ms:.0f} ms"))]


def friction_residual(rec: Recording, settings: ValidationSettings | None = None,
                      params: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Return (τ_MOB − friction fit [n, 6] in Nm, the fitted eq. 18 parameters [5, 6]).

    The fit uses every 10th settled sample (100 Hz at 1 kHz); the residual is computed at full rate.
    """
    settings = settings or ValidationSettings()
    settled = settled_mask(rec, settings)
    if params is None:
        rows = np.flatnonzero(settled)[::10]
        params = fit_friction(rec.tau_mob[rows].astype(np.float64), _regressors(rec, rows, settings), "fitted")
    residual = np.empty((len(rec), 6))
    for start in range(0, len(rec), _CHUNK_ROWS):
        rows = np.arange(start, min(start + _CHUNK_ROWS, len(rec)))
        fit = np.einsum("njk,kj->nj", _regressors(rec, rows, settings), params)
        residual[rows] = rec.tau_mob[rows] - fit
    residual[~settled] = np.nan
    return residual, params


def _regressors(rec: Recording, rows: np.ndarray, settings: ValidationSettings) -> np.ndarray:
    q_err = rec.q_d[rows].astype(np.float64) - rec.q[rows]
    return friction_regressors(rec.dq[rows].astype(np.float64), rec.dq_d[rows].astype(np.float64), q_err,
                               settings.velocity_eps_rad_s, 1e-3)


def settled_mask(rec: Recording, settings: ValidationSettings) -> np.ndarray:
    """Return True where the momentum observer has settled: past `settle_time_constants`/k0 after a restart."""
    settle = int(np.ceil(settings.settle_time_constants / min(rec.header.observer_gain) * rec.header.rate_hz))
    mask = np.ones(len(rec), dtype=bool)
    for start in np.flatnonzero(np.asarray(rec.segment_start, dtype=bool)):
        mask[start:start + settle] = False
    return mask


def collision_spikes(rec: Recording, settings: ValidationSettings | None = None) -> list[Spike]:
    """Return the collision-like excursions of τ_MOB from a friction fit, per joint (see the module doc)."""
    settings = settings or ValidationSettings()
    residual, _ = friction_residual(rec, settings)
    min_rows = max(1, int(round(settings.spike_min_ms * 1e-3 * rec.header.rate_hz)))
    spikes: list[Spike] = []
    for j in range(6):
        e = residual[:, j]
        med = np.nanmedian(e)
        dev = np.nan_to_num(np.abs(e - med), nan=0.0)
        scale = max(1.4826 * float(np.nanmedian(np.abs(e - med))), settings.mad_floor_nm)
        above = (dev > settings.spike_mad_k * scale) & (dev > settings.spike_floor_nm)
        for start, stop in _runs(above):
            if stop - start >= min_rows:
                peak = start + int(np.argmax(dev[start:stop]))
                spikes.append(Spike(joint=j + 1, row=int(start), t_s=float(rec.t[start]),
                                    duration_ms=(stop - start) * 1e3 / rec.header.rate_hz,
                                    peak_nm=float(dev[peak]), peak_mad=float(dev[peak] / scale)))
    return spikes


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Return the [start, stop) row ranges of the True runs of a boolean array."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1).tolist(), np.flatnonzero(edges == -1).tolist(), strict=True))
