"""What the registry exists to stop (issue 16): each defect a quality engineer found, as behaviour."""

from __future__ import annotations

import json
import sqlite3
from collections.abc import Callable
from pathlib import Path
from typing import Any

import onnx
import pytest
from blob_backends import overwrite_blob_in
from typer.testing import CliRunner

from registry.api import Registry
from registry.cli import EXIT_ERROR, EXIT_VERIFY_FAILED, registry_app
from registry.errors import ArtifactError, DuplicateArtifactError, InvalidReferenceError, PolicyError
from registry.manifest import ManifestExtra, load_manifest_extra
from registry.store import LocalBlobStore

Onnx = Callable[..., bytes]
Extra = Callable[..., ManifestExtra]
LAYOUT = "[batch, 6 joints, 5 steps x F features]"  # as tests/registry/conftest.py writes it


class Cli:
    """Runs `fleet registry … --home HOME` in-process (the option after the command, as people type it)."""

    def __init__(self, home: Path) -> None:
        self.home = home
        self.runner = CliRunner()

    def __call__(self, *args: str, code: int = 0) -> Any:
        result = self.runner.invoke(registry_app, [*args, "--home", str(self.home)])
        assert result.exit_code == code, f"{args}: exit {result.exit_code}\n{result.stdout}\n{result.stderr}"
        return result

    def json(self, *args: str, code: int = 0) -> Any:
        return json.loads(self(*args, "--json", code=code).stdout)


@pytest.fixture
def cli(registry_home: Path) -> Cli:
    made = Cli(registry_home)
    made("keygen", "--actor", "qe")
    return made


def _write(tmp_path: Path, name: str, data: bytes | str) -> str:
    path = tmp_path / name
    path.write_bytes(data.encode() if isinstance(data, str) else data)
    return str(path)


def _sql(registry: Registry, statement: str, *params: object) -> None:
    with sqlite3.connect(registry.root / "registry.sqlite") as conn:
        conn.execute(statement, params)


# --- 3. anything gets signed -------------------------------------------------------------------------


def test_a_text_file_is_not_a_model(cli: Cli, tmp_path: Path) -> None:
    result = cli("publish", _write(tmp_path, "m.onnx", "hello\n"), "--name", "mnn-ur5", "--kind", "baseline",
                 code=EXIT_ERROR)
    assert "m.onnx is not an ONNX model" in result.stderr
    assert cli.json("list") == []


@pytest.mark.parametrize("props, fragment", [
    ({"threshold": "0.95"}, "threshold: the manifest says 0.99, the ONNX metadata says 0.95"),
    ({"model_version": "v9"}, "model_version: the manifest says '0', the ONNX metadata says 'v9'"),
    ({"input_layout": "[batch, 30]"}, "input_layout: the manifest says"),
    ({"feature_version": "ver2"}, "feature_version: the manifest says 'ver4', the ONNX metadata says 'ver2'"),
    ({"serial": "UR5-0001"}, "serial: published as 'UR5-0042', the ONNX metadata says 'UR5-0001'"),
])
def test_metadata_that_disagrees_with_the_manifest_is_refused(registry: Registry, onnx_bytes: Onnx,
                                                             props: dict[str, str], fragment: str) -> None:
    extra = load_manifest_extra({"contract": {"model_version": "0", "threshold": 0.99, "input_layout": LAYOUT,
                                              "feature_version": "ver4"}, "gate": {"accepted": True}})
    with pytest.raises(ArtifactError, match="does not match its manifest: .*" + _escape(fragment)):
        registry.publish(onnx_bytes(0, props=props), name="unit/UR5-0042", kind="unit", serial="UR5-0042",
                         extra=extra)
    assert registry.list_models() == [] and list(registry.store.digests()) == []


def _escape(text: str) -> str:
    import re

    return re.escape(text)


def test_metrics_threshold_must_be_the_files_threshold(registry: Registry, onnx_bytes: Onnx) -> None:
    extra = load_manifest_extra({"metrics": {"threshold": 0.995}})
    with pytest.raises(ArtifactError, match="metrics.threshold: the manifest says 0.995, the ONNX metadata says 0.99"):
        registry.publish(onnx_bytes(0), name="mnn-ur5", kind="baseline", extra=extra)


def test_a_file_without_the_metadata_the_policy_requires_is_refused(registry: Registry) -> None:
    bare = _bare_model({"model_version": "1", "threshold": "0.99", "input_layout": LAYOUT,
                        "feature_version": "ver4"})
    registry.publish(bare, name="mnn-ur5", kind="baseline")  # a baseline needs only the contract's four keys
    with pytest.raises(ArtifactError, match="lacks ONNX metadata the release policy requires: cf_ms, "
                                            "training_data_sha256, detector"):
        registry.publish(bare, name="unit/SN1", kind="unit", serial="SN1")
    with pytest.raises(ArtifactError, match="the release policy requires: model_version, threshold$"):
        registry.publish(_bare_model({"feature_version": "ver4", "input_layout": "x"}), name="mnn-x",
                         kind="baseline")


