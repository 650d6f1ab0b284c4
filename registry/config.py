"""Registry configuration (`HOME/registry/config.toml`): which blob store backs the registry.

With no file the registry keeps blobs in a local directory beside its SQLite database. For a
plant-scale deployment, point it at an S3-compatible object store::

    schema_version = 1
    [blobs]
    type = "s3"
    bucket = "cobot-models"
    prefix = "registry"
    endpoint_override = "minio.plant.local:9000"   # omit for AWS S3
    scheme = "https"
    region = "eu-central-1"

Credentials come from the usual AWS environment variables or files, never from this file.
`type = "arrow"` with `uri = "..."` accepts any pyarrow file-system URI (e.g. `file:///mnt/nas/models`).
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from registry.errors import ConfigError
from registry.store import ArrowFsBlobStore, BlobStore, LocalBlobStore

CONFIG_FILE = "config.toml"


class _Config(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class LocalBlobsConfig(_Config):
    """Blobs in a local directory (default: the registry directory itself)."""

    type: Literal["local"] = "local"
    root: Path | None = None


class S3BlobsConfig(_Config):
    """Blobs in an S3 bucket or an S3-compatible object store (MinIO, Ceph RGW, …)."""

    type: Literal["s3"]
    bucket: str = Field(min_length=1)
    prefix: str = ""
    region: str | None = None
    endpoint_override: str | None = Field(default=None, description="host:port of an S3-compatible server")
    scheme: Literal["https", "http"] = "https"


class ArrowBlobsConfig(_Config):
    """Blobs on any file system pyarrow can open from a URI."""

    type: Literal["arrow"]
    uri: str = Field(min_length=1)


BlobsConfig = Annotated[LocalBlobsConfig | S3BlobsConfig | ArrowBlobsConfig, Field(discriminator="type")]


class RegistryConfig(_Config):
    """The resolved registry configuration."""

    schema_version: Literal[1] = 1
    blobs: BlobsConfig = Field(default_factory=LocalBlobsConfig)


def load_config(registry_dir: Path) -> RegistryConfig:
    """Read `registry_dir/config.toml` if present (else defaults); ConfigError saying what is wrong."""
    path = registry_dir / CONFIG_FILE
    if not path.exists():
        return RegistryConfig()
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
        return RegistryConfig.model_validate(raw)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path} is not valid TOML: {exc}") from None
    except ValidationError as exc:
        problems = "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in exc.errors())
        raise ConfigError(f"{path} is not a valid registry configuration: {problems}") from None


def open_blob_store(config: RegistryConfig, registry_dir: Path) -> BlobStore:
    """Build the blob store a configuration names."""
    blobs = config.blobs
    if isinstance(blobs, LocalBlobsConfig):
        return LocalBlobStore(blobs.root if blobs.root is not None else registry_dir)
    import pyarrow.fs as pafs  # only when an object store is configured: it costs 0.4 s to import

    if isinstance(blobs, S3BlobsConfig):
        filesystem = pafs.S3FileSystem(region=blobs.region, endpoint_override=blobs.endpoint_override,
                                       scheme=blobs.scheme)
        return ArrowFsBlobStore(filesystem, f"{blobs.bucket}/{blobs.prefix}".rstrip("/"))
    try:
        filesystem, base = pafs.FileSystem.from_uri(blobs.uri)
    except (ValueError, OSError) as exc:
        raise ConfigError(f"blob store URI {blobs.uri!r} cannot be opened: {exc}") from None
    return ArrowFsBlobStore(filesystem, base)
