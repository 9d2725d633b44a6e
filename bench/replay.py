"""Rank-based PER cost: sample + priority update of a batch of 256.

1. one agent with 10^6 transitions: this project's replay (stale ranks merged when 10% are out of
   date) against a full re-sort of the buffer per batch (exact ranks, the naive way);
2. 100 agents with 10^5 transitions each, sampled and updated in one call, amortised over
   enough batches to include the re-ranks.

    python bench/replay.py [--size 1000000] [--agents 100] [--agent-size 100000]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from timing import timed  # bench/timing.py (scripts run from bench/)

from common.learning.replay import SwarmReplay
from common.learning.transition_store import TransitionStore
from common.types import Transitions


def filled(n: int, k: int, rng: np.random.Generator) -> SwarmReplay:
    store = TransitionStore(2, 3, n)
    z = np.zeros
    store.append(
        Transitions(
            z((n, 2), np.float32),
            z((n, 3), np.float32),
            rng.normal(size=n).astype(np.float32),
            z((n, 2), np.float32),
            z(n, np.float32),
            z(n, bool),
        )
    )
    rep = SwarmReplay(2, 3, n_agents=k, common=store)
    rep.update_priorities(np.tile(np.arange(n), (k, 1)), rng.exponential(size=(k, n)))
    for a in range(k):
        rep.rerank(a)
    return rep


def per_batch(rep: SwarmReplay, rng, batches: int, bsz: int = 256) -> float:
    t0 = time.perf_counter()
    for _ in range(batches):
        b = rep.sample(bsz, rng)
        rep.update_priorities(b.index, rng.exponential(size=b.index.shape))
    return (time.perf_counter() - t0) / batches


def full_sort_per_batch(rep: SwarmReplay, rng, batches: int, bsz: int = 256) -> float:
    """The naive exact method: argsort all priorities before every batch."""
    n = int(rep.size[0])
    cum = rep._cum[: n + 1]
    t0 = time.perf_counter()
    for _ in range(batches):
        order = np.argsort(-rep.prio[0, :n])
        u = (np.arange(bsz) + rng.random(bsz)) / bsz * cum[n]
        idx = order[np.searchsorted(cum, u) - 1]
        rep.prio[0, idx] = rng.exponential(size=bsz)
    return (time.perf_counter() - t0) / batches


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=1_000_000)
    ap.add_argument("--agents", type=int, default=100)
    ap.add_argument("--agent-size", type=int, default=100_000)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    rep = filled(args.size, 1, rng)
    ours = per_batch(rep, rng, 2000)
    naive = full_sort_per_batch(rep, rng, 10)
    print(f"one agent, {args.size:,} transitions, batch 256 (sample + priority update):")
    print(f"  this replay (amortised re-rank): {ours * 1e3:8.3f} ms   (target ≤ 1 ms)")
    print(f"  full re-sort per batch:          {naive * 1e3:8.3f} ms")
    print(f"  ratio:                           {naive / ours:8.1f} ×")
    swarm = filled(args.agent_size, args.agents, rng)
    batches = 200  # ≥ 2 re-rank rounds at 10% stale, 256 per batch, 10^5 per agent
    t = per_batch(swarm, rng, batches)
    t_draw = timed(lambda: swarm.draw(256, rng), batches)
    t_sample = timed(lambda: swarm.sample(256, rng), batches)
    print(
        f"{args.agents} agents × {args.agent_size:,} transitions, batch 256 each, one call for all:"
    )
    print(f"  PER draw (ranks, IS weights, store rows): {t_draw * 1e3:8.3f} ms   (target ≤ 1 ms)")
    print(f"  + gathering the 25,600 transitions:       {t_sample * 1e3:8.3f} ms")
    print(f"  + priority update and re-ranks:           {t * 1e3:8.3f} ms (amortised)")
    per = t - (t_sample - t_draw)
    print(f"  PER alone (draw, update, re-ranks):       {per * 1e3:8.3f} ms (amortised, no gather)")
    full = timed(lambda: np.argsort(-swarm.prio[:, : args.agent_size], axis=1), 3)
    print(f"  (a full argsort of all {args.agents} buffers: {full * 1e3:8.1f} ms per batch)")


if __name__ == "__main__":
    main()
