"""Fine-tuning a copy of a baseline network on a window mixture (pipelines.train.finetune)."""

import torch

from pipelines.models import MNNDetector
from pipelines.train.data import WindowSet
from pipelines.train.finetune import finetune_network

FAST = {"max_epochs": 3, "batch_size": 32, "num_threads": 1}


def _mixture(windows: int = 96, width: int = 20, seed: int = 0) -> WindowSet:
    g = torch.Generator().manual_seed(seed)
    labels = (torch.rand(windows, generator=g) < 0.3).long()
    x = torch.rand(windows, 6, width, generator=g) + labels[:, None, None].float()
    return WindowSet(x, labels)


def test_the_epoch_probe_sees_the_fine_tuned_copy_after_every_epoch(tmp_path):
    baseline = MNNDetector("ver4", seed=0)
    before = {k: v.clone() for k, v in baseline.network.state_dict().items()}
    seen = []

    def probe(epoch, detector):
        seen.append(detector)
        return {"weight_sum": float(sum(p.detach().sum() for p in detector.network.parameters()))}

    detector, summary = finetune_network(baseline, _mixture(), tmp_path, seed=1, probe=probe, **FAST)
    assert [row["epoch"] for row in summary["epoch_probe"]] == [1, 2, 3]
    assert len({row["weight_sum"] for row in summary["epoch_probe"]}) == 3  # the weights moved every epoch
    assert all(d is detector for d in seen) and detector is not baseline
    assert all(torch.equal(v, baseline.network.state_dict()[k]) for k, v in before.items())


def test_without_a_probe_the_best_checkpoint_is_kept(tmp_path):
    detector, summary = finetune_network(MNNDetector("ver4", seed=0), _mixture(), tmp_path, seed=1, **FAST)
    assert summary["epoch_probe"] == [] and summary["epochs_run"] == 3
    assert (tmp_path / "checkpoints" / "best.ckpt").is_file()
    assert not detector.network.training
