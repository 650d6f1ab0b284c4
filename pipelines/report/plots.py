"""The report's figures, drawn with matplotlib (headless: Figure objects, no pyplot) as inline SVG text.

Each function takes report data and returns one `<svg>` element as a string, text kept as text
(`svg.fonttype = none`) and ids salted so two renders of the same data give the same bytes.
Sizes fit the A4 page's text width (about 7 inches).
"""

from __future__ import annotations

import io

import matplotlib
import numpy as np
from matplotlib.figure import Figure

from pipelines.report.model import FalseAlarms, Trace, TryRow
from pipelines.report.verdict import UnitHealth

WIDTH_IN = 7.0
_STYLE = {"svg.fonttype": "none", "svg.hashsalt": "cobot-fleet-unit-report", "font.size": 8.0,
          "axes.spines.top": False, "axes.spines.right": False, "font.family": "sans-serif"}
ALARM, OK, FLEET = "#c0392b", "#1f6f8b", "#9aa5ad"


def _svg(fig: Figure) -> str:
    buf = io.StringIO()
    with matplotlib.rc_context(_STYLE):
        fig.savefig(buf, format="svg", metadata={"Date": None, "Creator": None}, bbox_inches="tight")
    text = buf.getvalue()
    return text[text.index("<svg"):]


def _figure(height_in: float, ncols: int = 1, nrows: int = 1) -> tuple[Figure, np.ndarray]:
    with matplotlib.rc_context(_STYLE):
        fig = Figure(figsize=(WIDTH_IN, height_in), layout="constrained")
        axes = fig.subplots(nrows, ncols, squeeze=False)
    return fig, axes.ravel()


def delay_histogram(delays_ms: list[float], mean_limit_ms: float | None, p95_limit_ms: float | None) -> str:
    """Histogram of detection delays (ms) over detected held-out collisions, with the gate limits."""
    fig, (ax,) = _figure(2.2)
    with matplotlib.rc_context(_STYLE):
        if delays_ms:
            top = max(max(delays_ms), p95_limit_ms or 0) * 1.05 + 1
            ax.hist(delays_ms, bins=np.linspace(0, top, 31), color=OK)
            ax.axvline(float(np.mean(delays_ms)), color="black", lw=1, label=f"mean {np.mean(delays_ms):.1f} ms")
        else:
            ax.text(0.5, 0.5, "no collision was detected", transform=ax.transAxes, ha="center")
        for limit, style, name in ((mean_limit_ms, "--", "mean limit"), (p95_limit_ms, ":", "p95 limit")):
            if limit is not None:
                ax.axvline(limit, color=ALARM, ls=style, lw=1, label=f"{name} {limit:g} ms")
        ax.set(xlabel="detection delay (ms)", ylabel="collisions")
        ax.legend(frameon=False, loc="upper right")
    return _svg(fig)


