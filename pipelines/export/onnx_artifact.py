"""The model artifact: a single-file ONNX graph, raw feature window in, collision probability out.

The graph holds the min–max scaling (x · scale + offset, so raw windows go in), the network with its
joint modules as one batched operation, and the softmax; `metadata_props` say what the file is
(model version, threshold, CF, input layout, feature version, training data hashes). Every export is
checked for parity against torch on a few thousand windows before it becomes visible, and the loader
refuses a file whose input shape or metadata does not match the contract.
"""

from __future__ import annotations

import contextlib
import io
import json
import logging
import os
import tempfile
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import torch
from torch import nn

ARTIFACT_SCHEMA_VERSION = "1"
INPUT_NAME = "window"
OUTPUT_NAME = "collision_probability"
#: metadata_props every artifact carries; the loader refuses a file missing any of them.
REQUIRED_METADATA = ("cobot_fleet.artifact_schema", "model_version", "threshold", "cf_ms", "input_layout",
                     "feature_version", "window_shape", "training_data_sha256", "detector")
PARITY_TOLERANCE = 1e-5


class OnnxArtifactError(ValueError):
    """An ONNX file that is not a valid Cobot Fleet model artifact, or an export that failed parity."""


class ScoringGraph(nn.Module):
    """Raw window [B, 6, W] → scaled → network logits [B, 2] → P(collision) [B]."""

    def __init__(self, network: nn.Module, scale: np.ndarray, offset: np.ndarray) -> None:
        super().__init__()
        self.network = network
        self.register_buffer("scale", torch.as_tensor(np.asarray(scale, dtype=np.float32)))
        self.register_buffer("offset", torch.as_tensor(np.asarray(offset, dtype=np.float32)))

    def forward(self, window: torch.Tensor) -> torch.Tensor:
        """Return the collision probability of each raw window."""
        logits = self.network(window * self.scale + self.offset)
        return torch.softmax(logits, dim=-1)[:, 1]


def export_onnx(graph: ScoringGraph, metadata: Mapping[str, str], path: str | Path,
                parity_windows: np.ndarray) -> Path:
    """Export `graph` to a single-file ONNX at `path`, check torch parity, then publish atomically.

    `parity_windows` are raw windows [N, 6, W] (a few thousand, from real data); the export is refused
    when max |p_onnx − p_torch| > 1e-5 on them. Metadata values must be strings.
    """
    graph = graph.eval()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    model = _to_onnx(graph, np.asarray(parity_windows, dtype=np.float32)[:2])
    _set_metadata(model, {**metadata, "cobot_fleet.artifact_schema": ARTIFACT_SCHEMA_VERSION,
                          "window_shape": json.dumps(list(parity_windows.shape[1:]))})
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        onnx.save_model(model, tmp, save_as_external_data=False)
        check_parity(graph, Path(tmp), parity_windows)
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        Path(tmp).unlink(missing_ok=True)
    return path


def _to_onnx(graph: ScoringGraph, example: np.ndarray) -> onnx.ModelProto:
    batch = torch.export.Dim("batch", min=1)
    logging.getLogger("torch.onnx").setLevel(logging.ERROR)
    quiet = contextlib.redirect_stdout(io.StringIO())
    with warnings.catch_warnings(), torch.inference_mode(False), quiet:
        warnings.simplefilter("ignore")
        program = torch.onnx.export(graph, (torch.from_numpy(example),), dynamo=True, verbose=False,
                                    input_names=[INPUT_NAME], output_names=[OUTPUT_NAME],
                                    dynamic_shapes={"window": {0: batch}}, optimize=True)
    if program is None:
        raise OnnxArtifactError("torch.onnx.export returned no program")
    model = program.model_proto
    onnx.checker.check_model(model)
    return model


def _set_metadata(model: onnx.ModelProto, metadata: Mapping[str, str]) -> None:
    del model.metadata_props[:]
    for key in sorted(metadata):
        value = metadata[key]
        if not isinstance(value, str):
            raise OnnxArtifactError(f"metadata {key!r} must be a string, got {type(value).__name__}")
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value


def session_options(threads: int = 1) -> ort.SessionOptions:
    """Return onnxruntime options for low-latency scoring on a unit: sequential, `threads` threads."""
    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    options.log_severity_level = 3
    return options


