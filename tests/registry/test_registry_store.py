"""Blob stores: content addressing, atomic writes, dedup, tamper detection, backend selection."""

from __future__ import annotations

import hashlib
import io
import json
import os
import re
import socket
import stat
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pyarrow.fs as pafs
import pytest

from registry.api import Registry
from registry.config import (
    BLOBS_ENV,
    ArrowBlobsConfig,
    LocalBlobsConfig,
    RegistryConfig,
    S3BlobsConfig,
    load_config,
    open_blob_store,
    open_blobs,
    parse_blobs_uri,
)
from registry.errors import ConfigError, IntegrityError, StorageError
from registry.store import ArrowFsBlobStore, BlobStore, LocalBlobStore

REPO = Path(__file__).resolve().parents[2]


def _local(tmp_path: Path) -> BlobStore:
    return LocalBlobStore(tmp_path / "reg")


def _arrow_memory(tmp_path: Path) -> BlobStore:
    return ArrowFsBlobStore(pafs._MockFileSystem(), "bucket/registry")


def _arrow_local(tmp_path: Path) -> BlobStore:
    return ArrowFsBlobStore(pafs.LocalFileSystem(), str(tmp_path / "arrow"))


BACKENDS = [_local, _arrow_memory, _arrow_local, "s3"]


@pytest.fixture(params=BACKENDS, ids=["local", "arrow-memory", "arrow-localfs", "s3-moto"])
def store(request: pytest.FixtureRequest, tmp_path: Path) -> BlobStore:
    if request.param == "s3":
        server = request.getfixturevalue("s3_server")
        return open_blobs(parse_blobs_uri(server.uri(server.fresh_prefix("store"))), tmp_path)
    factory: Callable[[Path], BlobStore] = request.param
    return factory(tmp_path)


def test_put_addresses_by_sha256_and_reads_back(store: BlobStore) -> None:
    data = b"onnx-bytes" * 1000
    info = store.put_bytes(data)
    assert info.sha256 == hashlib.sha256(data).hexdigest()
    assert (info.size, info.deduplicated) == (len(data), False)
    assert store.read_verified(info.sha256) == data
    assert list(store.digests()) == [info.sha256]
    store.check(info.sha256, len(data))


def test_same_bytes_are_stored_once(store: BlobStore) -> None:
    first = store.put_bytes(b"model")
    second = store.put_bytes(b"model")
    assert second == type(second)(first.sha256, first.size, deduplicated=True)
    assert list(store.digests()) == [first.sha256]


def test_a_failed_write_leaves_no_blob_and_no_temp(store: BlobStore) -> None:
    class DyingDisk(io.BytesIO):
        """A source that yields two chunks, then fails like a disk read error."""

        calls = 0

        def read(self, size: int | None = -1) -> bytes:
            self.calls += 1
            if self.calls > 2:
                raise OSError(5, "Input/output error")
            return b"abcd"

    with pytest.raises(StorageError, match="Input/output error"):
        store.put_stream(DyingDisk())
    assert list(store.digests()) == []
    assert store.remove_stale_temp(older_than_s=0) == 0


def test_missing_blob_is_named(store: BlobStore) -> None:
    digest = "0" * 64
    with pytest.raises(IntegrityError, match=f"blob {digest} is missing"):
        store.check(digest)
    with pytest.raises(IntegrityError, match="is missing"):
        store.open(digest)


def test_malformed_digest_is_refused(store: BlobStore) -> None:
    with pytest.raises(IntegrityError, match="not a sha256 digest"):
        store.size("../../etc/passwd")


def test_delete_and_stale_temp_cleanup(store: BlobStore) -> None:
    info = store.put_bytes(b"x")
    store.delete(info.sha256)
    store.delete(info.sha256)
    assert store.size(info.sha256) is None
    temp = store._new_temp()
    with store._open_temp(temp) as sink:
        sink.write(b"half a model")
    assert store.remove_stale_temp(older_than_s=3600) == 0
    assert store.remove_stale_temp(older_than_s=0) == 1


def test_local_blobs_are_read_only_files_under_their_digest(tmp_path: Path) -> None:
    store = LocalBlobStore(tmp_path)
    info = store.put_bytes(b"abc")
    path = store.path_of(info.sha256)
    assert path == tmp_path / "blobs" / "sha256" / info.sha256[:2] / info.sha256
    assert stat.S_IMODE(path.stat().st_mode) == 0o444
    assert list((tmp_path / "tmp").iterdir()) == []


def test_local_tampered_blob_is_detected_and_healed_by_a_new_put(tmp_path: Path) -> None:
    store = LocalBlobStore(tmp_path)
    info = store.put_bytes(b"good model")
    path = store.path_of(info.sha256)
    os.chmod(path, 0o644)
    path.write_bytes(b"evil model")
    with pytest.raises(IntegrityError, match=f"blob {info.sha256}: content hashes to "):
        store.check(info.sha256)
    with pytest.raises(IntegrityError, match="altered or corrupted"):
        store.read_verified(info.sha256)
    assert store.put_bytes(b"good model").deduplicated is False
    store.check(info.sha256, info.size)


