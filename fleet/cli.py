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

if __name__ == "__main__":  # pragma: no cover
    app()
