"""Upload one recording to the fleet service over Zenoh, resuming where the service stopped.

The unit puts the manifest, asks the service's status queryable which chunks it holds, sends the missing
ones, commits once all are held and waits for the IntakeVerdict. While the service takes other units'
uploads first (status not `admitted`), the unit waits its turn and reports its place (`waiting` events).
When the service does not answer (down, restarting, unreachable) it retries with bounded exponential
backoff; a restarted service reports the chunks it kept on disk, so only the rest is sent again.
"""

from __future__ import annotations

import queue
import random
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from fleet.transport import keys
from fleet.transport.chunks import plan_upload, put_reliable, read_chunk
from fleet.transport.messages import (
    MAX_CHUNK_BYTES,
    ChunkStatus,
    IntakeVerdict,
    MessageError,
    UploadCommit,
    UploadManifest,
    parse_message,
)

SendChunk = Callable[[zenoh.Session, str, int, bytes], None]


class UploadError(RuntimeError):
    """The upload did not reach a verdict before its deadline."""


@dataclass
class Backoff:
    """Bounded exponential backoff with jitter: `initial_s` doubling up to `max_s` (seeded)."""

    initial_s: float = 0.2
    max_s: float = 5.0
    seed: int = 0
    _next: float = field(default=0.0, init=False)

    def __post_init__(self) -> None:
        self._rng = random.Random(self.seed)
        self.reset()

    def reset(self) -> None:
        """Start again from `initial_s` (after a success)."""
        self._next = self.initial_s

    def wait(self) -> float:
        """Sleep the current delay (with +-20 % jitter), double it up to `max_s`, return seconds slept."""
        delay = self._next * self._rng.uniform(0.8, 1.2)
        time.sleep(delay)
        self._next = min(self._next * 2.0, self.max_s)
        return delay


@dataclass
class UploadResult:
    """How an upload ended: the verdict, chunks sent in all, sent again, and status queries unanswered."""

    verdict: IntakeVerdict
    manifest: UploadManifest
    chunks_sent: int
    chunks_resent: int
    unanswered: int
    seconds: float


def _put_chunk(session: zenoh.Session, key: str, index: int, data: bytes) -> None:
    put_reliable(session, key, data)


