"""Content-addressed blob storage: artifacts stored once under their sha256, written atomically.

`LocalBlobStore` (a directory, the default) and `ArrowFsBlobStore` (any pyarrow file system: S3 or
an S3-compatible object store such as MinIO, a local path, or pyarrow's in-memory one) share the
`BlobStore` interface. A blob becomes visible under its digest only once completely written.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
import re
import time
import uuid
from abc import ABC, abstractmethod
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, BinaryIO

from registry.errors import IntegrityError, StorageError
from registry.fsutil import fsync_directory

if TYPE_CHECKING:
    import pyarrow.fs as pafs

CHUNK_BYTES = 1 << 20
_HEX64 = re.compile(r"[0-9a-f]{64}")


@dataclass(frozen=True)
class BlobInfo:
    """A stored blob: its sha256 (hex) and size in bytes; `deduplicated` if it was already there."""

    sha256: str
    size: int
    deduplicated: bool = False


def check_digest(digest: str) -> str:
    """Return `digest` if it is 64 lower-case hex digits, else raise IntegrityError."""
    if not _HEX64.fullmatch(digest):
        raise IntegrityError(f"{digest!r} is not a sha256 digest (64 lower-case hex digits)")
    return digest


def hash_stream(stream: BinaryIO) -> tuple[str, int]:
    """Return (sha256 hex, size in bytes) of everything left in a binary stream."""
    hasher = hashlib.sha256()
    size = 0
    while chunk := stream.read(CHUNK_BYTES):
        hasher.update(chunk)
        size += len(chunk)
    return hasher.hexdigest(), size


def _altered(digest: str, actual: str) -> str:
    return f"blob {digest}: content hashes to {actual} (the blob was altered or corrupted)"


class BlobStore(ABC):
    """Blobs addressed by sha256: put (atomic, deduplicated), open, check, list, delete."""

    description: str = "blob store"

    def put_bytes(self, data: bytes) -> BlobInfo:
        """Store bytes under their sha256 and return where they went."""
        return self.put_stream(io.BytesIO(data))

    def put_file(self, path: Path) -> BlobInfo:
        """Store a file's bytes under their sha256 (streamed, so large files are fine)."""
        try:
            handle = open(path, "rb")
        except OSError as exc:
            raise StorageError(f"cannot read artifact {path}: {exc.strerror}") from None
        with handle:
            return self.put_stream(handle)

    def put_stream(self, source: BinaryIO) -> BlobInfo:
        """Copy a stream to a temporary object while hashing it, then publish it under its digest."""
        try:
            return self._put_stream(source)
        except OSError as exc:
            raise StorageError(f"cannot write a blob to the {self.description}: {exc}") from None

    def _put_stream(self, source: BinaryIO) -> BlobInfo:
        hasher = hashlib.sha256()
        size = 0
        temp = self._new_temp()
        try:
            with self._open_temp(temp) as sink:
                while chunk := source.read(CHUNK_BYTES):
                    hasher.update(chunk)
                    size += len(chunk)
                    sink.write(chunk)
            digest = hasher.hexdigest()
            if self._holds_valid(digest, size):
                self._discard_temp(temp)
                return BlobInfo(digest, size, deduplicated=True)
            self._publish_temp(temp, digest)
        except BaseException:
            self._discard_temp(temp)
            raise
        return BlobInfo(digest, size)

    def _holds_valid(self, digest: str, size: int) -> bool:
        """Return whether the store already holds an intact blob with this digest and size."""
        if self.size(digest) != size:
            return False
        with self.open(digest) as stream:
            return hash_stream(stream) == (digest, size)

    def check(self, digest: str, expected_size: int | None = None) -> None:
        """Re-hash a stored blob; IntegrityError naming the blob if it is missing or altered."""
        check_digest(digest)
        if self.size(digest) is None:
            raise IntegrityError(f"blob {digest} is missing from the {self.description}")
        with self.open(digest) as stream:
            actual, size = hash_stream(stream)
        if actual != digest:
            raise IntegrityError(_altered(digest, actual))
        if expected_size is not None and size != expected_size:
            raise IntegrityError(f"blob {digest}: {size} bytes, the manifest says {expected_size}")

    def read_verified(self, digest: str) -> bytes:
        """Return a blob's bytes after checking them against the digest; IntegrityError if altered."""
        with self.open(digest) as stream:
            data = stream.read()
        actual = hashlib.sha256(data).hexdigest()
        if actual != digest:
            raise IntegrityError(_altered(digest, actual))
        return data

    @abstractmethod
    def open(self, digest: str) -> BinaryIO:
        """Open a blob for reading; IntegrityError if it is missing."""

    @abstractmethod
    def size(self, digest: str) -> int | None:
        """Return a blob's size in bytes, or None if the store does not hold it."""

    @abstractmethod
    def delete(self, digest: str) -> None:
        """Remove a blob (no error if already gone)."""

    @abstractmethod
    def digests(self) -> Iterator[str]:
        """Yield the digest of every stored blob."""

    @abstractmethod
    def remove_stale_temp(self, older_than_s: float) -> int:
        """Delete temporary objects left by crashed writes older than `older_than_s`; return how many."""

    @abstractmethod
    def _new_temp(self) -> str:
        """Return a fresh temporary location."""

    @abstractmethod
    def _open_temp(self, temp: str) -> contextlib.AbstractContextManager[BinaryIO]:
        """Open a temporary location for writing; closing it makes the bytes durable."""

    @abstractmethod
    def _publish_temp(self, temp: str, digest: str) -> None:
        """Atomically move a completed temporary object to its digest's location."""

    @abstractmethod
    def _discard_temp(self, temp: str) -> None:
        """Remove a temporary object if it exists."""


