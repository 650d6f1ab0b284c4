"""Uploads in an object store: the intake puts an accepted recording in the bucket, a job copies it from
there (sha256 checked) and runs to the same verdict and the same model as from the service folder."""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import pytest

from fleet.service.config import ServiceConfig, ServiceConfigError, load_service_config
from fleet.service.jobs import JobQueue
from fleet.service.storage import open_upload_store, stage_upload, staged_path, store_upload
from fleet.service.worker import job_dir, run_job
from registry.api import Registry
from registry.config import LocalBlobsConfig, S3BlobsConfig, parse_blobs_uri
from registry.errors import IntegrityError
from registry.store import ArrowFsBlobStore

PARAMS = {"holdout_minutes": 0.5, "select_minutes": 0.3, "max_epochs": 1, "threads": 1, "batch_size": 512,
          "collision_ratio": 0.025}


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def service_config(tiny_fleet, home: Path, uploads: str | None) -> ServiceConfig:
    return ServiceConfig(home=home, baseline_ref="mnn-ur5@production", baseline_dir=tiny_fleet.baseline_dir,
                         source_collisions=tiny_fleet.source_collisions, gates=tiny_fleet.lenient_gates,
                         job=PARAMS, storage={"uploads": uploads})


def registry_on_s3(home: Path, s3_server) -> None:
    """Point `home`'s registry blobs at a fresh prefix of the test bucket (SQLite and keys stay in `home`)."""
    (home / "registry").mkdir(parents=True)
    uri = s3_server.uri(s3_server.fresh_prefix("registry"))
    blobs = parse_blobs_uri(uri)
    assert isinstance(blobs, S3BlobsConfig)
    (home / "registry" / "config.toml").write_text(
        f'schema_version = 1\n[blobs]\ntype = "s3"\nbucket = "{blobs.bucket}"\nprefix = "{blobs.prefix}"\n'
        f'endpoint_override = "{blobs.endpoint_override}"\nscheme = "http"\nregion = "us-east-1"\n'
        f'credentials_file = "{blobs.credentials_file}"\n')


def test_the_service_config_names_the_upload_store_by_uri_or_table(tmp_path: Path) -> None:
    base = ('baseline_ref = "mnn-ur5@production"\nbaseline_dir = "b"\nsource_collisions = ["c.parquet"]\n')
    (tmp_path / "uri.toml").write_text(base + '[storage]\nuploads = "s3://plant/uploads?endpoint_override=m:9000"\n')
    assert load_service_config(tmp_path / "uri.toml").storage.uploads == S3BlobsConfig(
        type="s3", bucket="plant", prefix="uploads", endpoint_override="m:9000")
    (tmp_path / "table.toml").write_text(base + '[storage.uploads]\ntype = "local"\nroot = "/srv/uploads"\n')
    assert load_service_config(tmp_path / "table.toml").storage.uploads == LocalBlobsConfig(root=Path("/srv/uploads"))
    (tmp_path / "none.toml").write_text(base)
    assert load_service_config(tmp_path / "none.toml").storage.uploads is None
    (tmp_path / "bad.toml").write_text(base + '[storage]\nuploads = "s3://plant/u?endpoint=m:9000"\n')
    with pytest.raises(ServiceConfigError, match="storage.uploads: unknown option"):
        load_service_config(tmp_path / "bad.toml")


def test_a_staged_upload_is_checked_against_its_sha256(s3_server, tmp_path: Path) -> None:
    store = open_upload_store(parse_blobs_uri(s3_server.uri(s3_server.fresh_prefix("uploads"))), tmp_path)
    assert isinstance(store, ArrowFsBlobStore)
    upload = tmp_path / "UR5-T1_eol.parquet"
    upload.write_bytes(b"PAR1 recording bytes PAR1")
    info = store_upload(store, upload, sha(upload))
    dest = staged_path(tmp_path / "job", upload.name)
    assert stage_upload(store, info.sha256, dest) == dest and dest.read_bytes() == upload.read_bytes()
    with pytest.raises(IntegrityError, match="its manifest says 0000"):
        store_upload(store, upload, "0" * 64)
    with store.fs.open_output_stream(store.key_of(info.sha256)) as sink:  # the bucket altered behind our back
        sink.write(b"PAR1 other bytes PAR1")
    dest.unlink()
    with pytest.raises(IntegrityError, match=r"hashes to [0-9a-f]{64} \(altered or corrupted\)"):
        stage_upload(store, info.sha256, dest)
    assert list(dest.parent.iterdir()) == []


