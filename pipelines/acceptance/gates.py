"""Acceptance gates (DESIGN.md §3.5): a versioned TOML gate file, checked against computed metrics.

A gate file sets limits per robot model; `check_gates` compares them with the detection reports
measured on held-out data and returns a `GateVerdict` with one `GateCheck` per limit, its measured
value, the one-sided 95 % bound where there is one, and a sentence a quality engineer can act on
for each failure. Nothing here decides *whether* to export: callers must refuse to export a model
whose verdict did not pass.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from pipelines.evaluate import DetectionReport
from pipelines.typed_files import first_error, read_toml

GATE_SCHEMA_VERSION = 1
SUPPORTED_GATE_VERSIONS = frozenset({GATE_SCHEMA_VERSION})
DEFAULT_GATES_FILE = Path(__file__).with_name("default_gates.toml")


class GateFileError(ValueError):
    """A gate file that is missing, not TOML, of an unknown version or with invalid limits."""


class DetectionLimits(BaseModel):
    """Limits on held-out collisions: missed-collision rate bound and detection delay, ms."""

    model_config = ConfigDict(extra="forbid")
    df_rate_upper95_max: float = Field(ge=0, le=1)
    dd_mean_ms_max: float = Field(gt=0)
    dd_p95_ms_max: float = Field(gt=0)


class FalsePositiveLimits(BaseModel):
    """Limits on false alarms per hour of the target's held-out free motion (95 % upper bounds)."""

    model_config = ConfigDict(extra="forbid")
    fpn_per_hour_upper95_max_cf: float = Field(gt=0, description="with the continuous filter")
    fpn_per_hour_upper95_max_raw: float | None = Field(default=None, gt=0, description="without CF")


class EvidenceLimits(BaseModel):
    """Minimum evidence: how many held-out collisions and minutes of held-out free motion."""

    model_config = ConfigDict(extra="forbid")
    min_collisions: int = Field(ge=1)
    min_free_motion_minutes: float = Field(gt=0)
    unseen_source_holdout: bool = Field(
        default=True, description="held-out source collisions must not be in the baseline's training data"
    )


class GateFile(BaseModel):
    """A versioned set of acceptance limits for one robot model."""

    model_config = ConfigDict(extra="forbid")
    schema_version: int
    name: str
    robot_model: str
    threshold: float = Field(default=0.99, gt=0, lt=1)
    cf_ms: float = Field(default=3.0, ge=1)
    grace_ms: float = Field(default=50.0, ge=0)
    detection: DetectionLimits
    false_positives: FalsePositiveLimits
    evidence: EvidenceLimits

    @field_validator("schema_version")
    @classmethod
    def _known(cls, value: int) -> int:
        if value not in SUPPORTED_GATE_VERSIONS:
            raise ValueError(f"unknown gate file schema version {value}; this build reads "
                             f"{sorted(SUPPORTED_GATE_VERSIONS)}")
        return value


def load_gates(path: str | Path | None = None) -> GateFile:
    """Read and validate a gate file (the packaged default when `path` is None)."""
    path = Path(path) if path is not None else DEFAULT_GATES_FILE
    raw = read_toml(path, "gate file", GateFileError)
    try:
        return GateFile.model_validate(raw)
    except ValidationError as exc:
        where, msg = first_error(exc)
        raise GateFileError(f"{path}: {where}: {msg}") from exc


class GateCheck(BaseModel):
    """One limit checked against one measured figure."""

    name: str
    measured: float | None
    bound: float | None = Field(description="one-sided 95 % upper bound where the check uses one")
    limit: float
    comparison: Literal["<=", ">="]
    passed: bool
    reason: str | None = Field(default=None, description="why it failed, in words; None when passed")


class GateVerdict(BaseModel):
    """The acceptance decision for one model: every check, and whether all passed."""

    gates: str
    gate_schema_version: int
    accepted: bool
    checks: list[GateCheck]

    @property
    def failures(self) -> list[GateCheck]:
        """Return the checks that failed."""
        return [c for c in self.checks if not c.passed]

    def summary(self) -> str:
        """Return one line: ACCEPTED, or REJECTED with every failure's reason."""
        if self.accepted:
            return f"ACCEPTED by {self.gates}: {len(self.checks)} checks passed"
        return f"REJECTED by {self.gates}: " + "; ".join(c.reason or c.name for c in self.failures)


