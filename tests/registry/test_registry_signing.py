"""Ed25519 signing: key pair, signature over manifest+digest, unit-side verification with the public key."""

from __future__ import annotations

import hashlib
import stat
from collections.abc import Callable
from pathlib import Path

import pytest
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey

from registry.errors import IntegrityError, SignatureError, SigningKeyError
from registry.manifest import Manifest, load_manifest, manifest_json
from registry.signing import (
    KeyStore,
    key_id,
    public_key_pem,
    sign_manifest,
    verify_manifest_signature,
    verify_signed_artifact,
)

ARTIFACT = b"an onnx model"


@pytest.fixture
def signed(manifest_fields: Callable[..., dict[str, object]]) -> Callable[[Ed25519PrivateKey], Manifest]:
    """Factory: a manifest for ARTIFACT signed with the given key."""
    artifact = {"sha256": hashlib.sha256(ARTIFACT).hexdigest(), "size": len(ARTIFACT)}
    unsigned = load_manifest(manifest_fields(artifact=artifact))
    return lambda key: sign_manifest(unsigned, key)


Signer = Callable[[Ed25519PrivateKey], Manifest]


def test_unit_side_check_passes_with_only_the_public_key(signed: Signer) -> None:
    key = Ed25519PrivateKey.generate()
    manifest = signed(key)
    text = manifest_json(manifest)
    assert verify_signed_artifact(ARTIFACT, text, public_key_pem(key.public_key())) == manifest
    assert manifest.signature is not None and manifest.signature.key_id == key_id(key.public_key())


def test_altered_artifact_fails_naming_the_digests(signed: Signer) -> None:
    key = Ed25519PrivateKey.generate()
    manifest = signed(key)
    pattern = rf"artifact of {manifest.ref}: sha256 [0-9a-f]{{64}} .* does not match"
    with pytest.raises(IntegrityError, match=pattern):
        verify_signed_artifact(ARTIFACT + b"!", manifest, key.public_key())


@pytest.mark.parametrize("field, value", [("version", 4), ("metrics", {"dd_mean_ms": 1.0}),
                                          ("artifact", {"sha256": "0" * 64, "size": 13}),
                                          ("gate", {"passed": False})])
def test_altered_manifest_fails_the_signature(field: str, value: object, signed: Signer) -> None:
    key = Ed25519PrivateKey.generate()
    data = signed(key).model_dump(mode="json")
    data[field] = value
    tampered = load_manifest(data)
    with pytest.raises(SignatureError, match="signature does not match its content"):
        verify_manifest_signature(tampered, key.public_key())


def test_signature_by_another_key_is_not_trusted(signed: Signer) -> None:
    manifest = signed(Ed25519PrivateKey.generate())
    other = Ed25519PrivateKey.generate().public_key()
    with pytest.raises(SignatureError, match="which is not trusted here"):
        verify_manifest_signature(manifest, other)


def test_unsigned_manifest_is_refused(manifest_fields: Callable[..., dict[str, object]]) -> None:
    manifest = load_manifest(manifest_fields())
    with pytest.raises(SignatureError, match="is not signed"):
        verify_manifest_signature(manifest, Ed25519PrivateKey.generate().public_key())


def test_keystore_generates_private_key_0600_and_refuses_to_overwrite(tmp_path: Path) -> None:
    keys = KeyStore(tmp_path / "keys")
    with pytest.raises(SigningKeyError, match="run `fleet registry keygen` first"):
        keys.private_key()
    info = keys.generate()
    assert stat.S_IMODE(keys.private_key_path.stat().st_mode) == 0o600
    assert key_id(keys.private_key().public_key()) == info.key_id
    with pytest.raises(SigningKeyError, match=f"already exists \\(key id {info.key_id}\\); use --force"):
        keys.generate()


def test_rotated_keys_stay_trusted(tmp_path: Path, signed: Signer) -> None:
    keys = KeyStore(tmp_path / "keys")
    first = keys.generate()
    old_manifest = signed(keys.private_key())
    second = keys.generate(force=True)
    assert second.replaced_key_id == first.key_id != second.key_id
    assert set(keys.trusted_keys()) == {first.key_id, second.key_id}
    verify_manifest_signature(old_manifest, keys.trusted_keys())
    assert keys.trusted_key_pem(first.key_id) != keys.public_key_pem()


def test_garbage_public_key_is_a_key_error(signed: Signer) -> None:
    with pytest.raises(SigningKeyError, match="not a readable PEM key"):
        verify_signed_artifact(ARTIFACT, manifest_json(signed(Ed25519PrivateKey.generate())), b"nonsense")
