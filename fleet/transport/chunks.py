"""Chunked transfer over Zenoh: files split into <= 4 MiB chunks with a sha256 each, put reliably.

Every put of the fleet goes through `put_reliable`: reliable delivery (zenoh's default reliability) with
BLOCKING congestion control. Zenoh's default, DROP, silently loses samples when a queue is full, which
lost most of a 32 MiB upload on loopback.
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import zenoh

from fleet.transport.messages import MAX_CHUNK_BYTES, Message, UploadManifest

READ_BLOCK = 1 << 20


def sha256_hex(data: bytes | memoryview) -> str:
    """Return the sha256 of `data` as 64 lowercase hex digits."""
    return hashlib.sha256(data).hexdigest()


def file_sha256(path: Path) -> str:
    """Return the sha256 of a file, read in 1 MiB blocks."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(READ_BLOCK):
            digest.update(block)
    return digest.hexdigest()


def plan_upload(path: Path, *, serial: str, session: str, robot_model: str,
                chunk_size: int = MAX_CHUNK_BYTES) -> UploadManifest:
    """Describe a file as an upload: size, whole-file sha256 and one sha256 per chunk of `chunk_size` bytes."""
    if not 0 < chunk_size <= MAX_CHUNK_BYTES:
        raise ValueError(f"chunk_size {chunk_size} must be in 1..{MAX_CHUNK_BYTES} bytes")
    whole, per_chunk, size = hashlib.sha256(), [], 0
    with open(path, "rb") as fh:
        while chunk := fh.read(chunk_size):
            whole.update(chunk)
            per_chunk.append(sha256_hex(chunk))
            size += len(chunk)
    if size == 0:
        raise ValueError(f"{path} is empty: nothing to upload")
    return UploadManifest(serial=serial, session=session, robot_model=robot_model, file_name=Path(path).name,
                          size=size, sha256=whole.hexdigest(), chunk_size=chunk_size,
                          n_chunks=math.ceil(size / chunk_size), chunk_sha256=per_chunk)


def read_chunk(path: Path, manifest: UploadManifest, index: int) -> bytes:
    """Read chunk `index` of an upload's file from disk."""
    if not 0 <= index < manifest.n_chunks:
        raise IndexError(f"chunk {index} outside 0..{manifest.n_chunks - 1}")
    with open(path, "rb") as fh:
        fh.seek(index * manifest.chunk_size)
        return fh.read(manifest.chunk_length(index))


def put_reliable(session: zenoh.Session, key: str, payload: bytes | Message) -> None:
    """Put `payload` (raw bytes or a message as JSON) on `key`, reliable and with BLOCK congestion control."""
    data = payload.to_bytes() if isinstance(payload, Message) else payload
    session.put(key, data, congestion_control=zenoh.CongestionControl.BLOCK)
