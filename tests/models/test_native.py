import contextlib
import copy
import logging
import shutil

import pytest
import torch
import torch.nn.functional as F

from pipelines.models import native
from pipelines.models.nn import WindowRows, build_network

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
    monkeypatch.setattr(native, "SOURCES", (broken,))
    compiler = native._compiler()
    target = native.library_path(compiler)
    with pytest.raises(native.NativeBuildError, match="broken.c"):
        native.build(target, compiler)
    assert not target.exists()
    assert not [p for p in target.parent.iterdir()]  # no half-written file or scratch folder left


@needs_compiler
def test_the_library_is_built_once_into_the_cache_and_reused(fresh_library):
    library = native.kernels()
    built = list(fresh_library.rglob("training-kernels-*.so"))
    assert library is not None and len(built) == 1
    stamp = built[0].stat().st_mtime_ns
    native._library.cache_clear()
    assert native.kernels() is not None
    assert built[0].stat().st_mtime_ns == stamp


def _mnn_step(network, x, y):
    """One training forward/backward; return logits, gradients and buffers (float64 copies)."""
    network.zero_grad(set_to_none=True)
    logits = network(x)
    F.cross_entropy(logits, y).backward()
    grads = {n: p.grad.clone() for n, p in network.named_parameters() if p.grad is not None}
    return logits.detach().clone(), grads, {n: b.clone() for n, b in network.named_buffers()}


def _windows(batch, width=20, seed=2):
    gen = torch.Generator().manual_seed(seed)
    x = torch.rand(batch, 6, width, generator=gen) * 2 - 1
    return x, (torch.rand(batch, generator=gen) < 0.3).long()


@needs_compiler
def test_the_mnn_trains_through_the_whole_chain_kernel():
    network = build_network("mnn", 4)
    assert type(network(torch.rand(64, 6, 20)).grad_fn).__name__ == "_ChainNativeBackward"
    wide = build_network("mnn", 4, hidden=20)  # wider than the chain kernel takes: layer by layer
    assert type(wide(torch.rand(64, 6, 20)).grad_fn).__name__ != "_ChainNativeBackward"
    with native.layer_by_layer():
        assert type(network(torch.rand(64, 6, 20)).grad_fn).__name__ != "_ChainNativeBackward"


@needs_compiler
@pytest.mark.parametrize(("features", "arch", "batch"), [(4, {}, 2), (4, {}, 129), (5, {}, 1000),
                                                         (2, {"concat_layers": 1}, 300), (3, {"hidden": 16}, 17)])
def test_the_chain_kernel_matches_the_layer_by_layer_step(features, arch, batch):
    """Logits, every gradient and the running statistics agree with the torch path (float32 rounding)."""
    x, y = _windows(batch, 5 * features)
    chain = _mnn_step(build_network("mnn", features, seed=4, **arch), x, y)
    with native.disabled():
        reference = _mnn_step(build_network("mnn", features, seed=4, **arch), x, y)
    assert chain[1].keys() == reference[1].keys()
    torch.testing.assert_close(chain[0], reference[0], rtol=1e-5, atol=1e-5)
    scale = max(g.abs().max().item() for g in reference[1].values())
    for name, g in reference[1].items():
        assert (chain[1][name] - g).abs().max().item() <= 1e-5 * scale, name
    for name, b in reference[2].items():
        torch.testing.assert_close(chain[2][name], b, rtol=1e-5, atol=1e-6, msg=name)


@needs_compiler
def test_chain_results_do_not_depend_on_the_thread_count_or_the_input_strides():
    x, y = _windows(1000)  # not a multiple of the kernel's task of windows
    strided = x.transpose(0, 1).contiguous().transpose(0, 1)  # same values, batch not the outer axis
    assert not strided.is_contiguous()
    results, threads_before = [], torch.get_num_threads()
    try:
        for threads, windows in ((1, x), (2, x), (2, strided)):
            torch.set_num_threads(threads)
            results.append(_mnn_step(build_network("mnn", 4, seed=6), windows, y))
    finally:
        torch.set_num_threads(threads_before)
    for other in results[1:]:
        assert torch.equal(other[0], results[0][0])
        for part in (1, 2):
            assert other[part].keys() == results[0][part].keys()
            assert all(torch.equal(other[part][n], t) for n, t in results[0][part].items())


@needs_compiler
@pytest.mark.parametrize("path", ["chain kernel", "layer by layer", "torch"])
def test_a_window_rows_batch_trains_as_its_gathered_windows(path):
    """Rows read in place by the chain kernel, or gathered for the other paths: the same bits as
    the tensor batch source[rows], from a contiguous or a strided source."""
    source, labels = _windows(3000, seed=3)
    rows = torch.randperm(3000, generator=torch.Generator().manual_seed(1))[:1000]
    switch = {"chain kernel": contextlib.nullcontext, "layer by layer": native.layer_by_layer,
              "torch": native.disabled}[path]
    for windows in (source, source.transpose(0, 1).contiguous().transpose(0, 1)):
        with switch():
            logits = build_network("mnn", 4)(WindowRows(windows, rows))
            assert (type(logits.grad_fn).__name__ == "_ChainNativeBackward") == (path == "chain kernel")
            network = build_network("mnn", 4, seed=6)
            in_place = _mnn_step(network, WindowRows(windows, rows), labels[rows])
            gathered = _mnn_step(build_network("mnn", 4, seed=6), windows[rows], labels[rows])
            network.eval()
            assert torch.equal(network(WindowRows(windows, rows)), network(windows[rows]))
        assert torch.equal(in_place[0], gathered[0])
        for part in (1, 2):
            assert in_place[part].keys() == gathered[part].keys()
            assert all(torch.equal(in_place[part][n], t) for n, t in gathered[part].items())


