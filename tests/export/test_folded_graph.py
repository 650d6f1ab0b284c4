from pathlib import Path

import numpy as np
import onnx
import pytest
import torch

import pipelines.export.onnx_artifact as art
from pipelines.export import (
    FOLDED_GRAPH,
    TORCH_GRAPH,
    DenseLayer,
    OnnxArtifactError,
    ScoringGraph,
    export_onnx,
    folded_layers,
    load_onnx_detector,
)
from pipelines.models.networks import build_network

META = {"model_version": "7", "threshold": "0.99", "cf_ms": "3", "input_layout": "[batch, joint, step*feature]",
        "feature_version": "ver4", "training_data_sha256": "[]", "detector": "test"}
MNN_OPS = ["Flatten"] + ["Gemm", "Relu"] * 3 + ["Gemm"] + ["Gemm", "Relu"] * 2 + ["Gemm", "Sigmoid", "Reshape"]


def _graph(kind: str, seed: int = 0, **arch) -> ScoringGraph:
    """A network with non-trivial BatchNorm statistics and a min–max scaling of raw windows."""
    net = build_network(kind, 4, seed=seed, **arch)
    gen = torch.Generator().manual_seed(seed + 1)
    with torch.no_grad():
        net.train()
        for _ in range(3):
            net(torch.randn(512, 6, 20, generator=gen) * 0.7 + 0.2)
    rng = np.random.default_rng(seed)
    return ScoringGraph(net.eval(), rng.uniform(0.02, 2.0, (6, 20)), rng.uniform(-1, 1, (6, 20))).eval()


def _raw_windows(graph: ScoringGraph, n: int, seed: int = 1) -> np.ndarray:
    """Raw windows whose scaled values are about N(0, 1), so large raw values where the scale is small."""
    scaled = np.random.default_rng(seed).normal(size=(n, 6, 20))
    return ((scaled - graph.offset.numpy()) / graph.scale.numpy()).astype(np.float32)


def _torch_p(graph: ScoringGraph, windows: np.ndarray) -> np.ndarray:
    with torch.inference_mode():
        return graph(torch.from_numpy(windows)).numpy()


@pytest.fixture(scope="module")
def mnn_artifact(tmp_path_factory) -> tuple[ScoringGraph, Path]:
    graph = _graph("mnn")
    return graph, export_onnx(graph, META, tmp_path_factory.mktemp("mnn") / "model.onnx", _raw_windows(graph, 3000))


def test_mnn_exports_the_folded_graph(mnn_artifact):
    _, path = mnn_artifact
    model = onnx.load(str(path))
    assert [n.op_type for n in model.graph.node] == MNN_OPS
    assert load_onnx_detector(path).metadata["export_graph"] == FOLDED_GRAPH
    (window,), (output,) = model.graph.input, model.graph.output
    assert (window.name, [d.dim_param or d.dim_value for d in window.type.tensor_type.shape.dim]) == (
        "window", ["batch", 6, 20])
    assert (output.name, [d.dim_param or d.dim_value for d in output.type.tensor_type.shape.dim]) == (
        "collision_probability", ["batch"])


def test_joint_modules_are_one_block_diagonal_gemm_per_layer(mnn_artifact):
    graph, path = mnn_artifact
    weights = {t.name: onnx.numpy_helper.to_array(t) for t in onnx.load(str(path)).graph.initializer}
    assert [weights[f"layer{i}.weight"].shape for i in range(7)] == [
        (90, 120), (90, 90), (90, 90), (6, 90), (15, 6), (15, 15), (1, 15)]
    with torch.no_grad():
        folded = graph.network.modules_net[0].folded()[0].numpy()
    scale = graph.scale.numpy()
    first = weights["layer0.weight"]
    for j in range(6):
        rows, cols = slice(15 * j, 15 * j + 15), slice(20 * j, 20 * j + 20)
        np.testing.assert_allclose(first[rows, cols], folded[j] * scale[j], rtol=1e-6)
        off_block = np.delete(first[rows], np.s_[20 * j:20 * j + 20], axis=1)
        assert not off_block.any()
    assert [int(np.count_nonzero(weights["layer3.weight"][j])) for j in range(6)] == [15] * 6


@pytest.mark.parametrize("kind, arch", [("mnn", {"concat_layers": 2}), ("mnn", {"concat_layers": 1}),
                                        ("fc", {"concat_layers": 2})])
