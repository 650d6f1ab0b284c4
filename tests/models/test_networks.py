import pytest
import torch
import torch.nn.functional as F

from pipelines.models.networks import CNN1D, FC, MNN, NaiveMNN, build_network, count_parameters


@pytest.mark.parametrize(("version_features", "expected"), [(1, 4505), (2, 4955), (4, 5855)])
def test_mnn_parameter_count_is_the_papers(version_features, expected):
    """Ver2 … Ver4 give exactly the paper's 4 505 … 5 855 learnable parameters (2 concat layers)."""
    count = count_parameters(build_network("mnn", version_features))
    assert count == expected
    assert 4505 <= count <= 5855


def test_parameter_counts_of_the_variants():
    assert count_parameters(build_network("mnn", 5)) == 6305  # Ver1: the paper's range stops at Ver4
    assert count_parameters(build_network("mnn", 4, concat_layers=1)) == 5585
    assert count_parameters(NaiveMNN(4)) == 5855
    assert count_parameters(build_network("fc", 4)) == 28805
    assert count_parameters(build_network("cnn1d", 4)) == 12226
    with pytest.raises(ValueError, match="1 or 2 hidden layers"):
        build_network("mnn", 4, concat_layers=3)


def _pair(features=4, concat_layers=2, seed=3):
    batched = build_network("mnn", features, seed=seed, concat_layers=concat_layers).double()
    naive = NaiveMNN(features, concat_layers).double().copy_from(batched)
    return batched, naive


@pytest.mark.parametrize("concat_layers", [1, 2])
def test_batched_forward_and_gradients_equal_the_naive_six_modules(concat_layers):
    batched, naive = _pair(concat_layers=concat_layers)
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(300, 6, 20, generator=gen, dtype=torch.float64)
    y = torch.randint(0, 2, (300,), generator=gen)
    loss_b, loss_n = F.cross_entropy(batched(x), y), F.cross_entropy(naive(x), y)
    torch.testing.assert_close(loss_b, loss_n, rtol=1e-12, atol=1e-12)
    loss_b.backward()
    loss_n.backward()
    for j in range(6):
        seq = naive.joint_modules[j]
        for layer, lin, bn in zip(batched.modules_net, [seq[0], seq[3], seq[6], seq[9]],
                                  [seq[1], seq[4], seq[7], seq[10]], strict=True):
            torch.testing.assert_close(layer.weight.grad[j], lin.weight.grad, rtol=1e-9, atol=1e-12)
            rows = slice(j * layer.n_out, (j + 1) * layer.n_out)
            torch.testing.assert_close(layer.bn_weight.grad[rows], bn.weight.grad, rtol=1e-9, atol=1e-12)
            torch.testing.assert_close(layer.bn_bias.grad[rows], bn.bias.grad, rtol=1e-9, atol=1e-12)
            torch.testing.assert_close(layer.running_mean[rows], bn.running_mean, rtol=1e-12, atol=1e-12)
            torch.testing.assert_close(layer.running_var[rows], bn.running_var, rtol=1e-12, atol=1e-12)
            assert lin.bias.grad.abs().max() < 1e-12  # a Linear bias before BatchNorm gets no gradient
    torch.testing.assert_close(batched.concat.logits.weight.grad[0], naive.concat[-1].weight.grad)


def test_eval_forward_folds_batchnorm_and_equals_naive():
    batched, naive = _pair()
    gen = torch.Generator().manual_seed(1)
    with torch.no_grad():
        for _ in range(3):  # move the running statistics away from their initial values
            batched(torch.randn(64, 6, 20, generator=gen, dtype=torch.float64) * 3 + 1)
    naive.copy_from(batched)
    batched.eval()
    naive.eval()
    x = torch.randn(50, 6, 20, generator=gen, dtype=torch.float64)
    torch.testing.assert_close(batched(x), naive(x), rtol=1e-10, atol=1e-12)


def test_output_shapes_and_input_checks():
    x = torch.randn(8, 6, 20)
    for net in (MNN(4), FC(4), CNN1D(4)):
        assert net(x).shape == (8, 2)
        with pytest.raises(ValueError, match=r"windows must be \[batch, 6, 20\]"):
            net(torch.randn(8, 6, 10))
    with pytest.raises(ValueError, match="at least 2 windows"):
        MNN(4)(torch.randn(1, 6, 20))


def test_same_seed_same_initial_weights():
    a, b, c = (build_network("mnn", 4, seed=s) for s in (7, 7, 8))
    for (name, pa), pb in zip(a.state_dict().items(), b.state_dict().values(), strict=True):
        assert torch.equal(pa, pb), name
    assert not torch.equal(a.modules_net[0].weight, c.modules_net[0].weight)
    cnn_a, cnn_b = build_network("cnn1d", 2, seed=1), build_network("cnn1d", 2, seed=1)
    assert torch.equal(cnn_a.convs[0].weight, cnn_b.convs[0].weight)


def _cnn_reference(net: CNN1D, x: torch.Tensor) -> torch.Tensor:
    """CNN1D forward through its nn.Conv1d and nn.BatchNorm1d layers (the textbook definition)."""
    h = x.reshape(-1, 6, 5, net.n_features).permute(0, 1, 3, 2).reshape(len(x), -1, 5)
    for conv, norm in zip(net.convs, net.norms, strict=True):
        h = torch.relu(norm(conv(h)))
    return net.linear(h.flatten(1))


def test_cnn1d_banded_training_path_is_conv1d_batchnorm():
    gen = torch.Generator().manual_seed(3)
    fast, ref = (build_network("cnn1d", 4, seed=5).double() for _ in range(2))
    for _ in range(2):  # two steps: outputs, gradients and running statistics must all agree
        x = torch.randn(32, 6, 20, generator=gen, dtype=torch.float64) * 2 + 0.5
        out_fast, out_ref = fast(x), _cnn_reference(ref, x)
        torch.testing.assert_close(out_fast, out_ref, rtol=1e-10, atol=1e-12)
        (out_fast ** 2).sum().backward()
        (out_ref ** 2).sum().backward()
    for (name, a), b in zip(fast.named_parameters(), ref.parameters(), strict=True):
        torch.testing.assert_close(a.grad, b.grad, rtol=1e-9, atol=1e-11, msg=name)
    for (name, a), b in zip(fast.named_buffers(), ref.buffers(), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12, msg=name)
