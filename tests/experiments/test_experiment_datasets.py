"""Tables I/II on a twin unit: the planned volumes at a scale, and the on-disk cache."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

from pipelines.data.recording import read_recording
from pipelines.experiments.datasets import ExperimentDataError, build_dataset, paper_fleet
from pipelines.sim.fleet import plan_fleet


def _planned_minutes(scale: float) -> dict[tuple[str, str, float], float]:
    totals: dict[tuple[str, str, float], float] = defaultdict(float)
    for job in plan_fleet(paper_fleet("EXP-U1", 1, scale)):
        totals[(job.split, job.session.scenario, job.session.tool_kg)] += job.session.duration_s / 60.0
    return {k: round(v, 6) for k, v in totals.items()}


def test_half_scale_plans_half_of_tables_i_and_ii() -> None:
    assert _planned_minutes(0.5) == {
        ("train", "free_motion", 0.0): 60.0, ("train", "free_motion", 2.0): 60.0,
        ("train", "free_motion", 5.0): 60.0,
        ("train", "collision_session", 0.0): 35.0, ("train", "collision_session", 2.0): 35.0,
        ("train", "collision_session", 5.0): 35.0,
        ("test", "free_motion", 0.0): 7.5, ("test", "free_motion", 2.0): 7.5,
        ("test", "free_motion", 3.3): 7.5, ("test", "free_motion", 5.0): 7.5,
        ("test", "collision_session", 0.0): 2.5, ("test", "collision_session", 2.0): 2.5,
        ("test", "collision_session", 3.3): 2.5, ("test", "collision_session", 5.0): 2.5,
    }


def test_long_sessions_are_cut_into_parts_of_at_most_ten_minutes() -> None:
    jobs = plan_fleet(paper_fleet("EXP-U1", 1, 1.0))
    free = [j for j in jobs if j.split == "train" and j.session.scenario == "free_motion"
            and j.session.tool_kg == 0.0]
    assert len(free) == 12 and {j.session.duration_s for j in free} == {600.0}
    assert [j.session.time_offset_s for j in free] == [600.0 * p for p in range(12)]


def test_tiny_scales_keep_every_session_at_least_five_seconds() -> None:
    assert set(_planned_minutes(1e-5).values()) == {round(5.0 / 60.0, 6)}


@pytest.mark.parametrize("scale", [0, -1, float("nan"), float("inf"), True])
def test_a_bad_scale_is_refused(scale: float) -> None:
    with pytest.raises(ExperimentDataError, match="scale must be a number > 0"):
        paper_fleet("EXP-U1", 1, scale)


def test_bad_twin_overrides_are_refused_with_the_field() -> None:
    with pytest.raises(ExperimentDataError, match="no_such_section"):
        paper_fleet("EXP-U1", 1, 0.1, twin={"no_such_section": {}})


def test_recordings_are_cached_reused_and_remade_for_another_twin(tmp_path: Path) -> None:
    first = build_dataset(tmp_path, "EXP-U1", 3, 1e-5, jobs=1)
    assert len(first.train) == 6 and len(first.test) == 8
    assert first.minutes("test")["collision_session"] == dict.fromkeys((0.0, 2.0, 3.3, 5.0), round(5 / 60, 6))
    stamps = {f.path: f.path.stat().st_mtime_ns for f in first.train + first.test}
    again = build_dataset(tmp_path, "EXP-U1", 3, 1e-5, jobs=1)
    assert again == first
    assert {f.path: f.path.stat().st_mtime_ns for f in again.train + again.test} == stamps
    other = build_dataset(tmp_path, "EXP-U1", 3, 1e-5, twin={"spread": {"coulomb_rel": 0.05}}, jobs=1)
    assert other.twin_config_sha256 != first.twin_config_sha256
    assert not {f.path for f in other.train} & {f.path for f in first.train}
    train = read_recording(next(f.path for f in first.train if (f.scenario, f.tool_kg) == ("free_motion", 0)))
    test = read_recording(next(f.path for f in first.test if (f.scenario, f.tool_kg) == ("free_motion", 0)))
    assert train.header.extra["twin_config_sha256"] == first.twin_config_sha256
    assert not np.array_equal(train.q_d, test.q_d)  # test motion was never simulated for training
