"""`fleet.publish`: the one checked path from a fine-tune job to the registry (issue 16, item 1)."""

from __future__ import annotations

from pathlib import Path

import pytest
from transfer_helpers import LENIENT_GATES, STRICT_GATES, publish_fixture_baseline, write_gates

from fleet.publish import PublishError, publish_unit_model
from pipelines.jobs.finetune_job import FinetuneJobSpec, run_finetune_job
from registry.api import Registry


def _spec(data, tmp_path: Path, gates: str, folder: str) -> FinetuneJobSpec:
    return FinetuneJobSpec(baseline=data.baseline_dir, target=data.target_upload, source_collisions=data.source_pool,
                           out=tmp_path / folder, holdout_minutes=1.0, max_epochs=1, batch_size=64, threads=1,
                           gates=write_gates(tmp_path, gates, f"{folder}.toml"))


@pytest.fixture
def reg(registry: Registry, transfer_data, tmp_path: Path) -> Registry:
    publish_fixture_baseline(registry, transfer_data.baseline_dir, transfer_data.source_collisions, tmp_path)
    return registry


def test_an_accepted_job_publishes_with_lineage_datasets_and_contract(reg: Registry, transfer_data,
                                                                     tmp_path: Path) -> None:
    spec = _spec(transfer_data, tmp_path, LENIENT_GATES, "job")
    result = run_finetune_job(spec)
    assert result.accepted
    manifest = publish_unit_model(reg, result, spec, baseline_ref="mnn-ur5@production", actor="eol-3")
    assert (manifest.ref, manifest.serial) == ("unit/TGT-3:1", "TGT-3")
    assert manifest.parent is not None and (manifest.parent.name, manifest.parent.version) == ("mnn-ur5", 1)
    names = [d.name for d in manifest.datasets]
    assert len(names) == len(set(names)) and {d.role for d in manifest.datasets} >= {"train", "holdout"}
    hashes = {d.sha256 for d in manifest.datasets}
    import json

    job = json.loads((spec.out / "job.json").read_text())
    uploaded = [f["sha256"] for f in job["target_files"]]  # the upload's files as sent, by file hash
    assert uploaded and {d.sha256 for d in manifest.datasets if d.role == "upload"} == set(uploaded)
    assert hashes == set(sum(job["hashes"]["target"].values(), []) + sum(job["hashes"]["source"].values(), [])
                         + uploaded)
    assert manifest.gate is not None and manifest.gate["accepted"] is True
    assert manifest.contract is not None and manifest.contract.threshold == result.threshold
    assert manifest.hyperparameters.r_col == result.collision_ratio
    assert reg.aliases("unit/TGT-3") == {"candidate": 1}
    assert reg.verify().ok


def test_a_rejected_job_is_never_published(reg: Registry, transfer_data, tmp_path: Path) -> None:
    spec = _spec(transfer_data, tmp_path, STRICT_GATES, "rejected")
    result = run_finetune_job(spec)
    assert not result.accepted
    with pytest.raises(PublishError, match="was not accepted \\(REJECTED by test-lenient: .*never published"):
        publish_unit_model(reg, result, spec, baseline_ref="mnn-ur5@production", actor="eol-3")
    accepted_but_empty = result.model_copy(update={"accepted": True})
    with pytest.raises(PublishError, match="was accepted but has no model file"):
        publish_unit_model(reg, accepted_but_empty, spec, baseline_ref="mnn-ur5@production", actor="eol-3")
    assert [m.name for m in reg.list_models()] == ["mnn-ur5"]
