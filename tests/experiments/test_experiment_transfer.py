"""`fleet experiment transfer`: clear refusals, the findings' criteria, the Markdown, and a tiny twin run (slow)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from fleet.cli import app
from fleet.commands.experiment import transfer_command_line
from pipelines.experiments.results import Metrics
from pipelines.experiments.transfer import RATIOS
from pipelines.experiments.transfer_findings import (
    direct_transfer,
    free_only_loses,
    kendall_tau,
    mixture_keeps,
    ratio_sweep,
)
from pipelines.experiments.transfer_render import render_transfer
from pipelines.experiments.transfer_results import (
    BaselineRun,
    CurvePoint,
    Evaluated,
    Fig9Result,
    Fig10Result,
    FinetuneRun,
    Table6Result,
    TransferProvenance,
    TransferResult,
)

runner = CliRunner()
SOURCES, TARGET = ["SRC-1", "SRC-2"], "TGT-3"


def _metrics(missed: int, fpn: float, dd: float | None = 12.0, events: int = 60) -> Metrics:
    return Metrics(events=events, missed=missed, dd_mean_ms=dd, dd_p95_ms=dd, false_positives=int(fpn),
                   free_motion_hours=1.0, fpn_per_hour=fpn, fpn_per_hour_upper95=fpn + 3.0)


def _evaluated(unit: str, missed: int, fpn: float, dd: float | None = 12.0) -> Evaluated:
    m = _metrics(missed, fpn, dd)
    return Evaluated(unit=unit, threshold=0.99, raw=m, cf=m, raw_per_tool={2.0: m}, cf_per_tool={2.0: m})


def _provenance() -> TransferProvenance:
    return TransferProvenance(
        command="fleet experiment transfer --part all", commit="abc1234", generated_utc="2026-01-01 00:00 UTC",
        data="data/x", target_train=None, twin_config_sha256="f" * 64, fleet_seed=1, scale=0.25, sources=SOURCES,
        target=TARGET, seeds=[0], baseline="runs/b", baseline_epochs=15, finetune_epochs=2, finetune_lr=2e-4,
        threshold=0.99, grace_ms=50.0, cf_ms=3.0,
        minutes={u: {"test": {"free_motion": 60.0, "collision_session": 20.0}} for u in [*SOURCES, TARGET]},
        spread={"coulomb_rel": 0.25}, units=[{"serial": u, "coulomb_nm": [1.0] * 6, "viscous_nms": [2.0] * 6,
                                             "warmup_time_constant_s": 900.0} for u in [*SOURCES, TARGET]])


def _baseline(label: str, fpn: dict[str, float]) -> BaselineRun:
    return BaselineRun(label=label, training="t", train_minutes=142.5, seed=0, model="m",
                       evaluations=[_evaluated(u, 0, f) for u, f in fpn.items()])


def _run(label: str, ratio: float, points: list[tuple[int, int, float, float]]) -> FinetuneRun:
    return FinetuneRun(label=label, collision_ratio=ratio, seed=0, epochs=points[-1][0], lr=2e-4, target_windows=100,
                       collision_windows=int(100 * ratio), upload_minutes=60.0, model="m",
                       points=[CurvePoint(epoch=e, evaluated=_evaluated(TARGET, df, fp, dd))
                               for e, df, fp, dd in points])


def test_kendall_tau_counts_concordant_minus_discordant_pairs() -> None:
    assert kendall_tau([1, 2, 3], [10, 20, 30]) == 1.0
    assert kendall_tau([1, 2, 3], [30, 20, 10]) == -1.0
    assert kendall_tau([1, 2, 3, 4], [1, 3, 2, 4]) == pytest.approx(4 / 6)
    assert kendall_tau([1], [2]) is None


def test_direct_transfer_needs_the_target_well_above_the_sources() -> None:
    high = Table6Result(provenance=_provenance(), baselines=[
        _baseline("Unit 1", {"SRC-1": 10.0, "SRC-2": 200.0, TARGET: 500.0}),
        _baseline("Unit 1, 2", {"SRC-1": 8.0, "SRC-2": 12.0, TARGET: 300.0})])
    found = direct_transfer(high)
    assert [f.reproduced for f in found] == [True, True, True]
    assert "target 500.0 vs its source unit(s) 10.0 (50.0×)" in found[0].evidence
    assert "target 300.0 vs its source unit(s) 10.0 (30.0×)" in found[1].evidence
    # twice the sources' level is not "well above" (criterion: >= 3x and >= 20 /h more)
    low = Table6Result(provenance=_provenance(), baselines=[_baseline("Unit 1", {"SRC-1": 30.0, TARGET: 60.0})])
    assert [f.reproduced for f in direct_transfer(low)] == [False]


def test_free_only_fine_tuning_loss_is_judged_against_the_baseline_epoch() -> None:
    losing = Fig9Result(provenance=_provenance(), runs=[
        _run("free motion only", 0.0, [(0, 1, 300.0, 12.0), (1, 10, 20.0, 14.0), (2, 30, 0.0, 20.0)])])
    finding = free_only_loses(losing)
    assert finding.reproduced is True
    assert finding.evidence.startswith("DF rate 1.7 % → 50.0 %, mean DD 12.0 → 20.0 ms, FPn/h 300.0 → 0.0")
    keeping = Fig9Result(provenance=_provenance(), runs=[
        _run("free motion only", 0.0, [(0, 1, 300.0, 12.0), (2, 2, 0.0, 12.5)])])
    assert free_only_loses(keeping).reproduced is False


def test_the_mixture_keeps_detection_when_it_does_not_diverge_after_the_first_epoch() -> None:
    def fig9(points: list[tuple[int, int, float, float]]) -> Fig9Result:
        return Fig9Result(provenance=_provenance(), runs=[_run("data mixture 5 %", 0.05, points)])

    stable = mixture_keeps(fig9([(0, 1, 3000.0, 10.0), (1, 6, 10.0, 14.0), (2, 7, 0.0, 15.0)]))
    assert stable.reproduced is True
    assert stable.evidence.startswith("DF rate 1.7 % / 10.0 % → 11.7 %, mean DD 10.0 / 14.0 → 15.0 ms")
    assert mixture_keeps(fig9([(0, 1, 3000.0, 10.0), (1, 6, 10.0, 14.0), (2, 12, 0.0, 15.0)])).reproduced is False
    assert mixture_keeps(fig9([(0, 1, 3000.0, 10.0), (1, 6, 10.0, 14.0), (2, 6, 0.0, 30.0)])).reproduced is False


def test_ratio_sweep_direction_from_rank_correlation() -> None:
    runs = [_run(f"r_col {q * 100:g} %", q, [(0, 5, 300.0, 12.0), (2, i, 50.0 / (i + 1), 12.0)])
            for i, q in enumerate(RATIOS)]  # higher ratio: fewer misses and more FPn
    result = Fig10Result(provenance=_provenance(), baseline=_evaluated(TARGET, 5, 300.0), runs=runs)
    df, dd, fpn = ratio_sweep(result)
    assert (df.reproduced, dd.reproduced, fpn.reproduced) == (True, False, True)
    assert "τ(r_col, value) = -1.00 over 6 ratios" in df.evidence


def test_markdown_has_a_row_per_baseline_unit_epoch_and_ratio() -> None:
    table6 = Table6Result(provenance=_provenance(), baselines=[
        _baseline(label, {"SRC-1": 10.0, "SRC-2": 20.0, TARGET: 400.0})
        for label in ("Unit 1", "Unit 1, 2", "Unit 1, 2 (all data)")])
    fig9 = Fig9Result(provenance=_provenance(), runs=[
        _run("free motion only", 0.0, [(0, 1, 300.0, 12.0), (1, 5, 30.0, 13.0), (2, 20, 0.0, 18.0)]),
        _run("data mixture 5 %", 0.05, [(0, 1, 300.0, 12.0), (1, 1, 40.0, 12.0), (2, 1, 20.0, 12.0)])])
    fig10 = Fig10Result(provenance=_provenance(), baseline=_evaluated(TARGET, 1, 300.0), runs=[
        _run(f"r_col {q * 100:g} %", q, [(0, 1, 300.0, 12.0), (2, 1, 10.0, 12.0)]) for q in RATIOS])
    text = render_transfer(TransferResult(table6=table6, fig9=fig9, fig10=fig10))
    assert text.startswith("# Transfer learning on the twin: reference/003 Table VI, Fig. 9, Fig. 10, Table VII\n")
    assert "Command: `fleet experiment transfer --part all`" in text
    assert ("| Unit 1, 2 | 142.5 | `TGT-3` (unit 3, target) | 0/60 | 12.0 | 400 | 0/60 | 12.0 | 400 "
            "| 0.33 | 11.5 | 334 |") in text
    assert "| 0 (baseline) | 1/60 | 12.0 | 300 | 300 | 1/60 | 12.0 | 300 | 300 |" in text
    assert "| 2 | 20/60 | 18.0 | 0.0 | 0.0 | 1/60 | 12.0 | 20.0 | 20.0 |" in text
    for q in RATIOS:
        assert f"| r_col {q * 100:g} % | {int(100 * q)} | 1/60 | 12.0 | 10.0 |" in text
    assert "- free-motion-only fine-tuning loses detection over the epochs: **yes**" in text
    assert "- the data mixture (5 %) keeps detection while FPn falls: **yes**" in text
    assert "Table VII" not in text.split("## Table VI")[-1]  # parts not run are not rendered


def test_the_recorded_command_names_what_changes_the_numbers() -> None:
    assert transfer_command_line(["all"], Path("data/transfer"), Path("data/tt"), Path("runs/b"), Path("docs/x"), 1, 15,
                                 20, 2e-4, 15.0, 10.0) == (
        "fleet experiment transfer --part all --data data/transfer --target-train data/tt --baseline runs/b "
        "--out docs/x --seeds 1 --baseline-epochs 15 --finetune-epochs 20")


@pytest.mark.parametrize(("args", "message"), [
    (["--part", "table9"], "unknown transfer part 'table9'"),
    (["--seeds", "0"], "--seeds must be >= 1"),
    (["--data", "/nonexistent/fleet"], "no readable fleet manifest"),
])
def test_bad_requests_exit_2_with_a_clear_message(tmp_path: Path, args: list[str], message: str) -> None:
    result = runner.invoke(app, ["experiment", "transfer", "--out", str(tmp_path), "--work", str(tmp_path), *args])
    assert result.exit_code == 2
    assert message in " ".join(result.output.split())


def _tiny_fleet(root: Path) -> tuple[Path, Path]:
    from pipelines.sim.fleet import FleetConfig, FleetSessions, FleetUnit, run_fleet

    units = [FleetUnit(serial="SRC-1", role="source"), FleetUnit(serial="SRC-2", role="source"),
             FleetUnit(serial=TARGET, role="target")]

    def s(split: str, scenario: str, roles: list[str], minutes: float) -> FleetSessions:
        return FleetSessions(split=split, scenario=scenario, roles=roles, tools_kg=[2.0], minutes=minutes)

    fleet = FleetConfig(fleet_seed=5, units=units, sessions=[
        s("train", "free_motion", ["source"], 0.5), s("train", "collision_session", ["source"], 0.7),
        s("upload", "free_motion", ["target"], 2.0), s("test", "free_motion", ["source", "target"], 0.3),
        s("test", "collision_session", ["source", "target"], 0.4)])
    own = FleetConfig(fleet_seed=5, units=units[2:], sessions=[
        s("train", "free_motion", ["target"], 0.4), s("train", "collision_session", ["target"], 0.4)])
    run_fleet(fleet, root / "fleet", workers=2)
    run_fleet(own, root / "own", workers=2)
    return root / "fleet", root / "own"


@pytest.mark.slow
def test_every_part_runs_on_a_tiny_twin_fleet_and_reruns_from_the_cache(tmp_path: Path) -> None:
    data, own = _tiny_fleet(tmp_path)
    out, work = tmp_path / "docs", tmp_path / "work"
    args = ["experiment", "transfer", "--data", str(data), "--target-train", str(own), "--out", str(out),
            "--work", str(work), "--baseline-epochs", "1", "--finetune-epochs", "1", "--holdout-minutes", "0.4",
            "--select-minutes", "0.3"]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    text = (out / "transfer.md").read_text()
    assert f"Command: `fleet experiment transfer --part all --data {data} --target-train {own}" in text
    for label in ("Unit 1", "Unit 1, 2", "Unit 1, 2 (all data)"):
        for unit in ("`SRC-1` (unit 1, source)", "`SRC-2` (unit 2, source)", "`TGT-3` (unit 3, target)"):
            assert f"| {label} | " in text and unit in text
    assert "| 0 (baseline) |" in text and "\n| 1 | " in text
    for q in RATIOS:
        assert f"| r_col {q * 100:g} % | " in text
    for line in ("specific-robot MNN", "r_col 2.5 % (whole upload)", "job r_col 2.5 %, calibrated @ calibrated",
                 "job r_col auto, calibrated @ fixed 0.99"):
        assert f"| {line}" in text
    parsed = TransferResult.model_validate(json.loads((out / "transfer.json").read_text()))
    assert parsed.table6 and parsed.fig9 and parsed.fig10 and parsed.table7
    assert parsed.table7.specific[0].evaluated.raw.events > 0
    # one part again: every fine-tuning comes from the cache and the other parts stay in the document
    again = runner.invoke(app, [*args[:2], "--part", "fig10", *args[2:]])
    assert again.exit_code == 0, again.output
    assert "cached" in again.output and "epoch 1:" not in again.output
    assert "## Table VII" in (out / "transfer.md").read_text()


def test_render_only_rewrites_the_markdown_from_the_json(tmp_path: Path) -> None:
    missing = runner.invoke(app, ["experiment", "transfer", "--render-only", "--out", str(tmp_path)])
    assert missing.exit_code == 2 and "no transfer results to render" in " ".join(missing.output.split())
    table6 = Table6Result(provenance=_provenance(), baselines=[_baseline("Unit 1", {"SRC-1": 1.0, TARGET: 90.0})])
    (tmp_path / "transfer.json").write_text(TransferResult(table6=table6).model_dump_json())
    result = runner.invoke(app, ["experiment", "transfer", "--render-only", "--out", str(tmp_path)])
    assert result.exit_code == 0, result.output
    text = (tmp_path / "transfer.md").read_text()
    assert "| Unit 1 | 142.5 | `SRC-1` (unit 1, source) | 0/60 | 12.0 | 1.0 |" in text
    assert "target 90.0 vs its source unit(s) 1.0 (90.0×)" in text


def test_a_job_is_cached_under_every_option_the_job_resolves(tmp_path: Path,
                                                             monkeypatch: pytest.MonkeyPatch) -> None:
    # a job's folder is its cache: an option left at the job's default is part of the key as the code
    # resolves it, so that changing a default (e.g. the line search's range) cannot reuse a stale job
    from pipelines.experiments.transfer_runs import JobRequest, _job_defaults
    from pipelines.jobs.finetune_job import FinetuneJobSpec

    assert _job_defaults()["line_search"]["max_ratio"] == 0.1
    request = JobRequest("auto", "auto", calibrate_threshold=True, seed=0, options={"max_epochs": 2})
    folder = request.folder(tmp_path, "baseline-key", "data-key")
    assert folder == request.folder(tmp_path, "baseline-key", "data-key")
    other = JobRequest("auto", "auto", calibrate_threshold=True, seed=0, options={"max_epochs": 3})
    assert other.folder(tmp_path, "baseline-key", "data-key") != folder
    monkeypatch.setattr(FinetuneJobSpec.model_fields["holdout_minutes"], "default", 12.0)  # a new default
    assert request.folder(tmp_path, "baseline-key", "data-key") != folder
