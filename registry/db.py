"""The registry's metadata in SQLite (WAL): model versions, aliases and the audit log.

The schema is versioned by `PRAGMA user_version` and upgraded by the ordered `MIGRATIONS`; a database
newer than this code is refused with DatabaseSchemaError. Writers take `BEGIN IMMEDIATE`, so two
processes publishing at once are serialized by SQLite and each gets its own version number.
"""

from __future__ import annotations

import contextlib
import difflib
import hashlib
import json
import sqlite3
import threading
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict

from registry.errors import DatabaseSchemaError, NotFoundError, StorageError
from registry.refs import ModelRef

DB_FILE = "registry.sqlite"

MIGRATIONS: tuple[str, ...] = (
    """
    CREATE TABLE models (
        name TEXT NOT NULL,
        version INTEGER NOT NULL CHECK (version >= 1),
        kind TEXT NOT NULL CHECK (kind IN ('baseline', 'unit')),
        serial TEXT,
        artifact_sha256 TEXT NOT NULL,
        artifact_size INTEGER NOT NULL,
        manifest_json TEXT NOT NULL,
        published_at TEXT NOT NULL,
        published_by TEXT NOT NULL,
        PRIMARY KEY (name, version)
    );
    CREATE INDEX models_by_artifact ON models (artifact_sha256);
    CREATE TABLE aliases (
        name TEXT NOT NULL,
        alias TEXT NOT NULL,
        version INTEGER NOT NULL,
        updated_at TEXT NOT NULL,
        PRIMARY KEY (name, alias),
        FOREIGN KEY (name, version) REFERENCES models (name, version)
    );
    CREATE TABLE audit_log (
        id INTEGER PRIMARY KEY AUTOINCREMENT,
        at TEXT NOT NULL,
        actor TEXT NOT NULL,
        action TEXT NOT NULL,
        name TEXT,
        alias TEXT,
        from_version INTEGER,
        to_version INTEGER,
        reason TEXT NOT NULL DEFAULT ''
    );
    CREATE INDEX audit_by_alias ON audit_log (name, alias, id);
    """,
    """
    ALTER TABLE audit_log ADD COLUMN prev_hash TEXT;
    ALTER TABLE audit_log ADD COLUMN key_id TEXT;
    ALTER TABLE audit_log ADD COLUMN signature TEXT
    """,
)

Action = Literal["publish", "set_alias", "override", "rollback", "gc", "keygen"]
#: actions that move an alias (replayed into the alias's history)
ALIAS_MOVES = ("set_alias", "override", "rollback")
AUDIT_CONTEXT = b"cobot-fleet/registry/audit-event/v1\n"
GENESIS_HASH = "0" * 64
#: signs an event hash: returns (key id, base64 signature)
Signer = Callable[[bytes], tuple[str, str]]
_EVENT_COLUMNS = ("id", "at", "actor", "action", "name", "alias", "from_version", "to_version", "reason",
                  "prev_hash", "key_id", "signature")


def utc_now() -> datetime:
    """Return the current time, timezone-aware in UTC."""
    return datetime.now(UTC)


@dataclass(frozen=True)
class ModelRow:
    """One row of the `models` table: a published version and its stored manifest JSON."""

    name: str
    version: int
    kind: str
    serial: str | None
    artifact_sha256: str
    artifact_size: int
    manifest_json: str
    published_at: str
    published_by: str


class AuditEvent(BaseModel):
    """One audit-log entry: who did what, when, to which model/alias, from which version to which, why."""

    model_config = ConfigDict(frozen=True)

    id: int
    at: datetime
    actor: str
    action: Action
    name: str | None
    alias: str | None
    from_version: int | None
    to_version: int | None
    reason: str
    prev_hash: str | None = None
    key_id: str | None = None
    signature: str | None = None


def _migrate(conn: sqlite3.Connection, migrations: Sequence[str], path: Path) -> None:
    """Apply the migrations this database has not had yet, in one write transaction."""
    conn.execute("BEGIN IMMEDIATE")
    try:
        current = conn.execute("PRAGMA user_version").fetchone()[0]
        if current > len(migrations):
            raise DatabaseSchemaError(
                f"registry database {path} has schema version {current}, newer than this cobot-fleet "
                f"knows ({len(migrations)}); upgrade cobot-fleet to use it"
            )
        for number in range(current, len(migrations)):
            for statement in migrations[number].split(";"):
                if statement.strip():
                    conn.execute(statement)
            conn.execute(f"PRAGMA user_version = {number + 1}")
        conn.execute("COMMIT")
    except BaseException:
        conn.execute("ROLLBACK")
        raise


