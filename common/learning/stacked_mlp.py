"""K independent MLPs with stacked weights, each layer one batched product for all K.

The forward and backward passes are written out (one ``torch.autograd.Function`` for the whole
network) so that each product takes its fastest memory layout on CPU: a layer with few outputs
(the critic's Q, the actor's d+1 actions) is a matrix–vector product, which MKL runs 3–10×
faster with the operands transposed when K > 1; the outer product of the critic's backward is
a broadcast, the ReLU backward masks the gradient in place, and a frozen network (the critic
during the actor update) computes no weight gradients. A 100-agent 2×64 update takes 13 % less
time than through autograd's own ``baddbmm`` and ``relu`` nodes (``bench/train.py``), with the
same arithmetic; the tests compare the two.

Mixed precision (``compute = torch.bfloat16``): the wide layers (more than ``SMALL_OUT`` inputs
and outputs, the hidden h×h products that dominate an update) multiply in bf16 on CPUs with
native bf16 units (AMX / AVX512-BF16); thin layers, the output, every gradient handed to the
optimiser and the parameters themselves stay fp32.
"""

from __future__ import annotations

import itertools
import math

import torch
from torch import nn

SMALL_OUT = 8  # layers with at most this many outputs run transposed (matrix–vector shaped)


def _thin(w: torch.Tensor) -> bool:
    """A layer whose products run transposed: few outputs, K > 1 (one agent: plain is faster)."""
    return w.shape[-1] <= SMALL_OUT and w.shape[0] > 1


def _dtype(w: torch.Tensor, compute: torch.dtype | None) -> torch.dtype:
    """The dtype a layer multiplies in: ``compute`` for wide layers, else the weights' own."""
    wide = w.shape[-1] > SMALL_OUT and w.shape[-2] > SMALL_OUT
    return compute if wide and compute is not None else w.dtype


def _layer(a: torch.Tensor, w: torch.Tensor, b: torch.Tensor, relu: bool) -> torch.Tensor:
    """``relu?(a @ w + b)`` for stacked ``a`` (K, B, in), ``w`` (K, in, out), ``b`` (K, 1, out)
    (all of one dtype)."""
    if not relu and _thin(w):  # (K, out, B) = wᵀ aᵀ, returned as a (K, B, out) view
        return torch.baddbmm(b.transpose(1, 2), w.transpose(1, 2), a.transpose(1, 2)).transpose(
            1, 2
        )
    z = torch.baddbmm(b, a, w)
    return z.relu_() if relu else z


def _forward(
    x, weights, biases, compute: torch.dtype | None = None,
    inputs: list[torch.Tensor] | None = None, used: list[torch.Tensor] | None = None,
) -> torch.Tensor:  # fmt: skip
    """All layers; ``inputs`` and ``used`` (if given) collect each layer's input and weights as
    it multiplied them (cast to its dtype), for the backward pass. The output has the input's
    dtype."""
    out_dtype, last = x.dtype, len(weights) - 1
    for i, (w, b) in enumerate(zip(weights, biases, strict=True)):
        dt = _dtype(w, compute)
        x, w, b = x.to(dt), w.to(dt), b.to(dt)
        if inputs is not None:
            inputs.append(x)
            used.append(w)
        x = _layer(x, w, b, relu=i < last)
    return x.to(out_dtype)


class _StackedMLPFunction(torch.autograd.Function):
    """All layers of the stack: inputs ``x, w_0 … w_{n−1}, b_0 … b_{n−1}``."""

    @staticmethod
    def forward(
        ctx, compute: torch.dtype | None, x: torch.Tensor, *params: torch.Tensor
    ) -> torch.Tensor:
        n = len(params) // 2
        ctx.dtypes = (x.dtype, params[0].dtype)
        inputs: list[torch.Tensor] = []
        used: list[torch.Tensor] = []
        out = _forward(x, params[:n], params[n:], compute, inputs, used)
        ctx.save_for_backward(*inputs, *used)
        return out

    @staticmethod
    def backward(ctx, g: torch.Tensor):
        saved = ctx.saved_tensors
        n = len(saved) // 2
        inputs, weights = saved[:n], saved[n:]
        need = ctx.needs_input_grad[1:]  # after ``compute``
        x_dtype, p_dtype = ctx.dtypes
        grad_w: list[torch.Tensor | None] = [None] * n
        grad_b: list[torch.Tensor | None] = [None] * n
        for i in reversed(range(n)):
            a, w = inputs[i], weights[i]
            g = g.to(a.dtype)
            if need[1 + i]:  # dL/dw = aᵀ g, as (gᵀ a)ᵀ where g is thin
                if _thin(w):
                    grad_w[i] = torch.bmm(g.transpose(1, 2), a).transpose(1, 2).to(p_dtype)
                else:
                    grad_w[i] = torch.bmm(a.transpose(1, 2), g).to(p_dtype)
            if need[1 + n + i]:
                grad_b[i] = g.to(p_dtype).sum(1, keepdim=True)
            if i == 0 and not need[0]:
                g = None
                break
            wt = w.transpose(1, 2)
            g = g * wt if w.shape[-1] == 1 else torch.bmm(g, wt)  # out = 1: an outer product
            if i > 0:  # through the ReLU whose output is this layer's input
                torch.ops.aten.threshold_backward.grad_input(g, a, 0, grad_input=g)
        return (None, None if g is None else g.to(x_dtype), *grad_w, *grad_b)


class StackedMLP(nn.Module):
    """K independent MLPs with ReLU hidden layers; input (K, B, in) → output (K, B, out)."""

    def __init__(
        self, k: int, sizes: list[int], out_tanh: bool, gen: torch.Generator,
        compute: torch.dtype | None = None,
    ) -> None:  # fmt: skip
        super().__init__()
        # dtype of the wide layers' products (None: the weights'); not saved, weights are fp32
        self.compute = compute
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in itertools.pairwise(sizes):
            bound = 1.0 / math.sqrt(fan_in)  # torch.nn.Linear's default initialisation
            w = (torch.rand(k, fan_in, fan_out, generator=gen) * 2 - 1) * bound
            b = (torch.rand(k, 1, fan_out, generator=gen) * 2 - 1) * bound
            self.weights.append(nn.Parameter(w))
            self.biases.append(nn.Parameter(b))
        self.out_tanh = out_tanh

    def preactivation(self, x: torch.Tensor) -> torch.Tensor:
        """The last layer's output before the (optional) tanh."""
        # not ParameterList iteration: 4 µs a parameter, 5 % of a K = 1 update (six calls)
        weights = tuple(self.weights._parameters.values())
        biases = tuple(self.biases._parameters.values())
        if torch.is_grad_enabled():
            return _StackedMLPFunction.apply(self.compute, x, *weights, *biases)
        return _forward(x, weights, biases, self.compute)  # acting, targets: no autograd

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.preactivation(x)
        return torch.tanh(x) if self.out_tanh else x
