import hashlib
import json
import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

import pipelines.export.onnx_artifact as artifact
from fleet.cli import app
from pipelines.acceptance.gates import load_gates
from pipelines.evaluate import evaluate_many
from pipelines.export import load_onnx_detector, score_recording_onnx
from pipelines.jobs.finetune_job import FinetuneJobError, FinetuneJobSpec, run_finetune_job
from pipelines.models import load_detector
from pipelines.train.mob_fit import fit_mob

LENIENT = (Path(__file__).resolve().parents[1] / "lenient_gates.toml").read_text()


def _gates(tmp_path: Path, text: str = LENIENT) -> Path:
    path = tmp_path / "gates.toml"
    path.write_text(text)
    return path


def _spec(data, tmp_path: Path, **kw) -> FinetuneJobSpec:
    return FinetuneJobSpec(baseline=data.baseline_dir, target=data.target_upload,
                           source_collisions=data.source_pool, out=tmp_path / "job", holdout_minutes=1.0,
                           max_epochs=2, **kw)


def test_accepted_job_exports_a_model_that_scores_like_torch(transfer_data, tmp_path):
    result = run_finetune_job(_spec(transfer_data, tmp_path, gates=_gates(tmp_path)))
    assert result.accepted and result.model_path == tmp_path / "job" / "model.onnx"
    out = tmp_path / "job"
    assert {"verdict.json", "job.json", "curves.csv", "report.json", "model.onnx"} <= {p.name for p in out.iterdir()}
    job = json.loads((out / "job.json").read_text())
    assert job["split_minutes"]["target"]["holdout"] == pytest.approx(1.0)
    assert not set(job["hashes"]["target"]["holdout"]) & set(job["hashes"]["target"]["train"])
    artifact = load_onnx_detector(result.model_path)
    assert set(json.loads(artifact.metadata["training_data_sha256"])) == set(
        job["hashes"]["target"]["train"] + job["hashes"]["source"]["train"])
    # the ONNX scorer and the torch scorer give the same DD / DF / FPn on held-out data
    torch_detector = load_detector(out / "detector")
    from pipelines.data.recording import read_recording
    from pipelines.train.mixture import split_source

    held = split_source([read_recording(p) for p in transfer_data.source_pool], 0.3).holdout
    kw = {"threshold": 0.99, "cf_ms": 3, "grace_ms": 50}
    a = evaluate_many([(torch_detector.score(r), r.collision, r.header.tool_mass_kg) for r in held], **kw)
    b = evaluate_many([(score_recording_onnx(artifact, r), r.collision, r.header.tool_mass_kg) for r in held], **kw)
    assert (a.events, a.missed, a.false_positives, a.detection_delay_ms) == (
        b.events, b.missed, b.false_positives, b.detection_delay_ms)


def test_failing_gate_gives_a_verdict_with_the_reason_and_no_model(transfer_data, tmp_path):
    strict = LENIENT.replace("min_collisions = 1", "min_collisions = 100000")
    result = run_finetune_job(_spec(transfer_data, tmp_path, gates=_gates(tmp_path, strict)))
    assert not result.accepted and result.model_path is None
    assert not (tmp_path / "job" / "model.onnx").exists()
    verdict = json.loads((tmp_path / "job" / "verdict.json").read_text())
    failed = [c for c in verdict["checks"] if not c["passed"]]
    assert [c["name"] for c in failed] == ["evidence.collisions"]
    assert "at least 1e+05 needed" in failed[0]["reason"]


def test_the_baselines_own_training_collisions_are_refused_as_evidence(transfer_data, tmp_path):
    spec = _spec(transfer_data, tmp_path, gates=_gates(tmp_path))
    result = run_finetune_job(spec.model_copy(update={"source_collisions": transfer_data.source_collisions}))
    assert not result.accepted and result.model_path is None
    [failed] = result.verdict.failures
    assert failed.name == "evidence.source_holdout_unseen" and failed.measured == 4
    assert "4 of 4 recordings the baseline was trained on" in failed.reason


def _cli_args(data, out: Path, gates: Path) -> list[str]:
    """`fleet finetune` arguments for a one-epoch job on the test fleet."""
    args = ["finetune", "--baseline", str(data.baseline_dir), "--out", str(out), "--holdout-minutes", "1",
            "--max-epochs", "1", "--gates", str(gates), "--collision-ratio", "0.025"]
    args += [x for p in data.target_upload for x in ("--target", str(p))]
    return args + [x for p in data.source_pool for x in ("--source-collisions", str(p))]