def test_default_config_is_a_local_store_in_the_registry_dir(tmp_path: Path) -> None:
    store = open_blob_store(load_config(tmp_path), tmp_path)
    assert isinstance(store, LocalBlobStore) and store.root == tmp_path


def test_config_file_selects_a_pyarrow_uri_store(tmp_path: Path) -> None:
    target = tmp_path / "nas"
    toml = f'schema_version = 1\n[blobs]\ntype = "arrow"\nuri = "{target.as_uri()}"\n'
    (tmp_path / "config.toml").write_text(toml)
    config = load_config(tmp_path)
    assert config.blobs == ArrowBlobsConfig(type="arrow", uri=target.as_uri())
    reg = Registry(tmp_path)
    try:
        assert isinstance(reg.store, ArrowFsBlobStore)
        info = reg.store.put_bytes(b"on the nas")
        assert (target / "blobs" / "sha256" / info.sha256[:2] / info.sha256).read_bytes() == b"on the nas"
    finally:
        reg.close()


def test_s3_config_builds_an_s3_filesystem_without_connecting(tmp_path: Path) -> None:
    config = RegistryConfig(blobs=S3BlobsConfig(type="s3", bucket="cobot-models", prefix="registry",
                                                endpoint_override="127.0.0.1:9", scheme="http",
                                                region="eu-central-1"))
    store = open_blob_store(config, tmp_path)
    assert isinstance(store, ArrowFsBlobStore)
    assert isinstance(store.fs, pafs.S3FileSystem)
    assert store.key_of("a" * 64) == f"cobot-models/registry/blobs/sha256/aa/{'a' * 64}"


@pytest.mark.parametrize("text, fragment", [
    ("[blobs\n", "not valid TOML"),
    ('[blobs]\ntype = "ftp"\n', "blobs: Input tag 'ftp'"),
    ('[blobs]\ntype = "s3"\n', "blobs.s3.bucket: Field required"),
    ('[blobs]\ntype = "local"\nroot = "/x"\ncolour = "red"\n', "colour: Extra inputs"),
])
def test_bad_config_is_refused_with_reason(tmp_path: Path, text: str, fragment: str) -> None:
    (tmp_path / "config.toml").write_text(text)
    with pytest.raises(ConfigError, match=fragment):
        load_config(tmp_path)


def test_registry_runs_on_the_in_memory_arrow_store(tmp_path: Path,
                                                    onnx_bytes: Callable[[int], bytes]) -> None:
    memory = ArrowFsBlobStore(pafs._MockFileSystem(), "bucket")
    with Registry(tmp_path / "reg", blob_store=memory) as reg:
        reg.keygen(actor="t")
        manifest = reg.publish(onnx_bytes(1), name="mnn-ur5", kind="baseline", actor="t")
        assert reg.read_artifact("mnn-ur5:1") == onnx_bytes(1)
        assert reg.verify().ok
        assert not (tmp_path / "reg" / "blobs").exists()
        assert memory.size(manifest.artifact.sha256) == manifest.artifact.size


def test_an_s3_uri_names_bucket_prefix_endpoint_and_credentials(tmp_path: Path) -> None:
    uri = (f"s3://cobot-models/plant/registry?endpoint_override=minio.plant.local:9000&scheme=http"
           f"&region=eu-central-1&credentials_file={tmp_path / 'creds.toml'}")
    assert parse_blobs_uri(uri) == S3BlobsConfig(type="s3", bucket="cobot-models", prefix="plant/registry",
                                                 endpoint_override="minio.plant.local:9000", scheme="http",
                                                 region="eu-central-1", credentials_file=tmp_path / "creds.toml")
    assert parse_blobs_uri("/mnt/nas/blobs") == LocalBlobsConfig(root=Path("/mnt/nas/blobs"))
    assert parse_blobs_uri("file:///mnt/nas") == ArrowBlobsConfig(type="arrow", uri="file:///mnt/nas")


@pytest.mark.parametrize("uri, fragment", [
    ("s3://bucket/p?endpoint=x:1", "unknown option(s) endpoint"),
    ("s3://bucket/p?scheme=ftp", "scheme: Input should be 'https' or 'http'"),
    ("s3:///p", "bucket: String should have at least 1 character"),
    ("s3://bucket?connect_timeout_s=-1", "connect_timeout_s: Input should be greater than 0"),
])
def test_a_bad_s3_uri_is_refused_with_reason(uri: str, fragment: str) -> None:
    with pytest.raises(ConfigError, match=re.escape(fragment)):
        parse_blobs_uri(uri)


def test_the_environment_names_the_blob_store_over_the_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "config.toml").write_text('schema_version = 1\n[blobs]\ntype = "local"\n')
    monkeypatch.setenv(BLOBS_ENV, "s3://cobot-models/registry?endpoint_override=127.0.0.1:9&scheme=http")
    config = load_config(tmp_path)
    assert config.blobs == S3BlobsConfig(type="s3", bucket="cobot-models", prefix="registry",
                                         endpoint_override="127.0.0.1:9", scheme="http")
    monkeypatch.setenv(BLOBS_ENV, " ")
    assert load_config(tmp_path).blobs == LocalBlobsConfig()
    monkeypatch.setenv(BLOBS_ENV, "s3://b/p?colour=red")
    with pytest.raises(ConfigError, match=f"{BLOBS_ENV}: unknown option"):
        load_config(tmp_path)