class MetadataDB:
    """A connection to the registry database with read and write transactions (thread-safe)."""

    def __init__(self, path: Path, *, busy_timeout_s: float = 60.0,
                 migrations: Sequence[str] = MIGRATIONS) -> None:
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self._conn = sqlite3.connect(path, timeout=busy_timeout_s, isolation_level=None,
                                         check_same_thread=False)
        except sqlite3.DatabaseError as exc:
            raise StorageError(f"cannot open registry database {path}: {exc}") from None
        try:
            self._conn.execute("PRAGMA journal_mode = WAL")
            self._conn.execute("PRAGMA synchronous = FULL")
            self._conn.execute("PRAGMA foreign_keys = ON")
            _migrate(self._conn, migrations, path)
        except BaseException as exc:
            self._conn.close()
            if isinstance(exc, sqlite3.DatabaseError):
                raise StorageError(f"cannot open registry database {path}: {exc}") from None
            raise
        self._lock = threading.RLock()

    @property
    def schema_version(self) -> int:
        """The schema version (`PRAGMA user_version`) of the open database."""
        with self._lock:
            return int(self._conn.execute("PRAGMA user_version").fetchone()[0])

    @contextlib.contextmanager
    def _transaction(self, begin: str) -> Iterator[sqlite3.Connection]:
        with self._lock:
            try:
                self._conn.execute(begin)
            except sqlite3.OperationalError as exc:
                raise StorageError(f"registry database {self.path} is unavailable: {exc}") from None
            try:
                yield self._conn
                self._conn.execute("COMMIT")
            except BaseException as exc:
                if self._conn.in_transaction:
                    self._conn.execute("ROLLBACK")
                if isinstance(exc, sqlite3.DatabaseError):
                    raise StorageError(f"registry database {self.path}: {exc}") from exc
                raise

    def write(self) -> contextlib.AbstractContextManager[sqlite3.Connection]:
        """A write transaction (`BEGIN IMMEDIATE`: holds the single writer lock until commit)."""
        return self._transaction("BEGIN IMMEDIATE")

    def read(self) -> contextlib.AbstractContextManager[sqlite3.Connection]:
        """A read transaction: one consistent snapshot across several queries."""
        return self._transaction("BEGIN")

    def close(self) -> None:
        """Close the connection."""
        with self._lock:
            self._conn.close()


_MODEL_COLUMNS = ("name, version, kind, serial, artifact_sha256, artifact_size, manifest_json, "
                  "published_at, published_by")


def next_version(conn: sqlite3.Connection, name: str) -> int:
    """Return the next version number for a model name (1 for a new name)."""
    row = conn.execute("SELECT MAX(version) FROM models WHERE name = ?", (name,)).fetchone()
    return 1 if row[0] is None else int(row[0]) + 1


def insert_model(conn: sqlite3.Connection, row: ModelRow) -> None:
    """Insert one published model version (inside a write transaction)."""
    conn.execute(f"INSERT INTO models ({_MODEL_COLUMNS}) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                 (row.name, row.version, row.kind, row.serial, row.artifact_sha256, row.artifact_size,
                  row.manifest_json, row.published_at, row.published_by))


def get_model(conn: sqlite3.Connection, name: str, version: int) -> ModelRow | None:
    """Return one model version's row, or None."""
    row = conn.execute(f"SELECT {_MODEL_COLUMNS} FROM models WHERE name = ? AND version = ?",
                       (name, version)).fetchone()
    return None if row is None else ModelRow(*row)


def latest_version(conn: sqlite3.Connection, name: str) -> int | None:
    """Return the highest version published under a name, or None if the name is unknown."""
    row = conn.execute("SELECT MAX(version) FROM models WHERE name = ?", (name,)).fetchone()
    return None if row[0] is None else int(row[0])


def list_models(conn: sqlite3.Connection, prefix: str | None = None) -> list[ModelRow]:
    """Return every model version (optionally only names starting with `prefix`), by name and version."""
    query = f"SELECT {_MODEL_COLUMNS} FROM models"
    params: tuple[object, ...] = ()
    if prefix:
        query += " WHERE substr(name, 1, ?) = ?"
        params = (len(prefix), prefix)
    rows = conn.execute(query + " ORDER BY name, version", params).fetchall()
    return [ModelRow(*row) for row in rows]


def model_names(conn: sqlite3.Connection) -> list[str]:
    """Return every model name, sorted."""
    return [r[0] for r in conn.execute("SELECT DISTINCT name FROM models ORDER BY name")]


def get_alias(conn: sqlite3.Connection, name: str, alias: str) -> int | None:
    """Return the version an alias points at, or None if the alias is not set."""
    row = conn.execute("SELECT version FROM aliases WHERE name = ? AND alias = ?", (name, alias)).fetchone()
    return None if row is None else int(row[0])


def aliases_of(conn: sqlite3.Connection, name: str | None = None) -> dict[tuple[str, str], int]:
    """Return {(name, alias): version} for one name's aliases, or for every name."""
    query, params = "SELECT name, alias, version FROM aliases", []
    if name is not None:
        query, params = query + " WHERE name = ?", [name]
    return {(n, a): int(v) for n, a, v in conn.execute(query + " ORDER BY name, alias", params)}


