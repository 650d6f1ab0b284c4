"""A unit's acceptance report and the line's index, written beside its verdict (DESIGN §2, pipelines.report).

The station writes them when it has written `HOME/units/SN/verdict.json`; `fleet report` rebuilds them.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from registry.home import registry_root

if TYPE_CHECKING:
    from pipelines.report.build import Lineage


def lineage(home: Path, model_name: str, version: int | str) -> Lineage | None:
    """Return the registry's lineage of `model_name:version` under HOME/registry, or None where it has none."""
    from pipelines.report.build import Lineage
    from registry.api import Registry
    from registry.db import DB_FILE
    from registry.errors import RegistryError

    if not (registry_root(home) / DB_FILE).is_file():  # never create a registry just to read one
        return None
    try:
        with Registry(registry_root(home)) as reg:
            m = reg.resolve(f"{model_name}:{version}")
    except (RegistryError, ValueError, OSError):
        return None
    return Lineage(name=m.name, version=m.version, sha256=m.artifact.sha256,
                   parent=f"{m.parent.name}:{m.parent.version}" if m.parent else None,
                   signed_by=m.signature.key_id if m.signature else None, published_at=m.created_at)


def write_unit_reports(home: Path, serial: str, out: Path | None = None) -> tuple[Path, Path]:
    """Build SN's report from HOME/units/SN/verdict.json and its job folder; write it and the index page.

    Returns (report.html, index.html). Raises VerdictError / ReportError with a reason on bad inputs.
    """
    from fleet.version_info import version_info
    from pipelines.report.build import build_report
    from pipelines.report.render import write_index, write_unit_report
    from pipelines.report.verdict import VERDICT_FILE, read_verdict, unit_dir

    folder = unit_dir(home, serial)
    verdict = read_verdict(folder / VERDICT_FILE)
    model = verdict.model
    found = lineage(home, model.name, model.version) if model is not None else None
    report = build_report(verdict, lineage=found, environment=version_info())
    html, _ = write_unit_report(report, out or folder / "report")
    index, _, _ = write_index(home / "units")
    return html, index
