"""The hand-written forward/backward of the stacked MLP equals autograd through plain layers."""

from __future__ import annotations

import pytest
import torch

from common.learning.stacked_mlp import StackedMLP


def reference(net: StackedMLP, x: torch.Tensor) -> torch.Tensor:
    """The same network as plain autograd ops: ``relu(x @ w + b)`` layer by layer."""
    last = len(net.weights) - 1
    for i, (w, b) in enumerate(zip(net.weights, net.biases, strict=True)):
        x = x @ w + b
        if i < last:
            x = torch.relu(x)
    return torch.tanh(x) if net.out_tanh else x


@pytest.mark.parametrize(
    "sizes", [[5, 16, 16, 1], [3, 12, 4], [2, 9, 9, 9, 3], [4, 1], [6, 20, 16]]
)
@pytest.mark.parametrize("frozen", [False, True])
@pytest.mark.parametrize("k", [1, 3])  # one agent keeps the plain layout of thin layers
def test_forward_and_every_gradient_equal_autograd(sizes: list[int], frozen: bool, k: int) -> None:
    gen = torch.Generator().manual_seed(len(sizes))
    net = StackedMLP(k, sizes, out_tanh=sizes[-1] > 1, gen=gen).double()
    for p in net.parameters():
        p.requires_grad_(not frozen)
    x = torch.randn(k, 7, sizes[0], dtype=torch.float64, generator=gen, requires_grad=True)
    upstream = torch.randn(k, 7, sizes[-1], dtype=torch.float64, generator=gen)

    wrt = [x] if frozen else [x, *net.parameters()]
    out = net(x)
    grads = torch.autograd.grad((out * upstream).sum(), wrt)
    ref = reference(net, x)
    ref_grads = torch.autograd.grad((ref * upstream).sum(), wrt)
    torch.testing.assert_close(out, ref, rtol=1e-12, atol=1e-12)
    for g, r in zip(grads, ref_grads, strict=True):
        torch.testing.assert_close(g, r, rtol=1e-10, atol=1e-12)
    assert (out > -1).any() and (grads[0] != 0).any()


def test_gradcheck_through_a_non_contiguous_upstream_gradient() -> None:
    """The actor loss ``-Q.mean()`` sends an expanded (stride 0) gradient back; gradcheck it."""
    gen = torch.Generator().manual_seed(1)
    net = StackedMLP(2, [3, 6, 6, 1], out_tanh=False, gen=gen).double()
    x = torch.randn(2, 5, 3, dtype=torch.float64, generator=gen, requires_grad=True)
    assert torch.autograd.gradcheck(lambda x, *p: net(x).mean(), (x, *net.parameters()))


def test_input_gradient_only_when_asked() -> None:
    gen = torch.Generator().manual_seed(2)
    net = StackedMLP(2, [3, 8, 2], out_tanh=True, gen=gen)
    x = torch.randn(2, 4, 3, generator=gen)  # an observation: needs no gradient
    net(x).sum().backward()
    assert x.grad is None and all(p.grad is not None for p in net.parameters())
