"""Ed25519 signing of manifests: the registry's key pair, signatures, and the check a unit runs.

The signature covers the manifest without its signature field; the manifest names the artifact's
sha256 and size, so one signature binds both. A unit needs only the public key (`signing.pub`,
exported beside every model) and `verify_signed_artifact`.
Keys come from the operating system's CSPRNG (never a seed): a reproducible signing key is no key.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

from registry.errors import IntegrityError, SignatureError, SigningKeyError
from registry.fsutil import atomic_write_bytes
from registry.manifest import Manifest, Signature, load_manifest, signing_payload

PRIVATE_KEY_FILE = "signing.key"
PUBLIC_KEY_FILE = "signing.pub"
TRUSTED_DIR = "trusted"


def key_id(public_key: Ed25519PublicKey) -> str:
    """Return a key's id: the first 16 hex digits of sha256 over its raw 32 bytes."""
    raw = public_key.public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)
    return hashlib.sha256(raw).hexdigest()[:16]


def public_key_pem(public_key: Ed25519PublicKey) -> bytes:
    """Return a public key as PEM (SubjectPublicKeyInfo) bytes."""
    return public_key.public_bytes(serialization.Encoding.PEM,
                                   serialization.PublicFormat.SubjectPublicKeyInfo)


def load_public_key(pem: bytes) -> Ed25519PublicKey:
    """Parse a PEM public key; SigningKeyError unless it is an Ed25519 key."""
    try:
        key = serialization.load_pem_public_key(pem)
    except ValueError as exc:
        raise SigningKeyError(f"public key is not a readable PEM key: {exc}") from None
    if not isinstance(key, Ed25519PublicKey):
        raise SigningKeyError(f"public key is {type(key).__name__}, expected an Ed25519 key")
    return key


def sign_manifest(manifest: Manifest, private_key: Ed25519PrivateKey) -> Manifest:
    """Return a copy of `manifest` carrying an Ed25519 signature over its signing payload."""
    value = private_key.sign(signing_payload(manifest))
    signature = Signature(key_id=key_id(private_key.public_key()), value=base64.b64encode(value).decode())
    return manifest.model_copy(update={"signature": signature})


def sign_bytes(private_key: Ed25519PrivateKey, payload: bytes) -> tuple[str, str]:
    """Sign `payload` with the registry key; return (key id, base64 signature)."""
    return key_id(private_key.public_key()), base64.b64encode(private_key.sign(payload)).decode()


def verify_manifest_signature(
    manifest: Manifest, trusted: Mapping[str, Ed25519PublicKey] | Ed25519PublicKey
) -> None:
    """Check a manifest's signature against a trusted key (or keys by id); SignatureError if not valid."""
    signature = manifest.signature
    if signature is None:
        raise SignatureError(f"manifest {manifest.ref} is not signed")
    if isinstance(trusted, Ed25519PublicKey):
        trusted = {key_id(trusted): trusted}
    public_key = trusted.get(signature.key_id)
    if public_key is None:
        raise SignatureError(f"manifest {manifest.ref} is signed by key {signature.key_id}, "
                             f"which is not trusted here (trusted: {', '.join(sorted(trusted)) or 'none'})")
    try:
        raw = base64.b64decode(signature.value, validate=True)
        public_key.verify(raw, signing_payload(manifest))
    except (InvalidSignature, binascii.Error):
        raise SignatureError(
            f"manifest {manifest.ref}: signature does not match its content "
            "(the manifest was changed after signing)"
        ) from None


def verify_signed_artifact(
    artifact: bytes, manifest: Manifest | str | bytes, public_key: bytes | Ed25519PublicKey
) -> Manifest:
    """The unit-side check: artifact bytes match the manifest's sha256 and size, and the manifest's
    signature is valid for the registry's public key. Returns the manifest; raises IntegrityError or
    SignatureError naming what is wrong."""
    if not isinstance(manifest, Manifest):
        manifest = load_manifest(manifest)
    if not isinstance(public_key, Ed25519PublicKey):
        public_key = load_public_key(public_key)
    verify_manifest_signature(manifest, public_key)
    digest = hashlib.sha256(artifact).hexdigest()
    if len(artifact) != manifest.artifact.size or digest != manifest.artifact.sha256:
        raise IntegrityError(
            f"artifact of {manifest.ref}: sha256 {digest} ({len(artifact)} bytes) does not match the "
            f"manifest's {manifest.artifact.sha256} ({manifest.artifact.size} bytes)"
        )
    return manifest


