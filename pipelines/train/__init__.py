"""Training of the learned detectors with Lightning: data module, classifier module, entry points."""

from pipelines.train.config import PRESETS, TrainConfig, TrainConfigError, resolve_config
from pipelines.train.data import (
    TensorBatches,
    WindowDataModule,
    WindowSet,
    build_windows,
    covered_samples,
    fit_scaler,
    split_by_time,
)
from pipelines.train.fit import TRAIN_CONFIG_FILE, fit_neural, train_detector, training_context, training_software
from pipelines.train.module import ClassifierModule

__all__ = [
    "PRESETS",
    "TRAIN_CONFIG_FILE",
    "ClassifierModule",
    "TensorBatches",
    "TrainConfig",
    "TrainConfigError",
    "WindowDataModule",
    "WindowSet",
    "build_windows",
    "covered_samples",
    "fit_neural",
    "fit_scaler",
    "resolve_config",
    "split_by_time",
    "train_detector",
    "training_context",
    "training_software",
]
