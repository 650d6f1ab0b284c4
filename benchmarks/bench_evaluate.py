"""Evaluation-contract throughput: samples (scored windows) per second on 1 h at 1 kHz.

Prints the vectorized metrics (DD/DF/FPn, CF, per-sample quality, ROC/PR-AUC) on 3.6 M samples
against the literal per-sample Python oracle on a slice, both measured in this process, as a
ratio, and the share of the replay budget (>= 2 M windows/s, DESIGN §6) the metrics take.
"""

from __future__ import annotations

import time

import numpy as np

from pipelines.evaluate import alarms_from_probability, evaluate_detection, event_outcome, ranking_aucs
from pipelines.evaluate._reference import reference_metrics
from pipelines.evaluate.events import segment_start_mask

RATE_HZ = 1000
HOUR = 3600 * RATE_HZ
SLICE = 60 * RATE_HZ
REPLAY_BUDGET = 2_000_000.0  # windows/s for the full replay (scoring + metrics)


def synthetic_hour(seed: int = 7) -> tuple[np.ndarray, np.ndarray]:
    """Return (probability float32, label bool) for 1 h: 720 collisions, short false-alarm bursts."""
    rng = np.random.default_rng(seed)
    onsets = np.sort(rng.choice(np.arange(0, HOUR - 3000, 5000), size=720, replace=False))
    onsets += rng.integers(0, 2000, size=onsets.shape[0])
    lengths = rng.integers(10, 2000, size=onsets.shape[0])
    delays = rng.integers(3, np.minimum(lengths, 40))
    label = np.zeros(HOUR, dtype=bool)
    p = rng.beta(0.3, 30.0, size=HOUR).astype(np.float32)
    for start in rng.integers(0, HOUR - 10, size=200):  # false-alarm bursts of 1-8 ms
        p[start:start + rng.integers(1, 9)] = 0.995
    for onset, length, delay in zip(onsets, lengths, delays, strict=True):
        label[onset:onset + length] = True
        p[onset + delay:onset + length] = rng.uniform(0.985, 1.0, size=length - delay)
    return p, label


def best_of(fn, repeats: int = 5) -> float:
    """Return the best wall time in seconds of ``repeats`` calls."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    """Print vectorized vs oracle throughput and the parts of the vectorized cost."""
    p, label = synthetic_hour()
    seg = segment_start_mask(None, HOUR)
    kw = {"threshold": 0.99, "cf_ms": 3, "grace_ms": 50}
    full = best_of(lambda: evaluate_detection(p, label, **kw))
    alarms = alarms_from_probability(p, cf_ms=3)
    parts = {
        "alarms (threshold + CF)": best_of(lambda: alarms_from_probability(p, cf_ms=3)),
        "events, DF, DD, FPn": best_of(lambda: event_outcome(alarms, label, seg, 50, 0)),
        "ROC-AUC + PR-AUC": best_of(lambda: ranking_aucs(p, label)),
    }
    ps, ys = p[:SLICE], label[:SLICE]
    t0 = time.perf_counter()
    ref = reference_metrics(ps.tolist(), ys.tolist(), [False] * SLICE, float(np.float32(0.99)), 3, 50, 0)
    naive = time.perf_counter() - t0
    ours = evaluate_detection(ps, ys, **kw)
    assert (ours.events, ours.missed, ours.false_positives) == (ref["events"], ref["missed"],
                                                                 ref["false_positives"])
    report = evaluate_detection(p, label, **kw)
    fast_rate, naive_rate = HOUR / full, SLICE / naive
    print(f"1 h at 1 kHz: {HOUR} samples, {report.events} events, DF {report.missed}, "
          f"DD mean {report.detection_delay_ms.mean:.1f} ms, FPn {report.false_positives} "
          f"({report.fpn_per_hour:.1f}/h), ROC-AUC {report.roc_auc:.4f}")
    print(f"vectorized evaluate_detection : {full * 1e3:8.1f} ms  = {fast_rate / 1e6:8.2f} M samples/s")
    for name, seconds in parts.items():
        print(f"  {name:28s}: {seconds * 1e3:8.1f} ms")
    print(f"per-sample Python oracle      : {naive * 1e3:8.1f} ms on {SLICE} samples "
          f"= {naive_rate / 1e6:8.3f} M samples/s")
    print(f"speed-up vectorized / oracle  : {fast_rate / naive_rate:8.0f}x")
    print(f"metrics vs replay budget      : {fast_rate / REPLAY_BUDGET:8.1f}x the 2 M windows/s budget "
          f"(metrics take {100 * REPLAY_BUDGET / fast_rate:.1f} % of the 1.8 s replay allowance)")


if __name__ == "__main__":
    main()