def test_a_model_with_external_data_is_refused(registry: Registry, onnx_bytes: Onnx) -> None:
    model = onnx.load_model_from_string(onnx_bytes(0))
    weight = model.graph.initializer[0]
    weight.data_location = onnx.TensorProto.EXTERNAL
    weight.external_data.add(key="location", value="weights.bin")
    weight.ClearField("float_data")
    with pytest.raises(ArtifactError, match="keeps tensors in external files \\(w\\); .* must be a single file"):
        registry.publish(model.SerializeToString(), name="mnn-ur5", kind="baseline")


def test_an_onnx_file_onnxruntime_cannot_load_is_refused(registry: Registry, onnx_bytes: Onnx) -> None:
    model = onnx.load_model_from_string(onnx_bytes(0))
    model.graph.node[0].op_type = "NoSuchOperator"
    with pytest.raises(ArtifactError, match="not a valid ONNX model|cannot be loaded by onnxruntime"):
        registry.publish(model.SerializeToString(), name="mnn-ur5", kind="baseline")


def _bare_model(props: dict[str, str]) -> bytes:
    import onnx.helper as oh

    graph = oh.make_graph([oh.make_node("Identity", ["x"], ["y"])], "g",
                          [oh.make_tensor_value_info("x", onnx.TensorProto.FLOAT, [2])],
                          [oh.make_tensor_value_info("y", onnx.TensorProto.FLOAT, [2])])
    model = oh.make_model(graph, opset_imports=[oh.make_opsetid("", 17)])
    oh.set_model_props(model, props)
    return model.SerializeToString()


# --- 4. rejected models ship ---------------------------------------------------------------------------


def test_a_rejected_model_cannot_be_released_and_export_warns(cli: Cli, tmp_path: Path, onnx_bytes: Onnx,
                                                              training_extra: Extra) -> None:
    rejected = _write(tmp_path, "x.json", training_extra(0.1, 30.0, passed=False).model_dump_json())
    cli("publish", _write(tmp_path, "m.onnx", onnx_bytes(0)), "--name", "unit/SN1", "--kind", "unit",
        "--serial", "SN1", "--manifest", rejected)
    refused = cli("promote", "unit/SN1:1", "candidate", code=EXIT_ERROR)
    assert "unit/SN1:1 was rejected by its gates, and 'candidate' releases a model under 'unit/'" in refused.stderr
    assert "--override" in refused.stderr
    stranger = cli("promote", "unit/SN1:1", "candidate", "--override", "-m", "trust me", "--actor", "eve",
                   code=EXIT_ERROR)
    assert "'eve' may not override (override_actors: quality-lead)" in stranger.stderr
    no_reason = cli("promote", "unit/SN1:1", "candidate", "--override", "--actor", "quality-lead", code=EXIT_ERROR)
    assert "an override needs a --reason" in no_reason.stderr
    assert cli.json("show", "unit/SN1")["aliases"] == []
    moved = cli.json("promote", "unit/SN1:1", "candidate", "--override", "--actor", "quality-lead",
                     "-m", "FPn gate waived for the probe fixture, QA-118")
    assert (moved["action"], moved["actor"], moved["to_version"]) == ("override", "quality-lead", 1)
    assert "override" in cli("history", "unit/SN1@candidate").stdout
    exported = cli("export", "unit/SN1:1", str(tmp_path / "out"))
    assert "warning: unit/SN1:1 was REJECTED by its acceptance gates" in exported.stderr
    assert cli.json("verify")["ok"] is True


def test_a_model_without_a_verdict_cannot_be_released_either(registry: Registry, onnx_bytes: Onnx) -> None:
    registry.publish(onnx_bytes(0), name="unit/SN1", kind="unit", serial="SN1")
    with pytest.raises(PolicyError, match="unit/SN1:1 has no gate verdict"):
        registry.set_alias("unit/SN1:1", "production")
    registry.set_alias("unit/SN1:1", "shadow")  # an alias the policy does not gate


def test_the_policy_can_come_from_a_file(tmp_path: Path, onnx_bytes: Onnx) -> None:
    policy = tmp_path / "policy.toml"
    policy.write_text('schema_version = 1\n[[rule]]\nprefix = "mnn-"\ngated_aliases = ["production"]\n')
    with Registry(tmp_path / "reg", policy=policy) as reg:
        reg.keygen()
        reg.publish(onnx_bytes(0), name="mnn-ur5", kind="baseline")
        with pytest.raises(PolicyError, match=f"has no gate verdict.*{policy}"):
            reg.set_alias("mnn-ur5:1", "production")


# --- 5. promote ------------------------------------------------------------------------------------------


