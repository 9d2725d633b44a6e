"""RRG growth rate at 10^5 vertices in 2-D: grid index against a brute-force nearest/near scan.

Grows the graph on the default 2-D map to ``--start`` vertices, then times the iterations from
there to ``--vertices`` once with the grid index and once, from the same state, with the
brute-force version of the same loop (the graphs must come out identical). Also times turning
the new edges into transitions through the environment step.

    python bench/rrg.py [--vertices 100000] [--start 90000]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from common.algorithm.graph_transitions import edge_transitions
from common.algorithm.rrg import RRG, kf_zeta
from common.config import EnvConfig
from common.sim.default_scenarios import default_2d
from common.sim.env import Dynamics


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vertices", type=int, default=100_000)
    ap.add_argument("--start", type=int, default=90_000)
    args = ap.parse_args()
    sc, cfg = default_2d(), EnvConfig()
    zeta = kf_zeta(sc)
    rng = np.random.default_rng(0)
    g = RRG(sc, cfg.step_min, cfg.step_max, zeta)
    pts, steps = g.sample(args.vertices - 1, rng)
    k = args.start - 1
    t0 = time.perf_counter()
    g.grow(pts[:k], steps[:k])
    warm = time.perf_counter() - t0
    snapshot = g.state_dict()
    rest = slice(k, args.vertices - 1)
    t0 = time.perf_counter()
    edges = g.grow(pts[rest], steps[rest])
    fast = time.perf_counter() - t0
    brute = RRG(sc, cfg.step_min, cfg.step_max, zeta, brute=True)
    brute.load_state_dict(snapshot)
    t0 = time.perf_counter()
    brute_edges = brute.grow(pts[rest], steps[rest])
    slow = time.perf_counter() - t0
    assert np.array_equal(edges.src, brute_edges.src) and np.array_equal(edges.dst, brute_edges.dst)
    n = rest.stop - rest.start
    t0 = time.perf_counter()
    t, stats = edge_transitions(Dynamics(sc, cfg), g.vertices, edges.src, edges.dst)
    trans = time.perf_counter() - t0
    print(f"default 2-D map, ζ = {zeta:.2f} (Karaman–Frazzoli bound), Δs ~ U[0.01, 2]")
    print(f"grown to {args.start:,} vertices in {warm:.2f} s; then {args.start:,} → {g.n:,}:")
    print(f"grid index:   {n / fast:12,.0f} vertices/s   (target ≥ 20,000)")
    print(f"brute force:  {n / slow:12,.0f} vertices/s   (identical graph)")
    print(f"ratio:        {slow / fast:12.1f} ×")
    print(
        f"edges: {g.n_edges:,} in all, {len(edges.src):,} new; their {stats.transitions:,} transitions"
        f" in {trans:.2f} s ({stats.transitions / trans:,.0f}/s, {stats.collisions / max(stats.transitions, 1):.2%} collisions)"
    )


if __name__ == "__main__":
    main()
