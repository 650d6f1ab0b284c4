"""A literal, sample-by-sample Python implementation of the evaluation contract.

It exists only as an oracle: the tests check the vectorized metrics against it on random
traces, and benchmarks/bench_evaluate.py measures the speed-up over it. Never use it on data.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any


def reference_alarms(p: Sequence[float], seg: Sequence[bool], threshold: float, cf: int) -> list[bool]:
    out, count = [], 0
    for i, value in enumerate(p):
        if seg[i]:
            count = 0
        count = count + 1 if value > threshold else 0
        out.append(count >= cf)
    return out


def _runs(mask: Sequence[bool], seg: Sequence[bool]) -> list[tuple[int, int]]:
    runs, start, n = [], 0, len(mask)
    for i in range(n):
        if mask[i] and (i == 0 or seg[i] or not mask[i - 1]):
            start = i
        if mask[i] and (i == n - 1 or seg[i + 1] or not mask[i + 1]):
            runs.append((start, i + 1))
    return runs


def _segment_of(seg: Sequence[bool]) -> tuple[list[int], list[int]]:
    lo, first = [], 0
    for i, s in enumerate(seg):
        first = i if s else first
        lo.append(first)
    hi, last = [0] * len(seg), len(seg)
    for i in range(len(seg) - 1, -1, -1):
        hi[i] = last
        last = i if seg[i] else last
    return lo, hi


def _mid_rank_auc(p: Sequence[float], y: Sequence[bool]) -> float | None:
    order = sorted(range(len(p)), key=lambda i: p[i])
    n_pos = sum(1 for v in y if v)
    n_neg = len(y) - n_pos
    if n_pos == 0 or n_neg == 0:
        return None
    rank_sum, i = 0.0, 0
    while i < len(order):
        j = i
        while j + 1 < len(order) and p[order[j + 1]] == p[order[i]]:
            j += 1
        mid_rank = (i + j) / 2 + 1
        rank_sum += mid_rank * sum(1 for k in order[i:j + 1] if y[k])
        i = j + 1
    return (rank_sum - n_pos * (n_pos + 1) / 2) / (n_pos * n_neg)


def _average_precision(p: Sequence[float], y: Sequence[bool]) -> float | None:
    n_pos = sum(1 for v in y if v)
    if n_pos == 0:
        return None
    order = sorted(range(len(p)), key=lambda i: -p[i])
    ap, tp, fp, i = 0.0, 0, 0, 0
    while i < len(order):
        j, new_tp = i, 0
        while j < len(order) and p[order[j]] == p[order[i]]:
            new_tp += 1 if y[order[j]] else 0
            fp += 0 if y[order[j]] else 1
            j += 1
        tp += new_tp
        ap += new_tp / n_pos * tp / (tp + fp)
        i = j
    return ap


def reference_metrics(p: Sequence[float], label: Sequence[bool], seg: Sequence[bool], threshold: float,
                      cf: int, grace: int, tol: int, sample_thresholds: Sequence[float] = (0.5, 0.99),
                      with_auc: bool = True) -> dict[str, Any]:
    """Return the contract's quantities computed one sample at a time (counts in samples)."""
    seg = [bool(s) or i == 0 for i, s in enumerate(seg)]
    alarm_starts = [a for a, _ in _runs(reference_alarms(p, seg, threshold, cf), seg)]
    events = _runs(label, seg)
    lo_of, hi_of = _segment_of(seg)
    windows = [(max(o - tol, lo_of[o]), min(e + grace, hi_of[o])) for o, e in events]
    in_window = [False] * len(p)
    for lo, hi in windows:
        for i in range(lo, hi):
            in_window[i] = True
    delays = []
    for (onset, _), (lo, hi) in zip(events, windows, strict=True):
        first = next((a for a in alarm_starts if lo <= a < hi), None)
        if first is not None:
            delays.append(max(first - onset, 0))
    confusion = {}
    for t in sample_thresholds:
        tp = sum(1 for v, y in zip(p, label, strict=True) if v > t and y)
        fp = sum(1 for v, y in zip(p, label, strict=True) if v > t and not y)
        fn = sum(1 for v, y in zip(p, label, strict=True) if not v > t and y)
        confusion[t] = (tp, fp, fn, len(p) - tp - fp - fn)
    return {
        "events": len(events), "detected": len(delays), "missed": len(events) - len(delays),
        "delays_samples": delays, "false_positives": sum(1 for a in alarm_starts if not in_window[a]),
        "free_samples": in_window.count(False), "confusion": confusion,
        "roc_auc": _mid_rank_auc(p, label) if with_auc else None,
        "pr_auc": _average_precision(p, label) if with_auc else None,
    }
