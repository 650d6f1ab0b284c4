"""The Python API the fleet service uses: publish, resolve, aliases with history, verify, gc, export."""

from __future__ import annotations

import json
import os
import sqlite3
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
from blob_backends import overwrite_blob

from registry.api import Registry
from registry.errors import AliasHistoryError, IntegrityError, ManifestError, NotFoundError, SigningKeyError
from registry.home import resolve_home
from registry.maintenance import verify_export
from registry.manifest import ArtifactContract, ManifestExtra

LAYOUT = "[batch, 6 joints, 5 steps x F features]"  # as tests/registry/conftest.py writes it
Onnx = Callable[..., bytes]
Extra = Callable[..., ManifestExtra]
REPO = Path(__file__).resolve().parents[2]


def _sql(reg: Registry, statement: str, *params: object) -> None:
    """Change the database behind the registry's back, as an attacker or a bad disk would."""
    with sqlite3.connect(reg.root / "registry.sqlite") as conn:
        conn.execute(statement, params)


def _tamper_blob(reg: Registry, digest: str, data: bytes) -> None:
    overwrite_blob(reg.store, digest, data)


def test_versions_are_monotonic_per_name_and_every_reference_form_resolves(registry: Registry,
                                                                           onnx_bytes: Onnx) -> None:
    published = [registry.publish(onnx_bytes(i), name="mnn-ur5", kind="baseline", actor="qe")
                 for i in range(3)]
    other = registry.publish(onnx_bytes(9), name="mnn-m0609", kind="baseline", actor="qe")
    assert [m.version for m in published] == [1, 2, 3] and other.version == 1
    registry.set_alias("mnn-ur5:2", "production", actor="qe")
    assert registry.resolve("mnn-ur5") == published[2]
    assert registry.resolve("mnn-ur5:1") == published[0]
    assert registry.resolve("mnn-ur5@production") == published[1]
    assert registry.read_artifact("mnn-ur5@production") == onnx_bytes(1)
    with registry.open_artifact("mnn-ur5:1") as stream:
        assert stream.read() == onnx_bytes(0)
    assert [(m.name, m.version, m.aliases) for m in registry.list_models()] == [
        ("mnn-m0609", 1, []), ("mnn-ur5", 1, []), ("mnn-ur5", 2, ["production"]), ("mnn-ur5", 3, [])]
    assert [m.version for m in registry.list_models("mnn-u")] == [1, 2, 3]


def test_unit_model_records_lineage_and_training_fields(registry: Registry, onnx_bytes: Onnx,
                                                        training_extra: Extra) -> None:
    registry.publish(onnx_bytes(0), name="mnn-ur5", kind="baseline")
    extra = training_extra(0.025, 12.7, parent=("mnn-ur5", 1))
    unit = registry.publish(onnx_bytes(5), name="unit/UR5-0042", kind="unit", serial="UR5-0042", extra=extra)
    assert (unit.name, unit.version, unit.serial) == ("unit/UR5-0042", 1, "UR5-0042")
    assert unit.parent is not None and (unit.parent.name, unit.parent.version) == ("mnn-ur5", 1)
    assert unit.hyperparameters == extra.hyperparameters
    assert unit.datasets == extra.datasets and unit.metrics == extra.metrics and unit.gate == extra.gate
    assert unit.software["torch"] == "2.13.0" and "cryptography" in unit.software
    assert unit.artifact.onnx_metadata == {"model_version": "5", "threshold": "0.99", "feature_version": "ver4",
                                           "input_layout": LAYOUT, "cf_ms": "3.0", "training_data_sha256": "[]",
                                           "detector": "mnn"}
    assert unit.contract == ArtifactContract(model_version="5", threshold=0.99, input_layout=LAYOUT,
                                             feature_version="ver4")
    assert registry.resolve("unit/UR5-0042:1") == unit


