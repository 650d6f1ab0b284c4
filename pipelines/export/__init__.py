"""Model artifact: single-file ONNX export with scaling inside the graph, parity checks, loader."""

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
    "export_onnx",
    "load_onnx_detector",
    "session_options",
]
