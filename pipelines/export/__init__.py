"""Model artifact: single-file ONNX export with scaling inside the graph, parity checks, loader."""

from pipelines.export.detector_export import export_detector, scaling_affine, score_recording_onnx
from pipelines.export.onnx_artifact import (
    INPUT_NAME,
    OUTPUT_NAME,
    REQUIRED_METADATA,
    OnnxArtifactError,
    OnnxDetector,
    ScoringGraph,
    check_parity,
    export_onnx,
    load_onnx_detector,
    session_options,
)

__all__ = [
    "INPUT_NAME",
    "OUTPUT_NAME",
    "REQUIRED_METADATA",
    "OnnxArtifactError",
    "OnnxDetector",
    "ScoringGraph",
    "check_parity",
    "export_detector",
    "export_onnx",
    "load_onnx_detector",
    "scaling_affine",
    "score_recording_onnx",
    "session_options",
]
