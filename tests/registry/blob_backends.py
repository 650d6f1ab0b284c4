"""The blob stores the registry tests run on: the local folder and an S3 bucket on a local moto server.

A registry home for the `s3` backend holds `registry/config.toml` pointing at a fresh prefix of the
session's bucket; everything else (SQLite, keys) stays in the folder, as in a plant.
"""

from __future__ import annotations

from pathlib import Path

from registry.api import Registry
from registry.store import ArrowFsBlobStore, BlobStore, LocalBlobStore

BACKENDS = ["local", "s3"]


def s3_config_toml(server, prefix: str) -> str:  # server: tests/s3_server.S3Server
    """The registry config.toml that keeps blobs under `prefix` of the test server's bucket."""
    return (f'schema_version = 1\n[blobs]\ntype = "s3"\nbucket = "{server.bucket}"\nprefix = "{prefix}"\n'
            f'endpoint_override = "{server.endpoint}"\nscheme = "http"\nregion = "us-east-1"\n'
            f'credentials_file = "{server.credentials_file}"\n')


def prepare_home(home: Path, backend: str, server=None) -> Path:
    """Make `home` a fleet home whose registry keeps blobs on `backend`; return it."""
    if backend == "s3":
        assert server is not None
        (home / "registry").mkdir(parents=True, exist_ok=True)
        (home / "registry" / "config.toml").write_text(s3_config_toml(server, server.fresh_prefix("registry")))
    return home


def overwrite_blob(store: BlobStore, digest: str, data: bytes) -> None:
    """Replace a stored blob's bytes behind the registry's back (a disk or bucket altered by someone)."""
    if isinstance(store, LocalBlobStore):
        path = store.path_of(digest)
        path.chmod(0o644)
        path.write_bytes(data)
    else:
        assert isinstance(store, ArrowFsBlobStore)
        with store.fs.open_output_stream(store.key_of(digest)) as sink:
            sink.write(data)


def overwrite_blob_in(home: Path, digest: str, data: bytes) -> None:
    """Replace a blob's bytes in the registry of a fleet home, whichever store backs it."""
    with Registry(home / "registry", create=False) as reg:
        overwrite_blob(reg.store, digest, data)
