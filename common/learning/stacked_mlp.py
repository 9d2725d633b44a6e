"""K independent MLPs with stacked weights, each layer one batched product for all K.

The forward and backward passes are written out (one ``torch.autograd.Function`` for the whole
network) so that each product takes its fastest memory layout on CPU: a layer with few outputs
(the critic's Q, the actor's d+1 actions) is a matrix–vector product, which MKL runs 3–10×
faster with the operands transposed when K > 1; the outer product of the critic's backward is
a broadcast, a hidden layer adds its bias and applies its ReLU in one pass, the ReLU backward
masks the gradient in place, and a frozen network (the critic during the actor update) computes
no weight gradients. A 100-agent 2×64 update takes 13 % less time than through autograd's own
``baddbmm`` and ``relu`` nodes (``bench/train.py``), with the same arithmetic; the tests compare
the two.
"""

from __future__ import annotations

import contextlib
import itertools
import math

import torch
from torch import nn

SMALL_OUT = 8  # layers with at most this many outputs run transposed (matrix–vector shaped)


def _thin(w: torch.Tensor) -> bool:
    """A layer whose products run transposed: few outputs, K > 1 (one agent: plain is faster)."""
    return w.shape[-1] <= SMALL_OUT and w.shape[0] > 1


def _layer(a: torch.Tensor, w: torch.Tensor, b: torch.Tensor, relu: bool) -> torch.Tensor:
    """``relu?(a @ w + b)`` for stacked ``a`` (K, B, in), ``w`` (K, in, out), ``b`` (K, 1, out)."""
    if not relu and _thin(w):  # (K, out, B) = wᵀ aᵀ, returned as a (K, B, out) view
        return torch.baddbmm(b.transpose(1, 2), w.transpose(1, 2), a.transpose(1, 2)).transpose(
            1, 2
        )
    if relu:  # bias and ReLU in one pass: 1.2× a bf16 layer (baddbmm first copies b into z)
        return torch.ops.aten._add_relu_(torch.bmm(a, w), b)
    return torch.baddbmm(b, a, w)


_ONEDNN = torch.backends.mkldnn.matmul


@contextlib.contextmanager
def bf16_products(on: bool = True):
    """Inside, fp32 products run on oneDNN with bf16 operands and fp32 accumulation, where the
    CPU multiplies bf16 natively (torch checks; elsewhere, and on CUDA, they stay fp32). A
    process-wide torch setting while it lasts, so only this thread multiplies meanwhile."""
    if not on:
        yield
        return
    saved = _ONEDNN.fp32_precision
    _ONEDNN.fp32_precision = "bf16"
    try:
        yield
    finally:
        _ONEDNN.fp32_precision = saved


def _forward(
    x, weights, biases, inputs: list[torch.Tensor] | None = None, bf16: bool = False
) -> torch.Tensor:
    """All layers; ``inputs`` (if given) collects each layer's input for the backward pass.
    ``bf16``: the hidden h×h products in bf16 (``bf16_products``); the first layer (the
    observation keeps its fp32 resolution) and the output layer (Q) stay fp32."""
    last = len(weights) - 1
    for i, (w, b) in enumerate(zip(weights, biases, strict=True)):
        if inputs is not None:
            inputs.append(x)
        with bf16_products(bf16 and 0 < i < last):
            x = _layer(x, w, b, relu=i < last)
    return x


def _grad_w(a: torch.Tensor, g: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """dL/dw = aᵀ g, as (gᵀ a)ᵀ where g is thin."""
    if _thin(w):
        return torch.bmm(g.transpose(1, 2), a).transpose(1, 2)
    return torch.bmm(a.transpose(1, 2), g)


class _StackedMLPFunction(torch.autograd.Function):
    """All layers of the stack: inputs ``x, bf16, w_0 … w_{n−1}, b_0 … b_{n−1}``; ``bf16``:
    the products of the hidden layers' weights in bf16 (``_forward``), backward included."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, bf16: bool, *params: torch.Tensor):
        n = len(params) // 2
        saved: list[torch.Tensor] = []
        out = _forward(x, params[:n], params[n:], saved, bf16)
        ctx.bf16 = bf16
        ctx.save_for_backward(*saved, *params[:n])
        return out

    @staticmethod
    def backward(ctx, g: torch.Tensor):
        saved = ctx.saved_tensors
        need = (ctx.needs_input_grad[0], *ctx.needs_input_grad[2:])
        n = len(saved) // 2
        inputs, weights = saved[:n], saved[n:]
        grad_w: list[torch.Tensor | None] = [None] * n
        grad_b: list[torch.Tensor | None] = [None] * n
        for i in reversed(range(n)):
            a, w = inputs[i], weights[i]
            with bf16_products(ctx.bf16 and i < n - 1):  # all but the output layer's
                if need[1 + i]:
                    grad_w[i] = _grad_w(a, g, w)
                if need[1 + n + i]:
                    grad_b[i] = g.sum(1, keepdim=True)
                if i == 0 and not need[0]:
                    g = None
                    break
                wt = w.transpose(1, 2)
                g = g * wt if w.shape[-1] == 1 else torch.bmm(g, wt)  # out = 1: an outer product
            if i > 0:  # through the ReLU whose output is this layer's input
                torch.ops.aten.threshold_backward.grad_input(g, a, 0, grad_input=g)
        return (g, None, *grad_w, *grad_b)


class StackedMLP(nn.Module):
    """K independent MLPs with ReLU hidden layers; input (K, B, in) → output (K, B, out)."""

    def __init__(self, k: int, sizes: list[int], out_tanh: bool, gen: torch.Generator) -> None:
        super().__init__()
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in itertools.pairwise(sizes):
            bound = 1.0 / math.sqrt(fan_in)  # torch.nn.Linear's default initialisation
            w = (torch.rand(k, fan_in, fan_out, generator=gen) * 2 - 1) * bound
            b = (torch.rand(k, 1, fan_out, generator=gen) * 2 - 1) * bound
            self.weights.append(nn.Parameter(w))
            self.biases.append(nn.Parameter(b))
        self.out_tanh = out_tanh
        self.bf16 = False  # the hidden layers' products in bf16 (``bf16_products``)

    def preactivation(self, x: torch.Tensor) -> torch.Tensor:
        """The last layer's output before the (optional) tanh."""
        # not ParameterList iteration: 4 µs a parameter, 5 % of a K = 1 update (six calls)
        weights = tuple(self.weights._parameters.values())
        biases = tuple(self.biases._parameters.values())
        if torch.is_grad_enabled():
            return _StackedMLPFunction.apply(x, self.bf16, *weights, *biases)
        return _forward(x, weights, biases, bf16=self.bf16)  # acting, targets: no autograd

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.preactivation(x)
        return torch.tanh(x) if self.out_tanh else x
