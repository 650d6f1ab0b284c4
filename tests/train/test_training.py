import csv
import json

import numpy as np
import pytest
import torch
from train_fixtures import synthetic_recording

from pipelines.models import MNNDetector, load_detector
from pipelines.train import TRAIN_CONFIG_FILE, TrainConfigError, fit_neural, train_detector
from pipelines.train.config import resolve_config

FAST = {"batch_size": 64, "num_threads": 1}


def _epoch_losses(path, key):
    with path.open() as fh:
        rows = list(csv.DictReader(fh))
    return [float(r[key]) for r in rows if r[key]]


def test_short_training_learns_to_detect(tmp_path):
    rec = synthetic_recording(seconds=40.0, events=24)
    det = train_detector("mnn", "ver4", [rec], tmp_path / "run", max_epochs=6, seed=0, batch_size=256,
                         lr=1e-2, num_threads=1)
    assert isinstance(det, MNNDetector)
    losses = _epoch_losses(tmp_path / "run" / "logs" / "metrics.csv", "train_loss")
    assert len(losses) == 6 and losses[-1] < 0.5 * losses[0]
    test = synthetic_recording(seconds=10.0, seed=11)  # unseen recording, same kind of collisions
    p = det.score(test)
    free = ~test.collision & (np.arange(len(test)) >= 40)
    assert p[test.collision].mean() > p[free].mean() + 0.4
    files = {p.relative_to(tmp_path / "run").as_posix() for p in (tmp_path / "run").rglob("*") if p.is_file()}
    assert {"detector.json", "model.pt", "scaler.json", TRAIN_CONFIG_FILE, "checkpoints/best.ckpt",
            "logs/metrics.csv"} <= files
    resolved = json.loads((tmp_path / "run" / TRAIN_CONFIG_FILE).read_text())
    assert resolved["config"]["training"]["config"]["batch_size"] == 256
    assert resolved["config"]["training"]["best_checkpoint"] == "checkpoints/best.ckpt"
    assert len(resolved["data"][0]["content_sha256"]) == 64
    np.testing.assert_array_equal(load_detector(tmp_path / "run").score(test), p)


def test_same_seed_same_weight_bits(separable_recording, tmp_path):
    runs = [train_detector("mnn", "ver4", [separable_recording], tmp_path / f"r{i}", max_epochs=2, seed=s,
                           **FAST) for i, s in enumerate((4, 4, 5))]
    same = [torch.equal(a, b) for a, b in zip(runs[0].network.state_dict().values(),
                                              runs[1].network.state_dict().values(), strict=True)]
    assert all(same)
    assert not torch.equal(runs[0].network.modules_net[0].weight, runs[2].network.modules_net[0].weight)
    assert not torch.are_deterministic_algorithms_enabled()  # the run's flag is restored afterwards


@pytest.mark.parametrize("kind", ["fc", "cnn1d"])
def test_other_networks_train(kind, separable_recording):
    det = train_detector(kind, "ver2", [separable_recording], None, max_epochs=2, seed=0, **FAST)
    p = det.score(separable_recording)
    assert p.shape == (len(separable_recording),) and np.isfinite(p).all()
    assert det.config()["training"]["epochs_run"] == 2


def test_fit_without_validation_monitors_train_loss(separable_recording):
    det = MNNDetector("ver3", seed=1)
    summary = fit_neural(det, [separable_recording], max_epochs=1, val_fraction=0.0, **FAST)
    assert summary["monitor"] == "train_loss" and summary["val_windows"] == 0
    assert det.scaler is not None and summary["best_checkpoint"] is None


def test_warm_start_keeps_weights_and_scaler(separable_recording):
    det = train_detector("mnn", "ver4", [separable_recording], None, max_epochs=1, seed=0, **FAST)
    scaler = det.scaler
    before = det.network.modules_net[0].weight.detach().clone()
    fit_neural(det, [separable_recording], max_epochs=1, lr=1e-6, warm_start=True, **FAST)
    assert det.scaler is scaler
    assert (det.network.modules_net[0].weight - before).abs().max() < 1e-3


def test_bad_options_are_refused(separable_recording):
    with pytest.raises(TrainConfigError, match=r"unknown option\(s\) \['epochs'\]"):
        train_detector("mnn", "ver4", [separable_recording], None, epochs=3)
    with pytest.raises(TrainConfigError, match="unknown detector 'svm'"):
        train_detector("svm", "ver4", [separable_recording], None)


def test_the_api_default_keeps_its_validation_share_for_the_twin_baselines():
    assert resolve_config("fast").val_fraction == 0.15 and resolve_config("paper").val_fraction == 0.15
    assert resolve_config("fast", val_fraction=0.0).val_fraction == 0.0
