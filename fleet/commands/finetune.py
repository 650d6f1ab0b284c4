"""`fleet finetune`: turn a baseline and one unit's EOL upload into a gated ONNX model for that unit.

Exit codes: 0 accepted (model.onnx written), 1 rejected by the gates (verdict written, no model),
2 error (bad input; nothing published).
"""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from fleet.errors import discard_if_failed, fail, finite, user_errors
from pipelines.acceptance.gates import GateFileError
from pipelines.atomic import write_json_atomic
from pipelines.data.recording import RecordingError
from pipelines.jobs.finetune_job import (
    FinetuneJobError,
    FinetuneJobSpec,
    FinetuneResult,
    manifest_extra,
    run_finetune_job,
)
from pipelines.models import DetectorError
from pipelines.train.config import FINETUNE_DEFAULTS
from pipelines.train.mixture import MixtureError


def _ratio(text: str) -> float | str:
    if text == "auto":
        return text
    try:
        value = float(text)
    except ValueError:
        raise typer.BadParameter(f"collision ratio must be 'auto' or a number like 0.025, got {text!r}") from None
    if not 0 <= value <= 1:
        raise typer.BadParameter(f"collision ratio must be 'auto' or a number in [0, 1], got {value:g}")
    return value


def _checked_ratio(text: str) -> str:
    """Option callback: refuse a bad --collision-ratio while parsing, before the job starts."""
    _ratio(text)
    return text


def finetune_cmd(
    baseline: Path = typer.Option(..., "--baseline", help="baseline detector directory (fleet train --out)"),
    target: list[Path] = typer.Option(..., "--target", help="the unit's free-motion upload, in time order"),
    source_collisions: list[Path] = typer.Option(..., "--source-collisions", help="source collision recordings"),
    out: Path = typer.Option(..., "--out", help="job folder: verdict.json, job.json, curves.csv, model.onnx"),
    collision_ratio: str = typer.Option("auto", "--collision-ratio", callback=_checked_ratio,
                                        help="r_col: 'auto' (the line search, as the service runs it) or a "
                                        "fixed ratio such as 0.025"),
    gates: Path | None = typer.Option(None, "--gates", help="gate file (TOML); default: the packaged gates"),
    holdout_minutes: float = typer.Option(15.0, "--holdout-minutes", callback=finite(0.0, low_open=True),
                                          help="last minutes of the upload, never trained"),
    calibrate_threshold: bool = typer.Option(False, "--calibrate-threshold", help="choose the unit's threshold"),
    freeze_modules: bool = typer.Option(False, "--freeze-modules", help="train only the concatenate network"),
    source_free_ratio: float = typer.Option(0.1, "--source-free-ratio", min=0.0,
                                            help="source free-motion windows per target window (0 = the paper)"),
    max_epochs: int = typer.Option(FINETUNE_DEFAULTS["max_epochs"], "--max-epochs", min=1),
    lr: float = typer.Option(FINETUNE_DEFAULTS["lr"], "--lr", callback=finite(0.0, low_open=True),
                             help="fine-tuning learning rate"),
    batch_size: int = typer.Option(FINETUNE_DEFAULTS["batch_size"], "--batch-size", min=2,
                                   help="windows per fine-tuning step"),
    threads: int = typer.Option(FINETUNE_DEFAULTS["num_threads"], "--threads", min=1,
                                help="torch CPU threads while fine-tuning"),
    seed: int = typer.Option(0, "--seed"),
    model_version: str = typer.Option("candidate", "--model-version", help="written into the ONNX metadata"),
    publish: bool = typer.Option(False, "--publish", help="publish an accepted model to the registry (signed)"),
    baseline_ref: str | None = typer.Option(None, "--baseline-ref", help="the baseline in the registry, e.g. "
                                            "mnn-ur5@production (recorded as parent; needed with --publish)"),
    alias: str = typer.Option("candidate", "--alias", help="alias set on the published model (release policy)"),
    actor: str | None = typer.Option(None, "--actor", help="who publishes, for the audit log (default: OS user)"),
    home: Path | None = typer.Option(None, "--home", envvar="FLEET_HOME", help="fleet state directory (registry)"),
) -> None:
    """Fine-tune on the data mixture, check the acceptance gates, export model.onnx only if they pass.

    With --publish an accepted model goes to the registry through the checked path.
    """
    if publish and baseline_ref is None:
        raise fail("--publish needs --baseline-ref (e.g. mnn-ur5@production)")
    parent = _parent(home, baseline_ref)  # before the job: a wrong reference should not cost a fine-tune
    with discard_if_failed(out), user_errors(FinetuneJobError, MixtureError, RecordingError, DetectorError,
                                             GateFileError):
        spec = FinetuneJobSpec(baseline=baseline, target=target, source_collisions=source_collisions, out=out,
                               gates=gates, collision_ratio=_ratio(collision_ratio), holdout_minutes=holdout_minutes,
                               calibrate_threshold=calibrate_threshold, freeze_modules=freeze_modules,
                               source_free_ratio=source_free_ratio, max_epochs=max_epochs, lr=lr,
                               batch_size=batch_size, threads=threads, seed=seed,
                               model_version=model_version)
        result = _run_job(spec)
    write_json_atomic(out / "manifest_extra.json", manifest_extra(result, spec, parent=parent))
    _print(result)
    if publish and result.accepted:
        _publish(result, spec, home, baseline_ref or "", alias, actor)
    raise typer.Exit(code=0 if result.accepted else 1)


