"""The fine-tune worker: a claimed job runs the real fine-tune job and ends in the right state."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from fleet.service.config import JobParameters
from fleet.service.jobs import JobQueue
from fleet.service.worker import ProgressEvent, build_spec, job_dir, run_job

PARAMS = JobParameters(holdout_minutes=0.5, select_minutes=0.3, max_epochs=1, threads=1, batch_size=512)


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