def test_accepting_an_upload_puts_it_in_the_bucket_before_its_job_is_queued(tiny_fleet, s3_server,
                                                                            tmp_path: Path) -> None:
    from fleet.service.app import UploadChecks
    from fleet.service.intake import AcceptedUpload
    from fleet.transport.chunks import plan_upload

    prefix = s3_server.fresh_prefix("uploads")
    config = service_config(tiny_fleet, tmp_path / "home", s3_server.uri(prefix))
    manifest = plan_upload(tiny_fleet.upload, serial="UR5-T1", session="eol", robot_model="ur5")
    extras = UploadChecks(config, tmp_path / "home").accept(AcceptedUpload(manifest, tiny_fleet.upload))
    key = f"{s3_server.bucket}/{prefix}/blobs/sha256/{manifest.sha256[:2]}/{manifest.sha256}"
    with s3_server.filesystem().open_input_stream(key) as stream:
        assert hashlib.sha256(stream.read()).hexdigest() == manifest.sha256
    queue = JobQueue(config.db_path())
    try:
        job = queue.get(extras["job_id"])
    finally:
        queue.close()
    assert (job.upload_sha256, job.state) == (manifest.sha256, "queued")


def _run_one(config: ServiceConfig, upload: Path, upload_sha256: str):
    queue = JobQueue(config.db_path())
    try:
        queue.submit("UR5-T1", upload, upload_sha256)
        job = queue.claim("test-worker")
        return run_job(job, home=config.resolved_home(), baseline_ref=config.baseline_ref,
                       source_collisions=config.source_collisions, gates=config.gates, baseline_dir=config.baseline_dir,
                       params=config.job, queue=queue, worker="test-worker", uploads=config.storage.uploads)
    finally:
        queue.close()


def test_a_job_on_s3_gives_the_local_runs_verdict_and_model(tiny_fleet, fleet_home_at, s3_server,
                                                           tmp_path: Path) -> None:
    upload_sha = sha(tiny_fleet.upload)
    local = _run_one(service_config(tiny_fleet, fleet_home_at(tmp_path / "local"), None), tiny_fleet.upload,
                     upload_sha)
    assert local.state == "published", local.reasons

    home = tmp_path / "plant"
    registry_on_s3(home, s3_server)
    fleet_home_at(home)
    config = service_config(tiny_fleet, home, s3_server.uri(s3_server.fresh_prefix("uploads")))
    service_disk = tmp_path / "service-machine" / tiny_fleet.upload.name  # gone before the job runs
    service_disk.parent.mkdir()
    shutil.copyfile(tiny_fleet.upload, service_disk)
    store_upload(open_upload_store(config.storage.uploads, config.service_dir()), service_disk, upload_sha)
    service_disk.unlink()
    remote = _run_one(config, service_disk, upload_sha)

    assert remote.state == local.state == "published", remote.reasons
    assert (remote.accepted, remote.summary, remote.reasons) == (local.accepted, local.summary, local.reasons)
    assert (remote.collision_ratio, remote.threshold) == (local.collision_ratio, local.threshold)
    assert remote.model is not None and local.model is not None
    assert (remote.model.name, remote.model.version, remote.model.sha256) == \
        (local.model.name, local.model.version, local.model.sha256)
    assert sha(staged_path(job_dir(home, remote.job_id), service_disk.name)) == upload_sha
    with Registry.open_home(home) as reg:
        assert isinstance(reg.store, ArrowFsBlobStore) and reg.store.size(remote.model.sha256) is not None
        assert not (home / "registry" / "blobs").exists() and reg.verify().ok
