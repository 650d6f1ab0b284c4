import logging
import shutil

import pytest
import torch
import torch.nn.functional as F

from pipelines.models import native
from pipelines.models.nn import build_network

needs_compiler = pytest.mark.skipif(not any(shutil.which(c) for c in ("cc", "gcc")), reason="no C compiler")


@pytest.fixture
def fresh_library(monkeypatch, tmp_path):
    """Build the kernels into an empty cache folder; restore the process-wide library afterwards."""
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    native._library.cache_clear()
    yield tmp_path
    native._library.cache_clear()


def _gradients(kind, dtype, use_native, x, y):
    network = build_network(kind, 4, seed=7).to(dtype)
    if use_native:
        loss = F.cross_entropy(network(x.to(dtype)), y)
    else:
        with native.disabled():
            loss = F.cross_entropy(network(x.to(dtype)), y)
    loss.backward()
    grads = {n: p.grad.double() for n, p in network.named_parameters() if p.grad is not None}
    buffers = {n: b.double() for n, b in network.named_buffers()}
    return loss.item(), grads, buffers


@needs_compiler
def test_kernels_build_here_and_train_on_the_fused_path():
    assert native.kernels() is not None
    layer = build_network("mnn", 4).modules_net[0]
    out = layer(torch.randn(6, 20, 64))
    assert out.grad_fn is not None and "Native" in type(out.grad_fn).__name__


@needs_compiler
@pytest.mark.parametrize("kind", ["mnn", "fc"])
def test_fused_gradients_and_statistics_are_as_accurate_as_torchs(kind):
    """Against a float64 reference, the fused float32 step errs no more than torch's float32 step."""
    gen = torch.Generator().manual_seed(0)
    x = torch.rand(777, 6, 20, generator=gen) * 2 - 1
    y = (torch.rand(777, generator=gen) < 0.3).long()
    loss64, ref, ref_buffers = _gradients(kind, torch.float64, False, x, y)
    loss_t, torch32, _ = _gradients(kind, torch.float32, False, x, y)
    loss_n, fused, fused_buffers = _gradients(kind, torch.float32, True, x, y)
    assert abs(loss_n - loss64) < 1e-6 and abs(loss_t - loss64) < 1e-6
    assert fused.keys() == ref.keys()  # the same parameters get gradients (not the pre-BN Linear bias)
    scale = max(g.abs().max().item() for g in ref.values())
    for name, g in ref.items():
        err_fused = (fused[name] - g).abs().max().item() / scale
        err_torch = (torch32[name] - g).abs().max().item() / scale
        assert err_fused <= max(4 * err_torch, 1e-6), name
    for name, b in ref_buffers.items():
        torch.testing.assert_close(fused_buffers[name], b, rtol=1e-5, atol=1e-6, msg=name)


@needs_compiler
@pytest.mark.parametrize("strided", [False, True])
def test_kernel_results_do_not_depend_on_the_thread_count(strided):
    library = native.kernels()
    gen = torch.Generator().manual_seed(1)
    batch = 1000  # not a multiple of the kernel's chunk of windows
    h = torch.randn(batch, 6, 20, generator=gen).permute(1, 2, 0) if strided else torch.randn(6, 20, batch)
    weight = torch.randn(6, 15, 20, generator=gen)
    gamma, beta = torch.rand(90, generator=gen) + 0.5, torch.randn(90, generator=gen)
    bias, grad_y = torch.randn(6, 15, generator=gen), torch.randn(90, batch, generator=gen)
    results, threads_before = [], torch.get_num_threads()
    try:
        for threads in (1, 2):
            torch.set_num_threads(threads)
            running = torch.zeros(90), torch.ones(90)
            z = torch.bmm(weight, h).view(90, batch)
            y, mean, var, rstd = native.bn_forward(library, z, gamma, beta, bias, True, 1e-5, 0.1, *running)
            backward = native.lbn_backward(library, h, z, y, mean, rstd, gamma, grad_y, True)
            results.append([y, mean, var, rstd, *backward, *running])
    finally:
        torch.set_num_threads(threads_before)
    for a, b in zip(*results, strict=True):
        assert torch.equal(a, b)


@needs_compiler
def test_same_seed_same_bits_on_the_fused_path():
    def train():
        torch.manual_seed(0)
        network = build_network("mnn", 4, seed=3)
        optimizer = torch.optim.Adam(network.parameters(), lr=1e-3)
        gen = torch.Generator().manual_seed(5)
        for _ in range(3):
            x, y = torch.rand(256, 6, 20, generator=gen), torch.randint(0, 2, (256,), generator=gen)
            optimizer.zero_grad()
            F.cross_entropy(network(x), y).backward()
            optimizer.step()
        return torch.cat([t.flatten().float() for t in network.state_dict().values()])

    assert torch.equal(train(), train())


def test_without_a_compiler_training_falls_back_to_torch_and_says_so(fresh_library, monkeypatch, caplog):
    def no_compiler():
        raise native.NativeBuildError("no C compiler found (test)")

    monkeypatch.setattr(native, "_compiler", no_compiler)
    with caplog.at_level(logging.WARNING, logger=native.__name__):
        assert native.kernels() is None
    assert "no C compiler found (test)" in caplog.text
    network = build_network("mnn", 4)
    logits = network(torch.randn(32, 6, 20))
    F.cross_entropy(logits, torch.randint(0, 2, (32,))).backward()
    assert "Native" not in type(network.modules_net[0](torch.randn(6, 20, 8)).grad_fn).__name__


def test_the_environment_switch_turns_the_kernels_off(fresh_library, monkeypatch):
    monkeypatch.setenv(native.ENV_SWITCH, "0")
    assert native.kernels() is None
    assert not list(fresh_library.rglob("*.so"))


@needs_compiler
def test_a_failed_build_names_the_error_and_leaves_no_library(fresh_library, monkeypatch):
    broken = fresh_library / "broken.c"
    broken.write_text("this is not C\n")
    monkeypatch.setattr(native, "SOURCE", broken)
    compiler = native._compiler()
    target = native.library_path(compiler)
    with pytest.raises(native.NativeBuildError, match="broken.c"):
        native.build(target, compiler)
    assert not target.exists()
    assert not [p for p in target.parent.iterdir()]  # no half-written file or scratch folder left


@needs_compiler
def test_the_library_is_built_once_into_the_cache_and_reused(fresh_library):
    library = native.kernels()
    built = list(fresh_library.rglob("batchnorm-*.so"))
    assert library is not None and len(built) == 1
    stamp = built[0].stat().st_mtime_ns
    native._library.cache_clear()
    assert native.kernels() is not None
    assert built[0].stat().st_mtime_ns == stamp
