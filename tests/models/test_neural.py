import json

import numpy as np
import pytest
import torch

import pipelines.models.neural as neural
from pipelines.data.recording import SIGNALS, Recording, RecordingHeader
from pipelines.features import MinMaxScaler, all_windows, input_features
from pipelines.models import DetectorError, MNNDetector, NeuralDetector, detector_types, load_detector


def _recording(n=400, rate_hz=1000.0, breaks=(), seed=0):
    rng = np.random.default_rng(seed)
    signals = {s: rng.standard_normal((n, 6)).astype(np.float32) for s in SIGNALS}
    seg = np.zeros(n, dtype=bool)
    seg[[0, *breaks]] = True
    header = RecordingHeader(serial="NN-1", robot_model="ur5", urdf_sha256="0" * 64, tool_mass_kg=2.0,
                             rate_hz=rate_hz, scenario="free", source="sim", observer_gain=(20.0,) * 6)
    return Recording(header, np.arange(n) / rate_hz, signals, np.zeros(n, dtype=bool), seg)


def _fitted(kind="mnn", version="ver4", seed=0):
    detector = detector_types()[kind](version, seed=seed)
    rec = _recording(seed=seed + 1)
    detector.scaler = MinMaxScaler.fit(version, input_features(rec, version))
    with torch.no_grad():  # give BatchNorm non-trivial running statistics
        detector.network.train()
        gen = torch.Generator().manual_seed(2)
        detector.network(torch.randn(256, 6, detector.network.width, generator=gen))
    return detector


def test_all_neural_types_are_registered():
    types = detector_types()
    assert {"mnn", "fc", "cnn1d"} <= set(types)
    assert all(issubclass(types[k], NeuralDetector) for k in ("mnn", "fc", "cnn1d"))
    assert types["mnn"] is MNNDetector and types["mnn"].type_name == "mnn"


@pytest.mark.parametrize("kind", ["mnn", "fc", "cnn1d"])
def test_save_load_round_trip_gives_identical_scores(kind, tmp_path):
    detector = _fitted(kind, "ver3")
    rec = _recording(breaks=(150,))
    before = detector.score(rec)
    detector.save(tmp_path / kind)
    loaded = load_detector(tmp_path / kind)
    assert type(loaded) is type(detector) and loaded.input_version == "ver3"
    np.testing.assert_array_equal(loaded.score(rec), before)
    config = json.loads((tmp_path / kind / "detector.json").read_text())
    assert config["type"] == kind and config["config"]["features"] == ["tau_mob", "dq"]
    assert sorted(p.name for p in (tmp_path / kind).iterdir()) == ["detector.json", "model.pt", "scaler.json"]


def test_scores_are_probabilities_and_zero_without_a_full_window():
    detector = _fitted()
    rec = _recording(n=300, breaks=(100, 180))
    p = detector.score(rec)
    assert p.shape == (300,) and p.dtype == np.float32
    assert ((p >= 0) & (p <= 1)).all()
    expected_zero = np.zeros(300, dtype=bool)
    expected_zero[[*range(0, 40), *range(100, 140), *range(180, 220)]] = True
    assert (p[expected_zero] == 0).all()
    assert (p[~expected_zero] > 0).all()


def test_score_matches_the_windows_across_chunk_boundaries(monkeypatch):
    detector = _fitted()
    rec = _recording(n=500, breaks=(230,))
    monkeypatch.setattr(neural, "SCORE_CHUNK", 37)
    p = detector.score(rec)
    scaled = detector.scaler.transform(input_features(rec, "ver4"))
    windows, valid = all_windows(scaled, rec.segment_start, 10)
    expected = np.where(valid, detector.predict_windows(windows), 0.0).astype(np.float32)
    np.testing.assert_allclose(p, expected, rtol=1e-6, atol=1e-7)
    assert detector.network.training  # scoring leaves the train/eval mode as it found it


def test_100hz_recording_uses_spacing_one():
    p = _fitted().score(_recording(n=50, rate_hz=100.0))
    assert (p[:4] == 0).all() and (p[4:] > 0).all()


def test_unfitted_and_mismatched_detectors_are_refused(tmp_path):
    with pytest.raises(DetectorError, match="not fitted"):
        MNNDetector("ver4").score(_recording())
    detector = _fitted("mnn", "ver4")
    detector.save(tmp_path / "m")
    MinMaxScaler.fit("ver2", np.zeros((3, 6, 1), dtype=np.float32)).save(tmp_path / "m" / "scaler.json")
    with pytest.raises(DetectorError, match="scaler is for ver2, model for ver4"):
        load_detector(tmp_path / "m")
    payload = json.loads((tmp_path / "m" / "detector.json").read_text())
    payload["config"]["input_version"] = "ver2"
    (tmp_path / "m" / "detector.json").write_text(json.dumps(payload))
    with pytest.raises(DetectorError, match="weights do not fit a mnn network"):
        load_detector(tmp_path / "m")
    with pytest.raises(DetectorError, match="unknown mnn architecture option"):
        MNNDetector("ver4", arch={"depth": 9})


def test_config_is_fully_resolved():
    config = _fitted("mnn", "ver2").config()
    assert config["arch"] == {"concat_layers": 2, "hidden": 15, "module_layers": 3}
    assert config["n_parameters"] == 4505
    assert config["window"]["steps"] == 5 and config["window"]["step_ms"] == 10.0


def test_scores_do_not_depend_on_worker_threads(monkeypatch):
    detector = _fitted("fc", "ver4")
    rec = _recording(n=700, breaks=(333,))
    monkeypatch.setattr(neural, "SCORE_CHUNK", 64)
    threads = torch.get_num_threads()
    runs = []
    for workers in (1, 2, 3):
        monkeypatch.setattr(neural, "SCORE_WORKERS", workers)
        runs.append(detector.score(rec))
    np.testing.assert_array_equal(runs[0], runs[1])
    np.testing.assert_array_equal(runs[0], runs[2])
    assert torch.get_num_threads() == threads