def test_folded_graph_matches_torch_at_any_batch(tmp_path: Path, kind: str, arch: dict):
    graph = _graph(kind, seed=3, **arch)
    path = export_onnx(graph, META, tmp_path / "model.onnx", _raw_windows(graph, 2000))
    detector = load_onnx_detector(path)
    assert detector.metadata["export_graph"] == FOLDED_GRAPH
    for n in (1, 7, 4096):
        windows = _raw_windows(graph, n, seed=n)
        assert np.max(np.abs(detector.score_windows(windows) - _torch_p(graph, windows))) <= 1e-5


def test_folded_layers_compute_the_torch_probability():
    graph = _graph("mnn", seed=5)
    windows = _raw_windows(graph, 500)
    h = windows.reshape(len(windows), -1).astype(np.float64)
    for layer in folded_layers(graph):
        h = h @ layer.weight.T + layer.bias
        h = np.maximum(h, 0) if layer.relu else h
    np.testing.assert_allclose(1 / (1 + np.exp(-h[:, 0])), _torch_p(graph, windows), atol=1e-6)


def test_cnn1d_keeps_the_torch_export(tmp_path: Path):
    graph = _graph("cnn1d")
    windows = _raw_windows(graph, 1000)
    detector = load_onnx_detector(export_onnx(graph, META, tmp_path / "model.onnx", windows))
    assert detector.metadata["export_graph"] == TORCH_GRAPH
    assert np.max(np.abs(detector.score_windows(windows) - _torch_p(graph, windows))) <= 1e-5


def test_mnn_can_still_take_the_torch_export(tmp_path: Path):
    graph = _graph("mnn")
    windows = _raw_windows(graph, 1000)
    path = export_onnx(graph, META, tmp_path / "model.onnx", windows, builder=TORCH_GRAPH)
    assert load_onnx_detector(path).metadata["export_graph"] == TORCH_GRAPH
    assert "Gemm" not in {n.op_type for n in onnx.load(str(path)).graph.node}


@pytest.mark.parametrize("kind, builder, message", [("cnn1d", FOLDED_GRAPH, "handles MNN and FC, not CNN1D"),
                                                    ("mnn", "fast", "unknown export builder 'fast'")])
def test_unsupported_builder_is_refused(tmp_path: Path, kind: str, builder: str, message: str):
    graph = _graph(kind)
    with pytest.raises(OnnxArtifactError, match=message):
        export_onnx(graph, META, tmp_path / "model.onnx", _raw_windows(graph, 10), builder=builder)
    assert list(tmp_path.iterdir()) == []


def test_a_wrong_folding_fails_parity_against_torch(tmp_path: Path, monkeypatch):
    graph = _graph("mnn")

    def off_by_a_little(g: ScoringGraph) -> list[DenseLayer]:
        layers = folded_layers(g)
        last = layers[-1]
        layers[-1] = DenseLayer(last.weight, last.bias + 1e-3, last.relu)  # inject the fault: a bias off by 1e-3
        return layers

    monkeypatch.setattr(art, "folded_layers", off_by_a_little)
    with pytest.raises(OnnxArtifactError, match="differs from torch"):
        export_onnx(graph, META, tmp_path / "model.onnx", _raw_windows(graph, 3000))
    assert list(tmp_path.iterdir()) == []


def test_window_scorer_matches_session_run(mnn_artifact):
    graph, path = mnn_artifact
    detector = load_onnx_detector(path)
    scorer = detector.window_scorer()
    windows = _raw_windows(graph, 50, seed=9)
    batch_one = [float(detector.score_windows(w[None])[0]) for w in windows]
    assert [scorer(w) for w in windows] == batch_one
    scorer.window[0] = windows[3]
    assert scorer.score_bound() == batch_one[3]
    assert max(abs(p - q) for p, q in zip(batch_one, _torch_p(graph, windows), strict=True)) <= 1e-5


def test_window_scorer_refuses_a_wrong_window(mnn_artifact):
    scorer = load_onnx_detector(mnn_artifact[1]).window_scorer()
    with pytest.raises(OnnxArtifactError, match=r"a window must be \[6, 20\], got \[1, 6, 20\]"):
        scorer(np.zeros((1, 6, 20), np.float32))
