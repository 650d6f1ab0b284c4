"""The `fleet` command line: one typer app, one verb or sub-command group per layer.

Each verb lives in the module that owns the concept and is imported only when it runs (or prints
its own help), so `fleet --help` and `fleet registry …` start without torch, Lightning or pinocchio.
"""

from __future__ import annotations

import typer

from fleet.lazy import LazyGroup, LazyVerb


class FleetGroup(LazyGroup):
    """The `fleet` verbs, in the order `fleet --help` lists them."""

    verbs = {
        "sim": LazyVerb("fleet.commands.sim:sim_app", "Digital twin: simulate a unit's session or a whole fleet."),
        "import": LazyVerb("fleet.commands.data:import_cmd",
                           "Import a real controller log into a recording, computing τ_MOB with the given URDF."),
        "inspect": LazyVerb("fleet.commands.data:inspect_cmd",
                            "Print a recording's header and summary statistics (tracking errors, events, τ_MOB "
                            "spread)."),
        "train": LazyVerb("fleet.commands.train:train_cmd",
                          "Train a detector on labelled recordings and save it (load it with `fleet evaluate "
                          "--model`)."),
        "evaluate": LazyVerb("fleet.commands.evaluate:evaluate_cmd",
                             "Score recordings at their own rate and report events, DF, DD, FPn/h with 95 % "
                             "bounds, per tool."),
        "finetune": LazyVerb("fleet.commands.finetune:finetune_cmd",
                             "Fine-tune on the data mixture, check the acceptance gates, export model.onnx only "
                             "if they pass."),
        "experiment": LazyVerb("fleet.commands.experiment:experiment_app",
                               "Regenerate reference/003's tables on twin units, next to the paper's numbers."),
        "registry": LazyVerb("registry.cli:registry_app",
                             "Versioned, signed ONNX models: publish, promote, roll back, verify, export."),
        "service": LazyVerb("fleet.commands.service:service_app",
                            "The fleet service: upload intake, fine-tune jobs, publication, model offers."),
        "agent": LazyVerb("fleet.commands.agent:agent_app",
                          "The unit's agent: upload free motion, install signed models, run the detector."),
        "router": LazyVerb("fleet.commands.router:router_app",
                           "The plant's Zenoh router: user/password sign-in and per-unit access rules."),
        "station": LazyVerb("fleet.commands.station:station_app",
                            "EOL station automation: one unit from start to verdict, unattended."),
        "report": LazyVerb("fleet.commands.report:report_app",
                           "Per-unit acceptance reports (HTML + JSON) and the index of the line."),
    }


app = typer.Typer(
    name="fleet",
    cls=FleetGroup,
    help="Cobot Fleet: per-unit learned collision detectors, from digital twin to signed ONNX model.",
    no_args_is_help=True,
)


def package_version() -> str:
    """Return the installed version of the cobot-fleet distribution ('unknown' when not installed)."""
    import importlib.metadata as md

    try:
        return md.version("cobot-fleet")
    except md.PackageNotFoundError:
        return "unknown"


def _print_version(value: bool) -> None:
    if value:
        typer.echo(f"fleet {package_version()}")
        raise typer.Exit()


@app.callback()
def main(
    version: bool = typer.Option(False, "--version", callback=_print_version, is_eager=True,
                                 help="Print the cobot-fleet version and exit."),
) -> None:
    """Cobot Fleet: per-unit learned collision detectors, from digital twin to signed ONNX model."""


if __name__ == "__main__":  # pragma: no cover
    app()
