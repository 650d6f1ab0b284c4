"""The learned detectors' networks: MNN, FC and 1D-CNN (reference/003 §II-B, §III-A; DESIGN §3.3).

All take windows float32 [batch, 6 joints, 5 steps × F] and return 2 logits [batch, 2]
(index 1 = collision; p(collision) = softmax[:, 1]).

- MNN: six joint modules, each 3 hidden layers of 15 (Linear → BatchNorm → ReLU) and a scalar
  output (Linear → BatchNorm), concatenated into a network of 1 or 2 hidden layers of 15 (default 2,
  the paper's Fig. 1) ending in 2 logits. "Batch normalization was applied to all layers": every
  layer but the logits has one; this gives exactly the paper's 4 505 (Ver2) … 5 855 (Ver4)
  parameters (Ver3 4 955, Ver1 6 305). The six modules are one batched operation (weights
  [6, out, in], one `bmm` per layer, BatchNorm over 6 × 15 channels), not a loop.
- FC: the six modules replaced by fully connected layers of 90 units (same depth, 6 outputs).
- CNN1D: four kernel-3 convolutions along the 5 time steps (channels = joints × features), then
  one linear layer to the logits. In training each convolution runs as one matmul with its banded
  (Toeplitz) weight on time-major activations, and BatchNorm on the [batch·5, channels] view:
  the same parameters and the same function as Conv1d → BatchNorm1d, faster on CPU, where
  Conv1d and BatchNorm1d over a length-5 axis are slow. Evaluation (and the ONNX export) uses the
  Conv1d layers.
Training is plain PyTorch on every CPU: a Linear → BatchNorm (→ ReLU) layer trains through
`_LinearBatchNormTrain`, a torch autograd function of bmm and elementwise ops.
`NaiveMNN` (six nn.Sequential in a Python loop) exists only as the reference for tests and the
training benchmark.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any, cast

import torch
import torch.nn.functional as F
from torch import nn

N_JOINTS = 6
HIDDEN = 15
STEPS = 5
#: Input scaling x · scale + shift, each [J, in] (the min–max scaler, tiled over the window steps).
Affine = tuple[torch.Tensor, torch.Tensor]


def uniform_(tensor: torch.Tensor, bound: float, generator: torch.Generator | None) -> torch.Tensor:
    """Fill `tensor` in place with U(−bound, bound) from `generator` (nn.Linear's default scheme)."""
    with torch.no_grad():
        return tensor.copy_((torch.rand(tensor.shape, generator=generator) * 2 - 1) * bound)


class _LinearBatchNormTrain(torch.autograd.Function):
    """Training step of J parallel Linear → BatchNorm layers, written for CPU throughput.

    z = W h per joint (bmm), batch statistics per channel (two-pass variance), y = γ x̂ + β.
    The Linear bias is omitted: the batch mean cancels it exactly (its gradient is zero); the
    module adds it back into the running mean. Backward reuses the saved x̂ buffer in place.
    """

    @staticmethod
    def forward(ctx: Any, h: torch.Tensor, weight: torch.Tensor, gamma: torch.Tensor, beta: torch.Tensor,
                eps: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        joints, _, batch = h.shape
        z = torch.bmm(weight, h).view(-1, batch)
        mean = z.sum(1).div_(batch)
        xhat = z.sub_(mean[:, None])
        var = torch.linalg.vector_norm(xhat, dim=1).square_().div_(batch)
        rstd = torch.rsqrt(var + eps)
        xhat.mul_(rstd[:, None])
        y = torch.mul(xhat, gamma[:, None]).add_(beta[:, None])
        ctx.save_for_backward(h, weight, xhat, rstd, gamma)
        ctx.mark_non_differentiable(mean, var)
        return y.view(joints, -1, batch), mean, var

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx: Any, grad_y: torch.Tensor, _mean: Any, _var: Any) -> tuple[Any, ...]:
        h, weight, xhat, rstd, gamma = ctx.saved_tensors
        joints, _, batch = h.shape
        g = grad_y.reshape(-1, batch)
        d_beta = g.sum(1)
        d_gamma = torch.mul(g, xhat).sum(1)
        k = gamma * rstd
        dz = xhat.mul_((-d_gamma / batch)[:, None]).add_(g).sub_((d_beta / batch)[:, None]).mul_(k[:, None])
        dz = dz.view(joints, -1, batch)
        d_w = torch.bmm(dz, h.transpose(1, 2)) if ctx.needs_input_grad[1] else None
        d_h = torch.bmm(weight.transpose(1, 2), dz) if ctx.needs_input_grad[0] else None
        return d_h, d_w, d_gamma, d_beta, None


class BatchedLinear(nn.Module):
    """J independent Linear layers as one bmm: h [J, in, batch] → W h + b, [J, out, batch]."""

    def __init__(self, joints: int, n_in: int, n_out: int, generator: torch.Generator | None = None) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.empty(joints, n_out, n_in))
        self.bias = nn.Parameter(torch.empty(joints, n_out))
        uniform_(self.weight, 1 / math.sqrt(n_in), generator)
        uniform_(self.bias, 1 / math.sqrt(n_in), generator)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        """Apply the J linear maps to feature-major activations [J, in, batch]."""
        return torch.baddbmm(self.bias.unsqueeze(-1), self.weight, h)


