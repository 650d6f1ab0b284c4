"""`fleet experiment …`: regenerate one of the paper's comparison tables on a twin unit."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path

import typer
from rich.console import Console

from fleet.commands.experiment_real import real_cmd
from fleet.commands.experiment_yield import yield_cmd
from fleet.errors import user_errors
from pipelines.data.recording import RecordingError
from pipelines.experiments.datasets import ExperimentDataError
from pipelines.experiments.runner import EXPERIMENTS, ExperimentError, RunSettings, run_experiments
from pipelines.experiments.training import ExperimentTrainingError
from pipelines.models.base import DetectorError
from pipelines.sim.config import SimConfigError

experiment_app = typer.Typer(
    help="Regenerate reference/003's tables on twin units, next to the paper's numbers.",
    no_args_is_help=True,
)
experiment_app.command("real")(real_cmd)
experiment_app.command("yield")(yield_cmd)

_DEFAULTS = {"robot": "ur5", "serial": "EXP-U1", "fleet_seed": 1}


def command_line(name: str, scale: float, out: Path, seeds: int, max_epochs: int | None, robot: str,
                 serial: str, fleet_seed: int) -> str:
    """Return the canonical command line that regenerates an experiment (recorded in its table)."""
    parts = [f"fleet experiment {name} --scale {scale:g} --out {out} --seeds {seeds}"]
    if max_epochs is not None:
        parts.append(f"--max-epochs {max_epochs}")
    for flag, value in (("robot", robot), ("serial", serial), ("fleet_seed", fleet_seed)):
        if value != _DEFAULTS[flag]:
            parts.append(f"--{flag.replace('_', '-')} {value}")
    return " ".join(parts)


def _run(name: str, scale: float, out: Path, seeds: int, max_epochs: int | None, work: Path, jobs: int,
         robot: str, serial: str, fleet_seed: int) -> None:
    console = Console()
    started = time.perf_counter()

    def log(message: str) -> None:
        console.print(f"[dim]{time.perf_counter() - started:7.1f} s[/] {message}", highlight=False)

    command = command_line(name, scale, out, seeds, max_epochs, robot, serial, fleet_seed)
    settings = RunSettings(scale=scale, out_dir=out, work_dir=work, seeds=seeds, max_epochs=max_epochs,
                           robot=robot, serial=serial, fleet_seed=fleet_seed, jobs=jobs, command=command)
    with user_errors(ExperimentError, ExperimentDataError, ExperimentTrainingError, RecordingError, DetectorError,
                     SimConfigError):
        written = run_experiments([name], settings, log)
    for path in written:
        console.print(f"wrote [bold]{path}[/]")


def _make_command(name: str, summary: str) -> Callable[..., None]:
    """Return the typer command of one experiment (typer reads its signature for the options)."""
    def command(
        scale: float = typer.Option(0.05, "--scale", help="share of the paper's data (1 = Tables I/II)"),
        out: Path = typer.Option(Path("runs/experiments/tables"), "--out",
                                 help="folder for <experiment>.md/.json (the committed ones: docs/experiments)"),
        seeds: int = typer.Option(3, "--seeds", help="models per configuration (the paper averages 3)"),
        max_epochs: int | None = typer.Option(None, "--max-epochs", help="epoch cap (default: trainer's)"),
        work: Path = typer.Option(Path("runs/experiments"), "--work", help="cache of recordings and models"),
        jobs: int = typer.Option(2, "--jobs", help="processes for simulation and training"),
        robot: str = typer.Option(_DEFAULTS["robot"], "--robot", help="twin preset (ur5, m0609)"),
        serial: str = typer.Option(_DEFAULTS["serial"], "--serial", help="twin unit serial"),
        fleet_seed: int = typer.Option(_DEFAULTS["fleet_seed"], "--fleet-seed", help="twin fleet seed"),
    ) -> None:
        _run(name, scale, out, seeds, max_epochs, work, jobs, robot, serial, fleet_seed)

    command.__doc__ = summary
    return command


for _name, _spec in EXPERIMENTS.items():
    experiment_app.command(_name)(_make_command(_name, f"Table {_spec.paper_table}: {_spec.title}."))
experiment_app.command("all")(_make_command("all", "Every table above, sharing data and trained models."))


def transfer_command_line(parts: list[str], data: Path, target_train: Path | None, baseline: Path | None, out: Path,
                          seeds: int, baseline_epochs: int, finetune_epochs: int, lr: float,
                          holdout_minutes: float, select_minutes: float, finetune_batch: int = 512) -> str:
    """Return the canonical `fleet experiment transfer` command line (recorded in transfer.md)."""
    words = ["fleet experiment transfer", *(f"--part {p}" for p in parts), f"--data {data}"]
    words += [f"--target-train {target_train}"] if target_train else []
    words += [f"--baseline {baseline}"] if baseline else []
    words += [f"--out {out} --seeds {seeds} --baseline-epochs {baseline_epochs} --finetune-epochs {finetune_epochs}"]
    words += [f"--lr {lr:g}"] if lr != 2e-4 else []
    words += [f"--finetune-batch {finetune_batch}"] if finetune_batch != 512 else []
    if (holdout_minutes, select_minutes) != (15.0, 10.0):
        words.append(f"--holdout-minutes {holdout_minutes:g} --select-minutes {select_minutes:g}")
    return " ".join(words)


@experiment_app.command("transfer")
def transfer(
    part: list[str] = typer.Option(["all"], "--part", help="table6, fig9, fig10, table7 or all (repeatable)"),
    data: Path = typer.Option(Path("data/transfer"), "--data", help="transfer fleet folder (fleet sim fleet)"),
    target_train: Path | None = typer.Option(None, "--target-train",
                                             help="the target's own training data (Table VII reference model)"),
    baseline: Path | None = typer.Option(None, "--baseline", help="fine-tuning baseline (default: trained here)"),
    out: Path = typer.Option(Path("runs/transfer/tables"), "--out",
                             help="folder for transfer.md / transfer.json (the committed ones: docs/experiments)"),
    work: Path = typer.Option(Path("runs/transfer"), "--work", help="cache of models, scores and jobs"),
    seeds: int = typer.Option(1, "--seeds", help="networks per line (the paper averages 3)"),
    baseline_epochs: int = typer.Option(15, "--baseline-epochs", help="epochs of every trained baseline"),
    finetune_epochs: int = typer.Option(20, "--finetune-epochs", help="fine-tuning epochs"),
    lr: float = typer.Option(2e-4, "--lr", help="fine-tuning learning rate"),
    finetune_batch: int = typer.Option(512, "--finetune-batch", help="fine-tuning batch (the job's default is 2048)"),
    holdout_minutes: float = typer.Option(15.0, "--holdout-minutes", help="job: upload minutes held out"),
    select_minutes: float = typer.Option(10.0, "--select-minutes", help="job: selection/calibration minutes"),
    jobs: int = typer.Option(1, "--jobs", help="processes training baselines at once"),
    render_only: bool = typer.Option(False, "--render-only", help="only re-render transfer.md from transfer.json"),
) -> None:
    """Reference/003 §V on twin units: Table VI, Fig. 9, Fig. 10, Table VII, next to the paper's numbers."""
    from pipelines.experiments.transfer import TransferError, TransferSettings, rerender, run_transfer
    from pipelines.experiments.transfer_data import TransferDataError
    from pipelines.jobs.finetune_job import FinetuneJobError
    from pipelines.train.mixture import MixtureError

    console = Console()
    started = time.perf_counter()
    command = transfer_command_line(part, data, target_train, baseline, out, seeds, baseline_epochs, finetune_epochs,
                                    lr, holdout_minutes, select_minutes, finetune_batch)
    settings = TransferSettings(data=data, out_dir=out, work_dir=work, target_train=target_train, baseline=baseline,
                                seeds=seeds, baseline_epochs=baseline_epochs, finetune_epochs=finetune_epochs, lr=lr,
                                finetune_batch=finetune_batch, holdout_minutes=holdout_minutes,
                                select_minutes=select_minutes, jobs=jobs,
                                command=command)

    def log(message: str) -> None:
        console.print(f"[dim]{time.perf_counter() - started:7.1f} s[/] {message}", highlight=False)

    with user_errors(TransferError, TransferDataError, FinetuneJobError, MixtureError, ExperimentTrainingError,
                     RecordingError, DetectorError, SimConfigError):
        if render_only:
            console.print(f"wrote [bold]{rerender(out)}[/] from {out / 'transfer.json'}")
            return
        md, js = run_transfer(part, settings, log)
    console.print(f"wrote [bold]{md}[/] and [bold]{js}[/]")


