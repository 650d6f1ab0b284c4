"""The unit's model installer: real registry signatures, real ONNX artifacts, injected crashes."""

from __future__ import annotations

import base64
import hashlib
import json
import os
from pathlib import Path

import numpy as np
import onnx
import pytest
import torch

import fleet.agent.installer as inst
from fleet.agent.installer import InstallRefused, ModelInstaller
from pipelines.export import ScoringGraph, export_onnx
from registry.api import Registry
from registry.manifest import ArtifactRef, load_manifest
from registry.signing import sign_manifest

SERIAL = "UR5-0042"
META = {"model_version": "candidate", "threshold": "0.99", "cf_ms": "3", "input_layout": "[batch, joint, step*feature]",
        "feature_version": "ver4", "training_data_sha256": "[]", "detector": "mnn", "serial": SERIAL}


def _onnx(tmp: Path, seed: int, meta: dict[str, str] = META) -> bytes:
    torch.manual_seed(seed)
    net = torch.nn.Sequential(torch.nn.Flatten(), torch.nn.Linear(120, 8), torch.nn.ReLU(), torch.nn.Linear(8, 2))
    rng = np.random.default_rng(seed)
    graph = ScoringGraph(net, rng.uniform(0.1, 2, (6, 20)), rng.uniform(-1, 1, (6, 20)))
    windows = rng.normal(size=(64, 6, 20)).astype(np.float32)
    return export_onnx(graph, meta, tmp / f"m{seed}.onnx", windows).read_bytes()


class Offers:
    """Three signed versions of unit/UR5-0042 from a real registry, plus its trusted keys."""

    def __init__(self, root: Path) -> None:
        self.registry = Registry.open_home(root / "home")
        self.registry.keygen(actor="test")
        self.artifacts = [_onnx(root, seed) for seed in range(3)]
        self.manifests = [self.registry.publish(a, name=f"unit/{SERIAL}", kind="unit", serial=SERIAL, actor="test")
                          for a in self.artifacts]
        self.trusted = self.registry.keys.trusted_keys()

    def offer(self, version: int) -> tuple[bytes, str]:
        return self.artifacts[version - 1], self.manifests[version - 1].model_dump_json()


@pytest.fixture(scope="module")
def offers(tmp_path_factory) -> Offers:
    made = Offers(tmp_path_factory.mktemp("offers"))
    yield made
    made.registry.close()


def _installer(tmp_path: Path, offers: Offers, **kw) -> ModelInstaller:
    return ModelInstaller(tmp_path / "state", offers.trusted, serial=SERIAL, **kw)


def test_install_then_upgrade_keeps_the_previous_and_rolls_back(tmp_path, offers):
    installer = _installer(tmp_path, offers)
    assert installer.current() is None
    first = installer.install(*offers.offer(1))
    second = installer.install(*offers.offer(2))
    assert (second.name, second.version, second.sha256) == (f"unit/{SERIAL}", 2, offers.manifests[1].artifact.sha256)
    assert second.model_path.read_bytes() == offers.artifacts[1]
    assert installer.current() == second and installer.previous() == first
    assert installer.rollback() == first
    assert installer.current() == first and installer.previous() is None
    assert [(e.action, e.version, e.from_version) for e in installer.history()] == [
        ("install", 1, None), ("install", 2, 1), ("rollback", 1, 2)]
    with pytest.raises(InstallRefused) as refused:
        installer.rollback()
    assert refused.value.code == "no_previous"


def test_state_survives_a_restart_and_only_two_versions_stay_on_disk(tmp_path, offers):
    installer = _installer(tmp_path, offers)
    for version in (1, 2, 3):
        installer.install(*offers.offer(version))
    again = ModelInstaller(tmp_path / "state", offers.registry.root / "keys" / "trusted", serial=SERIAL)
    assert (again.current().version, again.previous().version) == (3, 2)
    assert sorted(p.name for p in (tmp_path / "state" / "models").iterdir()) == ["2", "3"]


def test_a_repeated_offer_of_the_current_version_changes_nothing(tmp_path, offers):
    installer = _installer(tmp_path, offers)
    installer.install(*offers.offer(1))
    assert installer.install(*offers.offer(1)).version == 1
    assert len(installer.history()) == 1


def _refusal(installer: ModelInstaller, artifact: bytes, manifest_json: str) -> str:
    before = installer.current()
    with pytest.raises(InstallRefused) as refused:
        installer.install(artifact, manifest_json)
    assert installer.current() == before, "a refused offer must leave the current model active"
    assert refused.value.reason
    return refused.value.code


def _edit(manifest_json: str, **changes) -> str:
    data = json.loads(manifest_json)
    for dotted, value in changes.items():
        node = data
        *path, last = dotted.split("__")
        for key in path:
            node = node[key]
        if value is None:
            node.pop(last)
        else:
            node[last] = value
    return json.dumps(data)


