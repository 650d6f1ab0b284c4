"""Network inputs: input versions Ver1–Ver4, 5-step 10 ms windows, min–max scaling (DESIGN §3.2)."""

from pipelines.features.inputs import (
    DEFAULT_INPUT_VERSION,
    FEATURE_UNITS,
    INPUT_VERSIONS,
    FeatureError,
    feature_names,
    input_features,
    input_features_block,
    n_features,
)
from pipelines.features.scaler import SCALER_FORMAT, MinMaxScaler
from pipelines.features.windows import (
    N_STEPS,
    STEP_S,
    all_windows,
    decimation_mask,
    samples_since_segment_start,
    training_window_ends,
    valid_window_mask,
    window_chunks,
    window_spacing,
    window_span,
    window_view,
    windows_at,
    windows_feature_major,
)

__all__ = [
    "DEFAULT_INPUT_VERSION",
    "FEATURE_UNITS",
    "INPUT_VERSIONS",
    "N_STEPS",
    "SCALER_FORMAT",
    "STEP_S",
    "FeatureError",
    "MinMaxScaler",
    "all_windows",
    "decimation_mask",
    "feature_names",
    "input_features",
    "input_features_block",
    "n_features",
    "samples_since_segment_start",
    "training_window_ends",
    "valid_window_mask",
    "window_chunks",
    "window_spacing",
    "window_span",
    "window_view",
    "windows_at",
    "windows_feature_major",
]
