"""What the transfer experiments produce (reference/003 §V): typed, JSON-serializable, re-renderable.

One `TransferResult` holds up to four parts — Table VI (direct transfer, one vs two source units),
Fig. 9 (free-motion-only vs data-mixture fine-tuning over epochs), Fig. 10 (the collision-ratio
sweep) and Table VII (transferred vs specific-robot model) — each with the provenance of the command
that made it, so a part can be regenerated alone and the document re-rendered from the JSON.
"""

from __future__ import annotations

from typing import Any, Final, Literal

from pydantic import BaseModel, ConfigDict, Field

from pipelines.experiments.results import Metrics

__all__ = ["BaselineRun", "CurvePoint", "Evaluated", "Fig9Result", "Fig10Result", "FinetuneRun", "JobRun",
           "SpecificRun", "Table6Result", "Table7Result", "TransferProvenance", "TransferResult"]

TRANSFER_SCHEMA_VERSION: Final = 1


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid")


class Evaluated(_Model):
    """One model on one unit's test set at one threshold: totals and per tool, without and with CF."""

    unit: str
    threshold: float
    raw: Metrics
    cf: Metrics
    raw_per_tool: dict[float, Metrics]
    cf_per_tool: dict[float, Metrics]


class TransferProvenance(_Model):
    """How a part was made: command, commit, data, twin, seeds and the training / evaluation settings."""

    command: str
    commit: str
    generated_utc: str
    wall_s: float | None = None
    data: str
    target_train: str | None
    twin_config_sha256: str
    fleet_seed: int
    scale: float
    sources: list[str]
    target: str
    seeds: list[int]
    baseline: str
    baseline_epochs: int
    finetune_epochs: int
    finetune_lr: float
    finetune_batch: int = 512
    threshold: float
    grace_ms: float
    cf_ms: float
    minutes: dict[str, dict[str, dict[str, float]]] = Field(description="serial -> split -> scenario -> min")
    spread: dict[str, Any] = Field(description="the twin's unit-to-unit spread parameters")
    units: list[dict[str, Any]] = Field(description="each unit's drawn parameters (friction, masses …)")


class BaselineRun(_Model):
    """A baseline trained on source data, applied directly (no fine-tuning) to every unit's test set."""

    label: str
    training: str
    train_minutes: float | None
    seed: int
    model: str
    evaluations: list[Evaluated]


class Table6Result(_Model):
    """Table VI: direct transfer of baselines from one source unit vs two (equal total data)."""

    provenance: TransferProvenance
    baselines: list[BaselineRun]


class CurvePoint(_Model):
    """The target-test metrics after `epoch` fine-tuning epochs (0 = the baseline before fine-tuning)."""

    epoch: int = Field(ge=0)
    evaluated: Evaluated


class FinetuneRun(_Model):
    """One fine-tuning of the baseline on the target's whole upload, probed on the target test set."""

    label: str
    collision_ratio: float
    seed: int
    epochs: int
    lr: float
    target_windows: int
    collision_windows: int
    upload_minutes: float
    model: str
    points: list[CurvePoint]

    @property
    def final(self) -> Evaluated:
        """Return the evaluation after the last fine-tuning epoch."""
        return self.points[-1].evaluated


class Fig9Result(_Model):
    """Fig. 9: free-motion-only fine-tuning vs the data mixture, target test metrics per epoch."""

    provenance: TransferProvenance
    runs: list[FinetuneRun]


class Fig10Result(_Model):
    """Fig. 10: fine-tuning at collision ratios 10 % … 0.3125 %, and the baseline before fine-tuning."""

    provenance: TransferProvenance
    baseline: Evaluated
    runs: list[FinetuneRun]


class JobRun(_Model):
    """One `run_finetune_job` (the production path) and its model on the target's own test set."""

    label: str
    requested_ratio: float | Literal["auto"]
    collision_ratio: float
    calibrate_threshold: bool
    threshold: float
    accepted: bool
    failed_checks: list[str]
    tries: list[dict[str, Any]]
    split_minutes: dict[str, float]
    seed: int
    out: str
    fixed: Evaluated = Field(description="at the fixed threshold 0.99")
    calibrated: Evaluated | None = Field(None, description="at the unit's calibrated threshold")


class SpecificRun(_Model):
    """The specific-robot-trained model: trained on the target's own training data (only the twin has it)."""

    seed: int
    train_minutes: float
    model: str
    evaluated: Evaluated


class Table7Result(_Model):
    """Table VII: the transferred model vs the specific-robot model on the target's test set."""

    provenance: TransferProvenance
    direct: Evaluated
    specific: list[SpecificRun]
    whole_upload: list[FinetuneRun]
    jobs: list[JobRun]


class TransferResult(_Model):
    """Every transfer part that has been run (absent parts are None)."""

    schema_version: Literal[1] = TRANSFER_SCHEMA_VERSION
    table6: Table6Result | None = None
    fig9: Fig9Result | None = None
    fig10: Fig10Result | None = None
    table7: Table7Result | None = None