class LocalBlobStore(BlobStore):
    """Blobs in a directory: `ROOT/blobs/sha256/ab/abcd…`, temp files in `ROOT/tmp`, fsync on write."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self.blob_dir = self.root / "blobs" / "sha256"
        self.temp_dir = self.root / "tmp"
        self.description = f"local blob store {self.root}"

    def path_of(self, digest: str) -> Path:
        """Return the file path a blob lives at."""
        check_digest(digest)
        return self.blob_dir / digest[:2] / digest

    def open(self, digest: str) -> BinaryIO:
        """Open a blob file for reading; IntegrityError if it is missing."""
        try:
            return open(self.path_of(digest), "rb")
        except FileNotFoundError:
            raise IntegrityError(f"blob {digest} is missing from the {self.description}") from None

    def size(self, digest: str) -> int | None:
        """Return a blob file's size in bytes, or None if absent."""
        try:
            return self.path_of(digest).stat().st_size
        except FileNotFoundError:
            return None

    def delete(self, digest: str) -> None:
        """Remove a blob file (no error if already gone), and its shard folder once it is empty."""
        path = self.path_of(digest)
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
        with contextlib.suppress(OSError):  # not empty (another blob, or a publish racing in): keep it
            path.parent.rmdir()

    def digests(self) -> Iterator[str]:
        """Yield the digest of every blob file."""
        if not self.blob_dir.is_dir():
            return
        for path in sorted(self.blob_dir.glob("??/*")):
            if _HEX64.fullmatch(path.name) and path.parent.name == path.name[:2]:
                yield path.name

    def remove_stale_temp(self, older_than_s: float) -> int:
        """Delete temp files older than `older_than_s` seconds (left by crashed writes)."""
        if not self.temp_dir.is_dir():
            return 0
        cutoff = time.time() - older_than_s
        removed = 0
        for path in self.temp_dir.iterdir():
            with contextlib.suppress(FileNotFoundError):
                if path.stat().st_mtime <= cutoff:
                    path.unlink()
                    removed += 1
        return removed

    def _new_temp(self) -> str:
        self.temp_dir.mkdir(parents=True, exist_ok=True)
        return str(self.temp_dir / f"{uuid.uuid4().hex}.part")

    @contextlib.contextmanager
    def _open_temp(self, temp: str) -> Iterator[BinaryIO]:
        fd = os.open(temp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        with os.fdopen(fd, "wb") as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())

    def _publish_temp(self, temp: str, digest: str) -> None:
        final = self.path_of(digest)
        os.chmod(temp, 0o444)
        for attempt in range(3):  # a gc may remove the empty shard folder between mkdir and rename
            final.parent.mkdir(parents=True, exist_ok=True)
            try:
                os.replace(temp, final)
                break
            except FileNotFoundError:
                if attempt == 2 or not os.path.exists(temp):
                    raise
        fsync_directory(final.parent)

    def _discard_temp(self, temp: str) -> None:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(temp)


