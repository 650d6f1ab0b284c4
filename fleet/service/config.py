"""The fleet service's configuration (TOML, typed, versioned): where state lives and what each job runs.

Relative paths in the file are taken relative to the file's folder. `home` falls back to
`FLEET_HOME` / the user data folder (registry.home.resolve_home). Example: `deploy/service.toml`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from pipelines.data.recording import Recording
from pipelines.data.validation import UploadRejection, ValidationSettings, validate_upload
from pipelines.typed_files import first_error, read_toml
from registry.config import BlobsConfig, parse_blobs_uri
from registry.home import resolve_home

SERVICE_CONFIG_VERSION = 1


class ServiceConfigError(ValueError):
    """A service config that is missing, not TOML, of an unknown version or with invalid fields."""


class JobParameters(BaseModel):
    """What every fine-tune job of this service runs with (see pipelines.jobs.finetune_job.FinetuneJobSpec)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    collision_ratio: float | Literal["auto"] = Field(
        "auto", description="r_col, or 'auto': the line search (a fixed 2.5 % misses the default delay gates)")
    holdout_minutes: float = Field(15.0, gt=0, description="last minutes of the upload, never trained on")
    select_minutes: float = Field(10.0, gt=0)
    min_train_minutes: float = Field(20.0, ge=0, description="an upload needs this much beyond its holdout")
    calibrate_threshold: bool = False
    source_free_ratio: float = Field(0.1, ge=0)
    max_epochs: int | None = Field(None, ge=1, description="None: the fine-tuning default")
    lr: float | None = Field(None, gt=0, description="None: the fine-tuning default")
    batch_size: int | None = Field(None, ge=2, description="None: the fine-tuning default")
    threads: int = Field(1, ge=1, description="torch threads per job")
    seed: int = 0


class StorageConfig(BaseModel):
    """Where accepted uploads are kept for their jobs (the registry's blobs are named by the registry's own
    config.toml or FLEET_REGISTRY_BLOBS); see fleet.service.storage."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    uploads: BlobsConfig | None = Field(
        None, description="object store for accepted uploads: 's3://BUCKET/PREFIX?endpoint_override=HOST:PORT"
                          "&scheme=http', or a [storage.uploads] table; None: jobs read the service folder")

    @field_validator("uploads", mode="before")
    @classmethod
    def _from_uri(cls, value: object) -> object:
        return parse_blobs_uri(value, what="storage.uploads") if isinstance(value, str) else value


class ServiceConfig(BaseModel):
    """One fleet service: state root, the baseline and source collisions it fine-tunes from, gates, pool."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    schema_version: int = SERVICE_CONFIG_VERSION
    name: str = Field("fleet-service", pattern=r"^[A-Za-z0-9._-]+$", description="liveliness token name")
    home: Path | None = Field(None, description="FLEET_HOME; None: --home, FLEET_HOME or the user data folder")
    robot_model: str = Field("ur5", min_length=1, description="the robot model this service fine-tunes for")
    baseline_ref: str = Field(description="registry reference of the baseline, e.g. 'mnn-ur5@production'")
    baseline_dir: Path = Field(description="the baseline's trained detector folder (fleet train --out)")
    source_collisions: list[Path] = Field(min_length=1, description="source-unit collision recordings")
    gates: Path | None = Field(None, description="gate file; None: the packaged default gates")
    known_serials: list[str] | None = Field(None, description="units the fleet expects; None: any serial")
    workers: int = Field(1, ge=1, description="fine-tune jobs at once (local processes or Ray tasks)")
    executor: Literal["local", "ray"] = Field("local", description="where jobs run: a local process pool, or "
                                              "Ray tasks (pip install 'cobot-fleet[plant]')")
    ray_address: str | None = Field(None, description="Ray cluster to join ('auto', 'ray://head:10001'); "
                                    "None: a Ray instance started on this machine")
    max_sending_uploads: int = Field(4, ge=1, description="uploads that send chunks at once; the others wait "
                                     "their turn (fleet.service.admission)")
    lease_s: float = Field(60.0, gt=0, description="a worker's claim on a job lapses after this without heartbeat")
    max_attempts: int = Field(3, ge=1, description="a job that killed this many workers is failed")
    publish_alias: str = Field("candidate", description="alias set on a published unit model")
    zenoh_config: Path | None = Field(None, description="Zenoh session config (JSON5); None: loopback peer")
    job: JobParameters = Field(default_factory=JobParameters)
    storage: StorageConfig = Field(default_factory=StorageConfig)
    validation: ValidationSettings = Field(default_factory=ValidationSettings)

    @field_validator("schema_version")
    @classmethod
    def _known(cls, value: int) -> int:
        if value != SERVICE_CONFIG_VERSION:
            raise ValueError(f"unknown service config schema version {value}; this build reads "
                             f"{SERVICE_CONFIG_VERSION}")
        return value

    def resolved_home(self) -> Path:
        """Return the absolute fleet state folder this service uses."""
        return resolve_home(self.home)

    def service_dir(self) -> Path:
        """Return FLEET_HOME/service: the database, uploads and job folders."""
        return self.resolved_home() / "service"

    def db_path(self) -> Path:
        """Return the service database (uploads, jobs, unit health)."""
        return self.service_dir() / "service.sqlite"

    def min_upload_s(self) -> float:
        """Return the shortest upload a job can use, s: the gates' held-out free motion (at least the job's
        holdout) plus `job.min_train_minutes` of training data."""
        from pipelines.acceptance.gates import load_gates
        from pipelines.data.validation import min_free_motion_s

        gates = load_gates(self.gates)
        return min_free_motion_s(gates.evidence.min_free_motion_minutes, self.job.holdout_minutes,
                                 self.job.min_train_minutes)

    def validate_upload(self, upload: Path | Recording) -> list[UploadRejection]:
        """Check an assembled upload against this service's rules; return its UploadRejections (empty: valid)."""
        return validate_upload(upload, expected_robot_model=self.robot_model, min_free_motion_s=self.min_upload_s(),
                               known_serials=self.known_serials,
                               settings=self.validation)


_PATH_FIELDS = ("home", "baseline_dir", "gates", "zenoh_config")


def load_service_config(path: str | Path) -> ServiceConfig:
    """Read and validate a service config; relative paths are resolved against the file's folder."""
    path = Path(path)
    raw = read_toml(path, "service config", ServiceConfigError)
    base = path.resolve().parent
    for key in _PATH_FIELDS:
        if isinstance(raw.get(key), str):
            raw[key] = str(base / Path(raw[key]).expanduser())
    if isinstance(raw.get("source_collisions"), list):
        raw["source_collisions"] = [str(base / Path(p).expanduser()) if isinstance(p, str) else p
                                    for p in raw["source_collisions"]]
    try:
        return ServiceConfig.model_validate(raw)
    except ValidationError as exc:
        where, msg = first_error(exc)
        raise ServiceConfigError(f"{path}: {where}: {msg}") from exc
