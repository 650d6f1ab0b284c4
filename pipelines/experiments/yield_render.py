"""docs/experiments/yield.md from its JSON: per robot the yields, the failing gates, every unit's figures."""

from __future__ import annotations

from typing import Any

from pipelines.experiments.yield_results import RecipeSummary, YieldFigure, revisit_passes, summarize
from pipelines.experiments.yield_run import UnitResult

GROUP_TITLES = {"tuning": "tuning units (looked at while changing the recipe)",
                "held-out": "held-out units (never looked at while tuning)"}


def _pct(value: float | None) -> str:
    return "–" if value is None else f"{100 * value:.0f} %"


def _figure(fig: YieldFigure) -> str:
    if not fig.units:
        return "not run"
    return f"{fig.accepted}/{fig.units} = {_pct(fig.share)} ({_pct(fig.low95)}–{_pct(fig.high95)})"


def _num(value: float | None, digits: int = 1) -> str:
    return "–" if value is None else f"{value:.{digits}f}"


def _results(entry: dict[str, Any]) -> dict[str, list[UnitResult]]:
    return {name: [UnitResult.model_validate(r) for r in rows] for name, rows in entry["results"].items()}


def _summaries(entry: dict[str, Any], limit: float) -> list[RecipeSummary]:
    out = []
    for name, rows in _results(entry).items():
        for group in ("tuning", "held-out"):
            chosen = [r for r in rows if r.held_out == (group == "held-out")]
            out.append(summarize(chosen, name, group, limit))
    return out


def _summary_table(summaries: list[RecipeSummary]) -> list[str]:
    lines = ["| recipe | units | yield by the job's verdict (95 % CI) | yield with the revisit check (95 % CI) "
             "| failed gates (units) | errors | job wall s, median / max | revisit false alarms: model / baseline "
             "(h) |", "|---|---|---|---|---|---|---|---|"]
    for s in summaries:
        if not s.by_verdict.units:
            continue
        gates = ", ".join(f"{k} {v}" for k, v in s.failed_gates.items()) or "none"
        lines.append(f"| {s.recipe} | {s.group} | {_figure(s.by_verdict)} | {_figure(s.with_revisit)} | {gates} "
                     f"| {s.errors} | {_num(s.wall_s_median, 0)} / {_num(s.wall_s_max, 0)} "
                     f"| {s.revisit_false_alarms} / {s.revisit_baseline_false_alarms} ({s.revisit_hours:.2f}) |")
    return lines