def sim_to_real_command_line(seeds: list[int], out: Path, fleet_config: Path, matched_config: Path | None,
                             baseline_epochs: int | None, finetune_epochs: int, collision_ratio: float,
                             diagnostic_inputs: Sequence[str] = (), calibrated_configs: Sequence[Path] = (),
                             diagnostic_configs: Sequence[Path] = ()) -> str:
    """Return the canonical `fleet experiment sim-to-real` command line (recorded in its page)."""
    words = ["fleet experiment sim-to-real", *(f"--seeds {s}" for s in seeds), f"--out {out}"]
    words += [f"--fleet-config {fleet_config}"] if fleet_config != SIM_TO_REAL_FLEET else []
    words += [f"--matched-config {matched_config}"] if matched_config else []
    words += [f"--calibrated-config {path}" for path in calibrated_configs]
    words += [f"--baseline-epochs {baseline_epochs}"] if baseline_epochs is not None else []
    words += [f"--finetune-epochs {finetune_epochs}"] if finetune_epochs != 20 else []
    words += [f"--collision-ratio {collision_ratio:g}"] if collision_ratio != 0.025 else []
    words += [f"--diagnostic-input {iv}" for iv in diagnostic_inputs]
    words += [f"--diagnostic-config {path}" for path in diagnostic_configs]
    return " ".join(words)