def test_promote_names_a_version_reports_no_change_and_aliases_are_lower_case(
        cli: Cli, tmp_path: Path, onnx_bytes: Onnx) -> None:
    for i in range(2):
        cli("publish", _write(tmp_path, f"m{i}.onnx", onnx_bytes(i)), "--name", "mnn-ur5", "--kind", "baseline")
    assert "not mnn-ur5 alone" in cli("promote", "mnn-ur5", "production", code=EXIT_ERROR).stderr
    assert cli.json("list")[0]["aliases"] == []
    cli("promote", "mnn-ur5:1", "production", "-m", "first")
    again = cli("promote", "mnn-ur5:1", "production", "-m", "again")
    assert again.stdout.strip() == "no change: mnn-ur5@production already points at version 1"
    assert len(cli.json("history", "mnn-ur5@production")) == 1
    upper = cli("promote", "mnn-ur5:2", "Production", code=EXIT_ERROR)
    assert "aliases are lower-case" in upper.stderr and "use 'production'" in upper.stderr
    with pytest.raises(InvalidReferenceError, match="lower-case"):
        Registry(cli.home / "registry").resolve("mnn-ur5@Production")


# --- 6. verify and FLEET_HOME ---------------------------------------------------------------------------


def test_verify_name_checks_every_version_and_takes_several_names(cli: Cli, tmp_path: Path,
                                                                  onnx_bytes: Onnx) -> None:
    published = [cli.json("publish", _write(tmp_path, f"m{i}.onnx", onnx_bytes(i)), "--name", "unit/SN1",
                          "--kind", "unit", "--serial", "SN1") for i in range(3)]
    cli("publish", _write(tmp_path, "b.onnx", onnx_bytes(9)), "--name", "mnn-ur5", "--kind", "baseline")
    assert cli.json("verify", "unit/SN1", "mnn-ur5")["checked"] == 4
    digest = published[0]["artifact"]["sha256"]
    overwrite_blob_in(cli.home, digest, b"flipped")
    report = cli.json("verify", "unit/SN1", code=EXIT_VERIFY_FAILED)
    assert report["checked"] == 3 and [(p["ref"], p["what"]) for p in report["problems"]] == [("unit/SN1:1", "blob")]
    assert cli.json("verify", "unit/SN1:3")["ok"] is True


def test_a_mistyped_home_is_an_error_and_creates_nothing(tmp_path: Path) -> None:
    typo = tmp_path / "hoem"
    for args in (["verify"], ["list"], ["show", "mnn-ur5"], ["gc"]):
        result = CliRunner().invoke(registry_app, args, env={"FLEET_HOME": str(typo)})
        assert result.exit_code == EXIT_ERROR, (args, result.stdout)
        assert f"no registry at {typo / 'registry'} (nothing was created)" in result.stderr
    assert not typo.exists()


# --- 7. the same file twice ----------------------------------------------------------------------------


def test_the_same_file_is_not_published_twice_under_one_name(registry: Registry, onnx_bytes: Onnx) -> None:
    first = registry.publish(onnx_bytes(0), name="mnn-ur5", kind="baseline")
    with pytest.raises(DuplicateArtifactError, match=f"already mnn-ur5:1 \\(sha256 {first.artifact.sha256}\\)"):
        registry.publish(onnx_bytes(0), name="mnn-ur5", kind="baseline")
    assert [m.version for m in registry.list_models()] == [1]


# --- 8. diff shows the ONNX metadata ---------------------------------------------------------------------


def test_diff_shows_a_threshold_change_in_the_onnx_metadata(cli: Cli, tmp_path: Path, onnx_bytes: Onnx) -> None:
    for i, threshold in enumerate(("0.99", "0.95")):
        cli("publish", _write(tmp_path, f"m{i}.onnx", onnx_bytes(0, version="7", threshold=threshold)), "--name",
            "mnn-ur5", "--kind", "baseline")
    entries = cli.json("diff", "mnn-ur5:1", "mnn-ur5:2")["entries"]
    changed = {(e["section"], e["key"]): (e["a"], e["b"], e["delta"]) for e in entries}
    assert changed[("onnx", "threshold")] == (0.99, 0.95, pytest.approx(-0.04))
    assert changed[("contract", "threshold")] == (0.99, 0.95, pytest.approx(-0.04))
    table = cli("diff", "mnn-ur5:1", "mnn-ur5:2").stdout
    assert "threshold" in table and "0.95" in table


# --- 10. gc and --home -----------------------------------------------------------------------------------


def test_gc_dry_run_removes_nothing_and_says_so_and_gc_leaves_no_empty_folders(registry: Registry) -> None:
    orphan = registry.store.put_bytes(b"left by a crashed publish")
    registry.close()
    home = registry.root.parent
    dry = CliRunner().invoke(registry_app, ["gc", "--dry-run", "--home", str(home)])
    assert dry.exit_code == 0 and "removed" not in dry.stdout.replace("nothing was removed", "")
    assert "would remove 1 unreferenced blob(s)" in dry.stdout
    shard = registry.root / "blobs" / "sha256" / orphan.sha256[:2]
    assert shard.is_dir() == isinstance(registry.store, LocalBlobStore)
    assert registry.store.size(orphan.sha256) == orphan.size
    done = CliRunner().invoke(registry_app, ["gc", "--home", str(home)])
    assert done.exit_code == 0 and "gc removed 1 unreferenced blob(s)" in done.stdout
    assert not shard.exists() and registry.store.size(orphan.sha256) is None
