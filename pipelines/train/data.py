"""Training data for the learned detectors: windows of labelled recordings as in-memory tensors.

Each recording is split by time: its first (1 − val_fraction) is for training, its last share for
validation (the split acts as a segment break: no window straddles it). Training and validation
windows sit on the per-segment 100 Hz grid (1 kHz decimated by 10, aligned to each segment's first
sample), labelled with the collision switch at the window's newest sample. The min–max scaler is
fitted on the raw samples the training windows cover. Batches are drawn by indexing whole tensors
with a seeded torch.Generator permutation: no Dataset, no per-sample Python.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import lightning.pytorch as pl
import numpy as np
import torch

from pipelines.data.recording import Recording
from pipelines.features import (
    N_STEPS,
    MinMaxScaler,
    feature_names,
    input_features,
    training_window_ends,
    window_spacing,
    window_span,
    windows_at,
)
from pipelines.train.config import TrainConfig, TrainConfigError


@dataclass
class WindowSet:
    """Scaled windows float32 [m, 6, 5F] and collision labels int64 [m] (1 = collision)."""

    windows: torch.Tensor
    labels: torch.Tensor

    def __len__(self) -> int:
        return len(self.labels)

    @property
    def collision_ratio(self) -> float:
        """Share of windows labelled collision (the paper's r_col; about 5 % in its training data)."""
        return float(self.labels.float().mean()) if len(self) else 0.0


def split_by_time(recording: Recording, val_fraction: float) -> tuple[Recording, Recording | None]:
    """Split a recording into its first (1 − val_fraction) and its last val_fraction (None if 0)."""
    if val_fraction <= 0:
        return recording, None
    cut = int(len(recording) * (1 - val_fraction))
    if cut < 2 or len(recording) - cut < 2:
        return recording, None
    return recording.slice(0, cut), recording.slice(cut, len(recording))


def _ends_and_features(recording: Recording, input_version: str) -> tuple[np.ndarray, np.ndarray, int]:
    spacing = window_spacing(recording.header.rate_hz)
    ends = training_window_ends(recording.segment_start, spacing)
    return ends, input_features(recording, input_version), spacing


def covered_samples(ends: np.ndarray, spacing: int, n: int) -> np.ndarray:
    """Return bool [n]: the samples that the windows ending at `ends` read (k, k − d, …, k − 4d)."""
    mask = np.zeros(n, dtype=bool)
    for back in range(0, window_span(spacing) + 1, spacing):
        mask[ends - back] = True
    return mask


def fit_scaler(recordings: Sequence[Recording], input_version: str, quantile: float = 0.0) -> MinMaxScaler:
    """Fit the min–max scaler on the raw samples covered by the training windows of `recordings`.

    `quantile` > 0 scales on those quantiles of the samples instead of their extremes.
    """
    parts = []
    for rec in recordings:
        ends, features, spacing = _ends_and_features(rec, input_version)
        parts.append(features[covered_samples(ends, spacing, len(rec))])
    samples = np.concatenate(parts) if parts else np.empty((0, 6, 0), dtype=np.float32)
    if len(samples) == 0:
        raise TrainConfigError("no training window has a full 40 ms history; recordings are too short")
    return MinMaxScaler.fit(input_version, samples, quantile)


def after_onset(collision: np.ndarray, samples: int) -> np.ndarray:
    """Return bool [n]: True on the first `samples` samples of every labelled collision run."""
    label = np.asarray(collision, dtype=bool)
    if samples <= 0 or not label.any():
        return np.zeros(label.shape, dtype=bool)
    onset = label & ~np.concatenate([[False], label[:-1]])
    index = np.arange(label.size)
    since = index - np.maximum.accumulate(np.where(onset, index, 0))
    return label & (since < samples)


def build_windows(recordings: Sequence[Recording], input_version: str, scaler: MinMaxScaler,
                  onset_ignore_ms: float = 0.0) -> WindowSet:
    """Return the scaled training-grid windows and labels of `recordings`, concatenated.

    Windows ending in the first `onset_ignore_ms` ms of a labelled collision are left out.
    """
    windows, labels = [], []
    for rec in recordings:
        ends, features, spacing = _ends_and_features(rec, input_version)
        if onset_ignore_ms > 0:
            skip = after_onset(rec.collision, int(round(onset_ignore_ms * 1e-3 * rec.header.rate_hz)))
            ends = ends[~skip[ends]]
        if len(ends):
            windows.append(windows_at(scaler.transform(features), ends, spacing))
            labels.append(np.asarray(rec.collision, dtype=bool)[ends])
    if not windows:
        width = N_STEPS * len(feature_names(input_version))
        return WindowSet(torch.empty(0, 6, width), torch.empty(0, dtype=torch.long))
    return WindowSet(torch.from_numpy(np.concatenate(windows)),
                     torch.from_numpy(np.concatenate(labels)).long())


class TensorBatches:
    """Iterable of (windows, labels) batches over in-memory tensors, shuffled by a seeded generator.

    Shuffled: each pass draws a fresh permutation and yields max(1, m // batch) full batches, each
    gathered with one `index_select` (the remainder, different each epoch, is skipped so BatchNorm
    never sees a batch of 1). Unshuffled: consecutive slices covering every window.
    """

    def __init__(self, data: WindowSet, batch_size: int, shuffle: bool, seed: int = 0) -> None:
        self.data, self.batch_size, self.shuffle = data, batch_size, shuffle
        self.generator = torch.Generator().manual_seed(seed)

    def __len__(self) -> int:
        m = len(self.data)
        if self.shuffle:
            return max(1, m // self.batch_size)
        return -(-m // self.batch_size)

    def __iter__(self) -> Iterator[tuple[torch.Tensor, torch.Tensor]]:
        if not self.shuffle:
            for start in range(0, len(self.data), self.batch_size):
                stop = start + self.batch_size
                yield self.data.windows[start:stop], self.data.labels[start:stop]
            return
        order = torch.randperm(len(self.data), generator=self.generator)
        for i in range(len(self)):
            idx = order[i * self.batch_size:(i + 1) * self.batch_size]
            yield self.data.windows.index_select(0, idx), self.data.labels.index_select(0, idx)


class WindowDataModule(pl.LightningDataModule):
    """Lightning data module over recordings: scaler, training and validation windows, batches.

    The scaler is fitted on the training split unless one is given (fine-tuning keeps the baseline's).
    """

    def __init__(self, recordings: Sequence[Recording], input_version: str, config: TrainConfig,
                 scaler: MinMaxScaler | None = None) -> None:
        super().__init__()
        if not recordings:
            raise TrainConfigError("no recordings to train on")
        self.config = config
        parts = [split_by_time(rec, config.val_fraction) for rec in recordings]
        train_parts = [p[0] for p in parts]
        val_parts = [p[1] for p in parts if p[1] is not None]
        self.scaler = scaler if scaler is not None else fit_scaler(train_parts, input_version,
                                                                    config.scaler_quantile)
        self.train_set = build_windows(train_parts, input_version, self.scaler, config.onset_ignore_ms)
        self.val_set = build_windows(val_parts, input_version, self.scaler)
        if len(self.train_set) < 2:
            raise TrainConfigError(f"only {len(self.train_set)} training window(s); need at least 2")
        if self.train_set.labels.max() == self.train_set.labels.min():
            raise TrainConfigError("training windows hold a single class; a classifier needs free motion "
                                   "(label 0) and collisions (label 1)")

    @property
    def has_validation(self) -> bool:
        """True when the validation split holds at least one window."""
        return len(self.val_set) > 0

    def train_dataloader(self) -> TensorBatches:
        """Shuffled full batches of training windows (seeded: same seed, same batch order)."""
        return TensorBatches(self.train_set, self.config.batch_size, shuffle=True, seed=self.config.seed)

    def val_dataloader(self) -> TensorBatches:
        """Consecutive large batches of validation windows."""
        return TensorBatches(self.val_set, self.config.val_batch_size, shuffle=False)
