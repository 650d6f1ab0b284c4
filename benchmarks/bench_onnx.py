"""ONNX artifact latency and throughput with onnxruntime (DESIGN §6: single call p50 ≤ 10 µs).

Exports an MNN detector (Ver4, scaler inside the graph) as the model artifact, then measures in this
process: single-window latency p50/p99 of onnxruntime (1 thread) next to the same network called
from torch, and batch scoring windows/s of the artifact vs torch. Wall-clock on a shared machine:
the load average is printed; compare ratios measured in the same run.

    .venv/bin/python benchmarks/bench_onnx.py [--calls 20000]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from bench_replay import detector, hour

from pipelines.export import INPUT_NAME, OUTPUT_NAME, ScoringGraph, export_detector, load_onnx_detector, scaling_affine
from pipelines.features import input_features, windows_at
from pipelines.features.windows import training_window_ends

BUDGET_P50_US = 10.0


def latencies(call, windows: np.ndarray, calls: int) -> np.ndarray:
    """Time `calls` single-window calls (after a warm-up), return µs per call."""
    for w in windows[:500]:
        call(w[None])
    out = np.empty(calls)
    for i in range(calls):
        w = windows[i % len(windows)][None]
        t0 = time.perf_counter()
        call(w)
        out[i] = (time.perf_counter() - t0) * 1e6
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=20000)
    args = parser.parse_args()
    torch.set_num_threads(1)
    rec = hour(10)
    det = detector(rec)
    raw = windows_at(input_features(rec, "ver4"), training_window_ends(rec.segment_start, 10), 10)
    with tempfile.TemporaryDirectory() as tmp:
        path = export_detector(det, Path(tmp) / "model.onnx", [rec.slice(0, 120_000)], model_version="bench",
                               threshold=0.99, cf_ms=3, training_data_sha256=["bench"])
        artifact = load_onnx_detector(path)
        size = os.path.getsize(path)
    session = artifact.session
    graph = ScoringGraph(det.network.eval(), *scaling_affine(det)).eval()

    def onnx_call(w: np.ndarray) -> None:
        session.run([OUTPUT_NAME], {INPUT_NAME: w})

    def torch_call(w: np.ndarray) -> None:
        with torch.inference_mode():
            graph(torch.from_numpy(w))

    print(f"ONNX artifact: {size} bytes, MNN Ver4, load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    o = latencies(onnx_call, raw, args.calls)
    t = latencies(torch_call, raw, args.calls // 4)
    print(f"single window   onnxruntime p50 {np.median(o):6.1f} µs  p99 {np.percentile(o, 99):6.1f} µs   "
          f"(budget p50 ≤ {BUDGET_P50_US:g} µs: {'met' if np.median(o) <= BUDGET_P50_US else 'NOT met'})")
    print(f"                torch       p50 {np.median(t):6.1f} µs  p99 {np.percentile(t, 99):6.1f} µs   "
          f"ratio torch/onnx p50 {np.median(t) / np.median(o):.1f}x")
    batch = np.ascontiguousarray(np.resize(raw, (262_144, *raw.shape[1:])))
    t0 = time.perf_counter()
    artifact.score_windows(batch, batch=65536)
    onnx_rate = len(batch) / (time.perf_counter() - t0)
    t0 = time.perf_counter()
    with torch.inference_mode():
        for start in range(0, len(batch), 65536):
            graph(torch.from_numpy(batch[start:start + 65536]))
    torch_rate = len(batch) / (time.perf_counter() - t0)
    print(f"batch scoring   onnxruntime {onnx_rate / 1e6:5.2f} M windows/s   torch {torch_rate / 1e6:5.2f} M windows/s"
          f"   ratio {onnx_rate / torch_rate:.2f}x   (1 thread each)")


if __name__ == "__main__":
    main()
