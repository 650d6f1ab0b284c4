"""The split of the shared real M0609 logs by whole files (skipped when ../shared is absent)."""

from __future__ import annotations

import numpy as np
import pytest

from pipelines.experiments.real_logs import REAL_SPLIT, RealLogsMissing, import_split, real_logs

pytestmark = pytest.mark.real_data


def test_no_log_file_is_in_two_splits():
    names = [name for _, _, files in REAL_SPLIT.values() for name in files]
    assert len(names) == len(set(names))


def test_the_validation_logs_import_once_and_then_come_from_the_cache(shared_dir, tmp_path):
    logs = real_logs(shared_dir, "validation")
    assert [log.path.name for log in logs] == ["tool5kg_log7.csv.gz", "tool5kg_log8.csv.gz",
                                               "tool5kg_log9.csv.gz"]
    first = import_split(shared_dir, "validation", tmp_path)
    cached = sorted(tmp_path.glob("*.parquet"))
    assert len(cached) == 3
    mtimes = [p.stat().st_mtime_ns for p in cached]
    again = import_split(shared_dir, "validation", tmp_path)
    assert [p.stat().st_mtime_ns for p in sorted(tmp_path.glob("*.parquet"))] == mtimes
    assert [r.header.session for r in again] == ["tool5kg_log7", "tool5kg_log8", "tool5kg_log9"]
    assert all(len(a) == len(b) and a.header.rate_hz == 100.0 for a, b in zip(first, again, strict=True))


def test_a_missing_log_is_named(tmp_path):
    with pytest.raises(RealLogsMissing, match=r"tool5kg_log7.csv.gz"):
        real_logs(tmp_path, "validation")


def test_the_observer_recomputed_at_the_import_gain_gives_the_imported_residual(shared_dir, tmp_path):
    from pipelines.experiments.real_labels import with_observer_gain
    from pipelines.experiments.real_logs import nominal_robot

    log7 = import_split(shared_dir, "validation", tmp_path)[:1]
    robot = nominal_robot(shared_dir, "validation")
    same, fast = (with_observer_gain(log7, robot, gain)[0] for gain in (20.0, 100.0))
    assert np.abs(same.tau_mob - log7[0].tau_mob).max() < 1e-3  # Nm, against peaks of ~100 Nm
    assert fast.header.observer_gain == (100.0,) * 6 and len(fast) == len(log7[0])
    assert np.abs(fast.tau_mob - log7[0].tau_mob).max() > 1.0  # a faster observer: a different residual
