import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from pipelines.data.recording import content_hash
from pipelines.train.data import WindowSet
from pipelines.train.mixture import MixtureError, free_cut, mix, sample_count, split_source, split_target


def _windows(n: int, label: int) -> WindowSet:
    return WindowSet(torch.arange(n * 6 * 20, dtype=torch.float32).reshape(n, 6, 20),
                     torch.full((n,), label, dtype=torch.long))


@settings(max_examples=60, deadline=None)
@given(n_t=st.integers(1, 5000), pool=st.integers(1, 400), ratio=st.floats(0, 0.2), seed=st.integers(0, 2**31))
def test_mixture_has_the_requested_ratio_to_one_sample(n_t, pool, ratio, seed):
    mixture = mix(_windows(n_t, 0), _windows(pool, 1), ratio, seed)
    target, collisions = sample_count(mixture)
    assert target == n_t
    assert abs(collisions - ratio * n_t) <= 1


def test_mixture_is_seeded_and_uses_only_pool_windows():
    target, pool = _windows(1000, 0), _windows(50, 1)
    a, b = mix(target, pool, 0.025, seed=3), mix(target, pool, 0.025, seed=3)
    assert torch.equal(a.windows, b.windows)
    added = a.windows[1000:].reshape(25, -1)
    assert all(any(torch.equal(w, p) for p in pool.windows.reshape(50, -1)) for w in added)
    assert not torch.equal(mix(target, pool, 0.025, seed=4).windows, a.windows)


def test_free_only_variant_and_negative_ratio():
    assert sample_count(mix(_windows(10, 0), _windows(5, 1), 0.0, 0)) == (10, 0)
    with pytest.raises(MixtureError, match="collision ratio must be >= 0"):
        mix(_windows(10, 0), _windows(5, 1), -0.1, 0)


def test_target_split_by_time_keeps_the_holdout_out_of_training(transfer_data):
    split = split_target(transfer_data.target, holdout_s=60, select_s=30)
    minutes = [sum(r.duration_s for r in getattr(split, k)) for k in ("train", "select", "holdout")]
    assert minutes == pytest.approx([210, 30, 60])
    last = transfer_data.target[-1]
    assert np.array_equal(split.holdout[-1].tau_mob, last.tau_mob[-60_000:])
    assert split.train[-1].t[-1] < split.select[0].t[0] < split.holdout[0].t[0]
    hashes = split.hashes()
    assert not set(hashes["holdout"]) & set(hashes["train"])
    assert content_hash(split.holdout[-1]) in hashes["holdout"]


def test_target_upload_with_labels_or_too_short_is_refused(transfer_data):
    with pytest.raises(MixtureError, match="leaves 0.0 min to train on"):
        split_target(transfer_data.target, holdout_s=300)
    labelled = transfer_data.target[0].slice(0, 1000)
    labelled.collision[500:520] = True
    with pytest.raises(MixtureError, match="must be free motion only"):
        split_target([labelled], holdout_s=0.1)


def test_source_split_holds_out_the_tail_of_each_recording(transfer_data):
    rec = transfer_data.target[0]
    split = split_source([rec], 0.3)
    assert len(split.train[0]) + len(split.holdout[0]) == len(rec)
    assert len(split.holdout[0]) == len(rec) - int(len(rec) * 0.7)


@settings(max_examples=200, deadline=None)
@given(label=st.lists(st.booleans(), min_size=2, max_size=60), at=st.integers(0, 59))
def test_free_cut_never_splits_a_collision_event(label, at):
    label = np.array(label)
    at = min(at, len(label) - 1)
    cut = free_cut(label, at)
    assert at <= cut <= len(label)
    if 0 < cut < len(label):
        assert not (label[cut - 1] and label[cut])
    # nothing earlier than `cut` (and at or after `at`) would have done
    assert all(label[i - 1] and label[i] for i in range(max(at, 1), cut))


def test_source_split_moves_the_cut_out_of_a_collision(transfer_data):
    from pipelines.data.recording import read_recording

    recs = [read_recording(p) for p in transfer_data.source_pool]
    split = split_source(recs, 0.3)
    for train, held in zip(split.train, split.holdout, strict=True):
        assert not (train.collision[-1] and held.collision[0])


def test_source_free_windows_join_the_mixture_without_changing_r_col():
    target, collisions, source_free = _windows(1000, 0), _windows(50, 1), _windows(300, 0)
    mixture = mix(target, collisions, 0.025, seed=1, source_free=source_free, source_free_ratio=0.1)
    assert sample_count(mixture) == (1000 + 100, 25)
    assert torch.equal(mixture.windows[:1000], target.windows)
    with pytest.raises(MixtureError, match="must be >= 0"):
        mix(target, collisions, 0.025, seed=1, source_free=source_free, source_free_ratio=-0.1)
