"""The fleet service's durable job queue: one SQLite row per fine-tune job, a restart-safe state machine.

    queued → running → gated → published | rejected        (running, gated → failed on an error)

Every transition is recorded with its time in `job_events`. `claim()` takes `BEGIN IMMEDIATE`, so
of several processes claiming at once exactly one gets each job. A claim is a lease: the worker
(`host:pid:nonce`) must heartbeat before `lease_until`; `recover()` puts jobs left running or gated
by a dead worker (its pid gone on this host, or its lease expired) back in the queue, and a
transition by a worker that no longer holds the lease is refused, so a job re-run after a crash
completes exactly once. `submit()` is idempotent per upload sha256: the same upload never makes two
jobs. The same database keeps the uploads the intake saw (accepted or rejected, with the code).

Claims are fair across units: a unit runs one job at a time, and among the units with a job waiting
the one served longest ago (a unit never served before any other) goes first, its oldest job first; so a
unit that uploads ten sessions at once cannot hold the pool while another unit waits. `waiting()` lists
the queued jobs in that order, which the service tells each waiting unit as its place in the queue.
"""

from __future__ import annotations

import builtins
import json
import os
import socket
import sqlite3
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, Field

DB_FILE = "service.sqlite"
SCHEMA_VERSION = 1
JobState = Literal["queued", "running", "gated", "published", "rejected", "failed"]
TERMINAL: frozenset[str] = frozenset({"published", "rejected", "failed"})
#: Allowed moves; re-queueing of running/gated happens only through `recover()`.
TRANSITIONS: dict[str, frozenset[str]] = {
    "queued": frozenset({"running", "failed"}),
    "running": frozenset({"gated", "failed"}),
    "gated": frozenset({"published", "rejected", "failed"}),
}
DEFAULT_LEASE_S = 60.0
#: Queued jobs in claim order: units with a job running or gated last (`busy`), then the unit served
#: longest ago (never served: first), then the oldest job. `claim()` takes the first row that is not busy.
_FAIR_ORDER = """
WITH served AS (
    SELECT j.serial, MAX(e.at) AS last_claim FROM job_events e JOIN jobs j ON j.job_id = e.job_id
    WHERE e.to_state = 'running' GROUP BY j.serial),
busy AS (SELECT DISTINCT serial FROM jobs WHERE state IN ('running', 'gated'))
SELECT q.job_id, q.serial, (q.serial IN (SELECT serial FROM busy)) AS busy
FROM jobs q LEFT JOIN served s ON s.serial = q.serial
WHERE q.state = 'queued'
ORDER BY busy, s.last_claim IS NOT NULL, s.last_claim, q.created_at, q.job_id
"""

_SCHEMA = """
CREATE TABLE IF NOT EXISTS jobs (
    job_id TEXT PRIMARY KEY,
    serial TEXT NOT NULL,
    upload_path TEXT NOT NULL,
    upload_sha256 TEXT NOT NULL UNIQUE,
    state TEXT NOT NULL,
    attempts INTEGER NOT NULL DEFAULT 0,
    worker TEXT,
    lease_until REAL,
    created_at REAL NOT NULL,
    updated_at REAL NOT NULL,
    params_json TEXT NOT NULL DEFAULT '{}',
    info_json TEXT NOT NULL DEFAULT '{}'
);
CREATE INDEX IF NOT EXISTS jobs_by_state ON jobs (state, created_at);
CREATE INDEX IF NOT EXISTS jobs_by_serial ON jobs (serial, state);
CREATE TABLE IF NOT EXISTS job_events (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    job_id TEXT NOT NULL REFERENCES jobs (job_id),
    at REAL NOT NULL,
    from_state TEXT,
    to_state TEXT NOT NULL,
    worker TEXT,
    info_json TEXT NOT NULL DEFAULT '{}'
);
CREATE INDEX IF NOT EXISTS job_events_by_state ON job_events (to_state, job_id);
CREATE TABLE IF NOT EXISTS uploads (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    serial TEXT NOT NULL,
    session TEXT NOT NULL,
    upload_sha256 TEXT,
    path TEXT,
    accepted INTEGER NOT NULL,
    code TEXT NOT NULL,
    reason TEXT NOT NULL,
    job_id TEXT,
    at REAL NOT NULL
);
"""


class JobQueueError(RuntimeError):
    """A job that does not exist, a move the state machine forbids, or a lease lost to another worker."""


