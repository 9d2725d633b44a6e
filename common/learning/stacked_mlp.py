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


def _split(x: torch.Tensor, dt: torch.dtype) -> torch.Tensor:
    """``[hi, lo]`` in ``dt`` with ``hi + lo ≈ x``: an fp32 input keeps its resolution through
    a low-precision product (with the weights stacked twice, ``[w; w]``)."""
    hi = x.to(dt)
    return torch.cat([hi, (x - hi.to(x.dtype)).to(dt)], -1)


def _forward_lp(x, weights, biases, dt: torch.dtype, saved: list | None = None) -> torch.Tensor:
    """All layers with the hidden products in ``dt`` (bf16) and the last layer in fp32.

    The first layer's input is split (``_split``), so the observation is not rounded; the last
    hidden activation is cast up once, so Q and the actions keep fp32 resolution. ``saved``
    collects what the backward pass needs: each low-precision layer's input and the last one's
    input in both precisions."""
    last = len(weights) - 1
    a = _split(x, dt)
    for i in range(last):
        w = weights[i].to(dt)
        if i == 0:
            w = torch.cat([w, w], 1)
        if saved is not None:
            saved += [a, w]
        a = torch.baddbmm(biases[i].to(dt), a, w).relu_()
    a32 = a.to(x.dtype)
    if saved is not None:
        saved += [a, a32]
    return _layer(a32, weights[last], biases[last], relu=False)


def _backward_lp(g: torch.Tensor, saved, weights, need) -> tuple:
    """The gradients of ``_forward_lp``: weight and bias gradients in fp32, products in bf16."""
    n = len(weights)
    last = n - 1
    grad_w: list[torch.Tensor | None] = [None] * n
    grad_b: list[torch.Tensor | None] = [None] * n
    a16, a32 = saved[-2], saved[-1]
    w = weights[last]
    if need[1 + last]:
        grad_w[last] = _grad_w(a32, g, w)
    if need[1 + n + last]:
        grad_b[last] = g.sum(1, keepdim=True)
    dt = a16.dtype
    w16t = w.to(dt).transpose(1, 2)
    g = g.to(dt)
    g = g * w16t if w.shape[-1] == 1 else torch.bmm(g, w16t)
    torch.ops.aten.threshold_backward.grad_input(g, a16, 0, grad_input=g)
    for i in reversed(range(last)):
        a, w16 = saved[2 * i], saved[2 * i + 1]
        if need[1 + i]:
            gw = torch.bmm(a.transpose(1, 2), g).to(weights[i].dtype)
            grad_w[i] = gw[:, : gw.shape[1] // 2] + gw[:, gw.shape[1] // 2 :] if i == 0 else gw
        if need[1 + n + i]:
            grad_b[i] = g.sum(1, keepdim=True).to(weights[i].dtype)
        if i == 0:
            if not need[0]:
                return (None, *grad_w, *grad_b)
            d_in = weights[0].shape[1]
            g_x = torch.bmm(g, w16[:, :d_in].transpose(1, 2)).to(weights[0].dtype)
            return (g_x, *grad_w, *grad_b)
        g = torch.bmm(g, w16.transpose(1, 2))
        torch.ops.aten.threshold_backward.grad_input(g, a, 0, grad_input=g)
    raise AssertionError("unreachable: the loop ends at the first layer")


def _grad_w(a: torch.Tensor, g: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """dL/dw = aᵀ g, as (gᵀ a)ᵀ where g is thin."""
    if _thin(w):
        return torch.bmm(g.transpose(1, 2), a).transpose(1, 2)
    return torch.bmm(a.transpose(1, 2), g)


class _StackedMLPFunction(torch.autograd.Function):
    """All layers of the stack: inputs ``x, dt, w_0 … w_{n−1}, b_0 … b_{n−1}``; ``dt`` the
    dtype of the hidden products (None: the parameters' own)."""

    @staticmethod
    def forward(ctx, x: torch.Tensor, dt: torch.dtype | None, *params: torch.Tensor):
        n = len(params) // 2
        saved: list[torch.Tensor] = []
        if dt is None:
            out = _forward(x, params[:n], params[n:], saved)
        else:
            out = _forward_lp(x, params[:n], params[n:], dt, saved)
        ctx.lp = dt is not None
        ctx.save_for_backward(*saved, *params[:n])
        return out

    @staticmethod
    def backward(ctx, g: torch.Tensor):
        saved = ctx.saved_tensors
        need = (ctx.needs_input_grad[0], *ctx.needs_input_grad[2:])
        if ctx.lp:
            n = len(ctx.needs_input_grad[2:]) // 2
            g_x, *grads = _backward_lp(g, saved[:-n], saved[-n:], need)
            return (g_x, None, *grads)
        n = len(saved) // 2
        inputs, weights = saved[:n], saved[n:]
        grad_w: list[torch.Tensor | None] = [None] * n
        grad_b: list[torch.Tensor | None] = [None] * n
        for i in reversed(range(n)):
            a, w = inputs[i], weights[i]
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
        self.compute_dtype: torch.dtype | None = None  # of the hidden products; None: fp32

    def preactivation(self, x: torch.Tensor) -> torch.Tensor:
        """The last layer's output before the (optional) tanh."""
        # not ParameterList iteration: 4 µs a parameter, 5 % of a K = 1 update (six calls)
        weights = tuple(self.weights._parameters.values())
        biases = tuple(self.biases._parameters.values())
        dt = self.compute_dtype if len(weights) > 1 else None  # one layer: nothing to gain
        if torch.is_grad_enabled():
            return _StackedMLPFunction.apply(x, dt, *weights, *biases)
        if dt is None:  # acting, targets: no autograd wrapper
            return _forward(x, weights, biases)
        return _forward_lp(x, weights, biases, dt)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.preactivation(x)
        return torch.tanh(x) if self.out_tanh else x