def _run_job(spec: FinetuneJobSpec) -> FinetuneResult:
    """Run the job; an unexpected failure prints its traceback and exits 2, never Python's 1 ("rejected")."""
    try:
        return run_finetune_job(spec)
    except (FinetuneJobError, MixtureError, RecordingError, DetectorError, GateFileError):
        raise
    except Exception:
        Console(stderr=True).print_exception()
        raise fail("the fine-tune job failed unexpectedly (traceback above)") from None


def _parent(home: Path | None, baseline_ref: str | None) -> tuple[str, int] | None:
    """Resolve --baseline-ref to (name, version) for the manifest; exit 2 if the registry lacks it."""
    if baseline_ref is None:
        return None
    from registry import Registry, RegistryError, parse_ref

    try:
        with Registry.open_home(home, create=False) as reg:
            parent = reg.resolve(parse_ref(baseline_ref))
    except RegistryError as exc:
        raise fail(f"--baseline-ref: {exc}") from None
    return parent.name, parent.version


def _publish(result: FinetuneResult, spec: FinetuneJobSpec, home: Path | None, baseline_ref: str, alias: str,
             actor: str | None) -> None:
    """Publish the accepted model; exit 2 (nothing published) if the registry refuses it."""
    from fleet.publish import publish_unit_model
    from registry import Registry, RegistryError, default_actor

    try:
        with Registry.open_home(home, create=False) as reg:
            manifest = publish_unit_model(reg, result, spec, baseline_ref=baseline_ref, alias=alias,
                                          actor=actor or default_actor())
    except RegistryError as exc:
        raise fail(f"not published: {exc}") from None
    Console().print(f"published {manifest.ref} (sha256 {manifest.artifact.sha256[:12]}), alias {alias}",
                    markup=False, highlight=False)


def _print(result: FinetuneResult) -> None:
    console = Console()
    tries = Table(title="collision ratio tries", title_justify="left")
    for col in ("r_col", "collision windows", "FPn/h (select, CF)", "DF rate (source)", "DD mean ms", "chosen"):
        tries.add_column(col)
    for t in result.tries:
        tries.add_row(f"{t.collision_ratio:.5g}", str(t.collision_windows), _f(t.select_fpn_per_hour_cf),
                      _f(t.source_df_rate), _f(t.source_dd_mean_ms), "✔" if t.chosen else "")
    console.print(tries)
    checks = Table(title=f"acceptance gates: {result.verdict.gates}", title_justify="left")
    for col in ("check", "measured", "95 % bound", "limit", "result"):
        checks.add_column(col)
    for c in result.verdict.checks:
        checks.add_row(c.name, _f(c.measured), _f(c.bound), f"{c.comparison} {c.limit:g}",
                       "pass" if c.passed else f"[red]FAIL[/]: {c.reason}")
    console.print(checks)
    console.print(result.verdict.summary(), highlight=False)
    if result.model_path:
        console.print(f"model: {result.model_path} (threshold {result.threshold:g})", highlight=False)


def _f(value: float | None) -> str:
    return "–" if value is None else f"{value:.4g}"
