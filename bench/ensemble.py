"""One full DDPG update (critic, actor, targets) of K agents: one ensemble vs K separate agents.

Same batch size and network for both; the separate agents are K-independent ``EnsembleDDPG``
objects with K = 1 (the same code, one agent each), updated one after the other.

    python bench/ensemble.py [--agents 100] [--batch 256] [--hidden 64 256]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from common.agent import EnsembleDDPG
from common.config import AgentConfig
from common.types import Batch, Transitions


def batch(rng, k: int, b: int, d: int = 2) -> Batch:
    f = np.float32
    t = Transitions(rng.uniform(-1, 1, (k, b, d)).astype(f), rng.uniform(-1, 1, (k, b, d + 1)).astype(f),
                    rng.normal(size=(k, b)).astype(f), rng.uniform(-1, 1, (k, b, d)).astype(f),
                    np.full((k, b), 0.9, f), rng.random((k, b)) < 0.1)  # fmt: skip
    return Batch(t, np.ones((k, b), f), np.zeros((k, b), np.int64))


def split(b: Batch, j: int) -> Batch:
    return Batch(
        Transitions(*(x[j : j + 1] for x in b.data)), b.weight[j : j + 1], b.index[j : j + 1]
    )


def timed(fn, repeats: int) -> float:
    fn()  # warm-up
    t0 = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - t0) / repeats


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", type=int, default=100)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--hidden", type=int, nargs="+", default=[64, 256])
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    k = args.agents
    print(
        f"torch {torch.__version__}, {torch.get_num_threads()} threads, K = {k}, batch {args.batch}"
    )
    for h in args.hidden:
        cfg = AgentConfig(hidden=[h, h])
        ens = EnsembleDDPG(k, 2, 3, cfg)
        singles = [EnsembleDDPG(1, 2, 3, cfg, seed=j) for j in range(k)]
        b = batch(rng, k, args.batch)
        parts = [split(b, j) for j in range(k)]
        t_ens = timed(lambda ens=ens, b=b: ens.update(b), 5)
        t_sep = timed(
            lambda s=singles, p=parts: [a.update(x) for a, x in zip(s, p, strict=True)], 2
        )
        print(f"hidden 2×{h}: ensemble {t_ens * 1e3:8.1f} ms, separate {t_sep * 1e3:8.1f} ms, "
              f"ratio {t_sep / t_ens:5.1f} ×   ({k / t_ens:,.0f} agent-updates/s)")  # fmt: skip
        # A floor no implementation beats: an update has 10 products of (B × h)·(h × h) size
        # (5 forward passes, the critic's backward, the actor's backward through critic and actor).
        x, w = torch.randn(k, args.batch, h), torch.randn(k, h, h)
        t_mm = timed(lambda x=x, w=w: torch.bmm(x, w), 20)
        print(
            f"   floor: its 10 h×h products alone take {10 * t_mm * 1e3:6.1f} ms (bmm), so "
            f"no ensemble beats {t_sep / (10 * t_mm):4.1f} × against these separate agents here"
        )


if __name__ == "__main__":
    main()
