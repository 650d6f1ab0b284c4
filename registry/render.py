"""Human-readable tables for `fleet registry` (rich); the `--json` output never comes through here."""

from __future__ import annotations

import json
import os
import sys
from collections.abc import Iterable, Mapping
from datetime import datetime
from typing import Any

from rich.console import Console
from rich.table import Table
from rich.text import Text

from registry.api import ModelSummary
from registry.db import AuditEvent
from registry.diff import ManifestDiff, flatten
from registry.maintenance import GcReport, VerifyReport
from registry.manifest import Manifest
from registry.policy import gate_state

SHORT_SHA = 12
PIPED_WIDTH = 120
#: bidirectional-text controls that can make a line read differently from what it holds, and the Unicode
#: line and paragraph separators, which a terminal (and rich) break a line at
_BIDI = frozenset("\u202a\u202b\u202c\u202d\u202e\u2066\u2067\u2068\u2069\u2028\u2029")


def console() -> Console:
    """Return a console on the current stdout (so test runners capturing stdout see the tables).

    Piped output (not a terminal, no COLUMNS set) is laid out 120 columns wide, not rich's 80.
    """
    piped = not sys.stdout.isatty() and "COLUMNS" not in os.environ
    return Console(highlight=False, soft_wrap=False, width=PIPED_WIDTH if piped else None)


def when(value: datetime | str) -> str:
    """Format a time as `YYYY-MM-DD HH:MM:SSZ` (UTC)."""
    parsed = datetime.fromisoformat(value) if isinstance(value, str) else value
    return parsed.strftime("%Y-%m-%d %H:%M:%SZ")


def printable(value: str) -> str:
    """Return stored text as it should appear on a terminal: every character as it is, except control
    and bidirectional-override characters, shown as `\\xNN` / `\\uNNNN` escapes (they would move the
    cursor, recolour or reorder what a person reads)."""
    out = []
    for char in value:
        code = ord(char)
        if code < 0x20 or 0x7f <= code < 0xa0:
            out.append(f"\\x{code:02x}")
        elif char in _BIDI:
            out.append(f"\\u{code:04x}")
        else:
            out.append(char)
    return "".join(out)


def text(value: Any) -> Text:
    """A literal rich Text of a stored value: never parsed as markup or emoji codes."""
    return Text(printable(value if isinstance(value, str) else str(value)))


def cell(value: Any) -> Text:
    """Format one value for a table cell: '—' for missing, compact JSON for structures (literal text)."""
    if value is None:
        return Text("—")
    if isinstance(value, float):
        return Text(f"{value:.6g}")
    if isinstance(value, list | dict):
        return text(json.dumps(value, sort_keys=True, ensure_ascii=False))
    return text(value)


def model_table(models: Iterable[ModelSummary]) -> Table:
    """Table of model versions: name, version, kind, aliases, digest, who/when published.

    Stored text folds onto more lines when a column is narrow; it is never cut short with '…'.

    (A unit model's serial is in its name, `unit/SN`; sizes and serials are in `show`.)
    """
    table = Table(title="Models")
    for column in ("name", "ver", "kind", "aliases", "sha256", "published", "by"):
        table.add_column(column, justify="right" if column == "ver" else "left", overflow="fold",
                         no_wrap=column in ("name", "ver", "kind", "sha256", "published"))
    for m in models:
        table.add_row(text(m.name), str(m.version), m.kind, text(", ".join(m.aliases) or "—"),
                      m.sha256[:SHORT_SHA], when(m.published_at), text(m.published_by))
    return table


def _pairs_table(title: str, pairs: Mapping[str, Any]) -> Table:
    table = Table(title=title, show_header=False)
    table.add_column("field", style="bold", overflow="fold")
    table.add_column("value", overflow="fold")
    for key, value in pairs.items():
        table.add_row(text(key), cell(value))
    return table