class ArrowFsBlobStore(BlobStore):
    """Blobs on a pyarrow file system (S3FileSystem for S3/MinIO, LocalFileSystem, in-memory, …).

    Writes go to `BASE/tmp/<uuid>` then move to `BASE/blobs/sha256/ab/<digest>`; on S3 an object is
    visible only once its upload completed, so a crash never exposes a partial blob.
    """

    def __init__(self, filesystem: pafs.FileSystem, base: str) -> None:
        self.fs = filesystem
        self.base = base.rstrip("/")
        self.description = f"{filesystem.type_name} blob store {self.base or '/'}"

    def _key(self, *parts: str) -> str:
        return "/".join(p for p in (self.base, *parts) if p)

    def key_of(self, digest: str) -> str:
        """Return the object key a blob lives at."""
        check_digest(digest)
        return self._key("blobs", "sha256", digest[:2], digest)

    def open(self, digest: str) -> BinaryIO:
        """Open a blob object for reading; IntegrityError if it is missing."""
        if self.size(digest) is None:
            raise IntegrityError(f"blob {digest} is missing from the {self.description}")
        try:
            return self.fs.open_input_stream(self.key_of(digest))  # type: ignore[return-value]
        except FileNotFoundError:
            raise IntegrityError(f"blob {digest} is missing from the {self.description}") from None
        except OSError as exc:
            raise StorageError(f"cannot read blob {digest} from the {self.description}: {exc}") from None

    def size(self, digest: str) -> int | None:
        """Return a blob object's size in bytes, or None if absent."""
        import pyarrow.fs as pafs

        info = self._info(self.key_of(digest))
        return int(info.size) if info.type == pafs.FileType.File else None

    def _info(self, key: str) -> pafs.FileInfo:
        try:
            return self.fs.get_file_info(key)
        except OSError as exc:
            raise StorageError(f"cannot reach the {self.description}: {exc}") from None

    def delete(self, digest: str) -> None:
        """Remove a blob object (no error if already gone)."""
        if self.size(digest) is not None:
            with self._reaching(f"delete blob {digest} from"):
                self.fs.delete_file(self.key_of(digest))

    @contextlib.contextmanager
    def _reaching(self, doing: str) -> Iterator[None]:
        """Turn a file-system failure (network, permissions, missing bucket) into a StorageError naming it."""
        try:
            yield
        except FileNotFoundError:
            raise
        except OSError as exc:
            raise StorageError(f"cannot {doing} the {self.description}: {exc}") from None

    def _list(self, *parts: str, recursive: bool) -> list[pafs.FileInfo]:
        import pyarrow.fs as pafs

        selector = pafs.FileSelector(self._key(*parts), recursive=recursive, allow_not_found=True)
        with self._reaching("list"):
            return sorted(self.fs.get_file_info(selector), key=lambda i: i.path)

    def digests(self) -> Iterator[str]:
        """Yield the digest of every blob object."""
        import pyarrow.fs as pafs

        for info in self._list("blobs", "sha256", recursive=True):
            if info.type == pafs.FileType.File and _HEX64.fullmatch(info.base_name):
                yield info.base_name

    def remove_stale_temp(self, older_than_s: float) -> int:
        """Delete temporary objects older than `older_than_s` seconds (left by crashed writes)."""
        import pyarrow.fs as pafs

        cutoff = time.time() - older_than_s
        removed = 0
        for info in self._list("tmp", recursive=False):
            if info.type == pafs.FileType.File and (info.mtime is None or info.mtime.timestamp() <= cutoff):
                with self._reaching("delete a temporary object from"):
                    self.fs.delete_file(info.path)
                removed += 1
        return removed

    def _new_temp(self) -> str:
        self.fs.create_dir(self._key("tmp"), recursive=True)
        return self._key("tmp", f"{uuid.uuid4().hex}.part")

    def _open_temp(self, temp: str) -> contextlib.AbstractContextManager[BinaryIO]:
        return self.fs.open_output_stream(temp)  # type: ignore[return-value]

    def _publish_temp(self, temp: str, digest: str) -> None:
        key = self.key_of(digest)
        self.fs.create_dir(key.rsplit("/", 1)[0], recursive=True)
        self.fs.move(temp, key)

    def _discard_temp(self, temp: str) -> None:
        import pyarrow.fs as pafs

        if self._info(temp).type == pafs.FileType.File:
            self.fs.delete_file(temp)