def test_publish_from_a_file_records_its_name(registry: Registry, onnx_bytes: Onnx, tmp_path: Path) -> None:
    path = tmp_path / "mnn-ur5.onnx"
    path.write_bytes(onnx_bytes(3))
    manifest = registry.publish(path, name="mnn-ur5", kind="baseline")
    assert manifest.artifact.filename == "mnn-ur5.onnx" and manifest.artifact.size == len(onnx_bytes(3))


@pytest.mark.parametrize("kwargs, fragment", [
    ({"name": "unit/SN1", "kind": "unit"}, "needs the unit's serial"),
    ({"name": "unit/SN1", "kind": "unit", "serial": "SN2"}, "must be named 'unit/SN2'"),
    ({"name": "unit/SN1", "kind": "baseline"}, "are for unit models"),
    ({"name": "mnn-ur5", "kind": "baseline", "extra": ManifestExtra(name="mnn-m0609")},
     "extra manifest says name 'mnn-m0609'"),
    ({"name": "mnn-ur5", "kind": "baseline", "extra": ManifestExtra.model_validate(
        {"parent": {"name": "mnn-old", "version": 1}})}, "parent mnn-old:1 is not in the registry"),
])
def test_publish_refuses_an_inconsistent_model(registry: Registry, onnx_bytes: Onnx,
                                               kwargs: dict[str, object], fragment: str) -> None:
    with pytest.raises(ManifestError, match=fragment):
        registry.publish(onnx_bytes(0), **kwargs)  # type: ignore[arg-type]
    assert registry.list_models() == [] and list(registry.store.digests()) == []


def test_a_unit_model_cannot_be_a_parent(registry: Registry, onnx_bytes: Onnx) -> None:
    registry.publish(onnx_bytes(1), name="unit/SN1", kind="unit", serial="SN1")
    extra = ManifestExtra.model_validate({"parent": {"name": "unit/SN1", "version": 1}})
    with pytest.raises(ManifestError, match="is a unit model, not a baseline"):
        registry.publish(onnx_bytes(2), name="unit/SN2", kind="unit", serial="SN2", extra=extra)


def test_publish_without_a_signing_key_says_to_run_keygen(tmp_path: Path, onnx_bytes: Onnx) -> None:
    with Registry(tmp_path / "reg") as reg, pytest.raises(SigningKeyError, match="fleet registry keygen"):
        reg.publish(onnx_bytes(0), name="mnn-ur5", kind="baseline")


def test_lookups_that_fail_say_what_exists(registry: Registry, onnx_bytes: Onnx) -> None:
    registry.publish(onnx_bytes(0), name="mnn-ur5", kind="baseline")
    registry.set_alias("mnn-ur5:1", "candidate")
    with pytest.raises(NotFoundError, match=r"no model named 'mnn-ur6' .*\(did you mean mnn-ur5\?\)"):
        registry.resolve("mnn-ur6")
    with pytest.raises(NotFoundError, match=r"mnn-ur5 has no version 4 \(latest is 1\)"):
        registry.resolve("mnn-ur5:4")
    with pytest.raises(NotFoundError, match=r"mnn-ur5 has no alias 'production' \(its aliases: candidate\)"):
        registry.resolve("mnn-ur5@production")


def test_every_alias_move_is_logged_with_who_when_from_to_why(registry: Registry, onnx_bytes: Onnx,
                                                             training_extra: Extra) -> None:
    for i in range(2):
        registry.publish(onnx_bytes(i), name="unit/SN7", kind="unit", serial="SN7",
                         extra=training_extra(0.025, 12.0))
    first = registry.set_alias("unit/SN7:1", "candidate", actor="worker", reason="passed gates")
    registry.set_alias("unit/SN7:2", "candidate", actor="alice", reason="retrained")
    assert registry.set_alias("unit/SN7:2", "candidate", actor="bob", reason="duplicate ack") is None
    moves = registry.history("unit/SN7@candidate")
    assert [(m.actor, m.action, m.from_version, m.to_version, m.reason) for m in moves] == [
        ("worker", "set_alias", None, 1, "passed gates"), ("alice", "set_alias", 1, 2, "retrained")]
    assert moves[0] == first and moves[0].at <= moves[1].at and moves[0].at.tzinfo is not None
    everything = registry.history("unit/SN7")
    assert [e.action for e in everything] == ["publish", "publish", "set_alias", "set_alias"]


