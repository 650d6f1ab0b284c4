"""Tamper evidence of the registry's history: the audit log's hash chain and its agreement with the
models and aliases it explains.

Each audit event stores the sha256 of the event before it (`prev_hash`) and an Ed25519 signature
over its own hash, made with the registry key like manifests. `check_audit_log` walks the log and
names the first event that no longer fits: edited (its signature fails), deleted (the next event's
`prev_hash` or the id sequence breaks) or reordered. `check_records` then replays the log against
the tables: every model version needs its publish event with the same actor and time, and every
alias must point where its moves leave it. Events written before the chain existed (no signature,
at the start of the log) are counted as unchained, not as problems.
"""

from __future__ import annotations

import base64
import binascii
import sqlite3
from collections.abc import Mapping

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PublicKey

from registry import db


def _bad_signature(row: tuple[object, ...], digest: str, trusted: Mapping[str, Ed25519PublicKey]) -> str | None:
    """Return why an event's signature does not hold, or None when it does."""
    key_id, signature = row[10], row[11]
    key = trusted.get(str(key_id))
    if key is None:
        return f"signed by key {key_id}, which is not trusted here"
    try:
        key.verify(base64.b64decode(str(signature), validate=True), db.AUDIT_CONTEXT + bytes.fromhex(digest))
    except (InvalidSignature, binascii.Error):
        return "its signature does not match its content (the event was edited after it was written)"
    return None


def _describe(row: tuple[object, ...]) -> str:
    target = f"{row[4]}@{row[5]}" if row[5] else (row[4] or "")
    return f"{row[3]} {target}".strip()


def check_audit_log(conn: sqlite3.Connection, trusted: Mapping[str, Ed25519PublicKey]) -> tuple[int, int, list[str]]:
    """Walk the hash chain; return (events, unchained legacy events, problems naming each bad event)."""
    rows = db.event_rows(conn)
    problems: list[str] = []
    previous, legacy, chained, expected_id = db.GENESIS_HASH, 0, False, None
    for row in rows:
        event_id, name = int(str(row[0])), f"audit event {row[0]} ({_describe(row)})"
        digest = db.event_hash(row)
        if expected_id is not None and event_id != expected_id:
            problems.append(f"audit events {expected_id}..{event_id - 1} are missing (deleted)")
        expected_id = event_id + 1
        if row[11] is None and not chained:
            legacy, previous = legacy + 1, digest
            continue
        chained = True
        if row[11] is None:
            problems.append(f"{name} is not signed (written or altered outside the registry)")
        elif (why := _bad_signature(row, digest, trusted)) is not None:
            problems.append(f"{name}: {why}")
        if row[9] != previous:
            problems.append(f"{name} does not follow the event before it: an event was deleted, edited "
                            "or reordered")
        previous = digest
    return len(rows), legacy, problems


def _alias_targets(moves: list[db.AuditEvent]) -> dict[tuple[str, str], int]:
    """Replay alias moves into where each alias points now."""
    stacks: dict[tuple[str, str], list[int]] = {}
    for move in moves:
        if move.name is None or move.alias is None or move.to_version is None:
            continue
        stack = stacks.setdefault((move.name, move.alias), [])
        if move.action == "rollback" and stack:
            stack.pop()
            if not stack or stack[-1] != move.to_version:
                stack.append(move.to_version)
        else:
            stack.append(move.to_version)
    return {key: stack[-1] for key, stack in stacks.items() if stack}


def check_records(conn: sqlite3.Connection) -> list[str]:
    """Return where the models and aliases tables disagree with the audit log that explains them."""
    everything = db.events(conn)
    publishes = {(e.name, e.to_version): e for e in everything if e.action == "publish"}
    problems = []
    for row in db.list_models(conn):
        ref, event = f"{row.name}:{row.version}", publishes.get((row.name, row.version))
        if event is None:
            problems.append(f"{ref} has no publish event in the audit log")
            continue
        if event.actor != row.published_by:
            problems.append(f"{ref}: published_by is {row.published_by!r}, the audit log says {event.actor!r}")
        if event.at.isoformat() != row.published_at:
            problems.append(f"{ref}: published_at is {row.published_at}, the audit log says {event.at.isoformat()}")
        if row.artifact_sha256 not in event.reason:
            problems.append(f"{ref}: artifact {row.artifact_sha256[:12]} is not the one its publish event names")
    replayed = _alias_targets([e for e in everything if e.action in db.ALIAS_MOVES])
    current = db.aliases_of(conn)
    for key in sorted(set(replayed) | set(current)):
        if replayed.get(key) != current.get(key):
            problems.append(f"{key[0]}@{key[1]} points at {current.get(key)}, its moves in the audit log leave "
                            f"it at {replayed.get(key)}")
    return problems
