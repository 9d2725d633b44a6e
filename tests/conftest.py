"""Shared test helpers: random scenarios in any dimension; one CPU thread per process."""

from __future__ import annotations

import os

# The tests' networks are tiny: a second torch thread only adds synchronisation, and where the
# other core is busy (the swarm tests' own processes, a loaded machine) a two-thread training
# took 163 s against 40 s with one. Set before torch is imported; the processes tests start
# inherit it.
for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from common.sim.scenario import Scenario  # noqa: E402


def random_scenario(rng: np.random.Generator, dim: int, n_obstacles: int = 8) -> Scenario:
    """A random valid scenario in [0, 10]^dim with ball obstacles, a goal and 5 starts."""
    low, high = 0.0, 10.0
    goal_r = rng.uniform(0.3, 1.0)
    goal_c = rng.uniform(low + goal_r, high - goal_r, size=dim)
    obstacles = []
    while len(obstacles) < n_obstacles:
        r = rng.uniform(0.2, 1.5)
        c = rng.uniform(low, high, size=dim)
        if np.linalg.norm(c - goal_c) > r + goal_r + 0.1:
            obstacles.append({"center": c.tolist(), "radius": float(r)})
    starts = []
    while len(starts) < 5:
        p = rng.uniform(low, high, size=dim)
        free = all(
            np.linalg.norm(p - np.array(o["center"])) > o["radius"] + 0.05 for o in obstacles
        )
        if free and np.linalg.norm(p - goal_c) > goal_r + 0.05:
            starts.append(p.tolist())
    return Scenario(
        dim=dim,
        bounds=[(low, high)] * dim,
        obstacles=obstacles,
        goal={"center": goal_c.tolist(), "radius": float(goal_r)},
        starts=starts,
    )


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
