"""Fine-tuning a baseline on one target unit (reference/003 §IV): the data mixture and its training.

`finetune_network` trains a copy of the baseline's network on a mixture (target free motion labelled
0 plus source collision windows labelled 1 at the collision ratio) with the baseline's scaler kept,
all parameters trainable by default, or with the six joint modules frozen (weights and BatchNorm
statistics). Curves go to logs/metrics.csv; an optional probe is called after every epoch (the
per-epoch DF/DD/FPn of Fig. 9).
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from pathlib import Path
from typing import Any

import lightning.pytorch as pl
from torch import nn

from pipelines.models.neural import NeuralDetector
from pipelines.train.config import FINETUNE_DEFAULTS, TrainConfig, resolve_config
from pipelines.train.data import TensorBatches, WindowSet
from pipelines.train.fit import _load_best, _trainer, training_context, training_software
from pipelines.train.module import ClassifierModule

EpochProbe = Callable[[int, NeuralDetector], dict[str, Any]]


class FinetuneModule(ClassifierModule):
    """ClassifierModule that keeps `frozen` (e.g. the joint modules) in eval mode while training."""

    def __init__(self, network: nn.Module, config: TrainConfig, steps_per_epoch: int,
                 frozen: nn.Module | None = None) -> None:
        super().__init__(network, config, steps_per_epoch)
        self.frozen = frozen
        if frozen is not None:
            for p in frozen.parameters():
                p.requires_grad_(False)

    def on_train_epoch_start(self) -> None:
        """Freeze BatchNorm statistics of the frozen part (Lightning puts everything in train mode)."""
        if self.frozen is not None:
            self.frozen.eval()


class _ProbeCallback(pl.Callback):
    def __init__(self, probe: EpochProbe, detector: NeuralDetector) -> None:
        self.probe, self.detector = probe, detector
        self.rows: list[dict[str, Any]] = []

    def on_train_epoch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        was = pl_module.training
        self.rows.append({"epoch": trainer.current_epoch + 1, **self.probe(trainer.current_epoch + 1, self.detector)})
        pl_module.train(was)


def joint_modules(network: nn.Module) -> nn.Module | None:
    """Return the MNN's joint-module stack (what `freeze_modules` freezes), None for other networks."""
    return getattr(network, "modules_net", None)


def finetune_network(baseline: NeuralDetector, mixture: WindowSet, out_dir: str | Path, *, seed: int = 0,
                     freeze_modules: bool = False, probe: EpochProbe | None = None,
                     **options: Any) -> tuple[NeuralDetector, dict[str, Any]]:
    """Return (fine-tuned copy of `baseline`, summary) after training on `mixture` (scaled windows).

    `options` override FINETUNE_DEFAULTS (TrainConfig fields). The baseline itself is not modified.
    """
    if len(mixture) < 2:
        raise ValueError(f"a fine-tuning mixture needs at least 2 windows, got {len(mixture)}")
    detector = copy.deepcopy(baseline)
    config = resolve_config("fast", **{**FINETUNE_DEFAULTS, **options, "seed": seed})
    out = Path(out_dir)
    frozen = joint_modules(detector.network) if freeze_modules else None
    if freeze_modules and frozen is None:
        raise ValueError(f"freeze_modules applies to the MNN's joint modules; {detector.type_name} has none")
    with training_context(config):
        batches = TensorBatches(mixture, min(config.batch_size, len(mixture)), shuffle=True, seed=seed)
        module = FinetuneModule(detector.network, config, steps_per_epoch=len(batches), frozen=frozen)
        callback = _ProbeCallback(probe, detector) if probe else None
        trainer = _trainer(config, out, "train_loss", len(batches), validate=False,
                           callbacks=[callback] if callback else [])
        trainer.fit(module, train_dataloaders=batches)
        if not callback:  # with a probe, the curve is per epoch and the last epoch is what was probed
            _load_best(detector, trainer.checkpoint_callback.best_model_path)  # type: ignore[union-attr]
    detector.network.eval()
    summary = {"config": config.model_dump(mode="json"), "freeze_modules": freeze_modules,
               "epochs_run": trainer.current_epoch, "windows": len(mixture),
               "collision_windows": int(mixture.labels.sum()), "curves": "logs/metrics.csv",
               "epoch_probe": callback.rows if callback else [], "software": training_software()}
    detector.training_config = {"finetune": summary, "baseline": baseline.training_config}
    return detector, summary