class Job(BaseModel):
    """One fine-tune job as stored: which upload, where it is in the state machine, who holds it."""

    job_id: str
    serial: str
    upload_path: Path
    upload_sha256: str
    state: JobState
    attempts: int = Field(description="how many times a worker claimed it")
    worker: str | None
    lease_until: float | None = Field(description="Unix time, s, until which the worker holds it")
    created_at: float
    updated_at: float
    params: dict[str, Any]
    info: dict[str, Any] = Field(description="what the steps recorded, merged: verdict, model ref, error…")


class JobEvent(BaseModel):
    """One recorded transition of a job."""

    job_id: str
    at: float
    from_state: str | None
    to_state: str
    worker: str | None
    info: dict[str, Any]


class QueuePlace(BaseModel):
    """Where one queued job stands: its place in the claim order among all the jobs waiting."""

    job_id: str
    serial: str
    position: int = Field(ge=1, description="1: the next job a free worker takes")
    waiting: int = Field(ge=1, description="jobs queued in all")
    unit_busy: bool = Field(description="its unit has a job running: it waits for that one first")


class UploadRecord(BaseModel):
    """One upload the intake finished: accepted (with its job) or rejected with a code and reason."""

    serial: str
    session: str
    upload_sha256: str | None
    path: str | None
    accepted: bool
    code: str
    reason: str
    job_id: str | None
    at: float


def worker_id() -> str:
    """Return a worker identity for this process: host, pid and a random nonce."""
    return f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:8]}"


def job_id_for(serial: str, upload_sha256: str) -> str:
    """Return the job id of an upload (stable per upload; safe in a Zenoh key: no '/', '*', '$')."""
    return f"{serial}-{upload_sha256[:16]}"


def open_db(path: Path) -> sqlite3.Connection:
    """Open (creating if needed) the service database in WAL mode with a busy timeout; refuse newer schemas."""
    path.parent.mkdir(parents=True, exist_ok=True)
    conn = sqlite3.connect(path, timeout=30.0, isolation_level=None)
    conn.row_factory = sqlite3.Row
    conn.execute("PRAGMA journal_mode=WAL")
    conn.execute("PRAGMA synchronous=FULL")
    conn.execute("PRAGMA busy_timeout=30000")
    version = conn.execute("PRAGMA user_version").fetchone()[0]
    if version > SCHEMA_VERSION:
        conn.close()
        raise JobQueueError(f"{path}: service database schema {version} is newer than this build's "
                            f"{SCHEMA_VERSION}; upgrade cobot-fleet")
    conn.executescript(_SCHEMA)
    conn.execute(f"PRAGMA user_version={SCHEMA_VERSION}")
    return conn


