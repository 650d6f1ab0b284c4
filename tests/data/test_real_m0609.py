"""The import path on the real Doosan M0609 sample (skipped when ../shared is absent).

Labels there come from a hand-held switch and rise up to 20 samples (200 ms at 100 Hz) before the
torque response, so event metrics use a 200 ms onset tolerance and the per-sample AUC leaves out
the first 200 ms of each labelled event.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from pipelines.data.importer import import_file, import_log, load_import_map
from pipelines.data.recording import Recording
from pipelines.data.summary import summarize
from pipelines.evaluate import evaluate_detection, ranking_aucs
from pipelines.evaluate.events import runs_of
from pipelines.models.mob import MOBConfig, MOBFrictionDetector
from pipelines.train.mob_fit import fit_mob

pytestmark = pytest.mark.real_data

MAP = Path(__file__).resolve().parents[2] / "deploy" / "import_maps" / "doosan_m0609.toml"
TOLERANCE_SAMPLES = 20  # 200 ms at 100 Hz


@pytest.fixture(scope="module")
def real(m0609_sample, tmp_path_factory) -> dict[str, Recording]:
    out = tmp_path_factory.mktemp("m0609")
    return {name: import_file(m0609_sample / f"{name}.csv", MAP, m0609_sample / "m0609.urdf",
                              out / f"{name}.parquet")
            for name in ("random_collision_log4", "random_free_log7")}


def tolerant_auc(score: np.ndarray, rec: Recording) -> float:
    """ROC-AUC of a per-sample score, leaving out the first 200 ms of each event (early labels)."""
    keep = np.ones(len(rec), dtype=bool)
    for onset in runs_of(rec.collision, rec.segment_start).start:
        keep[onset:onset + TOLERANCE_SAMPLES] = False
    roc, _ = ranking_aucs(score[keep], rec.collision[keep])
    return roc


def test_both_logs_import_with_the_documented_shape(real):
    coll, free = real["random_collision_log4"], real["random_free_log7"]
    assert (len(coll), len(free)) == (8422, 4194)
    s_coll, s_free = summarize(coll), summarize(free)
    assert (s_coll.events, s_free.events) == (18, 0)
    assert s_coll.time_span_s == pytest.approx(81.7, abs=0.1)
    assert (coll.header.rate_hz, coll.header.source, coll.header.robot_model) == (100.0, "import", "m0609")
    assert np.isfinite(coll.tau_mob).all() and np.isfinite(free.tau_mob).all()
    # DESIGN §4 calibration figures of this arm (observer k0 = 20 /s with rotor inertia)
    for j in s_free.joints:
        assert 0.3 < j.tracking_error_mrad < 2.5 and 1.0 < j.velocity_error_mrad_s < 2.5
    std = [j.tau_mob_std_free_nm for j in s_free.joints]
    assert 12 < std[0] < 16 and 9 < std[1] < 17 and 6 < std[2] < 9 and all(3.5 < s < 6 for s in std[3:])


def test_current_times_constants_equals_the_logged_motor_torque(real, m0609_sample, tmp_path):
    text = MAP.read_text().replace('source = "current"', 'source = "column"\ncolumn = "tau_m{j}"')
    column_map = tmp_path / "tau_m.toml"
    column_map.write_text(text)
    rec = import_log(m0609_sample / "random_free_log7.csv", load_import_map(column_map),
                     m0609_sample / "m0609.urdf")
    np.testing.assert_allclose(rec.tau_m, real["random_free_log7"].tau_m, atol=1e-3)


def test_raw_observer_residual_scores_the_label(real):
    coll, free = real["random_collision_log4"], real["random_free_log7"]
    spread = free.tau_mob.astype(float).std(axis=0)
    score = np.max(np.abs(coll.tau_mob) / spread, axis=1)
    auc = tolerant_auc(score, coll)
    print(f"\nM0609 raw max_j |tau_MOB|/free spread: ROC-AUC {auc:.3f} (200 ms onset tolerance)")
    assert auc >= 0.8


def test_observer_separates_collisions_from_free_motion(real):
    coll, free = real["random_collision_log4"], real["random_free_log7"]
    p95_coll = np.percentile(np.abs(coll.tau_mob[coll.collision]), 95, axis=0)
    p95_free = np.percentile(np.abs(free.tau_mob), 95, axis=0)
    assert np.all(p95_coll[:3] > 1.5 * p95_free[:3])
    det = MOBFrictionDetector(MOBConfig(policy="ksigma"))
    fit_mob(det, [free])
    ext_coll = np.percentile(np.abs(det.external_torque(coll)[coll.collision]), 95, axis=0)
    ext_free = np.percentile(np.abs(det.external_torque(free)[15:]), 95, axis=0)
    print(f"\np95 |tau_ext| collision vs free (Nm): {np.round(ext_coll, 1)} vs {np.round(ext_free, 1)}")
    assert np.all(ext_coll[:3] > 4 * ext_free[:3])


@pytest.mark.parametrize("policy", ["ksigma", "paper"])
def test_mob_friction_detector_on_real_signals(real, policy):
    coll, free = real["random_collision_log4"], real["random_free_log7"]
    det = MOBFrictionDetector(MOBConfig(policy=policy))
    fit_mob(det, [free])
    report = evaluate_detection(det.score(coll), coll.collision, threshold=0.99, cf_ms=10, grace_ms=50,
                                onset_tolerance_ms=200, dt_s=0.01, segments=coll.segment_start)
    dd = report.detection_delay_ms
    print(f"\nM0609 MOB+friction ({policy}, k={det.state.k}): DF {report.missed}/{report.events}, "
          f"DD mean {dd.mean} median {dd.median} ms, FP {report.false_positives} "
          f"in {report.free_motion_hours * 3600:.0f} s = FPn {report.fpn_per_hour:.0f}/h, "
          f"AUC {report.roc_auc:.3f}")
    assert report.events == 18 and report.free_motion_hours > 0
    assert math.isfinite(report.fpn_per_hour) and math.isfinite(report.roc_auc)
    assert report.detected == 0 or math.isfinite(dd.mean)
    if policy == "ksigma":
        assert report.detected >= 12 and report.roc_auc > 0.9
