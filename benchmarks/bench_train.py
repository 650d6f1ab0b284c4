"""MNN training throughput: the batched MNN vs six nn.Sequential in a loop.

All train on the same in-memory Ver4 windows in this process (random batches by index_select, forward,
cross-entropy, backward, fused Adam step) and are reported in samples/s with their ratios, for several
batch sizes and torch thread counts: the two chain kernel calls alone on one fixed batch (the
ceiling: no gather, autograd, loss or Adam), the batched MNN as it trains (the whole network in one
C kernel call per direction, chain.c), the same network one layer call at a time (BatchNorm and dL/dW in the
C kernels of batchnorm.c, the products in torch.bmm), on its torch BatchNorm path, and the naive one;
then the batched MNN through the Lightning loop of pipelines.train (its per-step overhead), at the
`fast` preset's batch (512, what every committed model trains with) and at 4096. At 512 a step is
bound by per-op dispatch, not by arithmetic.
Budget (DESIGN §6): ≥ 1 M samples/s on 2 cores for the batched MNN. For scale (issue 3): the
authors' TensorFlow MNN ≈ 47 k/s on this kind of machine, a naive PyTorch one ≈ 210 k/s.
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

from pipelines.models import native
from pipelines.models.nn import NaiveMNN, build_network
from pipelines.train import ClassifierModule, TensorBatches, WindowSet, resolve_config, training_context

BUDGET = 1_000_000.0
PAPER_TF, PAPER_NAIVE = 47_000.0, 210_000.0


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
        batches = TensorBatches(data, batch, shuffle=True, seed=epoch,
                                rows=getattr(network, "takes_window_rows", False))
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


def kernel_rate(batch: int, rounds: int = 3, steps: int = 10) -> float:
    """Return the best round's samples/s of the two chain kernel calls alone, as a training step makes
    them (`native.chain_forward` and `chain_backward` with their Python side) on one fixed batch: no
    batch gather, autograd, loss or Adam. The ceiling of the "batched" column; 0 without the kernels."""
    library = native.kernels()
    network = build_network("mnn", 4)
    workspace = native.ChainWorkspace()
    plan = None if library is None else workspace.plan(library, network.chain_modules())
    if plan is None:
        return 0.0
    x, grad = torch.rand(batch, 6, 20) * 2 - 1, torch.randn(batch, 2) / batch
    best = 0.0
    for _ in range(rounds + 1):  # the first round warms the workspace up
        t0 = time.perf_counter()
        for _ in range(steps):
            _, step = native.chain_forward(library, workspace, plan, x)
            native.chain_backward(step, grad)
            del step  # hands the workspace's buffers back for the next forward
        best = max(best, steps * batch / (time.perf_counter() - t0))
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
        trainer.fit(module, train_dataloaders=TensorBatches(data, batch, shuffle=True, rows=True))
        return epochs * steps * batch / (time.perf_counter() - t0)


def main() -> None:
    """Print batched vs naive MNN training throughput and the Lightning loop's."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--windows", type=int, default=400_000)
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--batch", type=int, nargs="+", default=[512, 1000, 4096, 8192])
    args = parser.parse_args()
    data = dataset(args.windows)
    kernels = "C kernels" if native.kernels() is not None else "C kernels UNAVAILABLE (torch path)"
    print(f"MNN training, Ver4 (5 855 parameters), {args.windows} windows, float32, {kernels}, "
          f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    print(f"machine reference: 256 x 256 float32 matmul at {dense_gmacs():.1f} GMAC/s on 1 thread")
    print(f"{'threads':>7} {'batch':>6} {'kernels /s':>12} {'batched /s':>12} {'per layer /s':>12} "
          f"{'torch BN /s':>12} {'naive /s':>10} {'vs layer':>8} {'vs naive':>8} {'vs TF 47k':>9} {'vs budget':>9}")
    for threads in args.threads:
        torch.set_num_threads(threads)
        for batch in args.batch:
            kernel = kernel_rate(batch)
            fast = train_rate(build_network("mnn", 4), data, batch)
            with native.layer_by_layer():
                layer = train_rate(build_network("mnn", 4), data, batch)
            with native.disabled():
                torch_bn = train_rate(build_network("mnn", 4), data, batch)
            naive = train_rate(NaiveMNN(4), data, batch)
            print(f"{threads:>7} {batch:>6} {kernel:>12,.0f} {fast:>12,.0f} {layer:>12,.0f} {torch_bn:>12,.0f} "
                  f"{naive:>10,.0f} {fast / layer:>7.2f}x {fast / naive:>7.1f}x {fast / PAPER_TF:>8.1f}x "
                  f"{fast / BUDGET:>8.2f}x")
    preset = resolve_config().batch_size
    for threads in args.threads:
        for batch in sorted({preset, 4096}):
            rate = lightning_rate(data, batch, threads)
            print(f"Lightning loop (pipelines.train), batch {batch}{' (the fast preset)' * (batch == preset)}, "
                  f"{threads} thread(s): {rate:,.0f} samples/s")
    print(f"budget: >= {BUDGET:,.0f} samples/s on 2 cores for the batched MNN; "
          f"issue reference: naive PyTorch ~{PAPER_NAIVE:,.0f}/s, authors' TensorFlow ~{PAPER_TF:,.0f}/s")


if __name__ == "__main__":
    main()