class JobQueue:
    """The durable job queue in `db_path` (normally FLEET_HOME/service/service.sqlite)."""

    def __init__(self, db_path: str | Path, *, lease_s: float = DEFAULT_LEASE_S) -> None:
        self.db_path = Path(db_path)
        self.lease_s = lease_s
        self._conn: sqlite3.Connection | None = None
        self._pid = -1

    @property
    def conn(self) -> sqlite3.Connection:
        """The connection of this process (a forked child opens its own)."""
        if self._conn is None or self._pid != os.getpid():
            self._conn, self._pid = open_db(self.db_path), os.getpid()
        return self._conn

    def close(self) -> None:
        """Close this process's connection."""
        if self._conn is not None and self._pid == os.getpid():
            self._conn.close()
        self._conn = None

    @contextmanager
    def _write(self) -> Iterator[sqlite3.Connection]:
        conn = self.conn
        conn.execute("BEGIN IMMEDIATE")
        try:
            yield conn
        except BaseException:
            conn.execute("ROLLBACK")
            raise
        conn.execute("COMMIT")

    def submit(self, serial: str, upload_path: str | Path, upload_sha256: str, *,
               params: dict[str, Any] | None = None) -> str:
        """Queue a fine-tune job for one validated upload; return its id (the existing one for a known sha256)."""
        now = time.time()
        with self._write() as conn:
            row = conn.execute("SELECT job_id FROM jobs WHERE upload_sha256 = ?", (upload_sha256,)).fetchone()
            if row is not None:
                return str(row["job_id"])
            job_id = job_id_for(serial, upload_sha256)
            conn.execute("INSERT INTO jobs (job_id, serial, upload_path, upload_sha256, state, created_at, updated_at,"
                         " params_json) VALUES (?, ?, ?, ?, 'queued', ?, ?, ?)",
                         (job_id, serial, str(upload_path), upload_sha256, now, now, json.dumps(params or {})))
            _event(conn, job_id, None, "queued", None, {}, now)
        return job_id

    def claim(self, worker: str | None = None) -> Job | None:
        """Take the next job in fair order (module doc) for `worker` (default: this process) under a lease.

        None when no job waits, or every waiting job belongs to a unit that has one running already.
        """
        worker = worker or worker_id()
        now = time.time()
        with self._write() as conn:
            row = next((r for r in conn.execute(_FAIR_ORDER).fetchall() if not r["busy"]), None)
            if row is None:
                return None
            conn.execute("UPDATE jobs SET state = 'running', worker = ?, lease_until = ?, attempts = attempts + 1,"
                         " updated_at = ? WHERE job_id = ?", (worker, now + self.lease_s, now, row["job_id"]))
            _event(conn, row["job_id"], "queued", "running", worker, {}, now)
        return self.get(row["job_id"])

    def heartbeat(self, job_id: str, worker: str) -> None:
        """Extend `worker`'s lease on a job by `lease_s`; raise JobQueueError when it no longer holds it."""
        now = time.time()
        with self._write() as conn:
            cur = conn.execute("UPDATE jobs SET lease_until = ? WHERE job_id = ? AND worker = ? AND state IN "
                               "('running', 'gated')", (now + self.lease_s, job_id, worker))
            if cur.rowcount != 1:
                raise JobQueueError(f"job {job_id}: worker {worker} no longer holds it")

    def transition(self, job_id: str, state: JobState, *, worker: str | None = None, **info: Any) -> Job:
        """Move a job to `state`, merging `info` into its record; with `worker`, only while it holds the lease."""
        now = time.time()
        with self._write() as conn:
            row = _row(conn, job_id)
            allowed = TRANSITIONS.get(row["state"], frozenset())
            if state not in allowed:
                raise JobQueueError(f"job {job_id}: cannot go from {row['state']} to {state} "
                                    f"(allowed: {', '.join(sorted(allowed)) or 'none, it is finished'})")
            if worker is not None and row["worker"] != worker:
                raise JobQueueError(f"job {job_id}: worker {worker} lost it to {row['worker']}; not moved to {state}")
            merged = {**json.loads(row["info_json"]), **info}
            lease = None if state in TERMINAL else row["lease_until"]
            conn.execute("UPDATE jobs SET state = ?, info_json = ?, updated_at = ?, lease_until = ? WHERE job_id = ?",
                         (state, json.dumps(merged, default=str), now, lease, job_id))
            _event(conn, job_id, row["state"], state, worker, info, now)
        return self.get(job_id)

    def recover(self, *, max_attempts: int = 3, now: float | None = None) -> list[str]:
        """Re-queue jobs left running or gated by a dead worker; fail those claimed `max_attempts` times.

        A worker is dead when its lease has expired, or when it ran on this host and its pid is gone.
        Returns the ids of the jobs re-queued.
        """
        now = time.time() if now is None else now
        requeued = []
        with self._write() as conn:
            rows = conn.execute("SELECT * FROM jobs WHERE state IN ('running', 'gated')").fetchall()
            for row in rows:
                if not _worker_dead(row["worker"], row["lease_until"], now):
                    continue
                if row["attempts"] >= max_attempts:
                    reason = f"worker {row['worker']} died {row['attempts']} times on this job"
                    _set_state(conn, row, "failed", now, {"error": reason})
                    continue
                _set_state(conn, row, "queued", now, {"recovered_from": row["worker"]})
                requeued.append(str(row["job_id"]))
        return requeued

    def release(self, job_id: str, worker: str, reason: str, *, max_attempts: int = 3) -> JobState:
        """Give a job whose run crashed back to the queue (failed after `max_attempts` claims); return its state."""
        now = time.time()
        with self._write() as conn:
            row = _row(conn, job_id)
            if row["worker"] != worker or row["state"] not in ("running", "gated"):
                raise JobQueueError(f"job {job_id}: worker {worker} does not hold it (state {row['state']})")
            state = "failed" if row["attempts"] >= max_attempts else "queued"
            _set_state(conn, row, state, now, {"error" if state == "failed" else "released": reason})
        return state  # type: ignore[return-value]

    def waiting(self) -> builtins.list[QueuePlace]:
        """Return every queued job's place in the fair claim order (1 = claimed next), with the count waiting."""
        rows = self.conn.execute(_FAIR_ORDER).fetchall()
        return [QueuePlace(job_id=r["job_id"], serial=r["serial"], position=i, waiting=len(rows),
                           unit_busy=bool(r["busy"])) for i, r in enumerate(rows, start=1)]

    def running_count(self) -> int:
        """Return how many jobs a worker holds now (running or gated)."""
        return int(self.conn.execute("SELECT COUNT(*) FROM jobs WHERE state IN ('running', 'gated')").fetchone()[0])

    def get(self, job_id: str) -> Job:
        """Return one job; raise JobQueueError when there is none with that id."""
        return _job(_row(self.conn, job_id))

    def list(self, state: JobState | None = None) -> builtins.list[Job]:
        """Return all jobs (or those in `state`), oldest first."""
        sql, args = "SELECT * FROM jobs", ()  # type: tuple[str, tuple[str, ...]]
        if state is not None:
            sql, args = sql + " WHERE state = ?", (state,)
        return [_job(r) for r in self.conn.execute(sql + " ORDER BY created_at, job_id", args)]

    def events(self, job_id: str) -> builtins.list[JobEvent]:
        """Return a job's recorded transitions in order."""
        rows = self.conn.execute("SELECT * FROM job_events WHERE job_id = ? ORDER BY id", (job_id,))
        return [JobEvent(job_id=r["job_id"], at=r["at"], from_state=r["from_state"], to_state=r["to_state"],
                         worker=r["worker"], info=json.loads(r["info_json"])) for r in rows]

    def record_upload(self, serial: str, session: str, *, accepted: bool, code: str, reason: str,
                      upload_sha256: str | None = None, path: str | Path | None = None,
                      job_id: str | None = None) -> None:
        """Record what the intake decided about one upload (code 'ok' or a rejection code)."""
        with self._write() as conn:
            conn.execute("INSERT INTO uploads (serial, session, upload_sha256, path, accepted, code, reason, job_id,"
                         " at) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)", (serial, session, upload_sha256,
                                                                None if path is None else str(path), int(accepted),
                                                                code, reason, job_id, time.time()))

    def uploads(self, serial: str | None = None) -> builtins.list[UploadRecord]:
        """Return the recorded uploads (of one unit), oldest first."""
        sql, args = "SELECT * FROM uploads", ()  # type: tuple[str, tuple[str, ...]]
        if serial is not None:
            sql, args = sql + " WHERE serial = ?", (serial,)
        return [UploadRecord(**{**dict(r), "accepted": bool(r["accepted"])})
                for r in self.conn.execute(sql + " ORDER BY id", args)]


