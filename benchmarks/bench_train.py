"""MNN training throughput: the batched MNN against six nn.Sequential in a Python loop.

Both train on the same in-memory Ver4 windows in this process (random batches by index_select,
forward, cross-entropy, backward, fused Adam step), reported in samples/s with their ratio, for
several batch sizes and torch thread counts; then the batched MNN through the Lightning loop of
pipelines.train (its per-step overhead) at the `fast` preset's batch and at 4096.
Goal (DESIGN §6): the batched MNN ≥ 3x the naive one measured in the same process. For scale: the
paper's MNN ≈ 24 k samples/s, the authors' TensorFlow code ≈ 47 k/s on a 2-core machine.
Wall-clock times on a shared machine: the load average and a dense-matmul reference rate are printed.

    .venv/bin/python benchmarks/bench_train.py [--windows 400000] [--threads 1 2] [--batch 512 1000 4096 8192]
"""

from __future__ import annotations

import argparse
import os
import time

import lightning.pytorch as pl
import torch
import torch.nn.functional as F

from pipelines.models.networks import NaiveMNN, build_network
from pipelines.train import ClassifierModule, TensorBatches, WindowSet, resolve_config, training_context

GOAL_RATIO = 3.0
PAPER_MNN, PAPER_TF = 24_000.0, 47_000.0


def dataset(windows: int, seed: int = 0) -> WindowSet:
    """Random Ver4-shaped windows in [−1, 1] with 5 % collision labels."""
    gen = torch.Generator().manual_seed(seed)
    x = torch.rand(windows, 6, 20, generator=gen) * 2 - 1
    y = (torch.rand(windows, generator=gen) < 0.05).long()
    return WindowSet(x, y)


def dense_gmacs(seconds: float = 2.0, size: int = 256) -> float:
    """Return the machine's float32 GMAC/s on one thread for a cache-resident size × size matmul.

    A reference for the VM's speed at the moment of the run: training figures move with it.
    """
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    a, b = torch.rand(size, size), torch.rand(size, size)
    done, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        for _ in range(20):
            torch.mm(a, b)
        done += 20
    rate = done * size**3 / (time.perf_counter() - t0) / 1e9
    torch.set_num_threads(threads)
    return rate


def train_rate(network: torch.nn.Module, data: WindowSet, batch: int, epochs: int = 3) -> float:
    """Return the best epoch's samples/s of a plain Adam training loop over `data`."""
    optimizer = torch.optim.Adam(network.parameters(), lr=1e-3, fused=True)
    best = 0.0
    for epoch in range(epochs):
        batches = TensorBatches(data, batch, shuffle=True, seed=epoch)
        t0 = time.perf_counter()
        seen = 0
        for x, y in batches:
            loss = F.cross_entropy(network(x), y)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            seen += len(y)
        best = max(best, seen / (time.perf_counter() - t0))
    return best


def lightning_rate(data: WindowSet, batch: int, threads: int, epochs: int = 3) -> float:
    """Return samples/s of the batched MNN trained through ClassifierModule and a quiet Trainer."""
    config = resolve_config(batch_size=batch, max_epochs=epochs, num_threads=threads)
    steps = len(data) // batch
    module = ClassifierModule(build_network("mnn", 4), config, steps)
    with training_context(config):
        trainer = pl.Trainer(accelerator="cpu", max_epochs=epochs, logger=False, enable_checkpointing=False,
                             enable_progress_bar=False, enable_model_summary=False, limit_val_batches=0)
        t0 = time.perf_counter()
        trainer.fit(module, train_dataloaders=TensorBatches(data, batch, shuffle=True))
        return epochs * steps * batch / (time.perf_counter() - t0)


def main() -> None:
    """Print batched vs naive MNN training throughput and the Lightning loop's."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--windows", type=int, default=400_000)
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--batch", type=int, nargs="+", default=[512, 1000, 4096, 8192])
    args = parser.parse_args()
    data = dataset(args.windows)
    print(f"MNN training, Ver4 (5 855 parameters), {args.windows} windows, float32, torch {torch.__version__}, "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    print(f"machine reference: 256 x 256 float32 matmul at {dense_gmacs():.1f} GMAC/s on 1 thread")
    print(f"{'threads':>7} {'batch':>6} {'batched /s':>12} {'naive /s':>10} {'vs naive':>8} {'vs TF 47k':>9}")
    for threads in args.threads:
        torch.set_num_threads(threads)
        for batch in args.batch:
            fast = train_rate(build_network("mnn", 4), data, batch)
            naive = train_rate(NaiveMNN(4), data, batch)
            print(f"{threads:>7} {batch:>6} {fast:>12,.0f} {naive:>10,.0f} {fast / naive:>7.1f}x "
                  f"{fast / PAPER_TF:>8.1f}x")
    preset = resolve_config().batch_size
    for threads in args.threads:
        for batch in sorted({preset, 4096}):
            rate = lightning_rate(data, batch, threads)
            print(f"Lightning loop (pipelines.train), batch {batch}{' (the fast preset)' * (batch == preset)}, "
                  f"{threads} thread(s): {rate:,.0f} samples/s")
    print(f"goal: batched >= {GOAL_RATIO:.0f}x naive in the same run; for scale: the paper's MNN "
          f"~{PAPER_MNN:,.0f}/s, the authors' TensorFlow ~{PAPER_TF:,.0f}/s")


if __name__ == "__main__":
    main()
