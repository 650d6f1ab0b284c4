"""The fine-tune worker: a claimed job runs the real fine-tune job and ends in the right state."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from fleet.service.config import JobParameters
from fleet.service.jobs import JobQueue
from fleet.service.worker import ProgressEvent, build_spec, job_dir, run_job

PARAMS = JobParameters(holdout_minutes=0.5, select_minutes=0.3, max_epochs=1, threads=1, batch_size=512,
                       collision_ratio=0.025)


def file_sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def claimed(home: Path, upload: Path, serial: str = "UR5-T1"):
    queue = JobQueue(home / "service" / "service.sqlite")
    queue.submit(serial, upload, file_sha(upload))
    return queue, queue.claim("test-worker")


def test_the_spec_points_the_fine_tune_job_at_the_upload_and_the_jobs_folder(tiny_fleet, tmp_path: Path):
    queue, job = claimed(tmp_path, tiny_fleet.upload)
    spec = build_spec(job, home=tmp_path, baseline_dir=tiny_fleet.baseline_dir,
                      source_collisions=tiny_fleet.source_collisions, gates=tiny_fleet.lenient_gates, params=PARAMS)
    assert spec.out == tmp_path / "service" / "jobs" / job.job_id == job_dir(tmp_path, job.job_id)
    assert spec.target == [tiny_fleet.upload] and spec.holdout_minutes == 0.5 and spec.max_epochs == 1
    assert spec.threads == 1 and spec.batch_size == 512 and spec.collision_ratio == 0.025


def test_a_job_the_gates_reject_ends_rejected_with_its_reasons_and_no_model(tiny_fleet, tmp_path: Path):
    queue, job = claimed(tmp_path, tiny_fleet.upload)
    events: list[ProgressEvent] = []
    outcome = run_job(job, home=tmp_path, baseline_ref="mnn-ur5@production",
                      source_collisions=tiny_fleet.source_collisions, gates=tiny_fleet.strict_gates,
                      progress=events.append, baseline_dir=tiny_fleet.baseline_dir, params=PARAMS, queue=queue,
                      worker="test-worker")
    assert outcome.state == "rejected", outcome.reasons
    assert outcome.accepted is False and outcome.model is None
    assert any("not enough evidence" in r for r in outcome.reasons)
    out = job_dir(tmp_path, job.job_id)
    assert json.loads((out / "verdict.json").read_text())["accepted"] is False
    assert not (out / "model.onnx").exists()
    stored = queue.get(job.job_id)
    assert stored.state == "rejected" and stored.info["accepted"] is False and stored.info["reasons"]
    assert [e.to_state for e in queue.events(job.job_id)] == ["queued", "running", "gated", "rejected"]
    assert [(e.state, e.step) for e in events] == [("running", "finetune"), ("gated", "gates"),
                                                   ("rejected", "done")]
    assert events[-1].fraction == 1.0


def test_a_job_that_cannot_run_ends_failed_with_the_error(tiny_fleet, tmp_path: Path):
    queue, job = claimed(tmp_path, tiny_fleet.upload)
    outcome = run_job(job, home=tmp_path, baseline_ref="mnn-ur5@production",
                      source_collisions=tiny_fleet.source_collisions, gates=tiny_fleet.lenient_gates,
                      baseline_dir=tmp_path / "no-such-baseline", params=PARAMS, queue=queue, worker="test-worker")
    assert outcome.state == "failed" and outcome.accepted is None
    assert "no-such-baseline" in outcome.reasons[0]
    assert queue.get(job.job_id).state == "failed"
    assert [e.to_state for e in queue.events(job.job_id)] == ["queued", "running", "failed"]


def test_an_accepted_job_is_published_signed_with_lineage_to_the_baseline(tiny_fleet, fleet_home: Path):
    from registry.api import Registry

    queue, job = claimed(fleet_home, tiny_fleet.upload)
    outcome = run_job(job, home=fleet_home, baseline_ref="mnn-ur5@production",
                      source_collisions=tiny_fleet.source_collisions, gates=tiny_fleet.lenient_gates,
                      baseline_dir=tiny_fleet.baseline_dir, params=PARAMS, queue=queue, worker="test-worker",
                      actor="fleet-service")
    assert outcome.state == "published", outcome.reasons
    assert outcome.model is not None and (outcome.model.name, outcome.model.version) == ("unit/UR5-T1", 1)
    assert outcome.model.parent == "mnn-ur5:1"
    stored = queue.get(job.job_id)
    assert stored.state == "published" and stored.info["model"]["sha256"] == outcome.model.sha256
    with Registry.open_home(fleet_home) as reg:
        manifest = reg.resolve("unit/UR5-T1@candidate")
        assert manifest.version == 1 and manifest.serial == "UR5-T1"
        assert (manifest.parent.name, manifest.parent.version) == ("mnn-ur5", 1)
        assert manifest.signature is not None and manifest.artifact.sha256 == outcome.model.sha256
        assert manifest.gate["accepted"] is True
        uploads = [d for d in manifest.datasets if d.role == "upload"]
        assert [(d.sha256, d.uri) for d in uploads] == [(file_sha(tiny_fleet.upload), str(tiny_fleet.upload))]
        assert reg.verify().ok
    assert [e.to_state for e in queue.events(job.job_id)] == ["queued", "running", "gated", "published"]
    # the same job run again (its worker died after publishing, before recording it) publishes nothing new
    again = run_job(job, home=fleet_home, baseline_ref="mnn-ur5@production",
                    source_collisions=tiny_fleet.source_collisions, gates=tiny_fleet.lenient_gates,
                    baseline_dir=tiny_fleet.baseline_dir, params=PARAMS)
    assert again.state == "published" and again.model == outcome.model
    with Registry.open_home(fleet_home) as reg:
        assert [m.version for m in reg.list_models(prefix="unit/UR5-T1")] == [1]
