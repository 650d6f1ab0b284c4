"""Upload intake over Zenoh: chunks to disk as they arrive, a status queryable to resume, assembly, verdict.

A unit puts an UploadManifest, its chunks (raw bytes) and an UploadCommit under
`fleet/v1/units/{serial}/uploads/{session}/`; the service writes each verified chunk to disk (never a
whole upload in memory), answers `.../status` with the chunks it holds, and on commit assembles the file
atomically, checks the whole-file sha256, runs the content validation and puts an IntakeVerdict on
`.../verdict`. Duplicated or reordered chunks are harmless; a corrupt one is listed in the status so the
unit sends it again; everything survives a restart (see `fleet.service.uploads`).
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import zenoh

from fleet.service.admission import DEFAULT_LIMIT, Admission
from fleet.service.uploads import UploadRecord, UploadStore
from fleet.transport import keys
from fleet.transport.chunks import put_reliable
from fleet.transport.messages import (
    ChunkStatus,
    IntakeVerdict,
    MessageError,
    UploadCommit,
    UploadManifest,
    parse_message,
)

log = logging.getLogger(__name__)
QUEUE_SAMPLES = 16  # samples buffered between zenoh and the writer thread (<= 64 MiB of chunks)
IDLE_POLL_S = 0.002


class Rejection(Protocol):
    """What a validation hook returns for a bad upload (e.g. pipelines.data.validation.UploadRejection).

    An optional `health` attribute (a dict) travels in the verdict: the unit's inspection still counts.
    """

    @property
    def code(self) -> str:
        """The rejection code (pipelines.data.validation, transport-side codes)."""

    @property
    def reason(self) -> str:
        """One sentence naming what is wrong and where."""


@dataclass(frozen=True)
class AcceptedUpload:
    """An upload that passed intake: the assembled file on disk and its manifest."""

    manifest: UploadManifest
    path: Path

    @property
    def sha256(self) -> str:
        """The whole file's sha256."""
        return self.manifest.sha256


Validate = Callable[[Path, UploadManifest], Rejection | None]
KnownSerial = Callable[[UploadManifest], Rejection | None]
OnAccepted = Callable[[AcceptedUpload], dict[str, Any]]
OnVerdict = Callable[[UploadManifest | None, IntakeVerdict], None]


@dataclass(frozen=True)
class _Refused:
    code: str
    reason: str
    health: dict[str, Any] | None = None


