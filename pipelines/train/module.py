"""The LightningModule that trains a collision classifier (MNN, FC or 1D-CNN) on windows.

Loss: cross-entropy over the 2 logits (identical to the paper's BCE on p(collision) = softmax[:, 1]).
Optimizer: Adam (the paper's β1 0.9, β2 0.999, ε 1e-8), constant or per-step cosine learning rate.
Logged per epoch: train_loss (mean over the epoch's windows), val_loss and, at p > 0.5,
val_precision / val_recall / val_f1.
"""

from __future__ import annotations

from typing import Any

import lightning.pytorch as pl
import torch
import torch.nn.functional as F
from torch import nn

from pipelines.train.config import TrainConfig


class ClassifierModule(pl.LightningModule):
    """Trains `network` (windows [batch, 6, 5F] → logits [batch, 2]) with Adam on cross-entropy."""

    def __init__(self, network: nn.Module, config: TrainConfig, steps_per_epoch: int) -> None:
        super().__init__()
        self.network = network
        self.config = config
        self.steps_per_epoch = steps_per_epoch
        self._counts = torch.zeros(3)  # true positives, false positives, false negatives at p > 0.5
        self._train_sum = torch.zeros(2)  # Σ batch loss × windows, Σ windows (logged once per epoch)

    def forward(self, windows: torch.Tensor) -> torch.Tensor:
        """Return logits [batch, 2]."""
        return self.network(windows)

    def training_step(self, batch: tuple[torch.Tensor, torch.Tensor], batch_idx: int) -> torch.Tensor:
        """One Adam step on a batch: cross-entropy of the logits against the collision labels."""
        windows, labels = batch
        loss = F.cross_entropy(self.network(windows), labels)
        with torch.no_grad():  # accumulated here: Lightning's per-step logging costs ~0.5 ms a step
            self._train_sum.add_(torch.stack([loss.detach() * len(labels), torch.tensor(float(len(labels)))]))
        return loss

    def on_train_epoch_end(self) -> None:
        """Log the epoch's mean training loss (weighted by windows per batch)."""
        total, count = self._train_sum.tolist()
        if count:
            self.log("train_loss", total / count)
        self._train_sum.zero_()

    def validation_step(self, batch: tuple[torch.Tensor, torch.Tensor], batch_idx: int) -> None:
        """Accumulate validation loss and the per-sample confusion counts at p > 0.5."""
        windows, labels = batch
        logits = self.network(windows)
        self.log("val_loss", F.cross_entropy(logits, labels), on_step=False, on_epoch=True,
                 batch_size=len(labels))
        alarm = logits[:, 1] > logits[:, 0]
        hit = labels.bool()
        self._counts += torch.stack([(alarm & hit).sum(), (alarm & ~hit).sum(), (~alarm & hit).sum()]).float()

    def on_validation_epoch_end(self) -> None:
        """Log precision, recall and F1 at p > 0.5 over the whole validation split."""
        tp, fp, fn = self._counts.tolist()
        precision = tp / (tp + fp) if tp + fp else 0.0
        recall = tp / (tp + fn) if tp + fn else 0.0
        f1 = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
        self.log_dict({"val_precision": precision, "val_recall": recall, "val_f1": f1})
        self._counts.zero_()

    def configure_optimizers(self) -> Any:
        """Adam, with a per-step cosine decay to min_lr_ratio × lr when the schedule is 'cosine'."""
        cfg = self.config
        optimizer = torch.optim.Adam(self.network.parameters(), lr=cfg.lr, betas=cfg.betas, eps=cfg.adam_eps,
                                     weight_decay=cfg.weight_decay, fused=True)
        if cfg.schedule == "constant":
            return optimizer
        total = max(1, cfg.max_epochs * self.steps_per_epoch)
        scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=total,
                                                               eta_min=cfg.lr * cfg.min_lr_ratio)
        return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "interval": "step"}}