def test_credentials_readable_by_others_are_refused(tmp_path: Path) -> None:
    creds = tmp_path / "s3.toml"
    creds.write_text('access_key = "unit"\nsecret_key = "secret"\n')
    creds.chmod(0o644)
    blobs = S3BlobsConfig(type="s3", bucket="b", endpoint_override="127.0.0.1:9", scheme="http",
                          credentials_file=creds)
    with pytest.raises(ConfigError, match=r"readable by others \(mode 644\): run `chmod 600"):
        open_blobs(blobs, tmp_path)
    creds.chmod(0o600)
    creds.write_text('access_key = "unit"\n')
    with pytest.raises(ConfigError, match="secret_key: Field required"):
        open_blobs(blobs, tmp_path)
    with pytest.raises(ConfigError, match="No such file"):
        open_blobs(blobs.model_copy(update={"credentials_file": tmp_path / "none.toml"}), tmp_path)


def test_an_unreachable_object_store_is_a_storage_error_naming_it(tmp_path: Path) -> None:
    with socket.socket() as sock:  # a port that was free a moment ago: nothing listens there
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    creds = tmp_path / "s3.toml"
    creds.write_text('access_key = "unit"\nsecret_key = "secret"\n')
    creds.chmod(0o600)
    store = open_blobs(parse_blobs_uri(f"s3://cobot-models/reg?endpoint_override=127.0.0.1:{port}&scheme=http"
                                       f"&region=us-east-1&connect_timeout_s=1&request_timeout_s=2"
                                       f"&credentials_file={creds}"), tmp_path)
    with pytest.raises(StorageError, match="cannot reach the s3 blob store cobot-models/reg"):
        store.size("a" * 64)
    with pytest.raises(StorageError, match="cannot write a blob to the s3 blob store cobot-models/reg"):
        store.put_bytes(b"model")


def test_a_missing_bucket_is_named(s3_server, tmp_path: Path) -> None:
    uri = s3_server.uri("reg").replace(f"s3://{s3_server.bucket}/", "s3://no-such-bucket/")
    store = open_blobs(parse_blobs_uri(uri), tmp_path)
    with pytest.raises(StorageError, match="Bucket 'no-such-bucket' not found"):
        store.put_bytes(b"model")


def test_s3_blobs_are_plain_objects_under_their_digest(s3_server, tmp_path: Path) -> None:
    prefix = s3_server.fresh_prefix("layout")
    store = open_blobs(parse_blobs_uri(s3_server.uri(prefix)), tmp_path)
    info = store.put_bytes(b"abc")
    fs = s3_server.filesystem()
    key = f"{s3_server.bucket}/{prefix}/blobs/sha256/{info.sha256[:2]}/{info.sha256}"
    with fs.open_input_stream(key) as stream:
        assert stream.read() == b"abc"
    temps = fs.get_file_info(pafs.FileSelector(f"{s3_server.bucket}/{prefix}/tmp", allow_not_found=True))
    assert [t.path for t in temps if t.type == pafs.FileType.File] == []


def test_fleet_registry_commands_in_separate_processes_share_a_bucket_named_by_the_environment(
        s3_server, tmp_path: Path, onnx_bytes: Callable[[int], bytes]) -> None:
    prefix = s3_server.fresh_prefix("cli")
    env = {**os.environ, "PYTHONPATH": str(REPO), BLOBS_ENV: s3_server.uri(prefix), "COLUMNS": "200"}
    env.pop("FLEET_HOME", None)
    home = str(tmp_path / "home")
    (tmp_path / "m.onnx").write_bytes(onnx_bytes(3))

    def fleet(*args: str) -> str:
        done = subprocess.run([sys.executable, "-m", "fleet.cli", "registry", *args, "--home", home], env=env,
                              capture_output=True, text=True, timeout=120, check=False)
        assert done.returncode == 0, f"{args}: exit {done.returncode}\n{done.stdout}\n{done.stderr}"
        return done.stdout

    fleet("keygen")
    digest = json.loads(fleet("publish", str(tmp_path / "m.onnx"), "--name", "mnn-ur5", "--kind", "baseline",
                              "--json"))["artifact"]["sha256"]
    assert json.loads(fleet("verify", "--json"))["ok"] is True
    exported = json.loads(fleet("export", "mnn-ur5:1", str(tmp_path / "out"), "--json"))
    assert Path(exported["artifact"]).read_bytes() == onnx_bytes(3)
    key = f"{s3_server.bucket}/{prefix}/blobs/sha256/{digest[:2]}/{digest}"
    with s3_server.filesystem().open_input_stream(key) as stream:
        assert stream.read() == onnx_bytes(3)
    assert not (tmp_path / "home" / "registry" / "blobs").exists()
