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
from fleet.commands.data import import_cmd, inspect_cmd  # noqa: E402
from fleet.commands.evaluate import evaluate_cmd  # noqa: E402
from fleet.commands.experiment import experiment_app  # noqa: E402
from fleet.commands.finetune import finetune_cmd  # noqa: E402
from fleet.commands.report import report_app  # noqa: E402
from fleet.commands.sim import sim_app  # noqa: E402
from fleet.commands.train import train_cmd  # noqa: E402
from registry.cli import registry_app  # noqa: E402

app.add_typer(sim_app, name="sim")
app.command("import")(import_cmd)
app.command("inspect")(inspect_cmd)
app.command("train")(train_cmd)
app.command("evaluate")(evaluate_cmd)
app.command("finetune")(finetune_cmd)
app.add_typer(experiment_app, name="experiment")
app.add_typer(registry_app, name="registry")
app.add_typer(report_app, name="report")

if __name__ == "__main__":  # pragma: no cover
    app()
