"""ONNX artifact latency and throughput with onnxruntime (DESIGN §6: single call p50 ≤ 10 µs).

Exports an MNN detector (Ver4, scaler inside the graph) as the model artifact twice: the shipped
folded Gemm graph (`export_graph` = folded-gemm) and, as the side-by-side reference, the generic
torch.onnx dynamo graph of the same `ScoringGraph` (what artifacts were before). Prints node counts
(in the file, and after onnxruntime's own fusions), parity against torch, then in this process:
single-window (batch 1, 1 thread) latency p50/p99 of
- `session.run([output], {"window": w})`, the plain call (old-style; both graphs),
- `WindowScorer` (IO binding: buffers bound once, copy the window in, run), what a unit's tick calls,
- the torch `ScoringGraph` itself,
measured in interleaved rounds so machine load hits them alike; and batch scoring windows/s of the
artifact vs torch. Wall-clock on a shared machine: the load average is printed; compare ratios
measured in the same run.

    .venv/bin/python benchmarks/bench_onnx.py [--calls 20000]
"""

from __future__ import annotations

import argparse
import collections
import os
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import torch
from bench_replay import detector, hour

from pipelines.export import (
    FOLDED_GRAPH,
    INPUT_NAME,
    OUTPUT_NAME,
    TORCH_GRAPH,
    ScoringGraph,
    export_detector,
    load_onnx_detector,
    scaling_affine,
    session_options,
)
from pipelines.features import input_features, windows_at
from pipelines.features.windows import training_window_ends

BUDGET_P50_US = 10.0