def probability_traces(traces: list[Trace], threshold: float) -> str:
    """Collision probability around a few held-out collisions: label shaded, alarms marked, threshold dashed."""
    fig, axes = _figure(1.7 * ((len(traces) + 1) // 2), ncols=2, nrows=max(1, (len(traces) + 1) // 2))
    with matplotlib.rc_context(_STYLE):
        for ax, tr in zip(axes, traces, strict=False):
            t = tr.start_offset_ms + np.arange(len(tr.probability)) * 1e3 / tr.rate_hz
            label, alarm = np.asarray(tr.label, bool), np.asarray(tr.alarm, bool)
            ax.fill_between(t, 0, 1, where=label, color=FLEET, alpha=0.35, step="mid", lw=0, label="collision label")
            ax.plot(t, tr.probability, color=OK, lw=1, label="P(collision)")
            ax.plot(t[alarm], np.full(alarm.sum(), 1.04), "|", color=ALARM, ms=4, label="alarm")
            ax.axhline(threshold, color="black", ls="--", lw=0.6)
            state = f"detected after {tr.delay_ms:.0f} ms" if tr.detected else "MISSED"
            ax.set_title(f"{tr.recording}, t = {tr.onset_s:.1f} s: {state}", fontsize=7,
                         color="black" if tr.detected else ALARM)
            ax.set(ylim=(-0.02, 1.08), xlabel="time from onset (ms)")
        for ax in axes[len(traces):]:
            ax.set_axis_off()
        if traces:
            axes[0].legend(frameon=False, fontsize=6, loc="center left")
    return _svg(fig)


def false_alarm_timeline(timeline: FalseAlarms, threshold: float) -> str:
    """Per-second peak probability over the held-out free motion (minutes), false alarms marked."""
    fig, (ax,) = _figure(1.9)
    with matplotlib.rc_context(_STYLE):
        minutes = np.arange(len(timeline.peak_probability_per_s)) / 60.0
        ax.plot(minutes, timeline.peak_probability_per_s, color=OK, lw=0.7, label="peak P(collision) per second")
        ax.axhline(threshold, color="black", ls="--", lw=0.6, label=f"threshold {threshold:g}")
        at = np.asarray(timeline.alarm_at_s) / 60.0
        ax.plot(at, np.full(at.shape, 1.05), "v", color=ALARM, ms=4, label=f"false alarm ({len(at)})")
        for start in timeline.segment_starts_s[1:]:
            ax.axvline(start / 60.0, color=FLEET, lw=0.6)
        ax.set(xlim=(0, max(timeline.duration_s / 60.0, 1e-3)), ylim=(-0.02, 1.12),
               xlabel="held-out free motion (min)", ylabel="P(collision)")
        ax.legend(frameon=False, fontsize=6, loc="lower right", ncols=3)
    return _svg(fig)


def line_search_plot(tries: list[TryRow], fpn_limit: float | None) -> str:
    """Each r_col tried: mean DD (left axis) and the FPn 95 % bound (right axis); the chosen one ringed."""
    fig, (ax,) = _figure(2.0)
    with matplotlib.rc_context(_STYLE):
        tries = sorted(tries, key=lambda t: t.collision_ratio)
        r = np.asarray([t.collision_ratio * 100 for t in tries])
        dd = np.asarray([np.nan if t.dd_mean_ms is None else t.dd_mean_ms for t in tries])
        fpn = np.asarray([np.nan if t.fpn_per_hour_upper95_cf is None else t.fpn_per_hour_upper95_cf for t in tries])
        ax.plot(r, dd, "o-", color=OK, label="mean DD (ms)")
        ax.set(xscale="log", xlabel="collision ratio r_col (%)", ylabel="mean DD (ms)")
        right = ax.twinx()
        right.spines["right"].set_visible(True)
        right.plot(r, fpn, "s--", color=ALARM, label="FPn 95 % bound (/h)")
        if fpn_limit is not None:
            right.axhline(fpn_limit, color=ALARM, lw=0.6, ls=":")
        right.set_ylabel("FPn 95 % bound (/h)")
        chosen = [i for i, t in enumerate(tries) if t.chosen]
        ax.plot(r[chosen], dd[chosen], "o", ms=11, mfc="none", mec="black", label="chosen")
        ax.legend(frameon=False, fontsize=6, loc="upper left")
    return _svg(fig)


def health_plot(health: UnitHealth) -> str:
    """Each joint's Coulomb and viscous friction against the fleet's (box + points); flagged joints in red."""
    fig, axes = _figure(2.3, ncols=2)
    fleet = health.fleet
    with matplotlib.rc_context(_STYLE):
        for ax, field, title in ((axes[0], "coulomb_nm", "Coulomb friction (Nm)"),
                                 (axes[1], "viscous_nm_s_per_rad", "viscous friction (Nm·s/rad)")):
            values = np.asarray(getattr(fleet, field), dtype=float) if fleet is not None else np.empty((0, 6))
            if values.size:
                ax.boxplot([values[:, j] for j in range(values.shape[1])], positions=range(1, values.shape[1] + 1),
                           widths=0.5, showfliers=False, medianprops={"color": "black"})
                for j in range(values.shape[1]):
                    ax.plot(np.full(values.shape[0], j + 1.25), values[:, j], ".", color=FLEET, ms=3)
            for jh in health.joints:
                ax.plot(jh.joint, getattr(jh, field), "D" if jh.flagged else "o", ms=6 if jh.flagged else 4,
                        color=ALARM if jh.flagged else OK)
            ax.set(title=title, xlabel="joint", xticks=range(1, 7))
        axes[0].plot([], [], "o", color=OK, label="this unit")
        axes[0].plot([], [], "D", color=ALARM, label="this unit, flagged")
        axes[0].plot([], [], ".", color=FLEET, label="fleet units")
        axes[0].legend(frameon=False, fontsize=6, loc="upper right")
    return _svg(fig)
