"""The MNN's training batches read in place (`WindowRows`) against gathered into a batch tensor first.

Three A/Bs in this process, on the same random Ver4-shaped windows, 2 threads by default:

- the gather alone: `index_select` of a random batch into a fresh tensor against into a reused
  buffer (what TensorBatches does), alternating; medians.
- the forward: `index_select` of a random batch into a reused buffer, then the chain kernel's
  forward on it, against the forward reading the same rows where they lie (alternating step by
  step; medians; the backward runs after each, untimed). Also checks that both give the same bits.
- the training loop (TensorBatches → forward → cross-entropy → backward → fused Adam), alternating
  epoch by epoch between batches of rows and gathered batches; median epoch rates.

Wall-clock times on a shared machine: the load average is printed; compare ratios, not rates.

    .venv/bin/python benchmarks/bench_gather.py [--windows 400000] [--batch 2048 4096 8192] [--threads 2]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import torch
import torch.nn.functional as F
from bench_train import dataset

from pipelines.models import native
from pipelines.models.nn import MNN, WindowRows, build_network
from pipelines.train import TensorBatches, WindowSet


def gather_times(data: WindowSet, batch: int, steps: int) -> tuple[float, float]:
    """Return the median ms of gathering a random batch into a fresh tensor and into a reused one."""
    source, buffer = data.windows, torch.empty(batch, *data.windows.shape[1:])
    times: dict[str, list[float]] = {"fresh": [], "reused": []}
    for step in range(steps):
        order = torch.randperm(len(source))
        for slot, mode in enumerate(("fresh", "reused") if step % 2 else ("reused", "fresh")):
            rows = order[slot * batch:(slot + 1) * batch]
            t0 = time.perf_counter()
            batch_windows = source.index_select(0, rows) if mode == "fresh" else torch.index_select(
                source, 0, rows, out=buffer)
            times[mode].append(time.perf_counter() - t0)
            del batch_windows
    return 1e3 * statistics.median(times["fresh"]), 1e3 * statistics.median(times["reused"])


def forward_times(data: WindowSet, batch: int, steps: int) -> tuple[float, float, bool]:
    """Return the median forward ms with the gather and reading rows in place, and whether the
    logits and gradients of both were the same bits on one batch."""
    library, network = native.kernels(), build_network("mnn", 4)
    workspace = native.ChainWorkspace()
    plan = workspace.plan(library, network.chain_modules())
    source, buffer = data.windows, torch.empty(batch, *data.windows.shape[1:])
    grad = torch.randn(batch, 2) / batch
    times: dict[str, list[float]] = {"gathered": [], "rows": []}
    for step in range(steps):
        order = torch.randperm(len(source))
        for slot, mode in enumerate(("gathered", "rows") if step % 2 else ("rows", "gathered")):
            rows = order[slot * batch:(slot + 1) * batch].contiguous()
            t0 = time.perf_counter()
            if mode == "gathered":
                _, chain = native.chain_forward(library, workspace, plan, torch.index_select(source, 0, rows,
                                                                                              out=buffer))
            else:
                _, chain = native.chain_forward(library, workspace, plan, source, rows)
            times[mode].append(time.perf_counter() - t0)
            native.chain_backward(chain, grad)
            del chain  # hands the workspace's buffers back for the next forward
    rows = torch.randperm(len(source))[:batch].contiguous()
    results = []
    for windows, index in ((source[rows], None), (source, rows)):
        logits, chain = native.chain_forward(library, workspace, plan, windows, index)
        results.append([logits, *native.chain_backward(chain, grad)])
        del chain
    same = all(torch.equal(a, b) for a, b in zip(*results, strict=True))
    return 1e3 * statistics.median(times["gathered"]), 1e3 * statistics.median(times["rows"]), same


def loop_rates(data: WindowSet, batch: int, epochs: int) -> tuple[float, float]:
    """Return the median epoch samples/s of a plain Adam loop on gathered batches and on rows."""
    network = build_network("mnn", 4)
    optimizer = torch.optim.Adam(network.parameters(), lr=1e-3, fused=True)
    rates: dict[bool, list[float]] = {False: [], True: []}
    for epoch in range(2 + 2 * epochs):  # the first two warm up
        rows = bool(epoch % 2)
        t0, seen = time.perf_counter(), 0
        for x, y in TensorBatches(data, batch, shuffle=True, seed=epoch, rows=rows):
            assert isinstance(x, WindowRows) == rows
            loss = F.cross_entropy(network(x), y)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            seen += len(y)
        if epoch >= 2:
            rates[rows].append(seen / (time.perf_counter() - t0))
    return statistics.median(rates[False]), statistics.median(rates[True])


def main() -> None:
    """Print the three A/Bs for each batch size."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--windows", type=int, default=400_000)
    parser.add_argument("--batch", type=int, nargs="+", default=[2048, 4096, 8192])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--steps", type=int, default=40, help="forward A/B steps per mode")
    parser.add_argument("--epochs", type=int, default=5, help="training-loop epochs per mode")
    args = parser.parse_args()
    if native.kernels() is None or not MNN.takes_window_rows:
        raise SystemExit("the chain kernel is unavailable: nothing to compare")
    torch.set_num_threads(args.threads)
    data = dataset(args.windows)
    print(f"batch gather A/B, Ver4, {args.windows} windows, {args.threads} thread(s), "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    for batch in args.batch:
        fresh, reused = gather_times(data, batch, args.steps)
        gathered, rows, same = forward_times(data, batch, args.steps)
        loop_gathered, loop_rows = loop_rates(data, batch, args.epochs)
        print(f"batch {batch:>5}: gather into a fresh tensor {fresh:.3f} ms, into a reused one {reused:.3f} ms | "
              f"forward gathered {gathered:.3f} ms, rows in place {rows:.3f} ms (saves {gathered - rows:.3f} ms, "
              f"same bits: {same}) | training loop gathered {loop_gathered:,.0f}/s, rows {loop_rows:,.0f}/s "
              f"({loop_rows / loop_gathered:.2f}x)")


if __name__ == "__main__":
    main()