def interleaved_latencies(calls: dict[str, Callable[[np.ndarray], object]], windows: np.ndarray,
                          counts: dict[str, int], rounds: int = 4) -> dict[str, np.ndarray]:
    """Time single-window calls (after a warm-up) in `rounds` interleaved rounds; return µs per call."""
    for call in calls.values():
        for w in windows[:500]:
            call(w[None])
    out: dict[str, list[float]] = {name: [] for name in calls}
    for _ in range(rounds):
        for name, call in calls.items():
            times = out[name]
            for i in range(counts[name] // rounds):
                w = windows[i % len(windows)][None]
                t0 = time.perf_counter()
                call(w)
                times.append((time.perf_counter() - t0) * 1e6)
    return {name: np.asarray(times) for name, times in out.items()}


def node_counts(path: Path) -> tuple[int, int, str]:
    """Return (nodes in the file, nodes after onnxruntime's optimizations, optimized op histogram)."""
    with tempfile.TemporaryDirectory() as tmp:
        options = session_options()
        options.optimized_model_filepath = str(Path(tmp) / "optimized.onnx")
        ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        optimized = onnx.load(options.optimized_model_filepath)
    ops = collections.Counter(n.op_type for n in optimized.graph.node)
    return len(onnx.load(str(path)).graph.node), len(optimized.graph.node), ", ".join(f"{k} {v}" for k, v in
                                                                                     ops.most_common())


def export_both(det, rec, tmp: Path) -> dict[str, Path]:
    """Export the detector with each builder; return the artifact paths by builder."""
    return {builder: export_detector(det, tmp / f"{builder}.onnx", [rec.slice(0, 120_000)], model_version="bench",
                                     threshold=0.99, cf_ms=3, training_data_sha256=["bench"], builder=builder)
            for builder in (FOLDED_GRAPH, TORCH_GRAPH)}


def line(label: str, us: np.ndarray, budget: bool = False) -> str:
    """One latency line: p50/p99 in µs, and the budget verdict when asked."""
    p50 = np.median(us)
    met = "met" if p50 <= BUDGET_P50_US else "NOT met"
    verdict = f"   (budget p50 ≤ {BUDGET_P50_US:g} µs: {met})" if budget else ""
    return f"  {label:<44} p50 {p50:6.1f} µs  p99 {np.percentile(us, 99):6.1f} µs{verdict}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=20000)
    args = parser.parse_args()
    torch.set_num_threads(1)
    rec = hour(10)
    det = detector(rec)
    raw = windows_at(input_features(rec, "ver4"), training_window_ends(rec.segment_start, 10), 10)
    graph = ScoringGraph(det.network.eval(), *scaling_affine(det)).eval()
    with tempfile.TemporaryDirectory() as tmp:
        paths = export_both(det, rec, Path(tmp))
        artifacts = {b: load_onnx_detector(p) for b, p in paths.items()}
        sizes = {b: os.path.getsize(p) for b, p in paths.items()}
        nodes = {b: node_counts(p) for b, p in paths.items()}
    print(f"MNN Ver4, load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs, onnxruntime {ort.__version__}")
    with torch.inference_mode():
        expected = graph(torch.from_numpy(raw[:20_000])).numpy()
    for builder, artifact in artifacts.items():
        file_nodes, fused_nodes, ops = nodes[builder]
        parity = np.max(np.abs(artifact.score_windows(raw[:20_000]) - expected))
        print(f"ONNX {builder:<12} {sizes[builder]:6d} bytes, {file_nodes:2d} nodes in the file, "
              f"{fused_nodes:2d} after onnxruntime fusion ({ops}); max |p_onnx - p_torch| {parity:.1e} "
              "on 20000 windows")
    folded, dynamo = (artifacts[b].session for b in (FOLDED_GRAPH, TORCH_GRAPH))
    scorer = artifacts[FOLDED_GRAPH].window_scorer()
    names = [OUTPUT_NAME]

    def torch_call(w: np.ndarray) -> None:
        with torch.inference_mode():
            graph(torch.from_numpy(w))

    calls = {"folded": lambda w: folded.run(names, {INPUT_NAME: w}), "scorer": lambda w: scorer(w[0]),
             "dynamo": lambda w: dynamo.run(names, {INPUT_NAME: w}), "torch": torch_call}
    counts = {"folded": args.calls, "scorer": args.calls, "dynamo": args.calls, "torch": args.calls // 4}
    us = interleaved_latencies(calls, raw, counts)
    print("single window (batch 1, 1 thread), interleaved rounds:")
    print(line(f"{FOLDED_GRAPH}  session.run (old-style call)", us["folded"], budget=True))
    print(line(f"{FOLDED_GRAPH}  WindowScorer (IO binding)", us["scorer"], budget=True))
    print(line(f"{TORCH_GRAPH} session.run (previous artifact)", us["dynamo"]))
    print(line("torch ScoringGraph", us["torch"]))
    p50 = {k: np.median(v) for k, v in us.items()}
    print(f"  ratios p50: {TORCH_GRAPH}/{FOLDED_GRAPH} (session.run) {p50['dynamo'] / p50['folded']:.2f}x, "
          f"session.run/WindowScorer {p50['folded'] / p50['scorer']:.2f}x, torch/{FOLDED_GRAPH} "
          f"{p50['torch'] / p50['folded']:.1f}x")
    batch = np.ascontiguousarray(np.resize(raw, (262_144, *raw.shape[1:])))
    t0 = time.perf_counter()
    artifacts[FOLDED_GRAPH].score_windows(batch, batch=65536)
    onnx_rate = len(batch) / (time.perf_counter() - t0)
    t0 = time.perf_counter()
    with torch.inference_mode():
        for start in range(0, len(batch), 65536):
            graph(torch.from_numpy(batch[start:start + 65536]))
    torch_rate = len(batch) / (time.perf_counter() - t0)
    print(f"batch scoring   onnxruntime {onnx_rate / 1e6:5.2f} M windows/s   torch {torch_rate / 1e6:5.2f} M windows/s"
          f"   ratio {onnx_rate / torch_rate:.2f}x   (1 thread each, {FOLDED_GRAPH})")
    print(f"load average at the end {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