def _unit_table(rows: list[UnitResult], limit: float) -> list[str]:
    lines = ["| unit | tool kg | verdict | failed gates | r_col | tries | DF (95 % bound) | DD mean / p95 ms "
             "| DD mean ms by source tool | holdout FPn/h CF (bound) | revisit FPn/h CF (bound) | baseline revisit "
             "FPn/h | wall s |", "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        verdict = "error" if r.error else ("accepted" if r.accepted else "rejected")
        if r.accepted and not revisit_passes(r, limit):
            verdict += " (revisit fails)"
        failed = ", ".join(f"{k.split('.')[-1]} {_num(v['measured'], 3 if 'rate' in k else 1)}"
                           for k, v in r.failed_checks.items()) or ("–" if not r.error else r.error[:60])
        df = "–" if r.events is None else f"{r.missed}/{r.events} ({_pct(r.df_rate_upper95)})"
        tools = " / ".join(f"{k}: {_num(v)}" for k, v in sorted(r.dd_mean_ms_by_tool.items())) or "–"

        def fp(check: Any) -> str:
            return "–" if check is None else f"{_num(check.fpn_per_hour)} ({_num(check.fpn_per_hour_upper95)})"

        lines.append(f"| `{r.serial}` | {r.tool_kg:g} | {verdict} | {failed} | "
                     f"{'–' if r.collision_ratio is None else f'{100 * r.collision_ratio:g} %'} | {r.tries} | {df} "
                     f"| {_num(r.dd_mean_ms)} / {_num(r.dd_p95_ms)} | {tools} | {fp(r.holdout)} | {fp(r.revisit)} "
                     f"| {fp(r.revisit_baseline)} | {r.wall_s:.0f} |")
    return lines


def _pooled(rows: list[UnitResult], label: str) -> tuple[int, int, float | None]:
    """Events, misses and the mean delay (weighted by detections) of one label class over units."""
    classes = [c for r in rows for c in r.delay_classes if c.label == label]
    events, missed = sum(c.events for c in classes), sum(c.missed for c in classes)
    weighted = [(c.events - c.missed, c.dd_mean_ms) for c in classes if c.dd_mean_ms is not None]
    detected = sum(n for n, _ in weighted)
    return events, missed, (sum(n * d for n, d in weighted) / detected if detected else None)


def _delay_table(results: dict[str, list[UnitResult]]) -> list[str]:
    """Per recipe and group, the gates' source holdout by label length, accepted and rejected units apart."""
    labels = [c.label for r in next(iter(results.values()), []) for c in r.delay_classes][:4]
    if not labels:
        return []
    lines = ["| recipe | units | collisions | events | missed | mean DD ms |", "|---|---|---|---|---|---|"]
    for name, rows in results.items():
        for group in ("tuning", "held-out"):
            for verdict in (True, False):
                chosen = [r for r in rows if r.held_out == (group == "held-out") and r.accepted == verdict
                          and r.delay_classes]
                for label in labels if chosen else []:
                    events, missed, dd = _pooled(chosen, label)
                    lines.append(f"| {name} | {group}, {'accepted' if verdict else 'rejected'} ({len(chosen)}) "
                                 f"| {label} | {events} | {missed} | {_num(dd)} |")
    return ["### Which collisions cost the delay", "",
            "Every unit model on the gates' source holdout, events classed by how long their label lasts; "
            "pooled over the units of each row (mean DD weighted by detections).", "", *lines, ""]


def _runs_by(entry: dict[str, Any]) -> list[str]:
    runs = entry.get("runs_by", {})
    if len({c for commands in runs.values() for c in commands}) <= 1:
        return []
    return ["The commands that made each run's results:", "",
            *(f"- {name}: " + "; ".join(f"`{c}`" for c in commands) for name, commands in runs.items()), ""]


def _trained_by(settings: dict[str, Any]) -> str:
    if settings["baseline"] is not None:
        return ""
    return (f", seed {settings['baseline_seeds'][0]}, trained by the command on the source fleet's `train` split "
            "with the committed UR5 baseline's recipe")


def _robot_section(robot: str, entry: dict[str, Any]) -> list[str]:
    s, gates = entry["settings"], entry["gates"]
    limit = gates["false_positives"]["fpn_per_hour_upper95_max_cf"]
    commits = sorted({r["commit"] for rows in entry["results"].values() for r in rows if r.get("commit")})
    lines = [f"## {robot}", "",
             f"_Last run: `{s['command']}` at commit `{entry['commit']}`, {entry['generated_utc']}, "
             f"{entry['wall_s']:.0f} s (cached steps not re-run); jobs run at commit(s) "
             f"{', '.join(f'`{c}`' for c in commits) or '–'}._", "",
             *_runs_by(entry),
             f"- baseline `{entry.get('baseline', s['baseline'])}`{_trained_by(s)} (sha256 of its files "
             f"`{entry['baseline_sha256'][:16]}`); twin config "
             f"`{entry['twin_config_sha256'][:12]}`, fleet seed {entry['fleet_seed']}",
             *(f"- baseline {name} (`-baseline-s…` runs): trained by the command on the source fleet's `train` split "
               f"with the committed baseline's recipe (sha256 of its files `{b['sha256'][:16]}`)"
               for name, b in entry.get("baselines", {}).items()),
             f"- source collision pool: the `pool` split of `{s['source_fleet']}`, {entry['pool_files']} files, "
             f"{entry['pool_minutes']:.0f} min (manifest recordings sha256 `{entry['pool_sha256'][:16]}`)",
             f"- units: {s['tuning']} tuning + {s['held_out']} held out, drawn from the fleet seed like any "
             f"production unit; tools in turn {' / '.join(f'{t:g}' for t in entry['tools_kg'])} kg; each uploads "
             f"{entry['upload_minutes']:g} min of free motion and records a {entry['revisit_minutes']:g}-min "
             "revisit session (another day: other moves, another start warmth) that no job sees",
             f"- gates `{gates['name']}` as shipped: threshold {gates['threshold']}, CF {gates['cf_ms']:g} ms; "
             f"DF bound ≤ {gates['detection']['df_rate_upper95_max']:g}, mean DD ≤ "
             f"{gates['detection']['dd_mean_ms_max']:g} ms, p95 DD ≤ {gates['detection']['dd_p95_ms_max']:g} ms, "
             f"FPn/h bound with CF ≤ {limit:g}",
             "- recipes: " + "; ".join(f"**{n}**: {r['summary']}" for n, r in entry["recipes"].items()), "",
             "### Yield", "", *_summary_table(_summaries(entry, limit)), "", *_delay_table(_results(entry))]
    for name, rows in _results(entry).items():
        for group in ("tuning", "held-out"):
            chosen = [r for r in rows if r.held_out == (group == "held-out")]
            if chosen:
                lines += [f"### {name}: {GROUP_TITLES[group]}", "", *_unit_table(chosen, limit), ""]
    return lines


def render_yield(data: dict[str, Any], findings: str = "") -> str:
    """Return the whole page: how to read it, the findings (hand-written notes, if any), each robot."""
    lines = ["# First-pass yield at the station", "",
             "The share of healthy new units that the fine-tune job turns into an accepted model on the first "
             "try, at the default gates. Each unit's job is the service's own (`pipelines.jobs.finetune_job`); "
             "DD and DF come from the held-out part of the source collision pool, FPn from the last 15 min of "
             "the unit's upload (the gates' evidence), and the revisit columns from a separate session of the "
             "same unit. Intervals are two-sided 95 % Clopper–Pearson. A unit counts \"with the revisit check\" "
             "when it is accepted and its model's 95 % FPn bound on the revisit session also keeps the gate's "
             "limit.", ""]
    if findings.strip():
        lines += ["## Findings", "", findings.strip(), ""]
    for robot, entry in sorted(data["robots"].items()):
        lines += _robot_section(robot, entry)
    return "\n".join(lines).rstrip() + "\n"
