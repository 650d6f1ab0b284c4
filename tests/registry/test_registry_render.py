"""Stored text prints as it was stored: actor, reason and description are never parsed as Rich markup
(issue 16, item 2). Control and bidirectional-override characters show as escapes, never raw."""

from __future__ import annotations

import itertools
import json
from collections.abc import Callable
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from registry.api import Registry
from registry.cli import registry_app
from registry.manifest import ManifestExtra, load_manifest_extra
from registry.render import printable

Onnx = Callable[..., bytes]
WIDE = {"COLUMNS": "4000"}  # wide enough that no cell wraps: the test is about content, not layout


def _run(home: Path, *args: str) -> str:
    result = CliRunner().invoke(registry_app, [*args, "--home", str(home)], env=WIDE)
    assert result.exit_code == 0, (args, result.stdout, result.stderr)
    return result.stdout


def _extra(description: str) -> ManifestExtra:
    return load_manifest_extra({"description": description, "gate": {"accepted": True}})


def test_markup_in_an_actor_does_not_break_the_list(registry: Registry, onnx_bytes: Onnx) -> None:
    registry.publish(onnx_bytes(0), name="mnn-ur5", kind="baseline", actor="[/x]")
    assert "[/x]" in _run(registry.root.parent, "list")


def test_markup_in_a_reason_does_not_break_the_history(registry: Registry, onnx_bytes: Onnx) -> None:
    registry.publish(onnx_bytes(0), name="mnn-ur5", kind="baseline")
    registry.set_alias("mnn-ur5:1", "production", reason="[/b] closed [bold]too early[/bold]")
    assert "[/b] closed [bold]too early[/bold]" in _run(registry.root.parent, "history", "mnn-ur5@production")


def test_show_keeps_the_bracketed_input_layout(registry: Registry, onnx_bytes: Onnx) -> None:
    registry.publish(onnx_bytes(0), name="mnn-ur5", kind="baseline")
    assert "[batch, 6 joints, 5 steps x F features]" in _run(registry.root.parent, "show", "mnn-ur5:1")


def test_control_characters_are_escaped_not_sent_to_the_terminal() -> None:
    assert printable("a\x1b[31mred\x07\n\u202eevil") == "a\\x1b[31mred\\x07\\x0a\\u202eevil"
    assert printable("one\u2028two\u2029three") == "one\\u2028two\\u2029three"


_seeds = itertools.count(100)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(actor=st.text(min_size=1, max_size=40), reason=st.text(min_size=1, max_size=40),
       description=st.text(min_size=1, max_size=40))
def test_any_stored_string_prints_verbatim(registry: Registry, onnx_bytes: Onnx, actor: str, reason: str,
                                           description: str) -> None:
    published = registry.publish(onnx_bytes(next(_seeds)), name="mnn-ur5", kind="baseline", actor=actor,
                                 extra=_extra(description))
    alias = f"a{published.version}"
    registry.set_alias(published.ref, alias, actor=actor, reason=reason)
    home = registry.root.parent
    assert printable(actor) in _run(home, "list")
    assert printable(description) in _run(home, "show", published.ref)
    table = _run(home, "history", f"mnn-ur5@{alias}")
    assert printable(reason) in table and printable(actor) in table
    moves = json.loads(_run(home, "history", f"mnn-ur5@{alias}", "--json"))
    assert (moves[0]["actor"], moves[0]["reason"]) == (actor, reason)
    shown = json.loads(_run(home, "show", published.ref, "--json"))
    assert shown["manifest"]["description"] == description


@pytest.mark.parametrize("text", ["[red]x[/red]", ":smile:", "[link=http://x]y[/link]", "\\[escaped]"])
def test_rich_syntax_is_literal_text(text: str) -> None:
    assert printable(text) == text


def test_narrow_tables_fold_stored_text_instead_of_cutting_it(registry: Registry, onnx_bytes: Onnx) -> None:
    registry.publish(onnx_bytes(0), name="mnn-ur5", kind="baseline", actor="eol-station-3-line-b")
    registry.set_alias("mnn-ur5:1", "production", actor="quality-lead-of-plant-2", reason="x" * 150)
    result = CliRunner().invoke(registry_app, ["history", "mnn-ur5@production", "--home",
                                               str(registry.root.parent)], env={"COLUMNS": "80"})
    assert "…" not in result.stdout
    rows = [line.split("│") for line in result.stdout.splitlines() if line.startswith("│")]
    column = {name: "".join(row[i].strip() for row in rows) for name, i in (("who", 3), ("reason", 8))}
    assert column == {"who": "quality-lead-of-plant-2", "reason": "x" * 150}
    listed = CliRunner().invoke(registry_app, ["list", "--home", str(registry.root.parent)], env={"COLUMNS": "60"})
    assert "…" not in listed.stdout
