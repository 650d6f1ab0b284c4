"""Durable state of upload intake: one SQLite row per upload and one part file per chunk held.

Layout under the service root (`FLEET_HOME/service`): `service.sqlite` (table `uploads`) and, per upload,
`uploads/{serial}/{session}/.{file_name}.partial`, into which each chunk is written at its offset once its
sha256 matched the manifest (one write per byte: assembly is a fsync and a rename, not a copy). A restarted
service checks every chunk's region of the partial file against the manifest again when it first loads the
upload, so what `held` reports is always what is on disk and correct.
"""

from __future__ import annotations

import hashlib
import os
import sqlite3
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from fleet.transport.messages import IntakeVerdict, UploadManifest

_SCHEMA = """
CREATE TABLE IF NOT EXISTS intake_uploads (
    serial TEXT NOT NULL, session TEXT NOT NULL, manifest_json TEXT NOT NULL,
    state TEXT NOT NULL, verdict_json TEXT, created_at REAL NOT NULL, updated_at REAL NOT NULL,
    PRIMARY KEY (serial, session)
)"""
STATES = ("receiving", "assembling", "accepted", "rejected")


@dataclass
class UploadRecord:
    """One upload as the service knows it: manifest, state, the chunks held on disk and the verdict."""

    manifest: UploadManifest
    state: str
    held: set[int] = field(default_factory=set)
    corrupt: set[int] = field(default_factory=set)
    verdict: IntakeVerdict | None = None
    prefix: hashlib._Hash = field(default_factory=hashlib.sha256, repr=False)
    prefix_next: int = 0  # the whole-file sha256 covers chunks 0..prefix_next-1 in `prefix`
    fd: int | None = field(default=None, repr=False)

    @property
    def complete(self) -> bool:
        """True when every chunk of the manifest is held."""
        return len(self.held) == self.manifest.n_chunks