def test_rollback_restores_the_previous_target_and_logs_it(registry: Registry, onnx_bytes: Onnx) -> None:
    for i in range(3):
        registry.publish(onnx_bytes(i), name="mnn-ur5", kind="baseline")
        registry.set_alias(f"mnn-ur5:{i + 1}", "production", actor="qe")
    event = registry.rollback("mnn-ur5@production", actor="alice", reason="FPn regression on SN12")
    assert (event.action, event.from_version, event.to_version, event.actor, event.reason) == (
        "rollback", 3, 2, "alice", "FPn regression on SN12")
    assert registry.resolve("mnn-ur5@production").version == 2
    assert registry.rollback("mnn-ur5@production").to_version == 1
    with pytest.raises(AliasHistoryError, match="no earlier target in its history"):
        registry.rollback("mnn-ur5@production")
    assert registry.resolve("mnn-ur5@production").version == 1
    registry.set_alias("mnn-ur5:3", "production")
    assert registry.rollback("mnn-ur5@production").to_version == 1
    history = registry.history("mnn-ur5@production")
    assert [(e.action, e.from_version, e.to_version) for e in history] == [
        ("set_alias", None, 1), ("set_alias", 1, 2), ("set_alias", 2, 3), ("rollback", 3, 2),
        ("rollback", 2, 1), ("set_alias", 1, 3), ("rollback", 3, 1)]


def test_rollback_of_an_alias_never_set(registry: Registry, onnx_bytes: Onnx) -> None:
    registry.publish(onnx_bytes(0), name="mnn-ur5", kind="baseline")
    with pytest.raises(NotFoundError, match="has never been set"):
        registry.rollback("mnn-ur5@production")