def _row(conn: sqlite3.Connection, job_id: str) -> sqlite3.Row:
    row = conn.execute("SELECT * FROM jobs WHERE job_id = ?", (job_id,)).fetchone()
    if row is None:
        raise JobQueueError(f"no job {job_id!r}")
    return row


def _job(row: sqlite3.Row) -> Job:
    data = dict(row)
    return Job(**{k: v for k, v in data.items() if not k.endswith("_json")},
               params=json.loads(data["params_json"]), info=json.loads(data["info_json"]))


def _event(conn: sqlite3.Connection, job_id: str, from_state: str | None, to_state: str, worker: str | None,
           info: dict[str, Any], now: float) -> None:
    conn.execute("INSERT INTO job_events (job_id, at, from_state, to_state, worker, info_json)"
                 " VALUES (?, ?, ?, ?, ?, ?)",
                 (job_id, now, from_state, to_state, worker, json.dumps(info, default=str)))


def _set_state(conn: sqlite3.Connection, row: sqlite3.Row, state: str, now: float, info: dict[str, Any]) -> None:
    merged = {**json.loads(row["info_json"]), **info}
    conn.execute("UPDATE jobs SET state = ?, worker = NULL, lease_until = NULL, updated_at = ?, info_json = ? "
                 "WHERE job_id = ?", (state, now, json.dumps(merged, default=str), row["job_id"]))
    _event(conn, row["job_id"], row["state"], state, None, info, now)


def _worker_dead(worker: str | None, lease_until: float | None, now: float) -> bool:
    """Return True when the lease has expired, or the worker ran on this host and its process is gone."""
    if lease_until is None or lease_until < now:
        return True
    host, _, rest = (worker or "").partition(":")
    pid_text = rest.partition(":")[0]
    if host != socket.gethostname() or not pid_text.isdigit():
        return False
    return not _pid_alive(int(pid_text))


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