class Uploader:
    """Uploads one file on a zenoh session; `send_chunk` is the hook that puts one chunk (fault injection)."""

    def __init__(self, session: zenoh.Session, path: Path, manifest: UploadManifest, *,
                 query_timeout_s: float = 2.0, resend_after_s: float = 2.0, backoff: Backoff | None = None,
                 send_chunk: SendChunk = _put_chunk, on_event: Callable[[str, dict], None] | None = None,
                 wait_poll_s: float = 0.1) -> None:
        self.session, self.path, self.manifest = session, Path(path), manifest
        self.query_timeout_s, self.resend_after_s, self.wait_poll_s = query_timeout_s, resend_after_s, wait_poll_s
        self.backoff = backoff or Backoff()
        self.send_chunk, self.on_event = send_chunk, on_event or (lambda kind, info: None)
        self._verdicts: queue.Queue[IntakeVerdict] = queue.Queue()
        self._last_sent: dict[int, float] = {}
        self.sent = self.unanswered = 0
        self._held_seen = -1
        self._last_progress = time.monotonic()

    def run(self, timeout_s: float = 600.0) -> UploadResult:
        """Upload until the service gives a verdict; raise UploadError after `timeout_s` seconds."""
        started = time.monotonic()
        m = self.manifest
        sub = self.session.declare_subscriber(keys.upload_verdict(m.serial, m.session), self._on_verdict)
        try:
            verdict = self._loop(started + timeout_s)
        finally:
            sub.undeclare()
        return UploadResult(verdict=verdict, manifest=m, chunks_sent=self.sent,
                            chunks_resent=max(0, self.sent - m.n_chunks), unanswered=self.unanswered,
                            seconds=time.monotonic() - started)

    def _on_verdict(self, sample: zenoh.Sample) -> None:
        try:
            verdict = parse_message(IntakeVerdict, sample.payload.to_bytes())
        except MessageError:
            return
        if verdict.upload_sha256 in (self.manifest.sha256, ""):
            self._verdicts.put(verdict)

    def _loop(self, deadline: float) -> IntakeVerdict:
        m = self.manifest
        while time.monotonic() < deadline:
            verdict = self._take_verdict(0.0)
            status = self._status() if verdict is None else None
            if verdict is None and status is not None:
                verdict = status.verdict
            if verdict is not None:
                return verdict
            if status is None:
                self.unanswered += 1
                self.on_event("no_service", {"delay_s": self.backoff.wait()})
                continue
            self.backoff.reset()
            if not status.known:
                put_reliable(self.session, keys.upload_manifest(m.serial, m.session), m)
                self.on_event("manifest", {})
            elif status.committed:
                verdict = self._take_verdict(min(1.0, max(0.0, deadline - time.monotonic())))
            elif len(status.held) == m.n_chunks:
                put_reliable(self.session, keys.upload_commit(m.serial, m.session),
                             UploadCommit(serial=m.serial, session=m.session, sha256=m.sha256))
                self.on_event("commit", {})
                verdict = self._take_verdict(min(1.0, max(0.0, deadline - time.monotonic())))
            elif not status.admitted:
                self._wait_turn(status.position)
            else:
                self._send_missing(status, deadline)
            if verdict is not None:
                return verdict
        raise UploadError(f"upload {m.serial}/{m.session}: no verdict within the deadline "
                          f"({self.sent} chunks sent, {self.unanswered} status queries unanswered)")

    def _take_verdict(self, timeout_s: float) -> IntakeVerdict | None:
        try:
            return self._verdicts.get(timeout=timeout_s) if timeout_s > 0 else self._verdicts.get_nowait()
        except queue.Empty:
            return None

    def _status(self) -> ChunkStatus | None:
        m = self.manifest
        replies = self.session.get(keys.upload_status(m.serial, m.session), timeout=self.query_timeout_s)
        for reply in replies:
            if reply.ok is not None:
                try:
                    return parse_message(ChunkStatus, reply.ok.payload.to_bytes())
                except MessageError:
                    continue
        return None

    def _wait_turn(self, position: int) -> None:
        """The service takes other uploads first: say where this one stands, wait, ask again."""
        self.on_event("waiting", {"position": position})
        time.sleep(self.wait_poll_s)
        self._last_progress = time.monotonic()  # waiting is not a stall: nothing was sent to go missing

    def _send_missing(self, status: ChunkStatus, deadline: float) -> None:
        now = time.monotonic()
        if len(status.held) > self._held_seen:
            self._held_seen, self._last_progress = len(status.held), now
        stalled = now - self._last_progress > self.resend_after_s
        held, corrupt = set(status.held), set(status.corrupt)
        todo = [i for i in range(self.manifest.n_chunks) if i not in held and
                (i not in self._last_sent or i in corrupt or stalled)]
        if not todo:
            time.sleep(0.05)  # chunks in flight: let the service catch up before asking again
            return
        m = self.manifest
        for index in todo:
            if time.monotonic() > deadline or not self._verdicts.empty():
                return
            self.send_chunk(self.session, keys.upload_chunk(m.serial, m.session, index), index,
                            read_chunk(self.path, m, index))
            self._last_sent[index] = time.monotonic()
            self.sent += 1
            self.on_event("chunk", {"index": index, "sent": self.sent})
        self._last_progress = time.monotonic()


def upload_file(session: zenoh.Session, path: Path, *, serial: str, session_id: str, robot_model: str,
                chunk_size: int = MAX_CHUNK_BYTES, timeout_s: float = 600.0, **options: object) -> UploadResult:
    """Upload `path` as session `session_id` of unit `serial` and return how it ended (see Uploader)."""
    manifest = plan_upload(Path(path), serial=serial, session=session_id, robot_model=robot_model,
                           chunk_size=chunk_size)
    return Uploader(session, Path(path), manifest, **options).run(timeout_s)  # type: ignore[arg-type]
