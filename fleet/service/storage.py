"""Where an accepted upload lives for its job: the service folder (default) or an object store.

With `[storage] uploads = "s3://BUCKET/PREFIX?endpoint_override=HOST:PORT"` in the service config, the
intake puts each accepted, validated recording into that store under its sha256 (the same
content-addressed layout as registry blobs: `PREFIX/blobs/sha256/ab/abcd…`), and a worker copies it
from there into its job folder before fine-tuning, checking the sha256 as it copies, so a worker on
another machine needs no shared disk. Without it, a job reads the upload from the service folder.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

from fleet.transport.chunks import file_sha256
from registry.config import BlobsConfig, open_blobs
from registry.errors import IntegrityError
from registry.fsutil import atomic_writer
from registry.store import CHUNK_BYTES, BlobInfo, BlobStore

STAGED_DIR = "upload"


def open_upload_store(uploads: BlobsConfig | None, service_dir: Path) -> BlobStore | None:
    """Return the object store accepted uploads go to (None: they stay in the service folder only).

    A local store without a root keeps them in `service_dir/upload-objects`.
    """
    if uploads is None:
        return None
    return open_blobs(uploads, service_dir / "upload-objects")


def store_upload(store: BlobStore, path: Path, sha256: str) -> BlobInfo:
    """Put an accepted recording into the object store under its sha256 (streamed, atomic, stored once).

    IntegrityError if the file's content no longer hashes to the sha256 the unit declared.
    """
    info = store.put_file(path)
    if info.sha256 != sha256:
        raise IntegrityError(f"upload {path} hashes to {info.sha256}, its manifest says {sha256}; not queued")
    return info


def stage_upload(store: BlobStore, sha256: str, dest: Path) -> Path:
    """Copy the upload with this sha256 from the object store to `dest` and return `dest`.

    The copy appears only once complete and checked against the sha256 (IntegrityError if the stored
    object is altered: nothing is left at `dest`); an intact copy already at `dest` is reused.
    """
    if dest.is_file() and file_sha256(dest) == sha256:
        return dest
    hasher = hashlib.sha256()
    with store.open(sha256) as source, atomic_writer(dest) as sink:
        while chunk := source.read(CHUNK_BYTES):
            hasher.update(chunk)
            sink.write(chunk)
        if hasher.hexdigest() != sha256:
            raise IntegrityError(f"upload {sha256} in the {store.description} hashes to {hasher.hexdigest()} "
                                 "(altered or corrupted); the job does not run on it")
    return dest


def staged_path(job_dir: Path, file_name: str) -> Path:
    """Return where a job's copy of its upload goes: `{job_dir}/upload/{file_name}`."""
    return job_dir / STAGED_DIR / file_name


