"""Wall time per decentralized episode of the 100-UAV swarm (K = 100 agents, one UAV each),
with the rollout (environment + acting + storing) and the updates timed apart.

Starts from a short common stage so that the buffers hold a realistic common part.

    python bench/train.py [--episodes 5] [--set section.key=value ...]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from common.algorithm.algorithm1 import build_swarm, decentralized_episode
from common.config_files import variant_config
from common.sim.default_scenarios import default_2d


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=5)
    ap.add_argument("--variant", default="rvsddpg")
    ap.add_argument("--set", action="append", default=["common.iterations=2000"])
    args = ap.parse_args()
    cfg = variant_config(args.variant, overrides=args.set)
    sc = default_2d()
    t0 = time.perf_counter()
    stage = build_swarm(sc, cfg, Path(tempfile.mkdtemp(prefix="rvsdrl-bench-train-")), fresh=True)
    print(f"common stage ({cfg.common.iterations} iterations): {time.perf_counter() - t0:.1f} s")
    rows = []
    for _ in range(args.episodes):
        t = time.perf_counter()
        m = decentralized_episode(stage)
        rows.append((time.perf_counter() - t, m["rollout_s"], m["update_s"], m["env_steps"]))
    rows = np.array(rows)
    steps = np.diff(np.r_[0, rows[:, 3]])
    k = stage.agent.k
    upd = cfg.decentralized.updates_per_episode
    print(
        f"{k} UAVs (one agent each, hidden {cfg.agent.hidden}), {upd} updates/episode, batch {cfg.agent.batch_size}"
    )
    print(f"episode wall time:    {rows[:, 0].mean():.3f} s (mean of {args.episodes})")
    print(
        f"  rollout:            {rows[:, 1].mean():.3f} s  ({steps.mean():,.0f} UAV-steps, env + actor + store)"
    )
    print(
        f"  updates:            {rows[:, 2].mean():.3f} s  ({rows[:, 2].mean() / max(upd, 1) * 1e3:.1f} ms per ensemble update)"
    )


if __name__ == "__main__":
    main()
