"""Markdown view of an experiment: the twin's numbers beside the paper's, with how they were made.

Twin cells are the mean over seeds with the (min–max) across seeds when they differ. FPn is shown
per hour of free motion on both sides: the paper's per-tool counts are over 15 min (× 4), its
totals over 60 min. Nothing here tunes or filters a number; the ordering lines only sort the
means the table shows.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from pipelines.experiments.paper import DetectionRow, PaperTable
from pipelines.experiments.results import ExperimentResult, Metrics, Provenance, Spread, VariantResult, spread
from pipelines.experiments.spec import ExperimentSpec

__all__ = ["render_markdown"]

TOTAL = None
_SAMPLE_THRESHOLDS = (0.5, 0.99)


def _num(value: float | None, digits: int = 1) -> str:
    if value is None:
        return "—"
    return f"{value:.{digits}f}"


def _fpn(value: float | None) -> str:
    if value is None:
        return "—"
    return f"{value:.0f}" if abs(value) >= 100 else f"{value:.1f}"


def _cell(s: Spread, fmt: Callable[[float | None], str]) -> str:
    if s.mean is None:
        return "—"
    if s.n > 1 and s.low != s.high:
        return f"{fmt(s.mean)} ({fmt(s.low)}–{fmt(s.high)})"
    return fmt(s.mean)


def _tool_label(tool_kg: float | None) -> str:
    return "Total" if tool_kg is None else f"{tool_kg:g} kg"


def _metrics(variant: VariantResult, tool_kg: float | None) -> list[Metrics]:
    return variant.total if tool_kg is None else variant.per_tool.get(tool_kg, [])


def _count(value: float | None) -> str:
    if value is None:
        return "—"
    return f"{value:.2f}".rstrip("0").rstrip(".")


def _df_twin(ms: Sequence[Metrics]) -> str:
    if not ms:
        return "—"
    s = spread([m.missed for m in ms])
    text = f"{_count(s.mean)}/{ms[0].events}"
    return text + (f" ({_count(s.low)}–{_count(s.high)})" if s.n > 1 and s.low != s.high else "")


def _df_paper(row: DetectionRow | None) -> str:
    if row is None or row.missed is None:
        return "—"
    missed = f"{row.missed:g}"
    return missed if row.events is None else f"{missed}/{row.events}"


def _paper_row(paper: PaperTable, variant: VariantResult, tool_kg: float | None) -> DetectionRow | None:
    return paper.row(variant.label, tool_kg, variant.setting)


def _minutes_text(minutes: dict[str, dict[float, float]]) -> str:
    parts = []
    for scenario, per_tool in sorted(minutes.items()):
        values = sorted(set(round(v, 3) for v in per_tool.values()))
        tools = ", ".join(f"{t:g}" for t in sorted(per_tool))
        amount = f"{values[0]:g} min per tool" if len(values) == 1 else \
            ", ".join(f"{t:g} kg {m:g} min" for t, m in sorted(per_tool.items()))
        parts.append(f"{scenario.replace('_', ' ')} {amount} ({tools} kg)")
    return "; ".join(parts)


def _header(result: ExperimentResult, spec: ExperimentSpec, paper: PaperTable) -> list[str]:
    p: Provenance = result.provenance
    seeds = ", ".join(str(s) for s in p.seeds)
    epochs = "detector default" if p.max_epochs is None else str(p.max_epochs)
    lines = [
        f"# Table {paper.key} on the twin: {spec.title}",
        "",
        f"Command: `{p.command}`",
        "",
        f"- commit `{p.commit}`, generated {p.generated_utc}"
        + ("" if p.wall_s is None else f", {p.wall_s:.0f} s wall time"),
        f"- twin: robot `{p.robot}`, unit `{p.serial}` (fleet seed {p.fleet_seed}), twin config "
        f"`{p.twin_config_sha256[:12]}`, scale {p.scale:g} of the paper's volumes",
        f"- training data (Table I × scale): {_minutes_text(p.train_minutes)}",
        f"- test data (Table II × scale): {_minutes_text(p.test_minutes)}",
        f"- seeds {seeds} (max epochs: {epochs}); threshold {p.threshold:g}, grace {p.grace_ms:g} ms, "
        f"CF t_c = {p.cf_ms:g} ms where a line says CF",
        f"- paper (reference/003 Table {paper.key}): {paper.condition}",
        "",
        "Twin cells: mean over seeds, (min–max) across seeds when they differ. FPn/h is per hour of free "
        "motion on both sides (the paper's per-tool counts are over 15 min, its totals over 60 min).",
        "",
    ]
    if spec.question:
        lines += [f"Question: {spec.question}", ""]
    return lines


def _ordered_labels(result: ExperimentResult) -> list[tuple[str, str]]:
    labels = list(dict.fromkeys(v.label for v in result.variants))
    settings = list(dict.fromkeys(v.setting for v in result.variants))
    return [(label, setting) for label in labels for setting in settings
            if any(v.label == label and v.setting == setting for v in result.variants)]


def _variant(result: ExperimentResult, label: str, setting: str) -> VariantResult:
    return next(v for v in result.variants if v.label == label and v.setting == setting)


def _tools(result: ExperimentResult) -> list[float | None]:
    tools = sorted({kg for v in result.variants for kg in v.per_tool})
    return [*tools, TOTAL]


def _detection_table(result: ExperimentResult, spec: ExperimentSpec, paper: PaperTable) -> list[str]:
    setting_col = [spec.setting_name] if spec.setting_name else []
    head = ["Tool", "Method", *setting_col, "DF twin", "DF paper", "DD ms twin", "DD ms paper",
            "FPn/h twin", "FPn/h paper"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for tool in _tools(result):
        for label, setting in _ordered_labels(result):
            v = _variant(result, label, setting)
            ms = _metrics(v, tool)
            row = _paper_row(paper, v, tool)
            cells = [_tool_label(tool), label, *([setting] if spec.setting_name else []),
                     _df_twin(ms), _df_paper(row),
                     _cell(spread([m.dd_mean_ms for m in ms]), _num), _num(row.dd_ms if row else None),
                     _cell(spread([m.fpn_per_hour for m in ms]), _fpn),
                     _fpn(row.fpn_per_hour if row else None)]
            lines.append("| " + " | ".join(cells) + " |")
    return lines


def _sample_table(result: ExperimentResult, paper: PaperTable) -> list[str]:
    head = ["Tool", "Method", "Threshold", "Precision twin", "Precision paper", "Recall twin", "Recall paper",
            "F1 twin", "F1 paper", "ROC-AUC twin", "ROC-AUC paper"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    digits = lambda v: _num(v, 4)  # noqa: E731
    for tool in _tools(result):
        for label, setting in _ordered_labels(result):
            v = _variant(result, label, setting)
            ms = _metrics(v, tool)
            for t in _SAMPLE_THRESHOLDS:
                key = f"{t:g}"
                row = paper.sample_row(label, tool, t) if tool is not None else None
                auc = paper.extra.get(f"roc_auc_{label.lower()}_{tool:g}" if tool is not None else "")
                cells = [_tool_label(tool), label, key,
                         _cell(spread([m.precision.get(key) for m in ms]), digits),
                         digits(row and row.precision),
                         _cell(spread([m.recall.get(key) for m in ms]), digits), digits(row and row.recall),
                         _cell(spread([m.f1.get(key) for m in ms]), digits), digits(row and row.f1),
                         _cell(spread([m.roc_auc for m in ms]), digits), digits(auc)]
                lines.append("| " + " | ".join(cells) + " |")
    return lines


def _order(values: dict[str, float | None]) -> str | None:
    known = {k: v for k, v in values.items() if v is not None}
    if len(known) < 2:
        return None
    ranked = sorted(known.items(), key=lambda kv: kv[1])
    text = ranked[0][0]
    for (_, prev), (name, value) in zip(ranked, ranked[1:], strict=False):
        text += (" = " if abs(value - prev) <= 1e-9 * max(1.0, abs(prev)) else " < ") + name
    return text


def _ordering_line(metric: str, twin: dict[str, float | None], paper: dict[str, float | None]) -> str:
    """Compare the orders of the lines that have a value on both sides (lines beyond the paper drop out)."""
    common = [k for k in twin if twin[k] is not None and paper.get(k) is not None]
    t, p = _order({k: twin[k] for k in common}), _order({k: paper[k] for k in common})
    verdict = "same order" if t and p and t == p else "different order" if t and p else "not comparable"
    return f"- {metric}: twin {t or '—'}; paper {p or '—'} → **{verdict}**"


def _detection_ordering(result: ExperimentResult, paper: PaperTable) -> list[str]:
    lines = ["", "Ordering of the Total rows (lower is better):"]
    settings = list(dict.fromkeys(v.setting for v in result.variants))
    for setting in settings:
        group = [v for v in result.variants if v.setting == setting]
        prefix = f"[{setting}] " if setting else ""
        for metric, twin_of, paper_of in (
            ("FPn/h", lambda v: spread([m.fpn_per_hour for m in v.total]).mean,
             lambda r: r.fpn_per_hour if r else None),
            ("DF", lambda v: spread([m.missed for m in v.total]).mean, lambda r: r.missed if r else None),
            ("DD", lambda v: spread([m.dd_mean_ms for m in v.total]).mean, lambda r: r.dd_ms if r else None),
        ):
            twin = {v.label: twin_of(v) for v in group}
            ref = {v.label: paper_of(_paper_row(paper, v, TOTAL)) for v in group}
            lines.append(_ordering_line(prefix + metric, twin, ref))
    return lines


def _total_value(result: ExperimentResult, paper: PaperTable, line: tuple[str, str],
                 metric: str) -> tuple[float | None, float | None]:
    variant = next((v for v in result.variants if (v.label, v.setting) == line), None)
    row = paper.row(line[0], TOTAL, line[1])
    twin = None if variant is None else spread([getattr(m, metric) for m in variant.total]).mean
    ref = None if row is None else (row.fpn_per_hour if metric == "fpn_per_hour" else row.missed)
    return twin, ref


def _relation(a: float | None, b: float | None) -> str:
    if a is None or b is None:
        return "?"
    return "lower" if a < b else "higher" if a > b else "equal"


def _comparisons(result: ExperimentResult, spec: ExperimentSpec, paper: PaperTable) -> list[str]:
    if not spec.comparisons:
        return []
    lines = ["", "Direct comparisons of Total rows:"]
    for a, b in spec.comparisons:
        for metric, name, fmt in (("fpn_per_hour", "FPn/h", _fpn), ("missed", "DF", _count)):
            ta, pa = _total_value(result, paper, a, metric)
            tb, pb = _total_value(result, paper, b, metric)
            twin, ref = _relation(ta, tb), _relation(pa, pb)
            verdict = "same" if twin == ref and twin != "?" else "differs" if "?" not in (twin, ref) else "—"
            lines.append(f"- {name} of {a[0]} {a[1]} vs {b[0]} {b[1]}: twin {fmt(ta)} vs {fmt(tb)} ({twin}); "
                         f"paper {fmt(pa)} vs {fmt(pb)} ({ref}) → **{verdict}**")
    return lines


def _sample_ordering(result: ExperimentResult, paper: PaperTable) -> list[str]:
    lines = ["", "Ordering by F1, mean over the four test tools (higher is better; listed low to high):"]
    tools = [t for t in _tools(result) if t is not None]
    for t in _SAMPLE_THRESHOLDS:
        key = f"{t:g}"
        twin = {v.label: spread([spread([m.f1.get(key) for m in v.per_tool.get(kg, [])]).mean
                                 for kg in tools]).mean for v in result.variants}
        ref = {}
        for v in result.variants:
            rows = [paper.sample_row(v.label, kg, t) for kg in tools]
            ref[v.label] = spread([r.f1 for r in rows if r is not None]).mean
        lines.append(_ordering_line(f"F1 @ {key}", twin, ref))
    return lines


def render_markdown(result: ExperimentResult, spec: ExperimentSpec, paper: PaperTable) -> str:
    """Return the experiment as Markdown: provenance header, twin-vs-paper table, orderings, notes."""
    lines = _header(result, spec, paper)
    if spec.kind == "sample":
        lines += _sample_table(result, paper) + _sample_ordering(result, paper)
    else:
        lines += _detection_table(result, spec, paper) + _detection_ordering(result, paper)
        lines += _comparisons(result, spec, paper)
    if paper.notes:
        lines += ["", "Notes on the paper's table:"] + [f"- {n}" for n in paper.notes]
    return "\n".join(lines) + "\n"
