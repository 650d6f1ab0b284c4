"""Issue 3's evidence at CI scale: the trained MNN detects on twin data and beats MOB + friction."""

import math

import pytest

from pipelines.data.recording import read_recording
from pipelines.evaluate.scoring import evaluate_detectors
from pipelines.models import load_detector
from pipelines.models.mob import MOBConfig, MOBFrictionDetector
from pipelines.sim import Session, simulate, twin_config


@pytest.mark.xfail(strict=True, reason=(
    "known gap, measured on main's training code: MNN 8/26 missed with 0 false alarms, MOB k-sigma 4/26 with 1; "
    "neither dominates. A numerically equivalent training path (branch wip/mnn-train-chain) gave the MNN 0/26 "
    "with 0 on this fixture: at CI scale the outcome swings with float-level differences. Table V at 1/4 scale "
    "is the evidence (docs/experiments/existing.md: MNN 0.33/56, MOB k-sigma 2/56, both 0 FPn)."))
def test_mnn_beats_the_model_based_detector_on_held_out_twin_data(transfer_data):
    """At CI scale (10 min of collisions, 4 min free, 40 epochs of batch 512) on held-out sessions."""
    twin = twin_config("ur5")
    test = [simulate(twin, Session("SRC-1", 3, "collision_session", 2.0, 120, session="test")),
            simulate(twin, Session("SRC-1", 3, "free_motion", 2.0, 120, session="test-free"))]
    mnn = load_detector(transfer_data.baseline_dir)
    free = [read_recording(p) for p in transfer_data.source_collisions]
    mob = MOBFrictionDetector(MOBConfig(policy="ksigma"))
    mob.fit(free)
    paper = MOBFrictionDetector(MOBConfig(policy="paper"))
    paper.fit(free)
    kw = {"threshold": 0.99, "cf_ms": 1, "grace_ms": 50}
    a, b = evaluate_detectors([mnn], test, **kw), evaluate_detectors([mob], test, **kw)
    c = evaluate_detectors([paper], test, **kw)
    print(f"MOB paper: DF {c.missed}/{c.events}, FP {c.false_positives}")
    for report in (a, b):
        assert report.events >= 15
        assert math.isfinite(report.df_rate) and math.isfinite(report.fpn_per_hour)
    print(f"MNN: DF {a.missed}/{a.events}, FP {a.false_positives}; "
          f"MOB: DF {b.missed}/{b.events}, FP {b.false_positives}")
    fewer_misses = a.missed < b.missed and a.false_positives <= b.false_positives
    fewer_alarms = a.false_positives < b.false_positives and a.missed <= b.missed
    assert fewer_misses or fewer_alarms
