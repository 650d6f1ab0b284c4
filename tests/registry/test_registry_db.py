"""Metadata database: WAL, versioned migrations, refusal of a newer schema."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest

from registry.db import MIGRATIONS, MetadataDB
from registry.errors import DatabaseSchemaError, StorageError


def test_a_new_database_is_wal_with_every_migration_applied(tmp_path: Path) -> None:
    database = MetadataDB(tmp_path / "r.sqlite")
    assert database.schema_version == len(MIGRATIONS)
    with database.read() as conn:
        assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
    assert {"models", "aliases", "audit_log"} <= tables
    database.close()


def test_only_pending_migrations_run_on_upgrade(tmp_path: Path) -> None:
    path = tmp_path / "r.sqlite"
    MetadataDB(path).close()
    upgraded = (*MIGRATIONS, "ALTER TABLE models ADD COLUMN notes TEXT; CREATE TABLE probe (x INTEGER)")
    database = MetadataDB(path, migrations=upgraded)
    assert database.schema_version == len(MIGRATIONS) + 1
    database.close()
    MetadataDB(path, migrations=upgraded).close()  # a second open applies nothing twice
    with sqlite3.connect(path) as conn:
        columns = [r[1] for r in conn.execute("PRAGMA table_info(models)")]
    assert columns.count("notes") == 1


def test_a_database_from_a_newer_release_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "r.sqlite"
    MetadataDB(path).close()
    with sqlite3.connect(path) as conn:
        conn.execute(f"PRAGMA user_version = {len(MIGRATIONS) + 5}")
    with pytest.raises(DatabaseSchemaError, match=f"schema version {len(MIGRATIONS) + 5}, newer"):
        MetadataDB(path)


def test_a_failed_migration_leaves_the_schema_as_it_was(tmp_path: Path) -> None:
    path = tmp_path / "r.sqlite"
    MetadataDB(path).close()
    broken = (*MIGRATIONS, "CREATE TABLE fine (x INTEGER); CREATE TABLE models (x INTEGER)")
    with pytest.raises(StorageError, match="cannot open registry database .*table models already exists"):
        MetadataDB(path, migrations=broken)
    database = MetadataDB(path)
    assert database.schema_version == len(MIGRATIONS)
    with database.read() as conn:
        assert conn.execute("SELECT count(*) FROM sqlite_master WHERE name = 'fine'").fetchone()[0] == 0
    database.close()
