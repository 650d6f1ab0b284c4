import numpy as np
import pytest
import torch
from train_fixtures import synthetic_recording

from pipelines.features import input_features
from pipelines.train import (
    TensorBatches,
    TrainConfigError,
    WindowDataModule,
    WindowSet,
    covered_samples,
    resolve_config,
    split_by_time,
)


def test_split_by_time_is_a_segment_break():
    rec = synthetic_recording(seconds=2.0)
    train, val = split_by_time(rec, 0.25)
    assert len(train) == 1500 and len(val) == 500
    assert val.segment_start[0] and val.t[0] == rec.t[1500]
    assert split_by_time(rec, 0.0) == (rec, None)


def test_covered_samples_are_the_window_steps():
    mask = covered_samples(np.array([40, 45]), 10, 50)
    np.testing.assert_array_equal(np.flatnonzero(mask), [0, 5, 10, 15, 20, 25, 30, 35, 40, 45])


def test_data_module_windows_labels_and_scaler():
    rec = synthetic_recording(seconds=10.0)
    data = WindowDataModule([rec], "ver4", resolve_config(val_fraction=0.2))
    assert len(data.train_set) == 796  # ends 40, 50, …, 7990: the 100 Hz grid of the first 8 s
    assert len(data.val_set) == 196
    assert data.train_set.windows.shape == (796, 6, 20) and data.train_set.windows.dtype == torch.float32
    np.testing.assert_array_equal(data.train_set.labels.numpy(), rec.collision[40:8000:10])
    assert data.train_set.windows.min() == -1.0 and data.train_set.windows.max() == 1.0
    train_raw = input_features(rec.slice(0, 8000), "ver4")[0:8000:10]
    np.testing.assert_array_equal(data.scaler.minimum, train_raw.min(axis=0))  # fitted on training part only
    assert data.train_set.collision_ratio == pytest.approx(rec.collision[40:8000:10].mean())


def test_batches_are_seeded_full_and_disjoint():
    data = WindowSet(torch.arange(1000, dtype=torch.float32).view(-1, 1, 1).expand(-1, 6, 5).contiguous(),
                     torch.zeros(1000, dtype=torch.long))
    first = [b[0][:, 0, 0].long() for b in TensorBatches(data, 300, shuffle=True, seed=5)]
    again = [b[0][:, 0, 0].long() for b in TensorBatches(data, 300, shuffle=True, seed=5)]
    other = [b[0][:, 0, 0].long() for b in TensorBatches(data, 300, shuffle=True, seed=6)]
    assert len(first) == 3 and all(len(b) == 300 for b in first)
    assert all(torch.equal(a, b) for a, b in zip(first, again, strict=True))
    assert not torch.equal(first[0], other[0])
    assert len(torch.cat(first).unique()) == 900
    batches = TensorBatches(data, 300, shuffle=True, seed=5)
    epoch1, epoch2 = torch.cat([b[0][:, 0, 0] for b in batches]), torch.cat([b[0][:, 0, 0] for b in batches])
    assert not torch.equal(epoch1, epoch2)  # a new permutation each epoch
    ordered = list(TensorBatches(data, 300, shuffle=False))
    assert [len(b[1]) for b in ordered] == [300, 300, 300, 100]


def _numbered(m: int = 1000) -> WindowSet:
    return WindowSet(torch.arange(m * 30, dtype=torch.float32).view(m, 6, 5), torch.arange(m) % 2)


def _expected_batches(data: WindowSet, batch: int, seed: int) -> list[torch.Tensor]:
    order = torch.randperm(len(data), generator=torch.Generator().manual_seed(seed))
    return [data.windows[order[i * batch:(i + 1) * batch]] for i in range(len(data) // batch)]


def test_shuffled_batches_are_the_permutations_windows():
    data = _numbered()
    got = [(x.clone(), y.clone()) for x, y in TensorBatches(data, 128, shuffle=True, seed=3)]
    expected = _expected_batches(data, 128, 3)
    assert len(got) == len(expected) == 7
    for (x, y), want in zip(got, expected, strict=True):
        assert torch.equal(x, want) and torch.equal(y, want[:, 0, 0].long() // 30 % 2)


def test_a_held_batch_is_never_overwritten():
    data = _numbered()
    held = list(TensorBatches(data, 100, shuffle=True, seed=1))  # every batch alive at once, no copies
    assert len({x.data_ptr() for x, _ in held}) == 10
    for (x, _), want in zip(held, _expected_batches(data, 100, 1), strict=True):
        assert torch.equal(x, want)


def test_a_batch_saved_by_autograd_is_never_overwritten():
    data = _numbered()
    weight = torch.zeros(6, 5, requires_grad=True)
    batches = iter(TensorBatches(data, 100, shuffle=True, seed=2))
    x, _ = next(batches)
    loss = (x[:, 1:] * weight[1:]).sum()  # the graph keeps a view of the batch, nothing else does
    del x
    for _ in range(5):
        next(batches)
    loss.backward()
    assert torch.equal(weight.grad[1:], _expected_batches(data, 100, 2)[0][:, 1:].sum(0))


def test_single_class_or_empty_training_data_is_refused():
    rec = synthetic_recording(seconds=3.0, events=0)
    with pytest.raises(TrainConfigError, match="single class"):
        WindowDataModule([rec], "ver4", resolve_config())
    with pytest.raises(TrainConfigError, match="no recordings"):
        WindowDataModule([], "ver4", resolve_config())
    with pytest.raises(TrainConfigError, match="too short"):
        WindowDataModule([rec.slice(0, 30)], "ver4", resolve_config(val_fraction=0.0))


def test_config_presets_and_errors():
    assert resolve_config("paper").model_dump(include={"batch_size", "lr", "max_epochs", "schedule"}) == {
        "batch_size": 1000, "lr": 1e-5, "max_epochs": 500, "schedule": "constant"}
    assert resolve_config(max_epochs=None).max_epochs == 40
    with pytest.raises(TrainConfigError, match="unknown training preset 'slow'"):
        resolve_config("slow")
    with pytest.raises(TrainConfigError, match="invalid training option batch_size"):
        resolve_config(batch_size=1)


def test_empty_validation_split_has_the_window_shape():
    data = WindowDataModule([synthetic_recording(seconds=3.0)], "ver2", resolve_config(val_fraction=0.0))
    assert not data.has_validation and data.val_set.windows.shape == (0, 6, 5)
    assert list(data.val_dataloader()) == []