class UploadStore:
    """Uploads and their chunks on disk under `root`, safe to use from several threads of one process."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self._conn = sqlite3.connect(self.root / "service.sqlite", timeout=30.0, isolation_level=None,
                                     check_same_thread=False)
        self._conn.execute("PRAGMA journal_mode = WAL")
        self._conn.execute(_SCHEMA)
        self._lock = threading.RLock()
        self._cache: dict[tuple[str, str], UploadRecord] = {}

    def close(self) -> None:
        """Close the database connection."""
        with self._lock:
            self._conn.close()

    def upload_dir(self, serial: str, session: str) -> Path:
        """Return the folder of one upload (`uploads/{serial}/{session}`)."""
        return self.root / "uploads" / serial / session

    def partial_path(self, manifest: UploadManifest) -> Path:
        """Return the file the chunks are written into while the upload is received."""
        return self.upload_dir(manifest.serial, manifest.session) / f".{manifest.file_name}.partial"

    def assembled_path(self, manifest: UploadManifest) -> Path:
        """Return where the assembled upload lives once accepted."""
        return self.upload_dir(manifest.serial, manifest.session) / manifest.file_name

    def get(self, serial: str, session: str) -> UploadRecord | None:
        """Return the upload's record (loading and re-checking its parts after a restart), or None."""
        with self._lock:
            key = (serial, session)
            if key not in self._cache:
                row = self._conn.execute("SELECT manifest_json, state, verdict_json FROM intake_uploads "
                                         "WHERE serial = ? AND session = ?", key).fetchone()
                if row is None:
                    return None
                self._cache[key] = self._load(*row)
            return self._cache[key]

    def _load(self, manifest_json: str, state: str, verdict_json: str | None) -> UploadRecord:
        manifest = UploadManifest.model_validate_json(manifest_json)
        verdict = IntakeVerdict.model_validate_json(verdict_json) if verdict_json else None
        if state == "assembling":  # died while assembling: the parts are still there, go again
            state = "receiving"
        held = self._verified_parts(manifest) if state == "receiving" else set(range(manifest.n_chunks))
        return UploadRecord(manifest=manifest, state=state, held=held, verdict=verdict)

    def _verified_parts(self, manifest: UploadManifest) -> set[int]:
        path = self.partial_path(manifest)
        if not path.is_file():
            return set()
        held = set()
        with open(path, "rb") as fh:
            for index, expected in enumerate(manifest.chunk_sha256):
                fh.seek(index * manifest.chunk_size)
                if hashlib.sha256(fh.read(manifest.chunk_length(index))).hexdigest() == expected:
                    held.add(index)
        return held

    def create(self, manifest: UploadManifest, verdict: IntakeVerdict | None = None) -> UploadRecord:
        """Record a new upload: `receiving`, or `rejected` at once with `verdict` (the caller checked it is new)."""
        now, state = time.time(), "receiving" if verdict is None else "rejected"
        with self._lock:
            self._conn.execute("INSERT INTO intake_uploads VALUES (?, ?, ?, ?, ?, ?, ?)",
                               (manifest.serial, manifest.session, manifest.model_dump_json(), state,
                                verdict.model_dump_json() if verdict else None, now, now))
            record = UploadRecord(manifest=manifest, state=state, verdict=verdict)
            self._cache[(manifest.serial, manifest.session)] = record
            self.upload_dir(manifest.serial, manifest.session).mkdir(parents=True, exist_ok=True)
            return record

    def set_state(self, record: UploadRecord, state: str, verdict: IntakeVerdict | None = None) -> None:
        """Move an upload to `state` (one of STATES), with its verdict when it has one."""
        if state not in STATES:
            raise ValueError(f"unknown upload state {state!r}")
        m = record.manifest
        with self._lock:
            self._conn.execute("UPDATE intake_uploads SET state = ?, verdict_json = ?, updated_at = ? "
                               "WHERE serial = ? AND session = ?",
                               (state, verdict.model_dump_json() if verdict else None, time.time(),
                                m.serial, m.session))
            record.state, record.verdict = state, verdict

    def write_part(self, record: UploadRecord, index: int, data: bytes) -> bool:
        """Write chunk `index` at its offset if its length and sha256 match; False (marked corrupt) if not."""
        m = record.manifest
        if not 0 <= index < m.n_chunks or len(data) != m.chunk_length(index) or \
                hashlib.sha256(data).hexdigest() != m.chunk_sha256[index]:
            with self._lock:
                record.corrupt.add(index)
            return False
        with self._lock:
            if record.fd is None:
                record.fd = os.open(self.partial_path(m), os.O_RDWR | os.O_CREAT, 0o644)
            os.pwrite(record.fd, data, index * m.chunk_size)
            record.held.add(index)
            if index == record.prefix_next:
                record.prefix.update(data)
                record.prefix_next += 1
        return True

    def finalize(self, record: UploadRecord) -> str:
        """Complete the whole-file sha256, fsync the partial file and rename it to the upload's name.

        Returns the sha256 of what is now at `assembled_path`; the caller compares it with the manifest.
        """
        m = record.manifest
        with self._lock:
            fd = record.fd if record.fd is not None else os.open(self.partial_path(m), os.O_RDWR)
            record.fd = None
        try:
            for index in range(record.prefix_next, m.n_chunks):
                record.prefix.update(os.pread(fd, m.chunk_length(index), index * m.chunk_size))
            record.prefix_next = m.n_chunks
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(self.partial_path(m), self.assembled_path(m))
        return record.prefix.hexdigest()

    def discard_partial(self, record: UploadRecord) -> None:
        """Close and delete an upload's partial file (after a verdict)."""
        with self._lock:
            if record.fd is not None:
                os.close(record.fd)
                record.fd = None
        self.partial_path(record.manifest).unlink(missing_ok=True)

    def take_corrupt(self, record: UploadRecord) -> list[int]:
        """Return the chunks refused as corrupt since the last call and forget them (each re-requested once)."""
        with self._lock:
            taken = sorted(record.corrupt - record.held)
            record.corrupt.clear()
            return taken

    def list(self) -> list[tuple[str, str, str]]:
        """Return (serial, session, state) of every upload, oldest first."""
        with self._lock:
            return list(self._conn.execute("SELECT serial, session, state FROM intake_uploads ORDER BY created_at"))