def check_parity(graph: ScoringGraph, onnx_path: Path, windows: np.ndarray, batch: int = 4096) -> float:
    """Return max |p_onnx − p_torch| over `windows`; raise OnnxArtifactError above 1e-5."""
    session = ort.InferenceSession(str(onnx_path), session_options(), providers=["CPUExecutionProvider"])
    worst = 0.0
    with torch.inference_mode():
        for start in range(0, len(windows), batch):
            chunk = np.ascontiguousarray(windows[start:start + batch], dtype=np.float32)
            p_torch = graph(torch.from_numpy(chunk)).numpy()
            p_onnx = session.run([OUTPUT_NAME], {INPUT_NAME: chunk})[0]
            worst = max(worst, float(np.max(np.abs(p_onnx - p_torch))))
    if not worst <= PARITY_TOLERANCE:
        raise OnnxArtifactError(f"ONNX export differs from torch by {worst:.3g} (> {PARITY_TOLERANCE:g}) "
                                f"on {len(windows)} windows; not exported")
    return worst


@dataclass
class OnnxDetector:
    """An exported artifact loaded with onnxruntime: scores raw windows [N, 6, W] into probabilities."""

    path: Path
    metadata: dict[str, str]
    window_shape: tuple[int, int]
    session: ort.InferenceSession

    @property
    def threshold(self) -> float:
        """The alarm threshold the model was accepted with."""
        return float(self.metadata["threshold"])

    @property
    def cf_ms(self) -> float:
        """The continuous filter t_c in ms the model was accepted with."""
        return float(self.metadata["cf_ms"])

    @property
    def feature_version(self) -> str:
        """The input version (ver1..ver4) the windows must be built with."""
        return self.metadata["feature_version"]

    def score_windows(self, windows: np.ndarray, batch: int = 65536) -> np.ndarray:
        """Return P(collision) [N] float32 for raw windows [N, 6, W]."""
        windows = np.asarray(windows, dtype=np.float32)
        if windows.ndim != 3 or tuple(windows.shape[1:]) != self.window_shape:
            raise OnnxArtifactError(f"{self.path.name}: windows must be [N, {self.window_shape[0]}, "
                                    f"{self.window_shape[1]}], got {list(windows.shape)}")
        out = np.empty(len(windows), dtype=np.float32)
        for start in range(0, len(windows), batch):
            chunk = np.ascontiguousarray(windows[start:start + batch])
            out[start:start + len(chunk)] = self.session.run([OUTPUT_NAME], {INPUT_NAME: chunk})[0]
        return out


def load_onnx_detector(path: str | Path, threads: int = 1) -> OnnxDetector:
    """Load and check an artifact: required metadata present, input [batch, 6, W] as its metadata says."""
    path = Path(path)
    try:
        model = onnx.load(str(path), load_external_data=False)
    except (OSError, onnx.onnx_cpp2py_export.checker.ValidationError, ValueError) as exc:
        raise OnnxArtifactError(f"{path}: not a readable ONNX file ({exc})") from exc
    except Exception as exc:  # protobuf DecodeError has no stable import path
        raise OnnxArtifactError(f"{path}: not a readable ONNX file ({type(exc).__name__}: {exc})") from exc
    metadata = {p.key: p.value for p in model.metadata_props}
    missing = [k for k in REQUIRED_METADATA if k not in metadata]
    if missing:
        raise OnnxArtifactError(f"{path}: not a Cobot Fleet artifact, metadata missing {', '.join(missing)}")
    if metadata["cobot_fleet.artifact_schema"] != ARTIFACT_SCHEMA_VERSION:
        raise OnnxArtifactError(f"{path}: unknown artifact schema {metadata['cobot_fleet.artifact_schema']!r}")
    window_shape = tuple(json.loads(metadata["window_shape"]))
    _check_io(model, path, window_shape)
    session = ort.InferenceSession(model.SerializeToString(), session_options(threads),
                                   providers=["CPUExecutionProvider"])
    return OnnxDetector(path, metadata, (int(window_shape[0]), int(window_shape[1])), session)


def _check_io(model: onnx.ModelProto, path: Path, window_shape: tuple[int, ...]) -> None:
    inputs = [i for i in model.graph.input if i.name not in {t.name for t in model.graph.initializer}]
    if len(inputs) != 1 or inputs[0].name != INPUT_NAME:
        raise OnnxArtifactError(f"{path}: expected one input named {INPUT_NAME!r}, got {[i.name for i in inputs]}")
    dims = inputs[0].type.tensor_type.shape.dim
    shape = [d.dim_value if d.HasField("dim_value") else None for d in dims]
    if len(shape) != 3 or tuple(shape[1:]) != tuple(window_shape) or shape[0] not in (None, 0):
        raise OnnxArtifactError(f"{path}: input shape {shape} does not match [batch, {window_shape[0]}, "
                                f"{window_shape[1]}] from its metadata")
    outputs = [o.name for o in model.graph.output]
    if outputs != [OUTPUT_NAME]:
        raise OnnxArtifactError(f"{path}: expected one output {OUTPUT_NAME!r}, got {outputs}")