class JointLinearBN(BatchedLinear):
    """J parallel Linear → BatchNorm1d (→ ReLU) layers; BatchNorm over J × out channels.

    Training uses batch statistics (momentum 0.1 running averages, unbiased running variance, as
    nn.BatchNorm1d); evaluation folds BatchNorm into the weights: one bmm and a bias add (+ ReLU).
    """

    running_mean: torch.Tensor
    running_var: torch.Tensor
    num_batches_tracked: torch.Tensor

    def __init__(self, joints: int, n_in: int, n_out: int, relu: bool,
                 generator: torch.Generator | None = None, momentum: float = 0.1, eps: float = 1e-5) -> None:
        super().__init__(joints, n_in, n_out, generator)
        self.joints, self.n_out, self.relu, self.momentum, self.eps = joints, n_out, relu, momentum, eps
        channels = joints * n_out
        self.bn_weight = nn.Parameter(torch.ones(channels))
        self.bn_bias = nn.Parameter(torch.zeros(channels))
        self.register_buffer("running_mean", torch.zeros(channels))
        self.register_buffer("running_var", torch.ones(channels))
        self.register_buffer("num_batches_tracked", torch.tensor(0, dtype=torch.long))

    def forward(self, h: torch.Tensor, input_affine: Affine | None = None) -> torch.Tensor:
        """Map [J, in, batch] to [J, out, batch] (batch statistics in training, folded in eval).

        `input_affine` (eval only): inputs are scaled as x · scale + shift first, folded into W and b.
        """
        if not self.training:
            weight, bias = self.folded(input_affine)
            out = torch.bmm(weight, h).add_(bias.unsqueeze(-1))
            return out.clamp_min_(0) if self.relu else out
        if input_affine is not None:
            raise ValueError("an input affine is folded only in eval mode")
        batch = h.shape[-1]
        if batch < 2:
            raise ValueError("BatchNorm needs at least 2 windows per training batch")
        y, mean, var = _LinearBatchNormTrain.apply(h, self.weight, self.bn_weight, self.bn_bias, self.eps)
        with torch.no_grad():
            self.running_mean.lerp_(mean + self.bias.reshape(-1), self.momentum)
            self.running_var.lerp_(var * (batch / (batch - 1)), self.momentum)
            self.num_batches_tracked += 1
        return torch.relu(y) if self.relu else y

    def folded(self, input_affine: Affine | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Return eval-mode weights [J, out, in] and bias [J, out] with BatchNorm (and the affine) folded."""
        scale = self.bn_weight * torch.rsqrt(self.running_var + self.eps)
        shape = (self.joints, self.n_out)
        bias = ((self.bias.reshape(-1) - self.running_mean) * scale + self.bn_bias).view(shape)
        weight = self.weight * scale.view(*shape, 1)
        if input_affine is not None:
            in_scale, in_shift = input_affine
            bias = bias + torch.bmm(weight, in_shift.unsqueeze(-1)).squeeze(-1)
            weight = weight * in_scale.unsqueeze(1)
        return weight, bias

    @torch.no_grad()
    def copy_joint_into(self, joint: int, linear: nn.Linear, norm: nn.BatchNorm1d) -> None:
        """Copy joint `joint`'s Linear and BatchNorm parameters and statistics into plain torch layers."""
        rows = slice(joint * self.n_out, (joint + 1) * self.n_out)
        mean, var, tracked = _running_stats(norm)
        linear.weight.copy_(self.weight[joint])
        linear.bias.copy_(self.bias[joint])
        norm.weight.copy_(self.bn_weight[rows])
        norm.bias.copy_(self.bn_bias[rows])
        mean.copy_(self.running_mean[rows])
        var.copy_(self.running_var[rows])
        tracked.copy_(self.num_batches_tracked)


def _running_stats(norm: nn.BatchNorm1d) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Return the running mean, running variance and batch count buffers of a BatchNorm layer."""
    if norm.running_mean is None or norm.running_var is None or norm.num_batches_tracked is None:
        raise ValueError("the BatchNorm layer keeps no running statistics (track_running_stats=False)")
    return norm.running_mean, norm.running_var, norm.num_batches_tracked


def _check_windows(x: torch.Tensor, width: int) -> None:
    if x.dim() != 3 or x.shape[1] != N_JOINTS or x.shape[2] != width:
        raise ValueError(f"windows must be [batch, {N_JOINTS}, {width}], got {tuple(x.shape)}")


class ConcatNetwork(nn.Module):
    """The MNN's concatenate network: 6 joint features → 1 or 2 hidden layers of 15 → 2 logits."""

    def __init__(self, n_in: int = N_JOINTS, hidden_layers: int = 2, hidden: int = HIDDEN,
                 generator: torch.Generator | None = None) -> None:
        super().__init__()
        if hidden_layers not in (1, 2):
            raise ValueError(f"the concatenate network has 1 or 2 hidden layers, got {hidden_layers}")
        dims = [n_in] + [hidden] * hidden_layers
        self.hidden = nn.ModuleList(JointLinearBN(1, a, b, relu=True, generator=generator)
                                    for a, b in zip(dims[:-1], dims[1:], strict=True))
        self.logits = BatchedLinear(1, hidden, 2, generator=generator)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        """Map joint features [1, n_in, batch] (feature-major) to logits [batch, 2]."""
        for layer in self.hidden:
            h = layer(h)
        return self.logits(h)[0].t()


class MNN(nn.Module):
    """Modularized neural network: six joint modules as one batched op, then the concatenate network."""

    def __init__(self, n_features: int, concat_layers: int = 2, hidden: int = HIDDEN,
                 module_layers: int = 3, generator: torch.Generator | None = None) -> None:
        super().__init__()
        self.n_features, self.width = n_features, STEPS * n_features
        dims = [self.width] + [hidden] * module_layers
        layers = [JointLinearBN(N_JOINTS, a, b, relu=True, generator=generator)
                  for a, b in zip(dims[:-1], dims[1:], strict=True)]
        layers.append(JointLinearBN(N_JOINTS, hidden, 1, relu=False, generator=generator))
        self.modules_net = nn.ModuleList(layers)
        self.concat = ConcatNetwork(N_JOINTS, concat_layers, hidden, generator)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Return logits [batch, 2] for windows [batch, 6, 5F]."""
        _check_windows(x, self.width)
        return self.forward_feature_major(x.permute(1, 2, 0))  # [6, 5F, batch] view, no copy

    def forward_feature_major(self, h: torch.Tensor, input_affine: Affine | None = None) -> torch.Tensor:
        """Return logits [batch, 2] for windows laid out [6, 5F, batch] (the fast scoring layout)."""
        h = self.modules_net[0](h, input_affine)
        for layer in self.modules_net[1:]:
            h = layer(h)
        return self.concat(h.reshape(1, N_JOINTS, -1))


class FC(nn.Module):
    """Fully connected baseline: the joint modules replaced by layers of 90 units (same depth)."""

    def __init__(self, n_features: int, concat_layers: int = 2, hidden: int = N_JOINTS * HIDDEN,
                 module_layers: int = 3, generator: torch.Generator | None = None) -> None:
        super().__init__()
        self.n_features, self.width = n_features, STEPS * n_features
        dims = [N_JOINTS * self.width] + [hidden] * module_layers
        layers = [JointLinearBN(1, a, b, relu=True, generator=generator)
                  for a, b in zip(dims[:-1], dims[1:], strict=True)]
        layers.append(JointLinearBN(1, hidden, N_JOINTS, relu=False, generator=generator))
        self.body = nn.ModuleList(layers)
        self.concat = ConcatNetwork(N_JOINTS, concat_layers, HIDDEN, generator)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Return logits [batch, 2] for windows [batch, 6, 5F]."""
        _check_windows(x, self.width)
        return self.forward_feature_major(x.permute(1, 2, 0))

    def forward_feature_major(self, h: torch.Tensor, input_affine: Affine | None = None) -> torch.Tensor:
        """Return logits [batch, 2] for windows laid out [6, 5F, batch]."""
        h = h.reshape(1, -1, h.shape[-1])  # [1, 6·5F, batch]
        affine = None
        if input_affine is not None:
            affine = (input_affine[0].reshape(1, -1), input_affine[1].reshape(1, -1))
        h = self.body[0](h, affine)
        for layer in self.body[1:]:
            h = layer(h)
        return self.concat(h)


def _band_selectors(steps: int = STEPS) -> torch.Tensor:
    """Return S [3, steps, steps] with S[k, s, t] = 1 where input step s = output step t + k − 1."""
    selectors = torch.zeros(3, steps, steps)
    for k in range(3):
        for t in range(steps):
            if 0 <= t + k - 1 < steps:
                selectors[k, t + k - 1, t] = 1.0
    return selectors


_BAND = _band_selectors()


def banded_weight(weight: torch.Tensor) -> torch.Tensor:
    """Return a kernel-3, padding-1 Conv1d weight [O, C, 3] as the matrix [5·C, 5·O] it applies.

    Rows are (input step, channel), columns (output step, channel), both time-major, so that
    conv1d(x)[:, o, t] = (x_time_major @ banded_weight)[:, t·O + o].
    """
    out, channels, _ = weight.shape
    return torch.einsum("kst,ock->scto", _BAND.to(weight.dtype), weight).reshape(STEPS * channels, STEPS * out)


class CNN1D(nn.Module):
    """1D-CNN (Park et al.): four kernel-3 convolutions along time (Conv → BatchNorm → ReLU), one linear."""

    def __init__(self, n_features: int, channels: int = 32, generator: torch.Generator | None = None) -> None:
        super().__init__()
        self.n_features, self.width = n_features, STEPS * n_features
        sizes = [N_JOINTS * n_features] + [channels] * 4
        self.convs = nn.ModuleList(nn.Conv1d(a, b, 3, padding=1)
                                   for a, b in zip(sizes[:-1], sizes[1:], strict=True))
        self.norms = nn.ModuleList(nn.BatchNorm1d(channels) for _ in range(4))
        self.linear = nn.Linear(channels * STEPS, 2)
        for module in [*self.convs, self.linear]:
            fan_in = module.weight[0].numel()
            uniform_(module.weight, 1 / math.sqrt(fan_in), generator)
            uniform_(module.bias, 1 / math.sqrt(fan_in), generator)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Return logits [batch, 2] for windows [batch, 6, 5F]; channels = joint × feature, length 5."""
        _check_windows(x, self.width)
        if self.training:
            return self._forward_banded(x)
        h = x.reshape(-1, N_JOINTS, STEPS, self.n_features).permute(0, 1, 3, 2)
        h = h.reshape(-1, N_JOINTS * self.n_features, STEPS)
        for conv, norm in self._layers():
            h = F.relu(norm(conv(h)))
        return self.linear(h.flatten(1))

    def _forward_banded(self, x: torch.Tensor) -> torch.Tensor:
        """Training forward: each Conv1d as h [batch, 5·C] @ banded weight [5·C, 5·O], time-major."""
        batch = x.shape[0]
        h = x.view(batch, N_JOINTS, STEPS, self.n_features).transpose(1, 2).reshape(batch, -1)
        for conv, norm in self._layers():
            mean, var, tracked = _running_stats(norm)
            if conv.bias is None or norm.momentum is None:
                raise ValueError("banded training needs biased convolutions and a fixed BatchNorm momentum")
            out = conv.weight.shape[0]
            z = torch.addmm(conv.bias.repeat(STEPS), h, banded_weight(conv.weight))
            z = F.batch_norm(z.view(batch * STEPS, out), mean, var, norm.weight,
                             norm.bias, True, norm.momentum, norm.eps)
            tracked.add_(1)
            h = F.relu(z).view(batch, -1)
        channels = self.linear.in_features // STEPS
        weight = self.linear.weight.view(2, channels, STEPS).transpose(1, 2).reshape(2, -1)
        return F.linear(h, weight, self.linear.bias)

    def _layers(self) -> list[tuple[nn.Conv1d, nn.BatchNorm1d]]:
        """Return the four (Conv1d, BatchNorm1d) layer pairs, input side first."""
        convs = cast(Iterable[nn.Conv1d], self.convs)
        norms = cast(Iterable[nn.BatchNorm1d], self.norms)
        return list(zip(convs, norms, strict=True))

    def forward_feature_major(self, h: torch.Tensor, input_affine: Affine | None = None) -> torch.Tensor:
        """Return logits [batch, 2] for windows laid out [6, 5F, batch], scaled by `input_affine` first."""
        x = h.permute(2, 0, 1)
        if input_affine is not None:
            x = x * input_affine[0] + input_affine[1]
        return self.forward(x.contiguous())


class NaiveMNN(nn.Module):
    """Reference MNN as six nn.Sequential called in a Python loop (tests and benchmarks only)."""

    def __init__(self, n_features: int, concat_layers: int = 2, hidden: int = HIDDEN) -> None:
        super().__init__()
        self.width = STEPS * n_features

        def joint_module() -> nn.Sequential:
            layers: list[nn.Module] = []
            size = self.width
            for _ in range(3):
                layers += [nn.Linear(size, hidden), nn.BatchNorm1d(hidden), nn.ReLU()]
                size = hidden
            return nn.Sequential(*layers, nn.Linear(hidden, 1), nn.BatchNorm1d(1))

        self.joint_modules = nn.ModuleList(joint_module() for _ in range(N_JOINTS))
        head: list[nn.Module] = []
        size = N_JOINTS
        for _ in range(concat_layers):
            head += [nn.Linear(size, hidden), nn.BatchNorm1d(hidden), nn.ReLU()]
            size = hidden
        self.concat = nn.Sequential(*head, nn.Linear(hidden, 2))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Return logits [batch, 2] for windows [batch, 6, 5F]."""
        return self.concat(torch.cat([m(x[:, j]) for j, m in enumerate(self.joint_modules)], dim=1))

    @torch.no_grad()
    def copy_from(self, batched: MNN) -> NaiveMNN:
        """Copy the weights and BatchNorm statistics of a batched MNN into the six sequentials."""
        for j, seq in enumerate(cast(Iterable[nn.Sequential], self.joint_modules)):
            linears = [m for m in seq if isinstance(m, nn.Linear)]
            norms = [m for m in seq if isinstance(m, nn.BatchNorm1d)]
            for layer, lin, bn in zip(cast(Iterable[JointLinearBN], batched.modules_net), linears, norms, strict=True):
                layer.copy_joint_into(j, lin, bn)
        head_linears = [m for m in self.concat if isinstance(m, nn.Linear)]
        head_norms = [m for m in self.concat if isinstance(m, nn.BatchNorm1d)]
        for i, layer in enumerate(cast(Iterable[JointLinearBN], batched.concat.hidden)):
            layer.copy_joint_into(0, head_linears[i], head_norms[i])
        head_linears[-1].weight.copy_(batched.concat.logits.weight[0])
        head_linears[-1].bias.copy_(batched.concat.logits.bias[0])
        return self


#: A detector's network: windows [batch, 6, 5F] (or [6, 5F, batch] feature-major) to logits [batch, 2].
DetectorNetwork = MNN | FC | CNN1D
#: Network classes by detector type name.
NETWORKS: dict[str, type[DetectorNetwork]] = {"mnn": MNN, "fc": FC, "cnn1d": CNN1D}


def build_network(kind: str, n_features: int, seed: int = 0, **arch: Any) -> DetectorNetwork:
    """Build a network of `kind` ('mnn', 'fc', 'cnn1d') for F features, initialized from `seed`."""
    if kind not in NETWORKS:
        raise ValueError(f"unknown network {kind!r}; known: {sorted(NETWORKS)}")
    generator = torch.Generator().manual_seed(seed)
    return NETWORKS[kind](n_features, generator=generator, **arch)


def count_parameters(network: nn.Module) -> int:
    """Return the number of learnable parameters (BatchNorm scale and shift included, running stats not)."""
    return sum(p.numel() for p in network.parameters())