SIM_TO_REAL_FLEET = Path("pipelines/sim/fleets/sim_to_real.toml")


@experiment_app.command("sim-to-real")
def sim_to_real(
    seeds: list[int] = typer.Option([1, 2, 3], "--seeds", help="networks per recipe (repeat: --seeds 1 --seeds 2)"),
    out: Path = typer.Option(Path("runs/sim_to_real/real_transfer.md"), "--out",
                             help="Markdown page (the JSON goes beside it; the committed one: docs/real_transfer.md)"),
    work: Path = typer.Option(Path("runs/sim_to_real"), "--work", help="cache of recordings, models and scores"),
    shared: Path | None = typer.Option(None, "--shared", help="shared folder with the real logs (default: the twin's)"),
    fleet_config: Path = typer.Option(SIM_TO_REAL_FLEET, "--fleet-config", help="twin source fleet (TOML)"),
    matched_config: Path | None = typer.Option(None, "--matched-config",
                                               help="a second twin fleet (e.g. residual-matched) for extra rows"),
    calibrated_config: list[Path] = typer.Option(
        [], "--calibrated-config",
        help="a twin fleet calibrated to the real logs (controller, encoder, contacts) for extra rows (repeat)"),
    baseline_epochs: int | None = typer.Option(None, "--baseline-epochs",
                                               help="epochs of the baselines and the real model (default: 40)"),
    finetune_epochs: int = typer.Option(20, "--finetune-epochs", help="fine-tuning epochs (the job's default)"),
    collision_ratio: float = typer.Option(0.025, "--collision-ratio", help="r_col of the fine-tuning mixture"),
    diagnostic_input: list[str] = typer.Option([], "--diagnostic-input",
                                               help="extra twin baselines with this input version (e.g. ver3)"),
    diagnostic_config: list[Path] = typer.Option(
        [], "--diagnostic-config", help="a further twin fleet on which the --diagnostic-input baselines run (repeat)"),
    threads: int = typer.Option(1, "--threads", help="torch threads"),
    workers: int = typer.Option(1, "--workers", help="processes simulating the twin"),
    render_only: bool = typer.Option(False, "--render-only", help="only re-render the page from its JSON"),
) -> None:
    """The real M0609 as a new unit: twin baseline, fine-tuned on real free motion, vs real-trained."""
    from pipelines.experiments.real_logs import RealLogsMissing
    from pipelines.experiments.sim_to_real import SimToRealError, SimToRealSettings, rerender, run_sim_to_real
    from pipelines.sim.runner import shared_folder
    from pipelines.train.mixture import MixtureError

    console = Console()
    started = time.perf_counter()

    def log(message: str) -> None:
        console.print(f"[dim]{time.perf_counter() - started:7.1f} s[/] {message}", highlight=False)

    command = sim_to_real_command_line(seeds, out, fleet_config, matched_config, baseline_epochs, finetune_epochs,
                                       collision_ratio, diagnostic_input, calibrated_config, diagnostic_config)
    settings = SimToRealSettings(shared=shared or shared_folder(), out=out, work=work, fleet_config=fleet_config,
                                 matched_config=matched_config, calibrated_configs=tuple(calibrated_config),
                                 seeds=tuple(seeds), baseline_epochs=baseline_epochs,
                                 finetune_epochs=finetune_epochs, collision_ratio=collision_ratio, threads=threads,
                                 workers=workers, command=command, diagnostic_inputs=tuple(diagnostic_input),
                                 diagnostic_configs=tuple(diagnostic_config))
    with user_errors(SimToRealError, RealLogsMissing, MixtureError, ExperimentTrainingError, RecordingError,
                     DetectorError, SimConfigError):
        if render_only:
            console.print(f"wrote [bold]{rerender(out)}[/]")
            return
        md, js = run_sim_to_real(settings, log)
    console.print(f"wrote [bold]{md}[/] and [bold]{js}[/]")
