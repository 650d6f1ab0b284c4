"""What the sim-to-real experiment measures, how, and the JSON it keeps (rendered to Markdown).

Every detector is scored on the real validation logs (tool5kg_log7 … 9) at their own 100 Hz with the
evaluation contract (pipelines.evaluate): threshold 0.99, grace 50 ms, an **onset tolerance of 200
ms** (the hand-held switch closes 0–20 samples before the torque responds, so an alarm up to 200
ms before the labelled onset detects the event with DD = 0), without a continuous filter (t_c = one
100 Hz sample) and with CF 30 ms (three samples). An event is one labelled run of the whole log:
the logs' observer restarts (`seg_break`) are not event boundaries, so an event that one cuts is
counted once, not twice. FPn/h is counted in the logs' free motion (outside every detection
window). Beside the fixed threshold, `at_budget` is the operating point at an equal false-alarm
rate: the lowest threshold whose FPn/h without CF stays within the budget (30/h), chosen on the
validation logs themselves, so it compares rankings at equal false alarms, not a shipped setting.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from pipelines.data.recording import Recording
from pipelines.evaluate import DetectionReport, RecordingScores, evaluate_many
from pipelines.experiments.real_metrics import CF_MS, GRACE_MS, ONSET_TOLERANCE_MS

__all__ = ["BUDGET_PER_HOUR", "CF_MS", "ONSET_TOLERANCE_MS", "AtBudget", "RealMetrics", "ResidualRow", "Row",
           "SimToRealProvenance", "SimToRealResult", "evaluate_real"]

SCHEMA_VERSION = 1
THRESHOLD = 0.99
BUDGET_PER_HOUR = 30.0


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class AtBudget(_Model):
    """The operating point at an equal false-alarm budget: threshold, misses, DD median, FPn/h."""

    threshold: float
    missed: int
    dd_median_ms: float | None
    fpn_per_hour: float | None


class RealMetrics(_Model):
    """One detector on one set of logs: events, misses, DD (ms), FPn/h without and with CF, ROC-AUC."""

    events: int
    missed: int
    dd_median_ms: float | None
    dd_p95_ms: float | None
    fpn_per_hour: float | None
    fpn_per_hour_cf: float | None
    free_motion_hours: float
    roc_auc: float | None
    at_budget: AtBudget | None = None


class Row(_Model):
    """One table line for one seed: what was trained on what, where the model is, how it scored."""

    label: str
    recipe: str
    seed: int
    model: str
    real: RealMetrics
    twin: RealMetrics | None = Field(None, description="the same model on the twin sources' test set")


class ResidualRow(_Model):
    """Free-motion τ_MOB std per joint (Nm) after a Coulomb + viscous fit, for one recording group."""

    name: str
    minutes: float
    std_nm: list[float]
    p95_collision_nm: list[float] | None = Field(None, description="p95 |τ_MOB − fit| in collisions, per joint")
    p95_free_nm: list[float] | None = Field(None, description="the same in free motion (label 0)")
    p95_dq_err_collision: list[float] | None = Field(None, description="p95 |q̇_d − q̇| in collisions, rad/s")
    p95_dq_err_free: list[float] | None = Field(None, description="the same in free motion (label 0), rad/s")
    lag_ms: list[float] | None = Field(None, description="the arm's delay behind its logged reference, per joint")
    p95_q_err_collision: list[float] | None = Field(None, description="p95 |q_d − q − lag fit| in collisions, rad")
    p95_q_err_free: list[float] | None = Field(None, description="the same in free motion (margins clear), rad")
    events_per_minute: float | None = None
    event_median_s: float | None = None
    event_peak_median_nm: list[float] | None = Field(None, description="median per-event peak |τ_MOB − fit|, per joint")


class SimToRealProvenance(_Model):
    """How the numbers were made: command, commit, time, data hashes, settings."""

    command: str
    commit: str
    generated_utc: str
    wall_s: float
    twin_config: str
    twin_config_sha256: str
    twin_files: dict[str, str] = Field(description="100 Hz twin recording name -> sha256")
    real_files: dict[str, str] = Field(description="real log file -> sha256")
    settings: dict[str, float | int | str | list[int] | None]


class SimToRealResult(_Model):
    """The whole experiment: provenance, upload size, residual comparison, rows per seed."""

    schema_version: int = SCHEMA_VERSION
    provenance: SimToRealProvenance
    upload: dict[str, float]
    residual: list[ResidualRow]
    rows: list[Row]
    matched_residual: list[ResidualRow] = Field(default_factory=list)

    @field_validator("schema_version")
    @classmethod
    def _known(cls, value: int) -> int:
        if value != SCHEMA_VERSION:
            raise ValueError(f"unknown sim-to-real result schema version {value}; this build reads {SCHEMA_VERSION}")
        return value


def _parts(probabilities: Sequence[np.ndarray], recordings: Sequence[Recording]) -> list[RecordingScores]:
    """Score parts with no segment breaks inside a log: an event is one labelled run (see module doc)."""
    return [RecordingScores(np.asarray(p, dtype=np.float64), r.collision, r.header.tool_mass_kg)
            for p, r in zip(probabilities, recordings, strict=True)]


def _report(parts: list[RecordingScores], dt_s: float, threshold: float, cf_ms: float) -> DetectionReport:
    return evaluate_many(parts, threshold=threshold, cf_ms=cf_ms, grace_ms=GRACE_MS,
                         onset_tolerance_ms=ONSET_TOLERANCE_MS, dt_s=dt_s, sample_thresholds=())


def at_budget(parts: list[RecordingScores], dt_s: float, budget: float = BUDGET_PER_HOUR) -> AtBudget:
    """Return the lowest threshold (bisection on its logit) whose FPn/h without CF is within `budget`."""
    one_sample = dt_s * 1e3
    lo, hi = -12.0, 16.0  # logits: p from 6e-6 to 1 - 1e-7
    best = _report(parts, dt_s, 1.0 / (1.0 + np.exp(-hi)), one_sample)
    for _ in range(18):
        mid = 0.5 * (lo + hi)
        report = _report(parts, dt_s, 1.0 / (1.0 + np.exp(-mid)), one_sample)
        if (report.fpn_per_hour or 0.0) <= budget:
            hi, best = mid, report
        else:
            lo = mid
    return AtBudget(threshold=best.threshold, missed=best.missed, dd_median_ms=best.detection_delay_ms.median,
                    fpn_per_hour=best.fpn_per_hour)


def evaluate_real(probabilities: Sequence[np.ndarray], recordings: Sequence[Recording],
                  threshold: float = THRESHOLD, budget: float | None = BUDGET_PER_HOUR) -> RealMetrics:
    """Return the contract's figures of per-sample probabilities on (100 Hz) labelled recordings."""
    dt_s = 1.0 / recordings[0].header.rate_hz
    parts = _parts(probabilities, recordings)
    raw, cf = _report(parts, dt_s, threshold, dt_s * 1e3), _report(parts, dt_s, threshold, CF_MS)
    return RealMetrics(events=raw.events, missed=raw.missed, dd_median_ms=raw.detection_delay_ms.median,
                       dd_p95_ms=raw.detection_delay_ms.p95, fpn_per_hour=raw.fpn_per_hour,
                       fpn_per_hour_cf=cf.fpn_per_hour, free_motion_hours=raw.free_motion_hours,
                       roc_auc=raw.roc_auc, at_budget=None if budget is None else at_budget(parts, dt_s, budget))
