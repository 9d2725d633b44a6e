"""Compile the numba kernels into their on-disk cache once, at set-up, so that a first run does
not spend its first half-minute compiling: a tiny training of both stages (RRG, replay, env,
graph lookahead, evaluation) on a small map, in a temporary folder that is deleted after.

``./dev.sh setup`` (and so ``./dev.sh demo`` and ``./dev.sh test``) runs
``python -m rvsdrl.warmup``; a run without it compiles the same kernels the first time instead.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from common.algorithm.algorithm1 import run_training
from common.config_files import variant_config
from common.sim.scenario import Scenario

TINY_BUDGET = [
    "common.iterations=150",
    "common.warmup_transitions=100",
    "common.checkpoint_every=50",
    "guidance.backup_every=50",
    "decentralized.episodes=2",
    "decentralized.updates_per_episode=2",
    "decentralized.warmup_transitions=10",
    "decentralized.eval_every=1",
    "agent.batch_size=32",
    "env.max_steps=20",
    "env.route_step=null",
]


def warm_up(dim: int) -> None:
    """One tiny ``rvsddpg`` training in ``dim`` dimensions (the kernels specialise on it)."""
    box = [(0.0, 4.0)] * dim
    sc = Scenario(
        name=f"warmup-{dim}d",
        dim=dim,
        bounds=box,
        obstacles=[{"center": [2.0] * dim, "radius": 0.5}],
        goal={"center": [3.5] * dim, "radius": 0.4},
        starts=[[0.5] * dim, [1.0] + [0.5] * (dim - 1)],
    )
    with tempfile.TemporaryDirectory(prefix="rvsdrl-warmup-") as tmp:
        run_training(sc, variant_config("rvsddpg", overrides=TINY_BUDGET), Path(tmp) / "run")


def main() -> None:
    t0 = time.monotonic()
    for dim in (2, 3):
        warm_up(dim)
    print(f"numba kernels compiled and cached in {time.monotonic() - t0:.0f} s")


if __name__ == "__main__":
    main()