def test_cli_exit_codes(transfer_data, tmp_path):
    runner = CliRunner()
    base = _cli_args(transfer_data, tmp_path / "cli", _gates(tmp_path))
    ok = runner.invoke(app, base + ["--batch-size", "64", "--threads", "1"])
    assert ok.exit_code == 0, ok.output
    hyper = json.loads((tmp_path / "cli" / "manifest_extra.json").read_text())["hyperparameters"]
    assert hyper["r_col"] == 0.025 and hyper["extra"]["batch_size"] == 64
    trained = load_detector(tmp_path / "cli" / "detector").training_config["finetune"]["config"]
    assert (trained["batch_size"], trained["num_threads"]) == (64, 1)
    bad = runner.invoke(app, base + ["--holdout-minutes", "60"])
    assert bad.exit_code == 2 and "leaves 0.0 min to train on" in bad.output
    bad_ratio = runner.invoke(app, base + ["--collision-ratio", "lots"])
    assert bad_ratio.exit_code == 2


def test_an_export_that_fails_after_the_gates_passed_is_an_error_that_keeps_the_verdict(transfer_data, tmp_path,
                                                                                        monkeypatch):
    monkeypatch.setattr(artifact, "PARITY_TOLERANCE", -1.0)  # inject the fault: no export can pass parity
    out = tmp_path / "cli"
    args = _cli_args(transfer_data, out, _gates(tmp_path)) + ["--batch-size", "64", "--threads", "1"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2, result.output  # an error, not "rejected by gates" (1)
    assert "the gates passed but no model was exported" in result.output and "differs from torch" in result.output
    assert json.loads((out / "verdict.json").read_text())["accepted"] is True
    assert json.loads((out / "report.json").read_text())["model_path"] is None
    assert not list(out.glob("*.onnx")) and not list(out.glob(".model.onnx.*"))


def test_baseline_must_be_a_neural_detector(transfer_data, tmp_path):
    from pipelines.data.recording import read_recording
    from pipelines.models.mob import MOBFrictionDetector

    mob = MOBFrictionDetector()
    fit_mob(mob, [read_recording(transfer_data.target_upload[0])])
    mob.save(tmp_path / "mob")
    spec = _spec(transfer_data, tmp_path, gates=_gates(tmp_path))
    with pytest.raises(FinetuneJobError, match="baseline must be a neural detector"):
        run_finetune_job(spec.model_copy(update={"baseline": tmp_path / "mob"}))


def test_auto_collision_ratio_reports_each_try_and_the_target_it_searched_for(transfer_data, tmp_path):
    from pipelines.jobs.finetune_job import LineSearch

    gates = _gates(tmp_path)
    spec = _spec(transfer_data, tmp_path, gates=gates, collision_ratio="auto",
                 select_minutes=1.0, line_search=LineSearch(max_tries=2))
    result = run_finetune_job(spec)
    ref, limit = result.reference, load_gates(gates).detection.dd_mean_ms_max
    expected = limit if ref["dd_mean_ms"] is None else min(ref["dd_mean_ms"] * 1.2, limit)
    assert ref["target_dd_mean_ms"] == pytest.approx(expected)
    assert 1 <= len(result.tries) <= 2 and sum(t.chosen for t in result.tries) == 1
    assert result.collision_ratio == next(t.collision_ratio for t in result.tries if t.chosen)
    written = json.loads((spec.out / "job.json").read_text())
    assert written["reference"]["target_dd_mean_ms"] == pytest.approx(expected)
    assert [t["collision_ratio"] for t in written["tries"]] == [t.collision_ratio for t in result.tries]


def test_the_same_job_gives_the_same_model_bytes_wherever_the_baseline_folder_lives(transfer_data, tmp_path):
    moved = shutil.copytree(transfer_data.baseline_dir, tmp_path / "elsewhere" / transfer_data.baseline_dir.name)
    gates = _gates(tmp_path)
    runs = [run_finetune_job(_spec(transfer_data, tmp_path / name, gates=gates)
                             .model_copy(update={"baseline": base, "max_epochs": 1}))
            for name, base in (("a", transfer_data.baseline_dir), ("b", moved))]
    assert all(r.model_path is not None for r in runs)
    a, b = (hashlib.sha256(r.model_path.read_bytes()).hexdigest() for r in runs)
    assert a == b
    assert load_onnx_detector(runs[1].model_path).metadata["baseline"] == transfer_data.baseline_dir.name
