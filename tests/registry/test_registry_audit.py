"""The audit log is tamper-evident: `verify` names an edited, deleted or reordered event, and history
that disagrees with the models and aliases it explains (issue 16, item 9)."""

from __future__ import annotations

import json
import sqlite3
from collections.abc import Callable
from pathlib import Path

import pytest
from typer.testing import CliRunner

from registry.api import Registry
from registry.cli import EXIT_VERIFY_FAILED, registry_app
from registry.db import MIGRATIONS, MetadataDB
from registry.manifest import ManifestExtra
from registry.signing import KeyStore

Onnx = Callable[..., bytes]
Extra = Callable[..., ManifestExtra]


@pytest.fixture
def history(registry: Registry, onnx_bytes: Onnx, training_extra: Extra) -> Registry:
    """keygen(1), publish v1(2), v2(3), candidate -> 1(4), -> 2(5), rollback(6)."""
    for i in range(2):
        registry.publish(onnx_bytes(i), name="unit/SN1", kind="unit", serial="SN1", actor="station",
                         extra=training_extra(0.025, 12.0))
    registry.set_alias("unit/SN1:1", "candidate", actor="worker", reason="passed")
    registry.set_alias("unit/SN1:2", "candidate", actor="worker", reason="retrained")
    registry.rollback("unit/SN1@candidate", actor="qe", reason="FPn on the line")
    registry.close()
    return registry


def _sql(registry: Registry, *statements: str) -> None:
    with sqlite3.connect(registry.root / "registry.sqlite") as conn:
        for statement in statements:
            conn.execute(statement)


def _verify(registry: Registry) -> tuple[int, list[str], str]:
    """Run `fleet registry verify` as a person would; return exit code, problem details, table text."""
    home = str(registry.root.parent)
    as_json = CliRunner().invoke(registry_app, ["verify", "--json", "--home", home])
    table = CliRunner().invoke(registry_app, ["verify", "--home", home])
    assert as_json.exit_code == table.exit_code
    return as_json.exit_code, [p["detail"] for p in json.loads(as_json.stdout)["problems"]], table.stdout


def test_an_untouched_history_verifies(history: Registry) -> None:
    code, problems, text = _verify(history)
    assert (code, problems) == (0, [])
    assert "audit log: 6 event(s) chained and signed" in text


def test_an_edited_reason_is_named(history: Registry) -> None:
    _sql(history, "UPDATE audit_log SET reason = 'routine' WHERE id = 6")
    code, problems, text = _verify(history)
    assert code == EXIT_VERIFY_FAILED
    assert problems[0] == ("audit event 6 (rollback unit/SN1@candidate): its signature does not match its "
                           "content (the event was edited after it was written)")
    assert "audit event 6" in text


def test_a_deleted_event_is_named(history: Registry) -> None:
    _sql(history, "DELETE FROM audit_log WHERE id = 4")
    code, problems, _ = _verify(history)
    assert code == EXIT_VERIFY_FAILED
    assert "audit events 4..4 are missing (deleted)" in problems
    assert any(p.startswith("audit event 5 (set_alias unit/SN1@candidate) does not follow") for p in problems)


def test_reordered_events_are_named(history: Registry) -> None:
    swap = ("UPDATE audit_log SET id = -4 WHERE id = 4", "UPDATE audit_log SET id = 4 WHERE id = 5",
            "UPDATE audit_log SET id = 5 WHERE id = -4")
    _sql(history, *swap)
    code, problems, _ = _verify(history)
    assert code == EXIT_VERIFY_FAILED
    assert any(p.startswith("audit event 4 (set_alias unit/SN1@candidate): its signature does not match")
               for p in problems)
    assert any(p.startswith("audit event 5 (set_alias unit/SN1@candidate): its signature does not match")
               for p in problems)


def test_a_deleted_last_publish_event_shows_against_the_models(history: Registry) -> None:
    _sql(history, "DELETE FROM audit_log WHERE id = 3")
    _, problems, _ = _verify(history)
    assert "unit/SN1:2 has no publish event in the audit log" in problems


def test_an_edited_published_by_is_named(history: Registry) -> None:
    _sql(history, "UPDATE models SET published_by = 'alice' WHERE version = 1")
    code, problems, _ = _verify(history)
    assert code == EXIT_VERIFY_FAILED
    assert problems == ["unit/SN1:1: published_by is 'alice', the audit log says 'station'"]


def test_an_alias_moved_behind_the_registrys_back_is_named(history: Registry) -> None:
    _sql(history, "UPDATE aliases SET version = 2")
    _, problems, _ = _verify(history)
    assert problems == ["unit/SN1@candidate points at 2, its moves in the audit log leave it at 1"]


def test_an_event_signed_by_an_untrusted_key_is_named(history: Registry, tmp_path: Path) -> None:
    trusted = history.root / "keys" / "trusted"
    for key in trusted.iterdir():
        key.rename(tmp_path / key.name)
    _, problems, _ = _verify(history)
    assert any(p.startswith("audit event 1 (keygen): signed by key") and "not trusted here" in p for p in problems)


def test_events_from_before_the_chain_are_counted_not_failed(tmp_path: Path, onnx_bytes: Onnx) -> None:
    root = tmp_path / "home" / "registry"
    MetadataDB(root / "registry.sqlite", migrations=MIGRATIONS[:1]).close()  # a registry of the old schema
    KeyStore(root / "keys").generate()
    with sqlite3.connect(root / "registry.sqlite") as conn:
        conn.execute("INSERT INTO audit_log (at, actor, action, reason) VALUES "
                     "('2026-01-05T10:00:00+00:00', 'qe', 'keygen', 'key before the chain')")
    with Registry(root) as reg:  # upgrades the schema; the next event is chained to the old one
        reg.publish(onnx_bytes(0), name="mnn-ur5", kind="baseline")
        report = reg.verify()
    assert report.ok and (report.events, report.unchained_events) == (2, 1)
    with sqlite3.connect(root / "registry.sqlite") as conn:
        conn.execute("UPDATE audit_log SET actor = 'mallory' WHERE id = 1")
        conn.execute("UPDATE audit_log SET signature = NULL WHERE id = 2")
    with Registry(root) as reg:
        details = [p.detail for p in reg.verify().problems]
        assert details == ["audit event 2 (publish mnn-ur5) is not signed (written or altered outside the "
                           "registry)", "audit event 2 (publish mnn-ur5) does not follow the event before it: an "
                           "event was deleted, edited or reordered"]
    with sqlite3.connect(root / "registry.sqlite") as conn:  # strip the whole chain: the manifest still tells
        conn.execute("UPDATE audit_log SET prev_hash = NULL, key_id = NULL, signature = NULL")
    with Registry(root) as reg:
        details = [p.detail for p in reg.verify().problems]
    assert details == ["mnn-ur5:1: its publish event 2 is unchained, but its manifest comes from a registry "
                       "that chains every event (the chain was stripped)"]