@dataclass(frozen=True)
class KeyInfo:
    """Where the registry's key pair lives and its id."""

    key_id: str
    private_key_path: Path
    public_key_path: Path
    replaced_key_id: str | None = None


class KeyStore:
    """The registry's key pair (`keys/signing.key`, `keys/signing.pub`) and the public keys it trusts.

    Every public key ever generated here stays in `keys/trusted/`, so models signed before a key
    rotation still verify.
    """

    def __init__(self, directory: Path) -> None:
        self.directory = directory

    @property
    def private_key_path(self) -> Path:
        """Path of the PEM private key (mode 0600)."""
        return self.directory / PRIVATE_KEY_FILE

    @property
    def public_key_path(self) -> Path:
        """Path of the PEM public key to hand to units."""
        return self.directory / PUBLIC_KEY_FILE

    def exists(self) -> bool:
        """Return whether a signing key pair has been generated."""
        return self.private_key_path.exists()

    def generate(self, *, force: bool = False) -> KeyInfo:
        """Create a new Ed25519 key pair; SigningKeyError if one exists and `force` is not set."""
        replaced = None
        if self.exists():
            replaced = key_id(self.private_key().public_key())
            if not force:
                raise SigningKeyError(
                    f"a signing key already exists (key id {replaced}); use --force to rotate it "
                    "(models signed with the old key stay verifiable)"
                )
        private_key = Ed25519PrivateKey.generate()
        pem = public_key_pem(private_key.public_key())
        new_id = key_id(private_key.public_key())
        atomic_write_bytes(self.directory / TRUSTED_DIR / f"{new_id}.pub", pem)
        private_pem = private_key.private_bytes(
            serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
        )
        atomic_write_bytes(self.private_key_path, private_pem, mode=0o600)
        atomic_write_bytes(self.public_key_path, pem)
        return KeyInfo(new_id, self.private_key_path, self.public_key_path, replaced)

    def private_key(self) -> Ed25519PrivateKey:
        """Load the signing key; SigningKeyError if there is none or it is unreadable."""
        try:
            pem = self.private_key_path.read_bytes()
        except FileNotFoundError:
            raise SigningKeyError(
                f"no signing key in {self.directory}; run `fleet registry keygen` first"
            ) from None
        try:
            key = serialization.load_pem_private_key(pem, password=None)
        except (ValueError, TypeError) as exc:
            raise SigningKeyError(f"signing key {self.private_key_path} is not readable: {exc}") from None
        if not isinstance(key, Ed25519PrivateKey):
            raise SigningKeyError(f"signing key {self.private_key_path} is not an Ed25519 key")
        return key

    def public_key_pem(self) -> bytes:
        """Return the current public key as PEM; SigningKeyError if there is none."""
        try:
            return self.public_key_path.read_bytes()
        except FileNotFoundError:
            raise SigningKeyError(f"no public key in {self.directory}; run `fleet registry keygen`") from None

    def trusted_keys(self) -> dict[str, Ed25519PublicKey]:
        """Return every trusted public key (current and rotated-out), by key id."""
        keys: dict[str, Ed25519PublicKey] = {}
        for path in sorted((self.directory / TRUSTED_DIR).glob("*.pub")):
            key = load_public_key(path.read_bytes())
            keys[key_id(key)] = key
        return keys

    def trusted_key_pem(self, wanted_key_id: str) -> bytes:
        """Return the PEM of one trusted public key by id; SigningKeyError if not trusted here."""
        path = self.directory / TRUSTED_DIR / f"{wanted_key_id}.pub"
        try:
            pem = path.read_bytes()
        except FileNotFoundError:
            raise SigningKeyError(f"public key {wanted_key_id} is not among the trusted keys") from None
        if key_id(load_public_key(pem)) != wanted_key_id:
            raise SigningKeyError(f"trusted key file {path} does not hold key {wanted_key_id}")
        return pem