class Intake:
    """The service's upload intake on one zenoh session; `validate`, `check_unit`, `on_accepted` are hooks.

    `check_unit(manifest)` runs when a manifest arrives (e.g. unknown serial), `validate(path, manifest)`
    after assembly (content checks), `on_accepted(upload)` queues the job and returns the verdict's extra
    fields (`job_id`, `health`), `on_verdict(manifest, verdict)` records every verdict the intake sends.
    At most `max_sending` uploads are admitted to send chunks at once (`fleet.service.admission`); the
    others' status says where they wait, which keeps the service's memory flat in the number of units.
    """

    def __init__(self, session: zenoh.Session, root: Path, *, validate: Validate | None = None,
                 check_unit: KnownSerial | None = None, on_accepted: OnAccepted | None = None,
                 on_verdict: OnVerdict | None = None, commit_workers: int = 2, write_workers: int = 2,
                 max_sending: int = DEFAULT_LIMIT) -> None:
        self.session, self.store = session, UploadStore(root)
        self.admission = Admission(max_sending)
        self.validate, self.check_unit, self.on_accepted = validate, check_unit, on_accepted
        self.on_verdict = on_verdict
        self._commits = ThreadPoolExecutor(commit_workers, thread_name_prefix="intake-commit")
        # chunks are checked and written by a small pool (sha256 and pwrite release the GIL, so one chunk's
        # hash overlaps another's write); the semaphore bounds the chunks held in memory
        self._writers = ThreadPoolExecutor(write_workers, thread_name_prefix="intake-write")
        self._in_memory = threading.BoundedSemaphore(2 * write_workers)
        self._inflight: set[tuple[str, str, int]] = set()
        self._busy: set[tuple[str, str]] = set()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.counters = {"chunks": 0, "duplicates": 0, "corrupt": 0, "orphans": 0, "bytes": 0}
        self._decls: list[object] = []
        self._reader: threading.Thread | None = None

    def start(self) -> Intake:
        """Declare the upload subscriber and the status queryable; start the writer thread."""
        sub = self.session.declare_subscriber(f"{keys.PREFIX}/units/*/uploads/*/**",
                                              zenoh.handlers.FifoChannel(QUEUE_SAMPLES))
        self._decls = [self.session.declare_queryable(keys.ALL_UPLOAD_STATUS, self._on_status)]
        self._reader = threading.Thread(target=self._drain, args=(sub,), name="intake-writer", daemon=True)
        self._reader.start()
        return self

    def close(self) -> None:
        """Stop receiving, finish running commits and close the store."""
        self._stop.set()
        for decl in self._decls:
            decl.undeclare()  # type: ignore[attr-defined]
        if self._reader is not None:
            self._reader.join(timeout=5.0)
        self._writers.shutdown(wait=True)
        self._commits.shutdown(wait=True)
        self.store.close()

    def __enter__(self) -> Intake:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- receiving ------------------------------------------------------------------------------
    def _drain(self, sub: zenoh.Subscriber) -> None:
        # the subscriber is polled and undeclared by this thread alone: zenoh refuses to undeclare a
        # subscriber while another thread is blocked in its recv()
        try:
            while not self._stop.is_set():
                sample = sub.try_recv()
                if sample is None:
                    time.sleep(IDLE_POLL_S)
                    continue
                try:
                    self._on_sample(sample)
                except Exception:  # one bad sample must not stop the intake
                    log.exception("intake: failed to handle %s", sample.key_expr)
        finally:
            sub.undeclare()

    def _on_sample(self, sample: zenoh.Sample) -> None:
        try:
            serial, session, rest = keys.parse_upload_key(str(sample.key_expr))
        except ValueError:
            return
        if rest == ["manifest"]:
            self._on_manifest(serial, session, sample.payload.to_bytes())
        elif len(rest) == 2 and rest[0] == "chunks":
            self._on_chunk(serial, session, rest[1], sample)
        elif rest == ["commit"]:
            self._on_commit(serial, session, sample.payload.to_bytes())

    def _on_manifest(self, serial: str, session: str, payload: bytes) -> None:
        try:
            manifest = parse_message(UploadManifest, payload)
            if (manifest.serial, manifest.session) != (serial, session):
                raise MessageError("bad_message", "manifest serial/session differ from its key")
        except MessageError as err:
            verdict = IntakeVerdict(accepted=False, code=err.code, reason=err.reason, upload_sha256="")
            if self.on_verdict is not None:
                self.on_verdict(None, verdict)
            self._reply(serial, session, verdict)
            return
        record = self.store.get(serial, session)
        if record is not None:
            if record.manifest != manifest:
                self._reply(serial, session, IntakeVerdict(
                    accepted=False, code="session_conflict", upload_sha256=manifest.sha256,
                    reason=f"upload session {session} already holds another file ({record.manifest.sha256})"))
            elif record.verdict is not None:
                self._reply(serial, session, record.verdict)
            return
        refused = self.check_unit(manifest) if self.check_unit else None
        if refused is None:
            self.store.create(manifest)
            return
        verdict = IntakeVerdict(accepted=False, code=refused.code, reason=refused.reason,
                                upload_sha256=manifest.sha256)
        self.store.create(manifest, verdict=verdict)  # recorded rejected at once: no status says "send"
        self._announce(manifest, verdict)

    def _on_chunk(self, serial: str, session: str, index_text: str, sample: zenoh.Sample) -> None:
        record = self.store.get(serial, session)
        if record is None or record.state != "receiving" or not index_text.isdigit():
            self._count("orphans")
            return
        index = int(index_text)
        self.admission.touch((serial, session))
        with self._lock:
            duplicate = index in record.held or (serial, session, index) in self._inflight
            if not duplicate:
                self._inflight.add((serial, session, index))
        if duplicate:
            self._count("duplicates")
            return
        self._in_memory.acquire()  # blocks the zenoh queue, hence the sender, when the writers lag
        self._writers.submit(self._write_chunk, record, index, sample.payload.to_bytes())

    def _write_chunk(self, record: UploadRecord, index: int, data: bytes) -> None:
        m = record.manifest
        try:
            if self.store.write_part(record, index, data):
                self._count("chunks")
                self._count("bytes", len(data))
            else:
                self._count("corrupt")
                log.warning("intake: corrupt chunk %d of %s/%s refused", index, m.serial, m.session)
        except Exception:
            log.exception("intake: writing chunk %d of %s/%s failed", index, m.serial, m.session)
        finally:
            with self._lock:
                self._inflight.discard((m.serial, m.session, index))
            self._in_memory.release()

    def _count(self, name: str, n: int = 1) -> None:
        with self._lock:
            self.counters[name] += n

    def _on_commit(self, serial: str, session: str, payload: bytes) -> None:
        try:
            commit = parse_message(UploadCommit, payload)
        except MessageError as err:
            self._reply(serial, session, IntakeVerdict(accepted=False, code=err.code, reason=err.reason,
                                                       upload_sha256=""))
            return
        record = self.store.get(serial, session)
        if record is None or commit.sha256 != record.manifest.sha256:
            return  # the unit asks status next and sees what is missing
        if record.complete:
            self.admission.release((serial, session))
        if record.verdict is not None:
            self._reply(serial, session, record.verdict)
            return
        with self._lock:
            if not record.complete or (serial, session) in self._busy:
                return
            self._busy.add((serial, session))
        self.store.set_state(record, "assembling")
        self._commits.submit(self._assemble_and_judge, record)

    # --- status ---------------------------------------------------------------------------------
    def _on_status(self, query: zenoh.Query) -> None:
        try:
            serial, session, _ = keys.parse_upload_key(str(query.key_expr))
            record = self.store.get(serial, session)
            position = 0
            if record is not None and record.state == "receiving" and not record.complete:
                position = self.admission.ask((serial, session))
            status = ChunkStatus(known=False) if record is None else ChunkStatus(
                held=sorted(record.held), corrupt=self.store.take_corrupt(record),
                committed=record.state != "receiving", verdict=record.verdict, admitted=position == 0,
                position=position)
            query.reply(query.key_expr, status.to_bytes())
        except Exception:
            log.exception("intake: status query %s failed", query.key_expr)

    # --- commit ---------------------------------------------------------------------------------
    def _assemble_and_judge(self, record: UploadRecord) -> None:
        m = record.manifest
        try:
            verdict = self._judge(record)
        except Exception as err:  # an internal failure is an error verdict, never a silent drop
            log.exception("intake: judging %s/%s failed", m.serial, m.session)
            verdict = IntakeVerdict(accepted=False, code="intake_error", reason=f"{type(err).__name__}: {err}",
                                    upload_sha256=m.sha256)
        finally:
            with self._lock:
                self._busy.discard((m.serial, m.session))
        self._finish(record, verdict)

    def _judge(self, record: UploadRecord) -> IntakeVerdict:
        m = record.manifest
        path = self.store.assembled_path(m)
        digest = self.store.finalize(record)
        if digest != m.sha256:
            return self._rejected(m, _Refused("checksum", f"assembled file sha256 {digest} != manifest {m.sha256}"))
        refused = self.validate(path, m) if self.validate else None
        if refused is not None:
            return self._rejected(m, refused)
        extra = self.on_accepted(AcceptedUpload(m, path)) if self.on_accepted else {}
        return IntakeVerdict(accepted=True, code="accepted", reason=f"{m.size} bytes in {m.n_chunks} chunks",
                             upload_sha256=m.sha256, **extra)

    def _rejected(self, m: UploadManifest, refused: Rejection) -> IntakeVerdict:
        path = self.store.assembled_path(m)
        if path.exists():  # nothing stored as valid: the file keeps a name no reader takes for an upload
            os.replace(path, path.with_name(path.name + ".rejected"))
        return IntakeVerdict(accepted=False, code=refused.code, reason=refused.reason, upload_sha256=m.sha256,
                             health=getattr(refused, "health", None))

    def _finish(self, record: UploadRecord, verdict: IntakeVerdict) -> None:
        m = record.manifest
        self.admission.release((m.serial, m.session))
        self.store.set_state(record, "accepted" if verdict.accepted else "rejected", verdict)
        self.store.discard_partial(record)
        self._announce(m, verdict)

    def _announce(self, m: UploadManifest, verdict: IntakeVerdict) -> None:
        log.info("intake: %s/%s %s (%s)", m.serial, m.session, verdict.code, verdict.reason)
        if self.on_verdict is not None:
            try:
                self.on_verdict(m, verdict)
            except Exception:
                log.exception("intake: recording the verdict of %s/%s failed", m.serial, m.session)
        self._reply(m.serial, m.session, verdict)

    def _reply(self, serial: str, session: str, verdict: IntakeVerdict) -> None:
        put_reliable(self.session, keys.upload_verdict(serial, session), verdict)


def refuse(code: str, reason: str, health: dict[str, Any] | None = None) -> Rejection:
    """Return a rejection with `code` and `reason` (and the unit's health, when it was assessed)."""
    return _Refused(code, reason, health)


__all__ = ["AcceptedUpload", "Intake", "Rejection", "refuse"]
