"""Markdown view of the transfer experiments: the twin's numbers beside reference/003's, with provenance.

Cells are means over seeds with the (min–max) across seeds when they differ. FPn is per hour of
free motion on both sides; DF is misses / collision events. "CF" columns use the continuous filter
(t_c = 3 ms). Nothing here changes a number: the findings compare what the tables show.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from pipelines.experiments.paper import TABLES, DetectionRow
from pipelines.experiments.render import _cell, _count, _fpn, _num
from pipelines.experiments.results import Metrics, spread
from pipelines.experiments.transfer_findings import (
    Finding,
    direct_transfer,
    free_only_loses,
    mixture_keeps,
    ratio_sweep,
    transferred_vs_specific,
)
from pipelines.experiments.transfer_results import (
    Evaluated,
    Fig9Result,
    Fig10Result,
    FinetuneRun,
    Table6Result,
    Table7Result,
    TransferProvenance,
    TransferResult,
)

__all__ = ["render_transfer"]

METRIC_HEAD = ["DF", "DD ms", "FPn/h", "DF (CF)", "DD ms (CF)", "FPn/h (CF)"]


def _row(cells: Sequence[str]) -> str:
    return "| " + " | ".join(cells) + " |"


def _table(head: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    return [_row(head), "|" + "---|" * len(head), *(_row(r) for r in rows)]


def _df(ms: Sequence[Metrics]) -> str:
    if not ms:
        return "—"
    s = spread([m.missed for m in ms])
    text = f"{_count(s.mean)}/{ms[0].events}"
    return text + (f" ({_count(s.low)}–{_count(s.high)})" if s.n > 1 and s.low != s.high else "")


def _three(ms: Sequence[Metrics]) -> list[str]:
    return [_df(ms), _cell(spread([m.dd_mean_ms for m in ms]), _num), _cell(spread([m.fpn_per_hour for m in ms]), _fpn)]


def _metric_cells(evals: Sequence[Evaluated], tool: float | None = None) -> list[str]:
    def pick(e: Evaluated, cf: bool) -> Metrics | None:
        if tool is None:
            return e.cf if cf else e.raw
        return (e.cf_per_tool if cf else e.raw_per_tool).get(tool)

    raw = [m for m in (pick(e, False) for e in evals) if m is not None]
    cf = [m for m in (pick(e, True) for e in evals) if m is not None]
    return _three(raw) + _three(cf)


def _paper_cells(row: DetectionRow | None) -> list[str]:
    if row is None:
        return ["—", "—", "—"]
    df = "—" if row.missed is None else (f"{row.missed:g}" if row.events is None else f"{row.missed:g}/{row.events}")
    return [df, _num(row.dd_ms), _fpn(row.fpn_per_hour)]


def _minutes(p: TransferProvenance) -> list[str]:
    rows = []
    for serial, splits in p.minutes.items():
        role = "target" if serial == p.target else "source"
        cells = [f"{splits.get(s, {}).get(sc, 0.0):g}" for s, sc in (
            ("train", "free_motion"), ("train", "collision_session"), ("upload", "free_motion"),
            ("test", "free_motion"), ("test", "collision_session"))]
        rows.append([f"`{serial}` ({role})", *cells])
    return _table(["Unit", "train free min", "train collision min", "upload free min", "test free min",
                   "test collision min"], rows)


def _units(p: TransferProvenance) -> list[str]:
    rows = []
    for u in p.units:
        rows.append([f"`{u['serial']}`", " / ".join(f"{v:.2f}" for v in u.get("coulomb_nm", [])),
                     " / ".join(f"{v:.2f}" for v in u.get("viscous_nms", [])),
                     f"{u.get('warmup_time_constant_s', float('nan')):.0f}"])
    spread_text = ", ".join(f"{k} {v:g}" for k, v in sorted(p.spread.items()))
    return [f"Twin unit-to-unit spread (relative σ of the draw, from the manifest): {spread_text}.", "",
            *_table(["Unit", "Coulomb friction j1..j6 (Nm)", "viscous j1..j6 (Nm·s/rad)", "warm-up τ (s)"], rows)]


def _made_by(p: TransferProvenance) -> str:
    wall = "" if p.wall_s is None else f", {p.wall_s:.0f} s"
    return (f"_Made by `{p.command}` at commit `{p.commit}`, {p.generated_utc}{wall}; seeds "
            f"{', '.join(map(str, p.seeds))}._")


def _header(result: TransferResult) -> list[str]:
    parts = [x for x in (result.table6, result.fig9, result.fig10, result.table7) if x is not None]
    p = parts[-1].provenance
    commands = list(dict.fromkeys(x.provenance.command for x in parts))
    lines = ["# Transfer learning on the twin: reference/003 Table VI, Fig. 9, Fig. 10, Table VII", "",
             f"Command: `{commands[0]}`" if len(commands) == 1 else
             "Commands (one per part, named in each section): " + "; ".join(f"`{c}`" for c in commands), "",
             f"- data: `{p.data}` (fleet seed {p.fleet_seed}, twin config `{p.twin_config_sha256[:12]}`, scale "
             f"{p.scale:g} of the paper's volumes); source units {', '.join(f'`{s}`' for s in p.sources)} "
             f"(paper: units 1, 2), target `{p.target}` (paper: unit 3)"
             + (f"; the target's own training data: `{p.target_train}`" if p.target_train else ""),
             f"- baselines: MNN Ver 4, {p.baseline_epochs} epochs (fast preset); fine-tuning baseline `{p.baseline}`",
             f"- fine-tuning: {p.finetune_epochs} epochs of batch {p.finetune_batch}, lr {p.finetune_lr:g} "
             "(all parameters), on the target's `upload` only; every number below is measured on the units' "
             "`test` recordings",
             f"- evaluation: threshold {p.threshold:g}, grace {p.grace_ms:g} ms, CF t_c = {p.cf_ms:g} ms in the "
             "(CF) columns; DD/DF on the collision sessions, FPn per hour on the free-motion recordings",
             f"- seeds: {_seeds(result)}; cells are means over seeds, (min–max) when seeds differ. A part with one "
             "seed shows one network, not an average: the paper averages three (each section gives its wall time)",
             "", *_minutes(p), "", *_units(p), ""]
    return lines


def _seeds(result: TransferResult) -> str:
    named = (("Table VI", result.table6), ("Fig. 9", result.fig9), ("Fig. 10", result.fig10),
             ("Table VII", result.table7))
    per_part = {name: ", ".join(map(str, part.provenance.seeds)) for name, part in named if part is not None}
    if len(set(per_part.values())) == 1:
        return next(iter(per_part.values()))
    return "; ".join(f"{name} {seeds}" for name, seeds in per_part.items())


def _findings(result: TransferResult) -> list[str]:
    found: list[Finding] = []
    if result.table6:
        found += direct_transfer(result.table6)
    if result.fig9:
        found += [free_only_loses(result.fig9), mixture_keeps(result.fig9)]
    if result.fig10:
        found += ratio_sweep(result.fig10)
    if result.table7:
        found.append(transferred_vs_specific(result.table7))
    mark = {True: "**yes**", False: "**NO**", None: "not measured"}
    return ["## Does the twin reproduce the paper's findings?", "",
            *(f"- {f.claim}: {mark[f.reproduced]} — {f.evidence}" for f in found), ""]


def _table6(r: Table6Result) -> list[str]:
    paper, p = TABLES["VI"], r.provenance
    roles = {s: f"unit {i + 1}, source" for i, s in enumerate(p.sources)} | {p.target: "unit 3, target"}
    rows = []
    for label in dict.fromkeys(b.label for b in r.baselines):
        runs = [b for b in r.baselines if b.label == label]
        for serial in dict.fromkeys(e.unit for e in runs[0].evaluations):
            evals = [e for b in runs for e in b.evaluations if e.unit == serial]
            ref = paper.row(label, None, "avg") if serial == p.target else None
            rows.append([label, _num(runs[0].train_minutes, 1), f"`{serial}` ({roles.get(serial, '?')})",
                         *_metric_cells(evals), *_paper_cells(ref)])
    head = ["Baseline", "train min", "Test unit", *METRIC_HEAD, "paper DF", "paper DD ms", "paper FPn/h"]
    notes = [f"- `{b.label}` (seed {b.seed}): {b.training}; `{b.model}`" for b in r.baselines]
    return ["## Table VI — direct transfer, one vs two source units (equal data)", "", _made_by(p), "",
            *_table(head, rows), "", "Training data of each line:", *notes,
            "", "The paper reports only the target (unit 3); its `Unit 1, 2 (all data)` has no counterpart (it is "
            "this project's fine-tuning baseline, trained on twice the data).", ""]


def _by_label(runs: Sequence[FinetuneRun]) -> dict[str, list[FinetuneRun]]:
    out: dict[str, list[FinetuneRun]] = {}
    for run in runs:
        out.setdefault(run.label, []).append(run)
    return out


def _epoch_cells(runs: Sequence[FinetuneRun], epoch: int) -> list[str]:
    evals = [p.evaluated for r in runs for p in r.points if p.epoch == epoch]
    if not evals:
        return ["—"] * 4
    return [_df([e.raw for e in evals]), _cell(spread([e.raw.dd_mean_ms for e in evals]), _num),
            _cell(spread([e.raw.fpn_per_hour for e in evals]), _fpn),
            _cell(spread([e.cf.fpn_per_hour for e in evals]), _fpn)]


def _fig9(r: Fig9Result) -> list[str]:
    groups = _by_label(r.runs)
    epochs = sorted({p.epoch for run in r.runs for p in run.points})
    head = ["Epoch"] + [f"{label}: {m}" for label in groups for m in ("DF", "DD ms", "FPn/h", "FPn/h (CF)")]
    rows = [[str(e) + (" (baseline)" if e == 0 else ""),
             *(c for runs in groups.values() for c in _epoch_cells(runs, e))] for e in epochs]
    first = r.runs[0]
    return ["## Fig. 9 — free-motion-only fine-tuning vs the data mixture, over epochs", "", _made_by(r.provenance), "",
            f"Target test set after each epoch; fine-tuned on the whole upload ({first.upload_minutes:g} min, "
            f"{first.target_windows} windows at 100 Hz); the mixture adds "
            + ", ".join(f"{runs[0].collision_windows} source collision windows" for runs in groups.values()
                        if runs[0].collision_ratio > 0) + ". Paper: " + " ".join(TABLE_FIG9_FINDINGS), "",
            *_table(head, rows), ""]


TABLE_FIG9_FINDINGS = ("free-motion-only fine-tuning: DF and DD diverge within a few epochs while FPn drops to "
                       "zero; data mixture: DD and DF converge without divergence, FPn decreases and converges.",)


def _fig10(r: Fig10Result) -> list[str]:
    groups = _by_label(r.runs)
    rows = [["baseline (no fine-tuning)", "—", *_metric_cells([r.baseline])]]
    for label, runs in groups.items():
        rows.append([label, str(runs[0].collision_windows), *_metric_cells([x.final for x in runs])])
    epochs = sorted({p.epoch for run in r.runs for p in run.points if p.epoch > 0})
    curve = [[label, *(" · ".join(_epoch_cells(runs, e)[:3]) for e in epochs)] for label, runs in groups.items()]
    return ["## Fig. 10 — collision ratio sweep 10 % → 0.3125 % (halving)", "", _made_by(r.provenance), "",
            f"Target test set after {r.runs[0].epochs} fine-tuning epochs on the whole upload. Paper: DF and DD "
            "converge for every ratio; the higher the ratio the more sensitive the network and the more FPn "
            "(no values printed; the chosen ratio is 2.5 %).", "",
            *_table(["Fine-tuning", "collision windows", *METRIC_HEAD], rows), "",
            "Over the epochs (DF · DD ms · FPn/h, without CF):", "",
            *_table(["Fine-tuning", *(f"epoch {e}" for e in epochs)], curve), ""]


def _table7_per_tool(r: Table7Result) -> list[str]:
    v, t = TABLES["V"], TABLES["VII"]
    lines: list[tuple[str, list[Evaluated], Callable[[float | None, bool], Any]]] = []
    if r.specific:
        lines.append(("specific-robot MNN", [s.evaluated for s in r.specific],
                      lambda kg, cf: v.row("MNN w/ CF" if cf else "MNN", kg)))
    lines.append((r.whole_upload[0].label + " (whole upload)", [w.final for w in r.whole_upload],
                  lambda kg, cf: t.row("MNN w/ CF" if cf else "MNN w/o CF", kg)))
    tools = sorted({kg for _, evals, _ in lines for e in evals for kg in e.raw_per_tool})
    rows = []
    for kg in [*tools, None]:
        for name, evals, ref in lines:
            for cf in (False, True):
                cells = _metric_cells(evals, kg)
                rows.append([f"{kg:g} kg" if kg is not None else "Total", name + (" w/ CF" if cf else ""),
                             *(cells[3:] if cf else cells[:3]), *_paper_cells(ref(kg, cf))])
    return [*_table(["Tool", "Model", "DF", "DD ms", "FPn/h", "paper DF", "paper DD ms", "paper FPn/h"], rows),
            "", "Paper columns: the specific-robot lines are Table V's MNN (unit 1 on unit 1, 245 collisions); "
            "the transferred lines are Table VII (unit 3, 259 collisions, r_col 2.5 %, 50 epochs).", ""]


def _job_row(job: Any, evaluated: Evaluated, calibrated: bool) -> list[str]:
    verdict = "accepted" if job.accepted else "rejected"
    where = " @ calibrated threshold" if calibrated else (" @ fixed 0.99" if job.calibrate_threshold else "")
    return [job.label + where, f"{job.collision_ratio:g}", f"{evaluated.threshold:g}", verdict,
            *_metric_cells([evaluated]), _fpn(evaluated.cf.fpn_per_hour_upper95)]


def _table7_totals(r: Table7Result) -> list[str]:
    rows = [["direct transfer (no fine-tuning)", "—", "0.99", "—", *_metric_cells([r.direct]),
             _fpn(r.direct.cf.fpn_per_hour_upper95)]]
    if r.specific:
        evals = [s.evaluated for s in r.specific]
        rows.append([f"specific-robot MNN ({r.specific[0].train_minutes:g} min of the target's own data)", "—",
                     "0.99", "—", *_metric_cells(evals), _fpn(_mean_upper(evals))])
    finals = [w.final for w in r.whole_upload]
    rows.append([r.whole_upload[0].label + " (whole upload)", f"{r.whole_upload[0].collision_ratio:g}", "0.99", "—",
                 *_metric_cells(finals), _fpn(_mean_upper(finals))])
    for job in r.jobs:
        rows.append(_job_row(job, job.fixed, False))
        if job.calibrated is not None:
            rows.append(_job_row(job, job.calibrated, True))
    head = ["Model", "r_col", "threshold", "gates", *METRIC_HEAD, "FPn/h (CF) 95 % upper"]
    return _table(head, rows)


def _mean_upper(evals: Sequence[Evaluated]) -> float | None:
    return spread([e.cf.fpn_per_hour_upper95 for e in evals]).mean


def _jobs_detail(r: Table7Result) -> list[str]:
    lines = ["Jobs (`run_finetune_job`, default gates, verdict at the job's threshold; the target upload is split by "
             "time into train / selection / holdout; the reasons of failed gates are in transfer.json):"]
    for job in r.jobs:
        split = ", ".join(f"{k} {v:.1f} min" for k, v in job.split_minutes.items())
        tries = "; ".join(f"r_col {t['collision_ratio']:g}: selection FPn/h (CF) {_fpn(t['select_fpn_per_hour_cf'])}, "
                          f"source DF rate {_num(t['source_df_rate'], 3)}, DD {_num(t['source_dd_mean_ms'])} ms"
                          + (" ✔" if t.get("chosen") else "") for t in job.tries)
        fails = ", ".join(c.split(":")[0] for c in job.failed_checks) or "none"
        lines.append(f"- {job.label} (seed {job.seed}): upload {split}; tries: {tries}; threshold {job.threshold:g}; "
                     f"failed gates: {fails}")
    return lines


def _table7(r: Table7Result) -> list[str]:
    return ["## Table VII — transferred model vs specific-robot model on the target", "", _made_by(r.provenance), "",
            *_table7_per_tool(r), "All models on the target's test set (Totals):", "", *_table7_totals(r), "",
            *_jobs_detail(r), ""]


def render_transfer(result: TransferResult) -> str:
    """Return the transfer experiments as Markdown: provenance, findings, then each part that was run."""
    if not any((result.table6, result.fig9, result.fig10, result.table7)):
        return "# Transfer learning on the twin\n\nNo part has been run yet.\n"
    lines = _header(result) + _findings(result)
    if result.table6 is not None:
        lines += _table6(result.table6)
    if result.fig9 is not None:
        lines += _fig9(result.fig9)
    if result.fig10 is not None:
        lines += _fig10(result.fig10)
    if result.table7 is not None:
        lines += _table7(result.table7)
    return "\n".join(lines).rstrip() + "\n"