def put_alias(conn: sqlite3.Connection, name: str, alias: str, version: int, at: datetime) -> None:
    """Point an alias at a version (inside a write transaction)."""
    conn.execute(
        "INSERT INTO aliases (name, alias, version, updated_at) VALUES (?, ?, ?, ?) "
        "ON CONFLICT (name, alias) DO UPDATE "
        "SET version = excluded.version, updated_at = excluded.updated_at",
        (name, alias, version, at.isoformat()))


def event_hash(row: Sequence[object]) -> str:
    """Return the sha256 (hex) of one audit event as stored: every field but the signature, and the
    previous event's hash, so an edited, deleted or reordered event breaks the chain after it."""
    fields = dict(zip(_EVENT_COLUMNS[:10], row[:10], strict=True))
    payload = json.dumps(fields, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    return hashlib.sha256(AUDIT_CONTEXT + payload.encode("utf-8")).hexdigest()


def event_rows(conn: sqlite3.Connection) -> list[tuple[object, ...]]:
    """Return every audit-log row as stored (the columns of `_EVENT_COLUMNS`), by id."""
    return conn.execute(f"SELECT {', '.join(_EVENT_COLUMNS)} FROM audit_log ORDER BY id").fetchall()


def _head_hash(conn: sqlite3.Connection) -> str:
    row = conn.execute(f"SELECT {', '.join(_EVENT_COLUMNS)} FROM audit_log ORDER BY id DESC LIMIT 1").fetchone()
    return GENESIS_HASH if row is None else event_hash(row)


def log_event(conn: sqlite3.Connection, *, at: datetime, actor: str, action: Action, name: str | None = None,
              alias: str | None = None, from_version: int | None = None, to_version: int | None = None,
              reason: str = "", signer: Signer | None = None) -> AuditEvent:
    """Append an audit-log entry chained to the previous one (its hash inside), signed by `signer`."""
    prev = _head_hash(conn)
    stamp = at.isoformat()
    cursor = conn.execute(
        "INSERT INTO audit_log (at, actor, action, name, alias, from_version, to_version, reason, prev_hash) "
        "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
        (stamp, actor, action, name, alias, from_version, to_version, reason, prev))
    event_id = int(cursor.lastrowid or 0)
    key_id = signature = None
    if signer is not None:
        digest = event_hash((event_id, stamp, actor, action, name, alias, from_version, to_version, reason, prev))
        key_id, signature = signer(AUDIT_CONTEXT + bytes.fromhex(digest))
        conn.execute("UPDATE audit_log SET key_id = ?, signature = ? WHERE id = ?", (key_id, signature, event_id))
    return AuditEvent(id=event_id, at=at, actor=actor, action=action, name=name, alias=alias,
                      from_version=from_version, to_version=to_version, reason=reason, prev_hash=prev,
                      key_id=key_id, signature=signature)


def events(conn: sqlite3.Connection, name: str | None = None, alias: str | None = None) -> list[AuditEvent]:
    """Return audit-log entries, oldest first: all, one name's, or one alias's moves."""
    query = f"SELECT {', '.join(_EVENT_COLUMNS)} FROM audit_log"
    clauses: list[str] = []
    params: list[str] = []
    if name is not None:
        clauses.append("name = ?")
        params.append(name)
    if alias is not None:
        clauses.append(f"alias = ? AND action IN {ALIAS_MOVES!r}")
        params.append(alias)
    if clauses:
        query += " WHERE " + " AND ".join(clauses)
    rows = conn.execute(query + " ORDER BY id", params).fetchall()
    return [AuditEvent.model_validate(dict(zip(_EVENT_COLUMNS, row, strict=True))) for row in rows]


def referenced_digests(conn: sqlite3.Connection) -> set[str]:
    """Return the sha256 of every artifact any model version references."""
    return {r[0] for r in conn.execute("SELECT DISTINCT artifact_sha256 FROM models")}


def resolve_row(conn: sqlite3.Connection, ref: ModelRef) -> ModelRow:
    """Find the row a reference names; NotFoundError that says what exists instead."""
    latest = latest_version(conn, ref.name)
    if latest is None:
        close = difflib.get_close_matches(ref.name, model_names(conn), n=3)
        hint = f" (did you mean {', '.join(close)}?)" if close else ""
        raise NotFoundError(f"no model named {ref.name!r} in the registry{hint}")
    version = latest
    if ref.alias is not None:
        aliased = get_alias(conn, ref.name, ref.alias)
        if aliased is None:
            known = ", ".join(a for (_, a) in aliases_of(conn, ref.name)) or "none"
            raise NotFoundError(f"{ref.name} has no alias {ref.alias!r} (its aliases: {known})")
        version = aliased
    elif ref.version is not None:
        version = ref.version
    row = get_model(conn, ref.name, version)
    if row is None:
        raise NotFoundError(f"{ref.name} has no version {version} (latest is {latest})")
    return row