@needs_compiler
def test_a_second_forward_before_the_backward_does_not_overwrite_the_first():
    x1, y1 = _windows(300, seed=1)
    x2, y2 = _windows(300, seed=2)
    network = build_network("mnn", 4, seed=5)
    loss1 = F.cross_entropy(network(x1), y1)
    loss2 = F.cross_entropy(network(x2), y2)  # the workspace is lent to the first: fresh buffers
    (grad1,) = torch.autograd.grad(loss1, [network.modules_net[0].weight])
    (grad2,) = torch.autograd.grad(loss2, [network.modules_net[0].weight])
    for x, y, grad in ((x1, y1, grad1), (x2, y2, grad2)):
        alone = build_network("mnn", 4, seed=5)
        (expected,) = torch.autograd.grad(F.cross_entropy(alone(x), y), [alone.modules_net[0].weight])
        torch.testing.assert_close(grad, expected, rtol=1e-5, atol=1e-7)


def _backward_twice(network, loss):
    loss.backward(retain_graph=True)
    loss.backward()


def _change_a_parameter_then_backward(network, loss):
    with torch.no_grad():
        network.modules_net[0].weight.mul_(2.0)
    loss.backward()


@needs_compiler
@pytest.mark.parametrize(("misuse", "message"), [
    (_backward_twice, "backward twice"), (_change_a_parameter_then_backward, "modified by an inplace operation")])
def test_a_misused_training_step_is_refused_not_silently_wrong(misuse, message):
    """A second backward through one step, or a parameter changed in place between its forward and
    backward, is an error: the saved activations are gone, or the gradient would be of other weights."""
    network = build_network("mnn", 4)
    x, y = _windows(200)
    loss = F.cross_entropy(network(x), y)
    with pytest.raises(RuntimeError, match=message):
        misuse(network, loss)


@needs_compiler
def test_a_copied_network_gets_its_own_workspace():
    network = build_network("mnn", 4)
    x, y = _windows(200)
    F.cross_entropy(network(x), y).backward()
    twin = copy.deepcopy(network)
    assert twin._chain_workspace is not network._chain_workspace
    assert not twin._chain_workspace._scratch


@needs_compiler
def test_frozen_joint_modules_in_eval_mode_keep_their_statistics():
    """Fine-tuning with frozen modules runs them in eval mode inside a training MNN: no chain kernel."""
    x, y = _windows(300)
    results = []
    for use_kernels in (True, False):
        network = build_network("mnn", 4, seed=3)
        network.modules_net.eval()
        for p in network.modules_net.parameters():
            p.requires_grad_(False)
        before = network.modules_net[0].running_mean.clone()
        if use_kernels:
            results.append(_mnn_step(network, x, y))
        else:
            with native.disabled():
                results.append(_mnn_step(network, x, y))
        assert torch.equal(network.modules_net[0].running_mean, before)
    torch.testing.assert_close(results[0][0], results[1][0], rtol=1e-5, atol=1e-6)
    assert results[0][1].keys() == results[1][1].keys()
    assert not any(name.startswith("modules_net") for name in results[0][1])


def _replace_weight(network):
    layer = network.modules_net[1]
    layer.weight = torch.nn.Parameter(layer.weight.detach() * 0.5)


def _swap_weight_data(network):
    layer = network.concat.hidden[0]
    layer.weight.data = layer.weight.detach() * 2.0


def _change_momentum(network):
    for layer in [*network.modules_net, *network.concat.hidden]:
        layer.momentum = 0.3


def _replace_running_var(network):
    network.modules_net[2].running_var = torch.full_like(network.modules_net[2].running_var, 2.0)


@needs_compiler
@pytest.mark.parametrize("change", [_replace_weight, _swap_weight_data, _change_momentum, _replace_running_var])
def test_the_cached_chain_plan_follows_changes_to_the_network(change):
    """The kernel's descriptors are built once and reused; a step after the network changed must see
    the change (a new parameter object, new parameter data, new BatchNorm settings, a new buffer)."""
    x, y = _windows(300)
    network = build_network("mnn", 4, seed=8)
    _mnn_step(network, x, y)  # builds and caches the plan
    change(network)
    reference_network = copy.deepcopy(network)
    chain = _mnn_step(network, x, y)
    with native.disabled():
        reference = _mnn_step(reference_network, x, y)
    torch.testing.assert_close(chain[0], reference[0], rtol=1e-5, atol=1e-5)
    assert chain[1].keys() == reference[1].keys()
    for name, g in reference[1].items():
        torch.testing.assert_close(chain[1][name], g, rtol=1e-4, atol=1e-6, msg=name)
    for name, b in reference[2].items():
        torch.testing.assert_close(chain[2][name], b, rtol=1e-5, atol=1e-6, msg=name)


@needs_compiler
def test_every_chain_step_counts_its_batch_in_num_batches_tracked():
    network = build_network("mnn", 4)
    x, y = _windows(200)
    for _ in range(3):
        _mnn_step(network, x, y)
    layers = [*network.modules_net, *network.concat.hidden]
    assert all(int(layer.num_batches_tracked) == 3 for layer in layers)


@needs_compiler
def test_a_reloaded_library_gets_a_new_chain_plan(fresh_library):
    """The plan's buffers are sized by the library's constants: a library loaded anew never reuses them."""
    network = build_network("mnn", 4)
    x, y = _windows(200)
    _mnn_step(network, x, y)
    first = network._chain_workspace._plan
    _mnn_step(network, x, y)
    assert network._chain_workspace._plan is first
    native._library.cache_clear()
    _mnn_step(network, x, y)
    assert network._chain_workspace._plan is not first
