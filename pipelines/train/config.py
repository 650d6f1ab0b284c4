"""Training hyper-parameters of the learned detectors, as one typed, fully resolved config.

Two presets: 'fast' (the default: batch 512, Adam lr 1e-3 with a per-step cosine decay to 1 % over
40 epochs) and 'paper' (reference/003 §II-E: batch 1000, Adam lr 1e-5 constant, 500 epochs). Any
field can be overridden; the resolved config is written beside every trained model.

By default the last 15 % of each recording is held out to pick the best epoch (val_fraction 0.15),
which keeps the twin's committed baselines and experiments reproducible. `fleet train` trains on
every window instead (val_fraction 0, as the paper does; the best checkpoint is then the lowest
training loss): holding the share back cost detection on the real M0609 at equal false alarms
(docs/real.md: ROC-AUC 0.928–0.935 against 0.939–0.942 over three seeds, more misses at 100 FPn/h).
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from pipelines.typed_files import first_error

PRESETS: dict[str, dict[str, Any]] = {
    "fast": {"batch_size": 512, "lr": 1e-3, "max_epochs": 40, "schedule": "cosine"},
    "paper": {"batch_size": 1000, "lr": 1e-5, "max_epochs": 500, "schedule": "constant"},
}


class TrainConfigError(ValueError):
    """Training options that are unknown or out of range."""


class TrainConfig(BaseModel):
    """How a classifier is trained (Adam on cross-entropy over the 2 logits = BCE on p(collision))."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    preset: Literal["fast", "paper"] = "fast"
    batch_size: int = Field(default=512, ge=2)
    lr: float = Field(default=1e-3, gt=0)
    max_epochs: int = Field(default=40, ge=1)
    schedule: Literal["cosine", "constant"] = "cosine"
    min_lr_ratio: float = Field(default=0.01, ge=0, le=1, description="cosine floor as a fraction of lr")
    betas: tuple[float, float] = (0.9, 0.999)
    adam_eps: float = Field(default=1e-8, gt=0)
    weight_decay: float = Field(default=0.0, ge=0)
    val_fraction: float = Field(default=0.15, ge=0, lt=1, description="last share of each recording, by time, "
                                "held out to pick the best epoch (0: train on all, as the paper does)")
    val_batch_size: int = Field(default=65536, ge=1)
    onset_ignore_ms: float = Field(default=0.0, ge=0, description="leave out training windows ending this long "
                                   "after a labelled onset (a hand switch rises before the torque responds)")
    scaler_quantile: float = Field(default=0.0, ge=0, lt=0.5, description="fit the [-1, 1] scaling on the q and "
                                   "1 - q quantiles of the training samples instead of their min and max")
    seed: int = 0
    num_threads: int | None = Field(default=None, ge=1, description="torch threads; None keeps the current")
    deterministic: bool = True


def resolve_config(preset: str = "fast", **overrides: Any) -> TrainConfig:
    """Return the TrainConfig of `preset` with `overrides` applied; None-valued overrides are ignored."""
    if preset not in PRESETS:
        raise TrainConfigError(f"unknown training preset {preset!r}; known: {sorted(PRESETS)}")
    values = {**PRESETS[preset], **{k: v for k, v in overrides.items() if v is not None}, "preset": preset}
    try:
        return TrainConfig(**values)
    except ValidationError as exc:
        where, msg = first_error(exc, "config")
        raise TrainConfigError(f"invalid training option {where}: {msg}") from None


#: Fine-tuning defaults (the job's): 40 epochs of batch 2048 on 2 threads, Adam 1.6e-3 with cosine decay.
#: The first schedule (20 epochs at 8e-4: the paper's five times smaller fine-tuning rate, lr 2e-4 at
#: batch 512, scaled by 4 for batch 2048; docs/experiments/finetune-schedule.md) left the twin's long
#: pushes detected too late on 1 new unit in 5; twice the steps at twice the rate, with the line search
#: starting at 10 %, raised the first-pass yield on the same units (docs/experiments/yield.md).
FINETUNE_DEFAULTS: dict[str, Any] = {"lr": 1.6e-3, "max_epochs": 40, "batch_size": 2048, "schedule": "cosine",
                                     "val_fraction": 0.0, "num_threads": 2}
