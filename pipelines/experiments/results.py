"""What an experiment run produces: per-seed metrics per table line and tool, with provenance.

Saved as JSON beside the Markdown table (``<experiment>.json``) so a table can be re-rendered or
compared without retraining. Metrics are taken from ``pipelines.evaluate.DetectionReport``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from pydantic import BaseModel, ConfigDict, Field

from pipelines.evaluate import DetectionReport

__all__ = ["Metrics", "Provenance", "ExperimentResult", "Spread", "VariantResult", "metrics_from_reports",
           "spread"]

RESULT_SCHEMA_VERSION = 1


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Metrics(_Model):
    """DD / DF / FPn and per-sample quality of one model (or ensemble) on one tool or all tools."""

    events: int = Field(ge=0)
    missed: int = Field(ge=0)
    dd_mean_ms: float | None
    dd_p95_ms: float | None
    false_positives: int = Field(ge=0)
    free_motion_hours: float = Field(ge=0)
    fpn_per_hour: float | None
    fpn_per_hour_upper95: float | None
    precision: dict[str, float | None] = Field(default_factory=dict, description="by threshold, e.g. '0.5'")
    recall: dict[str, float | None] = Field(default_factory=dict)
    f1: dict[str, float | None] = Field(default_factory=dict)
    roc_auc: float | None = None


class VariantResult(_Model):
    """One line of the table (a method and setting), evaluated for every seed (or seed pair)."""

    label: str
    setting: str = ""
    cf_ms: float
    members: list[str] = Field(description="model id per seed, e.g. 'mnn-ver4 s0' or 's0+s1'")
    total: list[Metrics]
    per_tool: dict[float, list[Metrics]]


class Provenance(_Model):
    """How the numbers were made: command, commit, data scale and twin, seeds, evaluation settings."""

    command: str
    commit: str
    generated_utc: str
    scale: float
    robot: str
    serial: str
    fleet_seed: int
    twin_config_sha256: str
    seeds: list[int]
    max_epochs: int | None
    threshold: float
    grace_ms: float
    cf_ms: float
    train_minutes: dict[str, dict[float, float]]
    test_minutes: dict[str, dict[float, float]]
    wall_s: float | None = None


class ExperimentResult(_Model):
    """All lines of one experiment table with their provenance."""

    schema_version: int = RESULT_SCHEMA_VERSION
    experiment: str
    paper_table: str
    provenance: Provenance
    variants: list[VariantResult]


def _thresholds_key(threshold: float) -> str:
    return f"{threshold:g}"


def metrics_from_reports(events: DetectionReport, free: DetectionReport | None) -> Metrics:
    """Return table metrics: DF, DD and per-sample quality from `events`, FPn from `free`.

    As in reference/003 §III, DD/DF come from the collision recordings and FPn from the
    free-motion recordings; ``free`` None (no free-motion recording) leaves FPn empty.
    """
    dd = events.detection_delay_ms
    return Metrics(
        events=events.events, missed=events.missed, dd_mean_ms=dd.mean, dd_p95_ms=dd.p95,
        false_positives=free.false_positives if free else 0,
        free_motion_hours=free.free_motion_hours if free else 0.0,
        fpn_per_hour=free.fpn_per_hour if free else None,
        fpn_per_hour_upper95=free.fpn_per_hour_upper95 if free else None,
        precision={_thresholds_key(m.threshold): m.precision for m in events.per_sample},
        recall={_thresholds_key(m.threshold): m.recall for m in events.per_sample},
        f1={_thresholds_key(m.threshold): m.f1 for m in events.per_sample},
        roc_auc=events.roc_auc,
    )


class Spread(_Model):
    """Mean, minimum and maximum of a value over seeds (None where no seed has a value)."""

    mean: float | None
    low: float | None
    high: float | None
    n: int


def spread(values: Sequence[float | None]) -> Spread:
    """Return mean / min / max over the finite values (seeds without a value are left out)."""
    finite = [float(v) for v in values if v is not None and math.isfinite(v)]
    if not finite:
        return Spread(mean=None, low=None, high=None, n=0)
    return Spread(mean=sum(finite) / len(finite), low=min(finite), high=max(finite), n=len(finite))
