"""Issue 3's evidence at CI scale: the trained MNN detects on twin data and beats MOB + friction.

As in the paper (three models per configuration, averaged), three MNNs from seeds 0, 1 and 2 are held
against the deterministic MOB + friction detector, on the sums over the three (= means): one network at
this scale is not evidence either way (which borderline collision reaches 0.99 moves with float-level
details of training, i.e. with the CPU and its BLAS kernels).

The MOB here uses the paper's threshold policy (25 % / 100 % of the maximum training error), the
detector reference/003 compares against. Against the k·σ policy (beyond the paper, k tuned for event
F1 on the training data) the MNN does not dominate at this scale: on the CI VM the three MNNs missed
(5, 2, 3) of 49 with (1, 1, 0) false alarms, MOB k·σ 3 with 5, i.e. about the same misses at a fifth of
the false alarms. At 1/4 of the paper's data the MNN does beat it (docs/experiments/existing.md).
"""

import math

import pytest

from pipelines.data.recording import read_recording
from pipelines.evaluate.scoring import evaluate_detectors
from pipelines.models import load_detector
from pipelines.models.mob import MOBConfig, MOBFrictionDetector
from pipelines.sim import Session, simulate, twin_config
from pipelines.train import train_detector
from pipelines.train.mob_fit import fit_mob

SETTINGS = {"threshold": 0.99, "cf_ms": 1, "grace_ms": 50}


@pytest.fixture(scope="module")
def held_out_sessions():
    """Two minutes of collisions and two of free motion per source unit and tool, never trained on."""
    twin = twin_config("ur5")
    return [simulate(twin, Session(serial, 3, scenario, tool, 120, session=f"test-{scenario}"))
            for serial, tool in (("SRC-1", 2.0), ("SRC-2", 0.0))
            for scenario in ("collision_session", "free_motion")]


def test_mnn_beats_the_model_based_detector_on_held_out_twin_data(transfer_data, held_out_sessions):
    """At CI scale (10 min of collisions, 4 min free, 40 epochs of batch 512), three seeds summed."""
    training = transfer_data.source_collisions + transfer_data.source_free
    mnns = [load_detector(transfer_data.baseline_dir)]
    mnns += [train_detector("mnn", "ver4", training, **transfer_data.baseline_training, seed=s) for s in (1, 2)]
    mob_fit = [read_recording(p) for p in transfer_data.source_collisions]
    ksigma = MOBFrictionDetector(MOBConfig(policy="ksigma"))
    fit_mob(ksigma, mob_fit)
    paper = MOBFrictionDetector(MOBConfig(policy="paper"))
    fit_mob(paper, mob_fit)
    per_seed = [evaluate_detectors([m], held_out_sessions, **SETTINGS) for m in mnns]
    k = evaluate_detectors([ksigma], held_out_sessions, **SETTINGS)
    p = evaluate_detectors([paper], held_out_sessions, **SETTINGS)
    for report in (*per_seed, k, p):
        assert report.events >= 40
        assert math.isfinite(report.df_rate) and math.isfinite(report.fpn_per_hour)
    missed = sum(r.missed for r in per_seed)
    alarms = sum(r.false_positives for r in per_seed)
    print(f"MNN per seed (missed, FP): {[(r.missed, r.false_positives) for r in per_seed]} of {k.events}; "
          f"MOB k-sigma: ({k.missed}, {k.false_positives}); MOB paper: ({p.missed}, {p.false_positives})")
    n = len(per_seed)
    fewer_misses = missed < n * p.missed and alarms <= n * p.false_positives
    fewer_alarms = alarms < n * p.false_positives and missed <= n * p.missed
    assert fewer_misses or fewer_alarms
    assert alarms < n * k.false_positives or missed < n * k.missed  # better than k·σ in at least one
