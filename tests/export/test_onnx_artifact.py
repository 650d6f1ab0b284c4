import copy
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch

from pipelines.export import (
    REQUIRED_METADATA,
    OnnxArtifactError,
    ScoringGraph,
    export_onnx,
    load_onnx_detector,
)
from pipelines.export.onnx_artifact import check_parity

META = {"model_version": "7", "threshold": "0.99", "cf_ms": "3", "input_layout": "[batch, joint, step*feature]",
        "feature_version": "ver4", "training_data_sha256": "[]", "detector": "test"}


def _graph(seed: int = 0) -> ScoringGraph:
    torch.manual_seed(seed)
    net = torch.nn.Sequential(torch.nn.Flatten(), torch.nn.Linear(120, 15), torch.nn.ReLU(), torch.nn.Linear(15, 2))
    rng = np.random.default_rng(seed)
    return ScoringGraph(net, rng.uniform(0.1, 2, (6, 20)), rng.uniform(-1, 1, (6, 20)))


@pytest.fixture(scope="module")
def windows() -> np.ndarray:
    return np.random.default_rng(1).normal(size=(3000, 6, 20)).astype(np.float32)


@pytest.fixture(scope="module")
def artifact(tmp_path_factory, windows) -> Path:
    return export_onnx(_graph(), META, tmp_path_factory.mktemp("a") / "model.onnx", windows)


def test_export_is_single_file_with_metadata_and_parity(artifact: Path, windows):
    assert sorted(p.name for p in artifact.parent.iterdir()) == ["model.onnx"]
    detector = load_onnx_detector(artifact)
    assert set(REQUIRED_METADATA) <= set(detector.metadata)
    assert detector.window_shape == (6, 20) and detector.threshold == 0.99 and detector.feature_version == "ver4"
    with torch.inference_mode():
        expected = _graph()(torch.from_numpy(windows)).numpy()
    assert np.max(np.abs(detector.score_windows(windows) - expected)) <= 1e-5


def test_wrong_window_shape_is_refused(artifact: Path):
    detector = load_onnx_detector(artifact)
    with pytest.raises(OnnxArtifactError, match=r"windows must be \[N, 6, 20\]"):
        detector.score_windows(np.zeros((4, 6, 10), np.float32))


def test_missing_metadata_is_refused(artifact: Path, tmp_path: Path):
    model = onnx.load(str(artifact))
    kept = [p for p in model.metadata_props if p.key != "threshold"]
    del model.metadata_props[:]
    model.metadata_props.extend(kept)
    bad = tmp_path / "bad.onnx"
    onnx.save_model(model, str(bad))
    with pytest.raises(OnnxArtifactError, match="metadata missing threshold"):
        load_onnx_detector(bad)


def test_input_shape_not_matching_metadata_is_refused(artifact: Path, tmp_path: Path):
    model = onnx.load(str(artifact))
    next(p for p in model.metadata_props if p.key == "window_shape").value = "[6, 25]"
    bad = tmp_path / "bad.onnx"
    onnx.save_model(model, str(bad))
    with pytest.raises(OnnxArtifactError, match="does not match"):
        load_onnx_detector(bad)


def test_garbage_file_is_refused(tmp_path: Path):
    bad = tmp_path / "x.onnx"
    bad.write_bytes(b"\x00not an onnx model at all" * 10)
    with pytest.raises(OnnxArtifactError, match="not"):
        load_onnx_detector(bad)


def test_failed_parity_publishes_nothing(tmp_path: Path, windows, monkeypatch):
    import pipelines.export.onnx_artifact as art

    monkeypatch.setattr(art, "PARITY_TOLERANCE", -1.0)  # inject the fault: no export can pass
    with pytest.raises(OnnxArtifactError, match="differs from torch"):
        export_onnx(_graph(), META, tmp_path / "model.onnx", windows)
    assert list(tmp_path.iterdir()) == []


def test_parity_is_measured_against_the_graph_in_float64(artifact: Path, windows):
    """The reference is the model's exact function, not torch's float32 rounding of it."""
    exact = copy.deepcopy(_graph()).double().eval()
    with torch.inference_mode():
        p_exact = exact(torch.from_numpy(windows).double()).numpy()
    p_onnx = load_onnx_detector(artifact).score_windows(windows)
    assert check_parity(_graph(), artifact, windows) == pytest.approx(float(np.max(np.abs(p_onnx - p_exact))), rel=0,
                                                                       abs=1e-12)
