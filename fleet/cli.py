"""The `fleet` command line: one typer app, one sub-command group per layer.

Each group lives in the module that owns the concept; this file only wires them together.
"""

from __future__ import annotations

import typer

app = typer.Typer(
    name="fleet",
    help="Cobot Fleet: per-unit learned collision detectors, from digital twin to signed ONNX model.",
    no_args_is_help=True,
    add_completion=False,
)

# --- command groups (each module registers its own commands) ---------------------------------
from registry.cli import registry_app  # noqa: E402

app.add_typer(registry_app, name="registry")
from fleet.commands.data import import_cmd, inspect_cmd  # noqa: E402

app.command("import")(import_cmd)
app.command("inspect")(inspect_cmd)
from fleet.commands.sim import sim_app  # noqa: E402

app.add_typer(sim_app, name="sim")

from fleet.commands.train import train_cmd  # noqa: E402

app.command("train")(train_cmd)

if __name__ == "__main__":  # pragma: no cover
    app()
