"""Training data for the learned detectors: windows of labelled recordings as in-memory tensors.

Each recording is split by time: its first (1 − val_fraction) is for training, its last share for
validation (the split acts as a segment break: no window straddles it). Training and validation
windows sit on the per-segment 100 Hz grid (1 kHz decimated by 10, aligned to each segment's first
sample), labelled with the collision switch at the window's newest sample. The min–max scaler is
fitted on the raw samples the training windows cover. Batches are drawn by indexing whole tensors
with a seeded torch.Generator permutation: no Dataset, no per-sample Python.
"""

from __future__ import annotations

import functools
import math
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
from pipelines.models.nn import WindowRows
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


def fit_scaler(recordings: Sequence[Recording], input_version: str) -> MinMaxScaler:
    """Fit the min–max scaler on the raw samples covered by the training windows of `recordings`."""
    parts = []
    for rec in recordings:
        ends, features, spacing = _ends_and_features(rec, input_version)
        parts.append(features[covered_samples(ends, spacing, len(rec))])
    samples = np.concatenate(parts) if parts else np.empty((0, 6, 0), dtype=np.float32)
    if len(samples) == 0:
        raise TrainConfigError("no training window has a full 40 ms history; recordings are too short")
    return MinMaxScaler.fit(input_version, samples)


def build_windows(recordings: Sequence[Recording], input_version: str, scaler: MinMaxScaler) -> WindowSet:
    """Return the scaled training-grid windows and labels of `recordings`, concatenated."""
    windows, labels = [], []
    for rec in recordings:
        ends, features, spacing = _ends_and_features(rec, input_version)
        if len(ends):
            windows.append(windows_at(scaler.transform(features), ends, spacing))
            labels.append(np.asarray(rec.collision, dtype=bool)[ends])
    if not windows:
        width = N_STEPS * len(feature_names(input_version))
        return WindowSet(torch.empty(0, 6, width), torch.empty(0, dtype=torch.long))
    return WindowSet(torch.from_numpy(np.concatenate(windows)),
                     torch.from_numpy(np.concatenate(labels)).long())


def _storage_users(tensor: torch.Tensor) -> int:
    """Return how many tensors (views included, wherever held: autograd graphs too) share `tensor`'s storage."""
    return torch._C._storage_Use_Count(tensor.untyped_storage()._cdata) - 1  # less the temporary storage object


@functools.cache
def storage_users_countable() -> bool:
    """Return whether torch reports storage users as `_GatherBuffers` needs (a private torch API:
    checked once on a probe tensor; without it every batch is gathered into a fresh tensor)."""
    if not hasattr(torch._C, "_storage_Use_Count"):
        return False
    probe = torch.empty(4)
    alone = _storage_users(probe)
    view = probe.view(2, 2)
    held = _storage_users(probe)
    del view
    return alone == 1 and held == 2 and _storage_users(probe) == 1


class _GatherBuffers:
    """Output tensors of the shuffled batches' gather, each reused once nothing else shares it.

    A fresh tensor of some MB can cost a page fault per 4 KiB on first touch, whenever glibc maps
    it anew: in one process at batch 8192 on 2 threads, that made the gather 3.0 instead of 1.0 ms. A
    buffer is reused only when no other tensor shares its storage: no batch handed out from it, nor
    any view of one, is alive anywhere (the caller, Lightning's prefetched batch, an autograd
    graph). Otherwise the batch goes into a fresh tensor, kept for later while there are fewer
    than `keep`.
    """

    def __init__(self, rows: int, width: int, keep: int = 3) -> None:
        self.rows, self.width, self.keep = rows, width, keep
        self.pool: list[torch.Tensor] = []
        self.reuse = storage_users_countable()

    def take(self) -> torch.Tensor:
        """Return a [rows, width] float32 tensor that nothing else holds (contents undefined)."""
        if not self.reuse:
            return torch.empty(self.rows, self.width)
        for buffer in self.pool:
            if _storage_users(buffer) == 1:
                return buffer
        buffer = torch.empty(self.rows, self.width)
        if len(self.pool) < self.keep:
            self.pool.append(buffer)
        return buffer


class TensorBatches:
    """Iterable of (windows, labels) batches over in-memory tensors, shuffled by a seeded generator.

    Shuffled: each pass draws a fresh permutation and yields max(1, m // batch) full batches (the
    remainder, different each epoch, is skipped so BatchNorm never sees a batch of 1), gathered into
    reused buffers (`_GatherBuffers`: a batch is never overwritten while anything holds it), or with
    `rows`, as `WindowRows` (not gathered: for networks that read them in place, `takes_window_rows`;
    `windows()` gathers into the same buffers). Unshuffled: consecutive slices covering every window.
    """

    def __init__(self, data: WindowSet, batch_size: int, shuffle: bool, seed: int = 0, rows: bool = False) -> None:
        self.data, self.batch_size, self.shuffle, self.rows = data, batch_size, shuffle, rows
        self.generator = torch.Generator().manual_seed(seed)
        self._buffers = _GatherBuffers(min(batch_size, len(data)), math.prod(data.windows.shape[1:]))

    def __len__(self) -> int:
        m = len(self.data)
        if self.shuffle:
            return max(1, m // self.batch_size)
        return -(-m // self.batch_size)

    def __iter__(self) -> Iterator[tuple[torch.Tensor | WindowRows, torch.Tensor]]:
        if not self.shuffle:
            for start in range(0, len(self.data), self.batch_size):
                stop = start + self.batch_size
                yield self.data.windows[start:stop], self.data.labels[start:stop]
            return
        order = torch.randperm(len(self.data), generator=self.generator)
        for i in range(len(self)):
            idx = order[i * self.batch_size:(i + 1) * self.batch_size]
            batch = WindowRows(self.data.windows, idx, self._buffers.take)
            yield batch if self.rows else batch.windows(), self.data.labels.index_select(0, idx)


class WindowDataModule(pl.LightningDataModule):
    """Lightning data module over recordings: scaler, training and validation windows, batches.

    The scaler is fitted on the training split unless one is given (fine-tuning keeps the baseline's).
    With `window_rows` the training batches come as `WindowRows` (see `TensorBatches`).
    """

    def __init__(self, recordings: Sequence[Recording], input_version: str, config: TrainConfig,
                 scaler: MinMaxScaler | None = None, window_rows: bool = False) -> None:
        super().__init__()
        if not recordings:
            raise TrainConfigError("no recordings to train on")
        self.config, self.window_rows = config, window_rows
        parts = [split_by_time(rec, config.val_fraction) for rec in recordings]
        train_parts = [p[0] for p in parts]
        val_parts = [p[1] for p in parts if p[1] is not None]
        self.scaler = scaler if scaler is not None else fit_scaler(train_parts, input_version)
        self.train_set = build_windows(train_parts, input_version, self.scaler)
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
        return TensorBatches(self.train_set, self.config.batch_size, shuffle=True, seed=self.config.seed,
                             rows=self.window_rows)

    def val_dataloader(self) -> TensorBatches:
        """Consecutive large batches of validation windows."""
        return TensorBatches(self.val_set, self.config.val_batch_size, shuffle=False)
