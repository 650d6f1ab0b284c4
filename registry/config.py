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
    # credentials_file = "/etc/cobot-fleet/s3.toml"  # owner-only; omit: the AWS environment / files

or set `FLEET_REGISTRY_BLOBS=s3://cobot-models/registry?endpoint_override=minio.plant.local:9000`
(it wins over the file, so a container or a systemd unit needs no file). Credentials come from the
usual AWS environment variables or files, or from an owner-only `credentials_file`; never from
config.toml itself. `type = "arrow"` with `uri = "..."` accepts any pyarrow file-system URI
(e.g. `file:///mnt/nas/models`).
"""

from __future__ import annotations

import os
import stat
import tomllib
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal
from urllib.parse import parse_qs, urlsplit

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

from registry.errors import ConfigError
from registry.store import ArrowFsBlobStore, BlobStore, LocalBlobStore

if TYPE_CHECKING:
    import pyarrow.fs as pafs

CONFIG_FILE = "config.toml"
BLOBS_ENV = "FLEET_REGISTRY_BLOBS"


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
    credentials_file: Path | None = Field(
        default=None, description="owner-only TOML with access_key, secret_key (and session_token); "
                                  "None: the AWS environment variables or files")
    connect_timeout_s: float = Field(5.0, gt=0, description="give up connecting to the store after this, s")
    request_timeout_s: float = Field(60.0, gt=0, description="give up on one request after this, s")


class ArrowBlobsConfig(_Config):
    """Blobs on any file system pyarrow can open from a URI."""

    type: Literal["arrow"]
    uri: str = Field(min_length=1)


BlobsConfig = Annotated[LocalBlobsConfig | S3BlobsConfig | ArrowBlobsConfig, Field(discriminator="type")]
_BLOBS = TypeAdapter(BlobsConfig)


class S3Credentials(_Config):
    """The keys of one S3 user, read from an owner-only file."""

    access_key: str = Field(min_length=1)
    secret_key: str = Field(min_length=1)
    session_token: str | None = None


class RegistryConfig(_Config):
    """The resolved registry configuration."""

    schema_version: Literal[1] = 1
    blobs: BlobsConfig = Field(default_factory=LocalBlobsConfig)


def _problems(exc: ValidationError) -> str:
    return "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in exc.errors())


def load_config(registry_dir: Path) -> RegistryConfig:
    """Read `registry_dir/config.toml` if present (else defaults), then apply `FLEET_REGISTRY_BLOBS` if set;
    ConfigError saying what is wrong."""
    path = registry_dir / CONFIG_FILE
    config = RegistryConfig()
    if path.exists():
        try:
            raw = tomllib.loads(path.read_text(encoding="utf-8"))
            config = RegistryConfig.model_validate(raw)
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{path} is not valid TOML: {exc}") from None
        except ValidationError as exc:
            raise ConfigError(f"{path} is not a valid registry configuration: {_problems(exc)}") from None
    from_env = os.environ.get(BLOBS_ENV, "").strip()
    if from_env:
        config = config.model_copy(update={"blobs": parse_blobs_uri(from_env, what=BLOBS_ENV)})
    return config


_S3_QUERY = {"endpoint_override", "scheme", "region", "credentials_file", "connect_timeout_s", "request_timeout_s"}


def parse_blobs_uri(uri: str, *, what: str = "blob store URI") -> LocalBlobsConfig | S3BlobsConfig | ArrowBlobsConfig:
    """Turn a blob store URI into its configuration: `s3://BUCKET/PREFIX?endpoint_override=HOST:PORT&scheme=http
    &region=R&credentials_file=PATH`, a plain directory path (local), or any other pyarrow URI (`file://…`)."""
    parts = urlsplit(uri)
    if parts.scheme == "" or (len(parts.scheme) == 1 and os.name == "nt"):
        return LocalBlobsConfig(root=Path(uri).expanduser())
    if parts.scheme != "s3":
        return ArrowBlobsConfig(type="arrow", uri=uri)
    query = parse_qs(parts.query, keep_blank_values=True)
    unknown = sorted(set(query) - _S3_QUERY)
    if unknown:
        raise ConfigError(f"{what}: unknown option(s) {', '.join(unknown)} in {uri!r}; "
                          f"known: {', '.join(sorted(_S3_QUERY))}")
    fields: dict[str, Any] = {k: v[-1] for k, v in query.items()}
    fields.update(type="s3", bucket=parts.netloc, prefix=parts.path.strip("/"))
    try:
        return _BLOBS.validate_python(fields)  # type: ignore[no-any-return]
    except ValidationError as exc:
        raise ConfigError(f"{what} {uri!r} is not a valid blob store: {_problems(exc)}") from None


def read_s3_credentials(path: Path) -> S3Credentials:
    """Read an S3 credentials file (TOML: access_key, secret_key, session_token); ConfigError if it is
    missing, readable by anyone but its owner, or incomplete."""
    try:
        mode = stat.S_IMODE(path.stat().st_mode)
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"S3 credentials file {path}: {exc.strerror}") from None
    if mode & 0o077:
        raise ConfigError(f"S3 credentials file {path} is readable by others (mode {mode:o}): "
                          f"run `chmod 600 {path}`")
    try:
        return S3Credentials.model_validate(tomllib.loads(text))
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"S3 credentials file {path} is not valid TOML: {exc}") from None
    except ValidationError as exc:
        raise ConfigError(f"S3 credentials file {path}: {_problems(exc)}") from None


def s3_filesystem(blobs: S3BlobsConfig) -> pafs.S3FileSystem:
    """Build the pyarrow S3 file system a configuration names (no request is made yet)."""
    import pyarrow.fs as pafs  # only when an object store is configured: it costs 0.4 s to import

    keys: dict[str, Any] = {}
    if blobs.credentials_file is not None:
        creds = read_s3_credentials(blobs.credentials_file)
        keys = {"access_key": creds.access_key, "secret_key": creds.secret_key, "session_token": creds.session_token}
    return pafs.S3FileSystem(region=blobs.region, endpoint_override=blobs.endpoint_override, scheme=blobs.scheme,
                             connect_timeout=blobs.connect_timeout_s, request_timeout=blobs.request_timeout_s,
                             retry_strategy=pafs.AwsStandardS3RetryStrategy(max_attempts=3), **keys)


def open_blobs(blobs: LocalBlobsConfig | S3BlobsConfig | ArrowBlobsConfig, default_root: Path) -> BlobStore:
    """Build the blob store one blobs configuration names; a local one without a root uses `default_root`."""
    if isinstance(blobs, LocalBlobsConfig):
        return LocalBlobStore(blobs.root if blobs.root is not None else default_root)
    if isinstance(blobs, S3BlobsConfig):
        return ArrowFsBlobStore(s3_filesystem(blobs), f"{blobs.bucket}/{blobs.prefix}".rstrip("/"))
    import pyarrow.fs as pafs

    try:
        filesystem, base = pafs.FileSystem.from_uri(blobs.uri)
    except (ValueError, OSError) as exc:
        raise ConfigError(f"blob store URI {blobs.uri!r} cannot be opened: {exc}") from None
    return ArrowFsBlobStore(filesystem, base)


def open_blob_store(config: RegistryConfig, registry_dir: Path) -> BlobStore:
    """Build the blob store a registry configuration names (local blobs default to `registry_dir`)."""
    return open_blobs(config.blobs, registry_dir)
