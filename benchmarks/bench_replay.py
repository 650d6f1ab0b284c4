"""Replay scoring throughput: windows scored per second on 1 h of 1 kHz data (3.6 M windows).

End to end, `MNNDetector.score` on an in-memory recording (features, 5-step windows built
joint/feature-major, scaler and BatchNorm folded into the weights, chunks scored by worker threads
with single-threaded torch ops), with 1 and 2 workers; then the parts, and the network alone against
the unfolded naive six-nn.Sequential MNN in eval mode, in this process. Budget (DESIGN §6):
≥ 2 M windows/s (1 h in < 2 s) on 2 cores. Wall-clock times on a shared machine: the load
average is printed.

    .venv/bin/python benchmarks/bench_replay.py [--minutes 60]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch

import pipelines.models.neural as neural
from pipelines.data.recording import SIGNALS, Recording, RecordingHeader
from pipelines.features import MinMaxScaler, input_features, input_features_block, windows_feature_major
from pipelines.models import MNNDetector
from pipelines.models.networks import NaiveMNN

BUDGET = 2_000_000.0
CHUNK = neural.SCORE_CHUNK


def hour(minutes: float, seed: int = 0) -> Recording:
    """A recording of smooth random joint signals at 1 kHz, one segment."""
    n = int(minutes * 60_000)
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 1000.0
    freq = rng.uniform(0.05, 0.5, (len(SIGNALS), 6))
    signals = {s: (np.sin(2 * np.pi * freq[i] * t[:, None]) + 0.01 * rng.standard_normal((n, 6)))
               .astype(np.float32) for i, s in enumerate(SIGNALS)}
    seg = np.zeros(n, dtype=bool)
    seg[0] = True
    header = RecordingHeader(serial="BENCH", robot_model="ur5", urdf_sha256="0" * 64, tool_mass_kg=0.0,
                             rate_hz=1000.0, scenario="free_motion", source="sim", observer_gain=(20.0,) * 6)
    return Recording(header, t, signals, np.zeros(n, dtype=bool), seg)


def detector(rec: Recording) -> MNNDetector:
    """An MNN detector with a fitted scaler and non-trivial BatchNorm statistics."""
    det = MNNDetector("ver4", seed=0)
    det.scaler = MinMaxScaler.fit("ver4", input_features(rec.slice(0, 60_000), "ver4"))
    with torch.no_grad():
        det.network.train()
        det.network(torch.rand(8192, 6, 20, generator=torch.Generator().manual_seed(1)) * 2 - 1)
    return det


def best_of(fn, repeats: int = 3) -> float:
    """Return the best wall time in seconds of `repeats` calls."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def network_rates(det: MNNDetector, rec: Recording) -> tuple[float, float, float]:
    """Return (windows built /s, folded batched MNN /s, naive eval MNN /s), single-threaded."""
    n = min(len(rec), 40 * CHUNK)
    starts = range(40, n - CHUNK, CHUNK)
    build = best_of(lambda: [windows_feature_major(input_features_block(rec, "ver4", a - 40, a + CHUNK), 10)
                             for a in starts])
    windows = [torch.from_numpy(windows_feature_major(input_features_block(rec, "ver4", a - 40, a + CHUNK),
                                                      10)) for a in starts]
    batch_major = [w.permute(2, 0, 1).contiguous() for w in windows]
    affine = neural._tiled_affine(det.scaler)
    naive = NaiveMNN(4).copy_from(det.network).eval()
    det.network.eval()
    with torch.inference_mode():
        folded = best_of(lambda: [det.network.forward_feature_major(w, affine) for w in windows])
        plain = best_of(lambda: [naive(x) for x in batch_major])
    count = len(windows) * CHUNK
    return count / build, count / folded, count / plain


def main() -> None:
    """Print end-to-end replay windows/s with 1 and 2 workers, the parts, and folded vs naive."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--minutes", type=float, default=60.0)
    args = parser.parse_args()
    rec = hour(args.minutes)
    det = detector(rec)
    print(f"replay of {args.minutes:g} min at 1 kHz ({len(rec):,} windows), MNN Ver4, chunks of {CHUNK}, "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    for workers in (1, 2):
        neural.SCORE_WORKERS = workers
        seconds = best_of(lambda: det.score(rec), repeats=2)
        print(f"  score(), {workers} worker(s): {seconds:.2f} s, {len(rec) / seconds:,.0f} windows/s "
              f"({len(rec) / seconds / BUDGET:.2f}x the budget)")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        build, folded, plain = network_rates(det, rec)
    finally:
        torch.set_num_threads(threads)
    print(f"  parts, 1 thread: features + windows {build:,.0f}/s; network folded {folded:,.0f}/s vs naive "
          f"six-Sequential eval {plain:,.0f}/s ({folded / plain:.1f}x)")
    print(f"budget: >= {BUDGET:,.0f} windows/s on 2 cores (1 h in < {3.6e6 / BUDGET:.1f} s)")


if __name__ == "__main__":
    main()
