"""K independent MLPs with stacked weights, each layer one batched product for all K.

The forward and backward passes are written out (one ``torch.autograd.Function`` for the whole
network) so that each product takes its fastest memory layout on CPU: a layer with few outputs
(the critic's Q, the actor's d+1 actions) is a matrix–vector product, which MKL runs 3–10×
faster with the operands transposed when K > 1; the outer product of the critic's backward is
a broadcast, the ReLU backward masks the gradient in place, and a frozen network (the critic
during the actor update) computes no weight gradients. A 100-agent 2×64 update takes 13 % less
time than through autograd's own ``baddbmm`` and ``relu`` nodes (``bench/train.py``), with the
same arithmetic; the tests compare the two.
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


def _layer(a: torch.Tensor, w: torch.Tensor, b: torch.Tensor, relu: bool) -> torch.Tensor:
    """``relu?(a @ w + b)`` for stacked ``a`` (K, B, in), ``w`` (K, in, out), ``b`` (K, 1, out)."""
    if not relu and _thin(w):  # (K, out, B) = wᵀ aᵀ, returned as a (K, B, out) view
        return torch.baddbmm(b.transpose(1, 2), w.transpose(1, 2), a.transpose(1, 2)).transpose(
            1, 2
        )
    z = torch.baddbmm(b, a, w)
    return z.relu_() if relu else z


def _forward(x, weights, biases, inputs: list[torch.Tensor] | None = None) -> torch.Tensor:
    """All layers; ``inputs`` (if given) collects each layer's input for the backward pass."""
    last = len(weights) - 1
    for i, (w, b) in enumerate(zip(weights, biases, strict=True)):
        if inputs is not None:
            inputs.append(x)
        x = _layer(x, w, b, relu=i < last)
    return x


class _StackedMLPFunction(torch.autograd.Function):
    """All layers of the stack: inputs ``x, w_0 … w_{n−1}, b_0 … b_{n−1}``."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, *params: torch.Tensor) -> torch.Tensor:
        n = len(params) // 2
        inputs: list[torch.Tensor] = []
        out = _forward(x, params[:n], params[n:], inputs)
        ctx.save_for_backward(*inputs, *params[:n])
        return out

    @staticmethod
    def backward(ctx, g: torch.Tensor):
        saved = ctx.saved_tensors
        n = len(saved) // 2
        inputs, weights = saved[:n], saved[n:]
        need = ctx.needs_input_grad
        grad_w: list[torch.Tensor | None] = [None] * n
        grad_b: list[torch.Tensor | None] = [None] * n
        for i in reversed(range(n)):
            a, w = inputs[i], weights[i]
            if need[1 + i]:  # dL/dw = aᵀ g, as (gᵀ a)ᵀ where g is thin
                if _thin(w):
                    grad_w[i] = torch.bmm(g.transpose(1, 2), a).transpose(1, 2)
                else:
                    grad_w[i] = torch.bmm(a.transpose(1, 2), g)
            if need[1 + n + i]:
                grad_b[i] = g.sum(1, keepdim=True)
            if i == 0 and not need[0]:
                g = None
                break
            wt = w.transpose(1, 2)
            g = g * wt if w.shape[-1] == 1 else torch.bmm(g, wt)  # out = 1: an outer product
            if i > 0:  # through the ReLU whose output is this layer's input
                torch.ops.aten.threshold_backward.grad_input(g, a, 0, grad_input=g)
        return (g, *grad_w, *grad_b)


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

    def preactivation(self, x: torch.Tensor) -> torch.Tensor:
        """The last layer's output before the (optional) tanh."""
        # not ParameterList iteration: 4 µs a parameter, 5 % of a K = 1 update (six calls)
        weights = tuple(self.weights._parameters.values())
        biases = tuple(self.biases._parameters.values())
        if torch.is_grad_enabled():
            return _StackedMLPFunction.apply(x, *weights, *biases)
        return _forward(x, weights, biases)  # acting, targets: no autograd wrapper

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.preactivation(x)
        return torch.tanh(x) if self.out_tanh else x
