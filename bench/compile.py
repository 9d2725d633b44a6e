"""The critic's loss, forward and backward, for K stacked critics: the hand-written autograd
Function of ``StackedMLP`` against autograd's own ``baddbmm``/``relu`` nodes, and against those
compiled by ``torch.compile`` (inductor fuses the elementwise passes), interleaved, best of
``--rounds``. On the AMD Zen 3 2-core machine inductor took 0.85–0.92 × the hand-written time at
2×64 and 1.03 × at 2×256: the fusion is worth at most ~15 % of the critic's part of a narrow
update, and the update is not compiled (its partial ensembles change K between calls).

    python bench/compile.py [--agents 100] [--batch 256] [--hidden 64 256] [--rounds 7]
"""

from __future__ import annotations

import argparse

import torch
from timing import timed  # bench/timing.py (scripts run from bench/)

from common.learning.stacked_mlp import StackedMLP


def autograd_net(x: torch.Tensor, weights, biases) -> torch.Tensor:
    """The same network through autograd's own nodes."""
    last = len(weights) - 1
    for i, (w, b) in enumerate(zip(weights, biases, strict=True)):
        x = torch.baddbmm(b, x, w)
        x = torch.relu(x) if i < last else x
    return x


def ways_for(k: int, b: int, n_in: int, h: int) -> dict[str, object]:
    """The three ways of one critic loss's gradients at width ``h``, each a call of no arguments."""
    gen = torch.Generator().manual_seed(0)
    net = StackedMLP(k, [n_in, h, h, 1], False, gen)
    ws, bs = list(net.weights), list(net.biases)
    params = [*ws, *bs]
    x, y, w = torch.randn(k, b, n_in), torch.randn(k, b), torch.rand(k, b)

    def loss(q: torch.Tensor) -> torch.Tensor:
        return (w * (q.squeeze(-1) - y) ** 2).mean(1).sum()

    compiled = torch.compile(lambda: loss(autograd_net(x, ws, bs)))
    return {
        "hand-written (StackedMLP)": lambda: torch.autograd.grad(loss(net(x)), params),
        "autograd nodes": lambda: torch.autograd.grad(loss(autograd_net(x, ws, bs)), params),
        "torch.compile (inductor)": lambda: torch.autograd.grad(compiled(), params),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", type=int, default=100)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--hidden", type=int, nargs="+", default=[64, 256])
    ap.add_argument("--inputs", type=int, default=25, help="critic inputs (5 octaves in 2-D: 25)")
    ap.add_argument("--rounds", type=int, default=7)
    args = ap.parse_args()
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, K = {args.agents},"
        f" batch {args.batch}"
    )
    for h in args.hidden:
        ways = ways_for(args.agents, args.batch, args.inputs, h)
        for fn in ways.values():  # compiles, and grows the heap, before any timing
            for _ in range(3):
                fn()
        best = dict.fromkeys(ways, float("inf"))
        for _ in range(args.rounds):  # interleaved: the machine's drift hits every way alike
            for name, fn in ways.items():
                best[name] = min(best[name], timed(fn, 20))
        base = best["hand-written (StackedMLP)"]
        for name, t in best.items():
            print(f"2×{h} {name:27s} {t * 1e3:7.2f} ms, {t / base:4.2f} × the hand-written")


if __name__ == "__main__":
    main()