def test_tampered_unsigned_or_untrusted_offers_are_refused_with_their_code(tmp_path, offers):
    installer = _installer(tmp_path, offers)
    installer.install(*offers.offer(1))
    artifact, manifest = offers.offer(2)
    flipped = bytearray(artifact)
    flipped[len(flipped) // 2] ^= 0xFF
    assert _refusal(installer, bytes(flipped), manifest) == "checksum"
    assert _refusal(installer, artifact + b"\0", manifest) == "checksum"
    assert _refusal(installer, artifact, _edit(manifest, signature=None)) == "unsigned"
    assert _refusal(installer, artifact, _edit(manifest, description="swapped")) == "signature"
    forged = base64.b64encode(bytes(64)).decode()
    assert _refusal(installer, artifact, _edit(manifest, signature__value=forged)) == "signature"
    assert _refusal(installer, artifact, _edit(manifest, signature__key_id="0" * 16)) == "untrusted_key"
    assert _refusal(installer, artifact, _edit(manifest, schema_version=99)) == "bad_manifest"
    assert _refusal(installer, artifact, "{not json") == "bad_manifest"
    assert installer.current().version == 1


def test_a_model_signed_by_a_key_this_unit_does_not_trust_is_refused(tmp_path, offers):
    other = Registry.open_home(tmp_path / "other")
    other.keygen(actor="test")
    installer = ModelInstaller(tmp_path / "state", other.keys.trusted_keys(), serial=SERIAL)
    assert _refusal(installer, *offers.offer(1)) == "untrusted_key"
    other.close()


def test_models_for_another_unit_or_older_versions_are_refused(tmp_path, offers):
    assert _refusal(ModelInstaller(tmp_path / "a", offers.trusted, serial="UR5-0007"), *offers.offer(1)) == \
        "wrong_serial"
    installer = _installer(tmp_path, offers)
    installer.install(*offers.offer(2))
    assert _refusal(installer, *offers.offer(1)) == "older_version"
    assert _installer(tmp_path, offers, allow_downgrade=True).install(*offers.offer(1)).version == 1


def _metadata_of(artifact: bytes) -> dict[str, str]:
    try:
        return {p.key: p.value for p in onnx.load_model_from_string(artifact).metadata_props}
    except Exception:  # noqa: BLE001 - not an ONNX file: nothing to record
        return {}


def _signed_by_the_registry(offers: Offers, artifact: bytes, serial: str = SERIAL,
                            metadata: dict[str, str] | None = None) -> str:
    """A manifest for `artifact` signed with the registry's own key, as a registry that skipped its checks would."""
    template = offers.manifests[0]
    recorded = _metadata_of(artifact) if metadata is None else metadata
    ref = ArtifactRef(sha256=hashlib.sha256(artifact).hexdigest(), size=len(artifact), onnx_metadata=recorded)
    unsigned = template.model_copy(update={"artifact": ref, "signature": None, "name": f"unit/{serial}",
                                           "serial": serial, "version": 9, "contract": None})
    return sign_manifest(unsigned, offers.registry.keys.private_key()).model_dump_json()


def test_signed_files_that_are_not_a_fitting_onnx_model_are_refused(tmp_path, offers):
    """The unit re-checks what the registry checks at publication: a signature alone is not enough."""
    garbage = b"\x00not onnx" * 50
    assert _refusal(_installer(tmp_path, offers), garbage, _signed_by_the_registry(offers, garbage)) == "not_onnx"
    for_another_unit = _onnx(tmp_path, 7, {**META, "serial": "UR5-0098"})
    installer = ModelInstaller(tmp_path / "m", offers.trusted, serial="UR5-0097")
    offer = _signed_by_the_registry(offers, for_another_unit, serial="UR5-0097")
    assert _refusal(installer, for_another_unit, offer) == "metadata_mismatch"
    good = offers.artifacts[0]
    other_threshold = {**_metadata_of(good), "threshold": "0.5"}
    offer = _signed_by_the_registry(offers, good, metadata=other_threshold)
    assert _refusal(_installer(tmp_path, offers), good, offer) == "metadata_mismatch"
    contract = offers.manifests[0].contract.model_copy(update={"threshold": 0.5})
    offer = json.loads(_signed_by_the_registry(offers, good))
    offer.update(contract=contract.model_dump(), signature=None)
    resigned = sign_manifest(load_manifest(offer), offers.registry.keys.private_key()).model_dump_json()
    assert _refusal(_installer(tmp_path, offers), good, resigned) == "metadata_mismatch"
    assert _installer(tmp_path, offers).install(good, _signed_by_the_registry(offers, good)).version == 9


@pytest.mark.parametrize("failing_step", ["write", "rename", "pointer"])
def test_a_crash_during_install_leaves_the_old_model_current(tmp_path, offers, monkeypatch, failing_step):
    installer = _installer(tmp_path, offers)
    installer.install(*offers.offer(1))

    def crash(*_a, **_k):
        raise OSError(f"injected crash at {failing_step}")

    if failing_step == "write":
        monkeypatch.setattr(inst, "_write_synced", crash)
    elif failing_step == "rename":
        monkeypatch.setattr(inst.os, "replace", crash)
    else:
        monkeypatch.setattr(inst, "write_text_atomic", crash)
    with pytest.raises(OSError, match="injected crash"):
        installer.install(*offers.offer(2))
    monkeypatch.undo()
    restarted = _installer(tmp_path, offers)
    assert restarted.current().version == 1
    assert restarted.current().model_path.read_bytes() == offers.artifacts[0]
    assert not [p for p in (tmp_path / "state" / "models").iterdir() if p.name.startswith(".")]
    assert restarted.install(*offers.offer(2)).version == 2  # the interrupted install completes on retry
    assert restarted.current().model_path.read_bytes() == offers.artifacts[1]


def test_trusted_keys_load_from_a_pem_file_or_folder(tmp_path, offers):
    folder = offers.registry.root / "keys" / "trusted"
    pem = offers.registry.root / "keys" / "signing.pub"
    assert set(inst.load_trusted_keys(folder)) == set(offers.trusted) == set(inst.load_trusted_keys(pem))
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ValueError, match="no trusted public keys"):
        ModelInstaller(tmp_path / "s", empty)
    assert os.listdir(tmp_path) == ["empty"]
