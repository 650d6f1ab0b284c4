"""The fleet end to end with its blobs and uploads in an S3-compatible object store (moto on 127.0.0.1):
station → Zenoh → intake → bucket → pool worker (copies the upload from the bucket) → registry on S3 →
offer → unit installs. SQLite and the signing key stay in the service's home."""

from __future__ import annotations

import hashlib

import pytest
from e2e_helpers import FLEET_SEED, ServiceProcess, make_home, write_service_config

from fleet.agent.app import TwinUnit
from fleet.station.run import StationRun, run_station

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(400)]


def _object_sha256(fs, key: str) -> str:
    with fs.open_input_stream(key) as stream:
        return hashlib.sha256(stream.read()).hexdigest()


def test_a_plant_service_on_s3_takes_an_upload_to_an_installed_model(tiny_fleet, s3_server, endpoint, tmp_path):
    from registry.api import Registry
    from registry.store import ArrowFsBlobStore

    home, blobs, uploads = tmp_path / "home", s3_server.fresh_prefix("registry"), s3_server.fresh_prefix("uploads")
    (home / "registry").mkdir(parents=True)
    (home / "registry" / "config.toml").write_text(
        f'schema_version = 1\n[blobs]\ntype = "s3"\nbucket = "{s3_server.bucket}"\nprefix = "{blobs}"\n'
        f'endpoint_override = "{s3_server.endpoint}"\nscheme = "http"\nregion = "us-east-1"\n'
        f'credentials_file = "{s3_server.credentials_file}"\n')
    make_home(tiny_fleet, home)
    config = write_service_config(tiny_fleet, home, storage={"uploads": s3_server.uri(uploads)})
    service = ServiceProcess(home, endpoint, "--config", str(config)).start()
    try:
        run = StationRun(unit=TwinUnit("UR5-S3-1", fleet_seed=FLEET_SEED), home=home, minutes=1.5,
                         verify_minutes=0.3, probe_minutes=0.3, endpoint=endpoint, job_timeout_s=300)
        verdict = run_station(run)
    finally:
        service.stop()
    print(f"\nverdict {verdict.outcome}: {verdict.reasons}; timings {verdict.timings_s}")
    assert verdict.model is not None and verdict.install is not None, verdict.reasons
    assert verdict.install.sha256 == verdict.model.sha256 and verdict.install.version == 1
    fs, bucket = s3_server.filesystem(), s3_server.bucket
    up = verdict.upload_sha256
    assert _object_sha256(fs, f"{bucket}/{uploads}/blobs/sha256/{up[:2]}/{up}") == up
    model = verdict.model.sha256
    assert _object_sha256(fs, f"{bucket}/{blobs}/blobs/sha256/{model[:2]}/{model}") == model
    staged = list((home / "service" / "jobs" / verdict.job_id / "upload").iterdir())
    assert [hashlib.sha256(p.read_bytes()).hexdigest() for p in staged] == [up]
    assert not (home / "registry" / "blobs").exists()
    with Registry.open_home(home, create=False) as reg:
        assert isinstance(reg.store, ArrowFsBlobStore) and reg.verify().ok
        assert any(d.sha256 == up and d.uri == str(staged[0]) for d in reg.resolve("unit/UR5-S3-1@candidate").datasets)
