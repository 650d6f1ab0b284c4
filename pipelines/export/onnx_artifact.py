"""The model artifact: a single-file ONNX graph, raw feature window in, collision probability out.

The graph holds the min–max scaling (x · scale + offset, so raw windows go in), the network with its
joint modules as one batched operation, and softmax(logits)[1]; `metadata_props` say what the file is
(model version, threshold, CF, input layout, feature version, training data hashes, how the graph was
built). Every export is checked for parity against the torch `ScoringGraph` (the reference,
evaluated in float64) on a few thousand windows before it becomes visible, and the loader refuses a
file whose input shape or metadata does not match the contract.

Two graph builders (metadata `export_graph`):
- "folded-gemm" (MNN and FC): the inference graph is written directly, scaling and BatchNorm folded
  into the weights, each layer one Gemm on the flat [B, 6·W] window (the six joint modules as one
  block-diagonal Gemm) and the two logits reduced to one, softmax(l)[1] = sigmoid(l1 − l0). For a
  single window onnxruntime's cost is per node, so few nodes is what meets the latency budget.
- "torch-dynamo" (every other network, e.g. CNN1D): `torch.onnx.export` of the `ScoringGraph`.
"""

from __future__ import annotations

import contextlib
import copy
import io
import json
import logging
import os
import tempfile
import warnings
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import cast

import numpy as np
import onnx
import onnxruntime as ort
import torch
from onnx import TensorProto, helper, numpy_helper
from torch import nn

from pipelines.models.networks import FC, MNN, JointLinearBN

ARTIFACT_SCHEMA_VERSION = "1"
INPUT_NAME = "window"
OUTPUT_NAME = "collision_probability"
#: metadata_props every artifact carries; the loader refuses a file missing any of them.
REQUIRED_METADATA = ("cobot_fleet.artifact_schema", "model_version", "threshold", "cf_ms", "input_layout",
                     "feature_version", "window_shape", "training_data_sha256", "detector")
#: Largest |p_onnx − p_torch| an export may show. float32 rounding of a sharply trained MNN reaches about
#: 1e-5 (1.16e-5 on a unit model that had passed its gates: docs/experiments/yield.md), while a wrong
#: scaling, layout or BatchNorm fold moves probabilities by 1e-2 and more; the job also checks that the
#: artifact raises the same false alarms on the holdout as torch.
PARITY_TOLERANCE = 1e-4
FOLDED_GRAPH = "folded-gemm"
TORCH_GRAPH = "torch-dynamo"
#: Builders `export_onnx` accepts: "auto" picks FOLDED_GRAPH for MNN and FC, TORCH_GRAPH otherwise.
EXPORT_BUILDERS = ("auto", FOLDED_GRAPH, TORCH_GRAPH)
#: ONNX opset of the folded graph (Flatten, Gemm, Relu, Sigmoid, Reshape: all stable since opset 14).
FOLDED_OPSET = 17


class OnnxArtifactError(ValueError):
    """An ONNX file that is not a valid Cobot Fleet model artifact, or an export that failed parity."""


class ScoringGraph(nn.Module):
    """Raw window [B, 6, W] → scaled → network logits [B, 2] → P(collision) [B]."""

    scale: torch.Tensor
    offset: torch.Tensor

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
                parity_windows: np.ndarray, builder: str = "auto") -> Path:
    """Export `graph` to a single-file ONNX at `path`, check torch parity, then publish atomically.

    `parity_windows` are raw windows [N, 6, W] (a few thousand, from real data); the export is refused
    when max |p_onnx − p_torch| > PARITY_TOLERANCE on them (p_torch: the graph in float64, see `check_parity`),
    whichever builder (EXPORT_BUILDERS) made the graph.
    Metadata values must be strings.
    """
    graph = graph.eval()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    builder = _pick_builder(graph, builder)
    if builder == FOLDED_GRAPH:
        model = folded_model(graph)
    else:
        model = _torch_model(graph, np.asarray(parity_windows, dtype=np.float32)[:2])
    _set_metadata(model, {**metadata, "cobot_fleet.artifact_schema": ARTIFACT_SCHEMA_VERSION,
                          "window_shape": json.dumps(list(parity_windows.shape[1:])), "export_graph": builder})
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


