"""Summary statistics of a recording (what `fleet inspect` prints)."""

from __future__ import annotations

import numpy as np
import pytest

from pipelines.data.summary import collision_event_count, free_motion_mask, summarize


def test_summary_figures_on_a_hand_built_recording(recording_factory):
    rec = recording_factory(n=1000, seed=1, rate_hz=100.0)
    rec.signals["q_d"][:] = rec.q + np.array([1, 2, 3, 4, 5, 6], dtype=np.float32) * 1e-3
    rec.signals["dq_d"][:] = rec.dq - np.float32(5e-3)
    rec.collision[:] = False
    rec.collision[100:150] = True   # event 1
    rec.collision[400:420] = True   # event 2 ...
    rec.collision[420:430] = True   # ... same run
    rec.segment_start[425] = True   # a segment break splits it: event 3
    s = summarize(rec)
    assert (s.samples, s.rate_hz, s.segments, s.events) == (1000, 100.0, 2, 3)
    assert s.duration_s == 10.0 and s.time_span_s == pytest.approx(9.99)
    assert s.label_fraction == pytest.approx(80 / 1000)
    free = ~rec.collision & ~rec.segment_start
    assert s.free_motion_s == pytest.approx(free.sum() / 100.0)
    for j, joint in enumerate(s.joints):
        assert joint.joint == j + 1
        assert joint.tracking_error_mrad == pytest.approx(j + 1, rel=1e-3)
        assert joint.velocity_error_mrad_s == pytest.approx(5.0, rel=1e-3)
        std = float(rec.tau_mob[free, j].astype(float).std())
        assert joint.tau_mob_std_free_nm == pytest.approx(std, rel=1e-9)
        p95 = np.percentile(np.abs(rec.tau_mob[rec.collision, j].astype(float)), 95)
        assert joint.tau_mob_p95_collision_nm == pytest.approx(p95)


def test_free_motion_recording_has_no_collision_figures(recording_factory):
    rec = recording_factory(n=200, seed=2)
    rec.collision[:] = False
    s = summarize(rec)
    assert s.events == 0 and s.label_fraction == 0.0
    assert all(j.tau_mob_p95_collision_nm is None for j in s.joints)
    assert free_motion_mask(rec).sum() == 199


def test_event_count_edges():
    seg = np.array([True, False, False, True, False])
    assert collision_event_count(np.array([1, 1, 1, 1, 1], bool), seg) == 2
    assert collision_event_count(np.array([0, 1, 0, 1, 0], bool), seg) == 2
    assert collision_event_count(np.zeros(5, bool), seg) == 0
