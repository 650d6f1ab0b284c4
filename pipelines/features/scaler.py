"""Min–max scaling of network inputs to [−1, 1] with the training set's extremes (reference/003 §II-D).

One (minimum, maximum) pair per joint × feature, shared by the 5 time steps of a window: a step is
the same signal 10 ms earlier, so it gets the same scale (and the exported graph needs only one
affine per joint and feature). x_scaled = 2 (x − min) / (max − min) − 1, computed in float64 and
returned as float32, so training data land exactly inside [−1, 1]. Equivalently x_scaled =
(x − center) / half_range, the affine an exported graph applies. A feature that is constant on the
training data (max = min) gets half_range 1: it maps to x − min, its training value to 0 (no division
by zero). Values outside the training range are not clipped.
The scaler travels with the model as JSON (`to_json` / `from_json`, `save` / `load`).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from pipelines.atomic import write_json_atomic
from pipelines.features.inputs import FeatureError, feature_names

SCALER_FORMAT = 1


class MinMaxScaler:
    """Per joint × feature min–max scaler to [−1, 1]; `minimum`/`maximum` are float32 [6, F]."""

    def __init__(self, input_version: str, minimum: np.ndarray, maximum: np.ndarray) -> None:
        names = feature_names(input_version)
        minimum = np.asarray(minimum, dtype=np.float32)
        maximum = np.asarray(maximum, dtype=np.float32)
        if minimum.shape != maximum.shape or minimum.ndim != 2 or minimum.shape[1] != len(names):
            raise FeatureError(f"scaler for {input_version} needs minimum/maximum of shape [joints, "
                               f"{len(names)}], got {minimum.shape} and {maximum.shape}")
        if not (np.all(np.isfinite(minimum)) and np.all(np.isfinite(maximum))):
            raise FeatureError("scaler extremes must be finite")
        if np.any(maximum < minimum):
            raise FeatureError("scaler maximum below minimum")
        self.input_version = input_version.lower()
        self.minimum = minimum
        self.maximum = maximum

    @classmethod
    def fit(cls, input_version: str, samples: np.ndarray, quantile: float = 0.0) -> MinMaxScaler:
        """Fit on training samples [m, 6, F] (raw features of every sample the training windows use).

        `quantile` q > 0 maps the q and 1 − q quantiles (not the extremes) to ∓1, so a few outliers of
        real signals do not squeeze the bulk of the data into a small part of the range.
        """
        samples = np.asarray(samples)
        if samples.ndim != 3 or len(samples) == 0:
            raise FeatureError(f"cannot fit a scaler on samples of shape {samples.shape}; need [m ≥ 1, 6, F]")
        if not np.all(np.isfinite(samples)):
            raise FeatureError("training features contain NaN/inf")
        if not 0.0 <= quantile < 0.5:
            raise FeatureError(f"scaler quantile must lie in [0, 0.5), got {quantile}")
        if quantile > 0:
            low, high = np.quantile(samples, [quantile, 1.0 - quantile], axis=0)
            return cls(input_version, low, high)
        return cls(input_version, samples.min(axis=0), samples.max(axis=0))

    @property
    def center(self) -> np.ndarray:
        """Midpoint of the training range per joint × feature, float64 [6, F] (unit of the feature)."""
        return (self.minimum.astype(np.float64) + self.maximum.astype(np.float64)) / 2

    @property
    def half_range(self) -> np.ndarray:
        """Half the training range per joint × feature, float64 [6, F]; 1 where the feature is constant."""
        half = (self.maximum.astype(np.float64) - self.minimum.astype(np.float64)) / 2
        return np.where(half > 0, half, 1.0)

    def transform(self, features: np.ndarray) -> np.ndarray:
        """Scale raw per-sample features [..., 6, F] to float32 in [−1, 1] on the training range."""
        features = np.asarray(features)
        if features.shape[-2:] != self.minimum.shape:
            raise FeatureError(f"features of shape {features.shape} do not match the scaler's "
                               f"[…, {self.minimum.shape[0]}, {self.minimum.shape[1]}]")
        low = self.minimum.astype(np.float64)
        span = self.maximum.astype(np.float64) - low
        constant = span <= 0
        scaled = (features - low) / np.where(constant, 1.0, span) * 2.0 - 1.0
        if constant.any():  # constant on training data: the training value maps to 0
            scaled = np.where(constant, features - low, scaled)
        return scaled.astype(np.float32)

    def transform_windows(self, windows: np.ndarray) -> np.ndarray:
        """Scale windows [m, 6, steps × F] (layout step·F + feature) with the per joint × feature range."""
        m, joints, width = windows.shape
        f = self.minimum.shape[1]
        if width % f:
            raise FeatureError(f"window width {width} is not a multiple of F={f}")
        return self.transform(windows.reshape(m, joints, width // f, f).transpose(0, 2, 1, 3)) \
            .transpose(0, 2, 1, 3).reshape(m, joints, width)

    def inverse_transform(self, scaled: np.ndarray) -> np.ndarray:
        """Map scaled features [..., 6, F] back to raw units (float64)."""
        low = self.minimum.astype(np.float64)
        span = self.maximum.astype(np.float64) - low
        constant = span <= 0
        raw = (np.asarray(scaled, dtype=np.float64) + 1.0) / 2.0 * np.where(constant, 1.0, span) + low
        return np.where(constant, np.asarray(scaled, dtype=np.float64) + low, raw)

    def to_json(self) -> dict[str, Any]:
        """Return the scaler as plain JSON (exact: float32 values survive the round trip)."""
        return {"format": SCALER_FORMAT, "kind": "minmax_per_joint_feature", "range": [-1.0, 1.0],
                "input_version": self.input_version, "features": list(feature_names(self.input_version)),
                "minimum": self.minimum.astype(float).tolist(),
                "maximum": self.maximum.astype(float).tolist()}

    @classmethod
    def from_json(cls, payload: dict[str, Any]) -> MinMaxScaler:
        """Rebuild a scaler from `to_json` output; refuse unknown formats."""
        if payload.get("format") != SCALER_FORMAT:
            raise FeatureError(f"unknown scaler format {payload.get('format')!r}; "
                               f"this build reads {SCALER_FORMAT}")
        try:
            return cls(payload["input_version"], np.array(payload["minimum"]), np.array(payload["maximum"]))
        except KeyError as exc:
            raise FeatureError(f"scaler JSON lacks {exc}") from None

    def save(self, path: str | Path) -> Path:
        """Write the scaler JSON atomically (temp file, fsync, rename)."""
        return write_json_atomic(path, self.to_json(), sort_keys=False)

    @classmethod
    def load(cls, path: str | Path) -> MinMaxScaler:
        """Read a scaler written by `save`."""
        path = Path(path)
        if not path.is_file():
            raise FeatureError(f"{path}: no scaler file")
        try:
            payload = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise FeatureError(f"{path}: scaler is not valid JSON ({exc})") from None
        return cls.from_json(payload)