def manifest_tables(manifest: Manifest, aliases: Mapping[str, int]) -> list[Table | str]:
    """Tables describing one manifest: identity, hyper-parameters, datasets, metrics, gate.

    A section with nothing in it is a one-line note instead of an empty table.
    """
    here = sorted(a for a, v in aliases.items() if v == manifest.version)
    identity = {"model": manifest.ref, "kind": manifest.kind, "serial": manifest.serial,
                "aliases": ", ".join(here) or None,
                "parent": f"{manifest.parent.name}:{manifest.parent.version}" if manifest.parent else None,
                "created": when(manifest.created_at), "sha256": manifest.artifact.sha256,
                "bytes": manifest.artifact.size,
                "signed by key": manifest.signature.key_id if manifest.signature else None,
                "description": manifest.description, "gate verdict": gate_state(manifest)}
    if manifest.contract is not None:
        identity.update({f"contract {k}": v for k, v in manifest.contract.model_dump().items()})
    identity.update({f"onnx {key}": value for key, value in manifest.artifact.onnx_metadata.items()})
    hyper = manifest.hyperparameters.model_dump(mode="json")
    hyper.update({f"extra.{k}": v for k, v in hyper.pop("extra").items()})
    hyper = {k: v for k, v in hyper.items() if v is not None}
    tables: list[Table | str] = [_pairs_table("Model", identity), _section("Hyper-parameters", hyper)]
    if manifest.datasets:
        datasets = Table(title="Datasets")
        for column in ("name", "role", "rows", "sha256"):
            datasets.add_column(column, overflow="fold")
        for d in manifest.datasets:
            datasets.add_row(text(d.name), cell(d.role), cell(d.rows), d.sha256[:SHORT_SHA])
        tables.append(datasets)
    else:
        tables.append("Datasets: none recorded")
    tables.append(_section("Metrics", flatten(manifest.metrics)))
    tables.append(_section("Gate verdict", flatten(manifest.gate or {})))
    return tables


def _section(title: str, pairs: Mapping[str, Any]) -> Table | str:
    """A key/value table, or a one-line note when there is nothing to show."""
    return _pairs_table(title, pairs) if pairs else f"{title}: none recorded"


def diff_table(result: ManifestDiff, *, show_all: bool) -> Table:
    """Table of the fields that differ between A and B (all fields with `show_all`)."""
    table = Table(title=text(f"{result.a}  vs  {result.b}"))
    for column in ("section", "key", "A", "B", "Δ (B−A)"):
        table.add_column(column, no_wrap=column in ("section", "key"), overflow="fold")
    for e in result.entries if show_all else result.changes:
        table.add_row(e.section, Text(printable(e.key), style="" if e.changed else "dim"), cell(e.a), cell(e.b),
                      "" if e.delta is None or not e.changed else f"{e.delta:+.6g}")
    return table


def events_table(title: str, events: Iterable[AuditEvent]) -> Table:
    """Table of audit-log entries: when, who, what, model/alias, from → to, why."""
    table = Table(title=text(title))
    for column in ("#", "when", "who", "action", "target", "from", "to", "reason"):
        table.add_column(column, no_wrap=column in ("#", "when", "action"), overflow="fold")
    for e in events:
        target = f"{e.name}@{e.alias}" if e.alias else (e.name or "—")
        table.add_row(str(e.id), when(e.at), text(e.actor), e.action, text(target), cell(e.from_version),
                      cell(e.to_version), text(e.reason or "—"))
    return table


def verify_table(report: VerifyReport) -> Table:
    """Table of verification problems: which model version, what part, what exactly."""
    table = Table(title=f"Verification: {len(report.problems)} problem(s) in {report.checked} version(s)")
    for column in ("model", "what", "problem"):
        table.add_column(column, no_wrap=column != "problem", overflow="fold")
    for p in report.problems:
        table.add_row(text(p.ref), p.what, text(p.detail))
    return table


def gc_summary(report: GcReport) -> str:
    """One line saying what gc removed (or would remove)."""
    if report.dry_run:
        return (f"gc --dry-run: would remove {len(report.removed)} unreferenced blob(s), {report.bytes_freed} "
                f"bytes; would keep {report.kept} referenced blob(s); nothing was removed")
    return (f"gc removed {len(report.removed)} unreferenced blob(s), {report.bytes_freed} bytes; "
            f"kept {report.kept} referenced blob(s); {report.temp_removed} stale temp file(s) removed")