def _pick_builder(graph: ScoringGraph, builder: str) -> str:
    if builder not in EXPORT_BUILDERS:
        raise OnnxArtifactError(f"unknown export builder {builder!r}; known: {', '.join(EXPORT_BUILDERS)}")
    foldable = isinstance(graph.network, MNN | FC)
    if builder == FOLDED_GRAPH and not foldable:
        raise OnnxArtifactError(f"the {FOLDED_GRAPH} builder handles MNN and FC, not {type(graph.network).__name__}")
    if builder == "auto":
        return FOLDED_GRAPH if foldable else TORCH_GRAPH
    return builder


def _torch_model(graph: ScoringGraph, example: np.ndarray) -> onnx.ModelProto:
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


@dataclass(frozen=True)
class DenseLayer:
    """One layer of the folded graph on flat activations: y = x · weightᵀ + bias, then ReLU if `relu`."""

    weight: np.ndarray  # [out, in], float64
    bias: np.ndarray  # [out], float64
    relu: bool


def folded_layers(graph: ScoringGraph) -> list[DenseLayer]:
    """Return an MNN or FC `ScoringGraph` as dense layers from the flat raw window [B, 6·W] to one logit.

    Each layer's BatchNorm (eval statistics) comes folded from `JointLinearBN.folded()`; the J joint
    modules of a layer become one block-diagonal matrix, joint-major as [B, 6, W] flattens (joint j
    reads columns j·W … j·W + W − 1 and writes rows j·out …); the min–max scaling is folded into the
    first layer (W' = W · diag(scale), b' = b + W · offset); the last layer is the logit difference
    l1 − l0, so that sigmoid of it is softmax(l)[1]. Folding is done in float64.
    """
    if not isinstance(graph.network, MNN | FC):
        raise OnnxArtifactError(f"{type(graph.network).__name__} has no folded graph (MNN and FC only)")
    # BatchNorm folds in float64 too: a channel with a small running std scales its weights up
    # (×170 on a trained MNN), and folding in float32 put 1e-6 to 1e-5 into the artifact's probabilities
    network = copy.deepcopy(graph.network).double()
    body = network.modules_net if isinstance(network, MNN) else network.body
    with torch.no_grad():
        joint_layers = cast(list[JointLinearBN], [*body, *network.concat.hidden])
        layers = [_joint_layer(layer) for layer in joint_layers]
        weight = network.concat.logits.weight.double().numpy()[0]  # [2, hidden]
        bias = network.concat.logits.bias.double().numpy()[0]
        scale = graph.get_buffer("scale").double().numpy().reshape(-1)
        offset = graph.get_buffer("offset").double().numpy().reshape(-1)
    layers.append(DenseLayer((weight[1] - weight[0])[None], bias[1:] - bias[:1], relu=False))
    first = layers[0]
    if first.weight.shape[1] != scale.size:
        raise OnnxArtifactError(f"first layer reads {first.weight.shape[1]} inputs, the scaling has {scale.size}")
    layers[0] = DenseLayer(first.weight * scale, first.bias + first.weight @ offset, first.relu)
    return layers


def _joint_layer(layer: JointLinearBN) -> DenseLayer:
    weight, bias = (t.double().numpy() for t in layer.folded())  # [J, out, in], [J, out]
    joints, n_out, n_in = weight.shape
    dense = np.zeros((joints * n_out, joints * n_in))
    for j in range(joints):  # building the weights only: the graph has one Gemm for all joints
        dense[j * n_out:(j + 1) * n_out, j * n_in:(j + 1) * n_in] = weight[j]
    return DenseLayer(dense, bias.reshape(-1), bool(layer.relu))