def test_gc_removes_only_unreferenced_blobs(registry: Registry, onnx_bytes: Onnx) -> None:
    kept = [registry.publish(onnx_bytes(i % 2), name=("mnn-ur5", "mnn-m0609")[i // 2], kind="baseline")
            for i in range(3)]
    orphan = registry.store.put_bytes(b"left behind by a crashed publish")
    dry = registry.gc(dry_run=True, actor="qe")
    assert (dry.removed, dry.kept, dry.bytes_freed) == ([orphan.sha256], 2, orphan.size)
    assert registry.store.size(orphan.sha256) == orphan.size
    report = registry.gc(actor="qe")
    assert report.removed == [orphan.sha256] and report.kept == 2
    assert registry.store.size(orphan.sha256) is None
    assert sorted(registry.store.digests()) == sorted({m.artifact.sha256 for m in kept})
    assert registry.verify().ok and registry.gc(actor="qe").removed == []
    gc_events = [(e.actor, e.reason) for e in registry.audit_log() if e.action == "gc"]
    assert gc_events == [("qe", f"removed 1 unreferenced blob(s), {orphan.size} bytes")]


def test_a_gc_between_blob_write_and_commit_cannot_orphan_the_new_model(
    registry: Registry, onnx_bytes: Onnx, monkeypatch: pytest.MonkeyPatch
) -> None:
    original = registry._put
    gc_reports = []

    def put_then_gc(artifact: bytes) -> object:
        info = original(artifact)
        if not gc_reports:  # a janitor's gc lands right after the blob write, before the commit
            gc_reports.append(registry.gc(actor="janitor"))
        return info

    monkeypatch.setattr(registry, "_put", put_then_gc)
    manifest = registry.publish(onnx_bytes(0), name="mnn-ur5", kind="baseline")
    assert gc_reports[0].removed == [manifest.artifact.sha256]
    assert registry.verify().ok and registry.read_artifact(manifest.ref) == onnx_bytes(0)


def test_verify_names_a_tampered_blob(registry: Registry, onnx_bytes: Onnx) -> None:
    a = registry.publish(onnx_bytes(0), name="mnn-ur5", kind="baseline")
    registry.publish(onnx_bytes(0), name="mnn-m0609", kind="baseline")  # the same bytes, another name
    registry.publish(onnx_bytes(1), name="mnn-ur5", kind="baseline")
    _tamper_blob(registry, a.artifact.sha256, b"\x00" * a.artifact.size)
    report = registry.verify()
    assert report.checked == 3 and not report.ok
    assert [(p.ref, p.what) for p in report.problems] == [("mnn-m0609:1", "blob"), ("mnn-ur5:1", "blob")]
    assert f"blob {a.artifact.sha256}: content hashes to" in report.problems[0].detail
    with pytest.raises(IntegrityError, match="altered or corrupted"):
        registry.read_artifact("mnn-ur5:1")
    assert registry.verify("mnn-ur5:2").ok


def test_verify_names_a_tampered_manifest(registry: Registry, onnx_bytes: Onnx,
                                          training_extra: Extra) -> None:
    registry.publish(onnx_bytes(0), name="mnn-ur5", kind="baseline", extra=training_extra(0.025, 30.0))
    registry.publish(onnx_bytes(1), name="mnn-ur5", kind="baseline")
    stored = registry.resolve("mnn-ur5:1").model_dump(mode="json")
    stored["metrics"]["dd_mean_ms"] = 9.5  # make a failed model look good
    _sql(registry, "UPDATE models SET manifest_json = ? WHERE version = 1", json.dumps(stored))
    report = registry.verify()
    assert [(p.ref, p.what) for p in report.problems] == [("mnn-ur5:1", "signature")]
    assert "signature does not match its content" in report.problems[0].detail


def test_verify_names_a_record_that_disagrees_with_its_manifest(registry: Registry, onnx_bytes: Onnx) -> None:
    registry.publish(onnx_bytes(0), name="mnn-ur5", kind="baseline")
    other = registry.publish(onnx_bytes(1), name="mnn-ur5", kind="baseline")
    _sql(registry, "UPDATE models SET artifact_sha256 = ? WHERE version = 1", other.artifact.sha256)
    problems = registry.verify("mnn-ur5:1").problems
    assert [p.what for p in problems] == ["record", "audit"]
    assert problems[0].detail.startswith(f"artifact sha256: record says '{other.artifact.sha256}'")
    assert problems[1].detail == (f"mnn-ur5:1: artifact {other.artifact.sha256[:12]} is not the one its "
                                  "publish event names")


def test_verify_names_a_stored_manifest_of_unknown_schema(registry: Registry, onnx_bytes: Onnx) -> None:
    registry.publish(onnx_bytes(0), name="mnn-ur5", kind="baseline")
    stored = registry.resolve("mnn-ur5:1").model_dump(mode="json") | {"schema_version": 9}
    _sql(registry, "UPDATE models SET manifest_json = ?", json.dumps(stored))
    problems = registry.verify().problems
    assert [(p.ref, p.what) for p in problems] == [("mnn-ur5:1", "manifest")]
    assert "schema_version 9" in problems[0].detail


def test_export_gives_a_unit_everything_it_needs(registry: Registry, onnx_bytes: Onnx,
                                                 tmp_path: Path) -> None:
    registry.publish(onnx_bytes(4), name="unit/SN9", kind="unit", serial="SN9")
    result = registry.export("unit/SN9:1", tmp_path / "out")
    assert result.artifact.name == "unit-SN9-v1.onnx" and result.manifest.name == "unit-SN9-v1.manifest.json"
    assert result.artifact.read_bytes() == onnx_bytes(4)
    registry.close()
    os.rename(registry.root, tmp_path / "registry-gone")
    manifest = verify_export(result.artifact, result.manifest, result.public_key)
    assert manifest.ref == "unit/SN9:1"
    result.artifact.write_bytes(onnx_bytes(5))
    with pytest.raises(IntegrityError, match="does not match the manifest"):
        verify_export(result.artifact, result.manifest, result.public_key)


def test_diff_shows_hyperparameters_datasets_metrics_and_gates(registry: Registry, onnx_bytes: Onnx,
                                                               training_extra: Extra) -> None:
    registry.publish(onnx_bytes(0), name="mnn-ur5", kind="baseline", extra=training_extra(0.025, 12.7))
    registry.publish(onnx_bytes(1), name="mnn-ur5", kind="baseline",
                     extra=training_extra(0.1, 10.2, passed=False))
    result = registry.diff("mnn-ur5:1", "mnn-ur5:2")
    changes = {(e.section, e.key): (e.a, e.b, e.delta) for e in result.changes}
    assert changes[("hyperparameters", "r_col")] == (0.025, 0.1, pytest.approx(0.075))
    assert changes[("metrics", "dd_mean_ms")] == (12.7, 10.2, pytest.approx(-2.5))
    assert changes[("gate", "accepted")] == (True, False, None)
    assert changes[("model", "version")] == (1, 2, 1.0)
    assert not any(section == "datasets" for section, _ in changes)


def test_home_resolution_order(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("FLEET_HOME", str(tmp_path / "env-home"))
    assert resolve_home(tmp_path / "explicit") == tmp_path / "explicit"
    assert resolve_home(None) == tmp_path / "env-home"
    monkeypatch.setenv("FLEET_HOME", "  ")
    assert resolve_home(None).name == "cobot-fleet"
    with Registry.open_home(tmp_path / "h") as reg:
        assert reg.root == tmp_path / "h" / "registry"


def _run_python(code: str, **env: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                          cwd=REPO, env={**os.environ, **env}, check=False)


def test_registry_imports_neither_fleet_nor_pipelines_nor_onnx() -> None:
    """Layering (DESIGN §2), onnx optional, and pyarrow only for an object store (0.4 s of CLI start-up)."""
    code = ("import sys, registry, registry.cli, registry.api\n"
            "bad = sorted(m for m in sys.modules\n"
            "             if m.split('.')[0] in ('fleet', 'pipelines', 'onnx', 'pyarrow'))\n"
            "print(bad)")
    result = _run_python(code)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "[]"


def test_publish_where_onnx_is_not_installed_is_refused_not_unchecked(tmp_path: Path, onnx_bytes: Onnx) -> None:
    artifact = tmp_path / "m.onnx"
    artifact.write_bytes(onnx_bytes(0))
    code = ("import sys; sys.modules['onnx'] = None\n"
            "from pathlib import Path\nfrom registry.api import Registry\nfrom registry.errors import ArtifactError\n"
            f"reg = Registry(Path({str(tmp_path / 'reg')!r})); reg.keygen()\n"
            "try:\n"
            f"    reg.publish(Path({str(artifact)!r}), name='mnn-ur5', kind='baseline')\n"
            "except ArtifactError as exc:\n    print(exc)\n"
            "print(len(reg.list_models()))")
    result = _run_python(code)
    assert result.returncode == 0, result.stderr
    assert result.stdout.splitlines() == [f"cannot check {artifact}: onnx and onnxruntime are needed to "
                                          "publish a model (pip install onnx onnxruntime)", "0"]


def test_public_api_is_explicit() -> None:
    import registry

    assert sorted(registry.__all__) == sorted(set(registry.__all__))
    for name in registry.__all__:
        assert getattr(registry, name) is not None
    errors = [getattr(registry, n) for n in registry.__all__ if n.endswith("Error")]
    assert all(issubclass(e, registry.RegistryError) for e in errors)
