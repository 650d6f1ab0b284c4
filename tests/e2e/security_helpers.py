"""Helpers of the security e2e tests: signed unit models from a trusted and a foreign registry, TLS files."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np

from fleet.transport.access import TlsFiles


class Models:
    """Unit models of A (v1, v2) and B (v1) signed by the fleet's registry; A's signed by a foreign one."""

    def __init__(self, root: Path) -> None:
        from registry.api import Registry

        self.registry, self.foreign = Registry.open_home(root / "fleet"), Registry.open_home(root / "foreign")
        self.registry.keygen(actor="test")
        self.foreign.keygen(actor="test")
        self.trusted = self.registry.keys.trusted_keys()
        self._lock = threading.Lock()
        self._made: dict[tuple[str, str, int], tuple[bytes, str]] = {}
        self.root = root

    def _publish(self, which: str, serial: str, version: int) -> tuple[bytes, str]:
        with self._lock:
            if (which, serial, version) not in self._made:
                reg = self.registry if which == "fleet" else self.foreign
                for v in range(1, version + 1):
                    if (which, serial, v) not in self._made:
                        artifact = _onnx(self.root, serial, 10 * v + (which == "foreign"))
                        manifest = reg.publish(artifact, name=f"unit/{serial}", kind="unit", serial=serial,
                                               actor="test")
                        self._made[(which, serial, v)] = (artifact, manifest.model_dump_json())
            return self._made[(which, serial, version)]

    def offer(self, serial: str, version: int) -> tuple[bytes, str]:
        """Artifact and signed manifest of version `version` of unit `serial`'s model."""
        return self._publish("fleet", serial, version)

    def foreign_offer(self, serial: str, version: int) -> tuple[bytes, str]:
        """The same, signed by a key the units do not trust."""
        return self._publish("foreign", serial, version)


def _onnx(root: Path, serial: str, seed: int) -> bytes:
    import torch

    from pipelines.export import ScoringGraph, export_onnx

    meta = {"model_version": "candidate", "threshold": "0.99", "cf_ms": "3",
            "input_layout": "[batch, joint, step*feature]", "feature_version": "ver4",
            "training_data_sha256": "[]", "detector": "mnn", "serial": serial}
    torch.manual_seed(seed)
    net = torch.nn.Sequential(torch.nn.Flatten(), torch.nn.Linear(120, 8), torch.nn.ReLU(), torch.nn.Linear(8, 2))
    rng = np.random.default_rng(seed)
    graph = ScoringGraph(net, rng.uniform(0.1, 2, (6, 20)), rng.uniform(-1, 1, (6, 20)))
    windows = rng.normal(size=(64, 6, 20)).astype(np.float32)
    return export_onnx(graph, meta, root / f"{serial}-{seed}.onnx", windows).read_bytes()



def make_certificates(folder: Path) -> TlsFiles:
    """A throw-away CA and a router certificate for 127.0.0.1 / localhost signed by it (PEM files)."""
    import datetime
    import ipaddress

    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    folder.mkdir(parents=True)
    now = datetime.datetime.now(datetime.UTC)

    def issue(subject: str, key, issuer: str, issuer_key, *, ca: bool) -> x509.Certificate:  # noqa: ANN001
        builder = (x509.CertificateBuilder()
                   .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, subject)]))
                   .issuer_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, issuer)]))
                   .public_key(key.public_key()).serial_number(x509.random_serial_number())
                   .not_valid_before(now - datetime.timedelta(minutes=5))
                   .not_valid_after(now + datetime.timedelta(days=1))
                   .add_extension(x509.BasicConstraints(ca=ca, path_length=None), critical=True))
        if not ca:
            builder = builder.add_extension(x509.SubjectAlternativeName(
                [x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]), critical=False)
        return builder.sign(issuer_key, hashes.SHA256())

    ca_key, router_key = ec.generate_private_key(ec.SECP256R1()), ec.generate_private_key(ec.SECP256R1())
    ca = issue("plant-ca", ca_key, "plant-ca", ca_key, ca=True)
    files = TlsFiles(folder / "ca.pem", folder / "router.pem", folder / "router.key")
    files.root_ca.write_bytes(ca.public_bytes(serialization.Encoding.PEM))
    files.certificate.write_bytes(issue("router", router_key, "plant-ca", ca_key, ca=False)
                                  .public_bytes(serialization.Encoding.PEM))
    files.private_key.write_bytes(router_key.private_bytes(serialization.Encoding.PEM,
                                                           serialization.PrivateFormat.PKCS8,
                                                           serialization.NoEncryption()))
    return files