def _upper(name: str, value: float | None, limit: float, what: str, unit: str) -> GateCheck:
    passed = value is not None and value <= limit
    reason = None if passed else (f"{what} is not measurable (no data)" if value is None else
                                  f"{what} {value:.3g}{unit} exceeds the limit {limit:.3g}{unit}")
    return GateCheck(name=name, measured=value, bound=None, limit=limit, comparison="<=", passed=passed,
                     reason=reason)


def _bounded(name: str, measured: float | None, bound: float | None, limit: float, what: str,
             unit: str) -> GateCheck:
    passed = bound is not None and bound <= limit
    shown = "n/a" if measured is None else f"{measured:.3g}{unit}"
    reason = None if passed else (f"{what}: 95 % upper bound {bound if bound is None else f'{bound:.3g}'}"
                                  f"{unit} (measured {shown}) exceeds the limit {limit:.3g}{unit}")
    return GateCheck(name=name, measured=measured, bound=bound, limit=limit, comparison="<=",
                     passed=passed, reason=reason)


def _at_least(name: str, value: float, limit: float, what: str) -> GateCheck:
    passed = value >= limit
    reason = None if passed else f"not enough evidence: {value:.4g} {what}, at least {limit:.4g} needed"
    return GateCheck(name=name, measured=value, bound=None, limit=limit, comparison=">=", passed=passed,
                     reason=reason)


def _unseen(seen: int | None, recordings: int) -> GateCheck:
    passed = seen == 0
    reason = None if passed else (
        "cannot tell whether the baseline was trained on the held-out source collisions (no training data "
        "hashes with the baseline)" if seen is None else
        f"held-out source collisions come from {seen} of {recordings} recordings the baseline was trained on: "
        "DD and DF would be measured on training data; pass a source collision pool the baseline never saw")
    return GateCheck(name="evidence.source_holdout_unseen", measured=seen, bound=None, limit=0, comparison="<=",
                     passed=passed, reason=reason)


def check_gates(gates: GateFile, collisions: DetectionReport, free_motion_cf: DetectionReport,
                free_motion_raw: DetectionReport | None = None,
                seen_by_baseline: int | None = None) -> GateVerdict:
    """Check held-out collision metrics and target free-motion false alarms against the gate file.

    `collisions` is evaluated on held-out collision recordings at the gate threshold and CF;
    `free_motion_cf` / `free_motion_raw` on the target's held-out free motion with / without CF;
    `seen_by_baseline` is how many of the held-out collision recordings the baseline was trained on
    (None: unknown), checked when the gate file asks for an unseen source holdout.
    """
    det, fp, ev = gates.detection, gates.false_positives, gates.evidence
    dd = collisions.detection_delay_ms
    checks = [
        _at_least("evidence.collisions", collisions.events, ev.min_collisions, "held-out collisions"),
        _at_least("evidence.free_motion_minutes", free_motion_cf.free_motion_hours * 60,
                  ev.min_free_motion_minutes, "minutes of held-out free motion"),
        _bounded("detection.df_rate", collisions.df_rate, collisions.df_rate_upper95,
                 det.df_rate_upper95_max, f"missed collisions ({collisions.missed}/{collisions.events})", ""),
        _upper("detection.dd_mean_ms", dd.mean, det.dd_mean_ms_max, "mean detection delay", " ms"),
        _upper("detection.dd_p95_ms", dd.p95, det.dd_p95_ms_max, "p95 detection delay", " ms"),
        _bounded("false_positives.fpn_per_hour_cf", free_motion_cf.fpn_per_hour,
                 free_motion_cf.fpn_per_hour_upper95, fp.fpn_per_hour_upper95_max_cf,
                 f"false alarms with CF ({free_motion_cf.false_positives})", "/h"),
    ]
    if ev.unseen_source_holdout:
        checks.insert(2, _unseen(seen_by_baseline, collisions.recordings))
    if fp.fpn_per_hour_upper95_max_raw is not None and free_motion_raw is not None:
        checks.append(_bounded("false_positives.fpn_per_hour_raw", free_motion_raw.fpn_per_hour,
                               free_motion_raw.fpn_per_hour_upper95, fp.fpn_per_hour_upper95_max_raw,
                               f"false alarms without CF ({free_motion_raw.false_positives})", "/h"))
    return GateVerdict(gates=gates.name, gate_schema_version=gates.schema_version,
                       accepted=all(c.passed for c in checks), checks=checks)