def folded_model(graph: ScoringGraph) -> onnx.ModelProto:
    """Return the folded inference graph of an MNN or FC `ScoringGraph` (see `folded_layers`).

    window [batch, 6, W] → Flatten → (Gemm → Relu) per hidden layer, one Gemm per layer for all six
    joints → Gemm to the logit difference → Sigmoid → Reshape → collision_probability [batch].
    """
    layers = folded_layers(graph)
    if layers[-1].weight.shape[0] != 1:
        raise OnnxArtifactError("the folded graph must end in one logit-difference column")
    nodes = [helper.make_node("Flatten", [INPUT_NAME], ["window_flat"], axis=1)]
    initializers = [numpy_helper.from_array(np.array([-1], dtype=np.int64), "batch_shape")]
    h = "window_flat"
    for i, layer in enumerate(layers):
        w, b = f"layer{i}.weight", f"layer{i}.bias"
        initializers += [numpy_helper.from_array(layer.weight.astype(np.float32), w),
                         numpy_helper.from_array(layer.bias.astype(np.float32), b)]
        nodes.append(helper.make_node("Gemm", [h, w, b], [f"layer{i}"], transB=1))
        h = f"layer{i}"
        if layer.relu:
            nodes.append(helper.make_node("Relu", [h], [f"layer{i}.relu"]))
            h = f"layer{i}.relu"
    nodes += [helper.make_node("Sigmoid", [h], ["probability_column"]),
              helper.make_node("Reshape", ["probability_column", "batch_shape"], [OUTPUT_NAME])]
    joints, width = graph.get_buffer("scale").shape
    window = helper.make_tensor_value_info(INPUT_NAME, TensorProto.FLOAT, ["batch", int(joints), int(width)])
    output = helper.make_tensor_value_info(OUTPUT_NAME, TensorProto.FLOAT, ["batch"])
    opset = [helper.make_opsetid("", FOLDED_OPSET)]
    model = helper.make_model(helper.make_graph(nodes, "scoring_graph", [window], [output], initializers),
                              opset_imports=opset, ir_version=helper.find_min_ir_version_for(opset),
                              producer_name="cobot_fleet.export")
    onnx.checker.check_model(model, full_check=True)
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
    """Return max |p_onnx − p_torch| over `windows`; raise OnnxArtifactError above PARITY_TOLERANCE.

    p_torch is the `ScoringGraph` evaluated in float64, i.e. the function the trained model defines.
    Comparing against the float32 torch graph would measure the rounding of two float32
    implementations at once: on a sharply trained MNN the float32 torch graph alone is off the exact
    function by about 1e-5, twice as much as the folded ONNX graph, and a model that passed its gates
    was refused for torch's rounding, not the artifact's.
    """
    exact = copy.deepcopy(graph).double().eval()
    session = ort.InferenceSession(str(onnx_path), session_options(), providers=["CPUExecutionProvider"])
    worst = 0.0
    with torch.inference_mode():
        for start in range(0, len(windows), batch):
            chunk = np.ascontiguousarray(windows[start:start + batch], dtype=np.float32)
            p_exact = exact(torch.from_numpy(chunk).double()).numpy()
            p_onnx = session.run([OUTPUT_NAME], {INPUT_NAME: chunk})[0]
            worst = max(worst, float(np.max(np.abs(p_onnx - p_exact))))
    if not worst <= PARITY_TOLERANCE:
        raise OnnxArtifactError(f"ONNX export differs from torch (the model's graph in float64) by {worst:.3g} "
                                f"(> {PARITY_TOLERANCE:g}) on {len(windows)} windows; not exported")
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

    def window_scorer(self) -> WindowScorer:
        """Return a scorer of one raw window per call (the unit's 1 kHz tick), on this session."""
        return WindowScorer(self.session, self.window_shape)


class WindowScorer:
    """Score one raw window [6, W] per call through input and output buffers bound once (IO binding).

    A call copies the window into the bound input buffer and runs the session: no feed dict, no output
    allocation, no name lookups per call (what `session.run` redoes every time). A unit that builds its
    window in place can write `window[0]` itself and call `score_bound()`. One scorer per thread.
    """

    def __init__(self, session: ort.InferenceSession, window_shape: tuple[int, int]) -> None:
        self.window = np.zeros((1, *window_shape), dtype=np.float32)
        self._shape = tuple(window_shape)
        self._probability = np.zeros(1, dtype=np.float32)
        self._session = session
        self._binding = session.io_binding()
        self._binding.bind_cpu_input(INPUT_NAME, self.window)
        address = self._probability.__array_interface__["data"][0]
        self._binding.bind_output(OUTPUT_NAME, "cpu", 0, np.float32, [1], address)

    def __call__(self, window: np.ndarray) -> float:
        """Return P(collision) of one raw window [6, W]."""
        if window.shape != self._shape:
            raise OnnxArtifactError(f"a window must be {list(self._shape)}, got {list(window.shape)}")
        self.window[0] = window
        return self.score_bound()

    def score_bound(self) -> float:
        """Return P(collision) of the window already written into `window[0]`."""
        self._session.run_with_iobinding(self._binding)
        return float(self._probability[0])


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
