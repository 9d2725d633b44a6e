"""Built-in scenarios in the paper's spirit (Section IV.A): 11 ball obstacles, one goal ball,
100 UAV start points, meant for the step range (0.01, 2).

The obstacles leave passages of 0.3–1.5 units in a 10-unit arena, so a 2-unit step is coarse
compared with the gaps (the situation where a variable step size pays off). Starts are drawn
once from a fixed seed in the lower-left corner region, away from the goal in the opposite corner.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from common.sim.scenario import Scenario, ScenarioError, read_scenario_file

_OBSTACLES_2D = [
    ((3.2, 3.3), 0.7),
    ((2.3, 5.6), 1.0),
    ((5.4, 2.3), 1.0),
    ((4.9, 5.0), 0.9),
    ((2.0, 8.2), 0.8),
    ((8.2, 2.0), 0.8),
    ((7.2, 4.4), 0.9),
    ((4.4, 7.4), 0.9),
    ((6.9, 6.9), 0.8),
    ((8.9, 6.4), 0.6),
    ((6.4, 8.9), 0.6),
]
_GOAL_2D = ((8.9, 8.9), 0.5)

_OBSTACLES_3D = [
    ((3.3, 3.3, 3.3), 1.0),
    ((2.4, 6.0, 3.0), 1.2),
    ((6.0, 2.4, 3.0), 1.2),
    ((3.0, 3.0, 6.6), 1.2),
    ((5.2, 5.2, 5.0), 1.2),
    ((7.4, 4.2, 6.6), 1.1),
    ((4.2, 7.4, 6.6), 1.1),
    ((6.6, 6.6, 2.6), 1.1),
    ((7.4, 7.4, 7.4), 0.9),
    ((8.8, 5.6, 8.8), 0.7),
    ((5.6, 8.8, 8.8), 0.7),
]
_GOAL_3D = ((8.9, 8.9, 8.9), 0.6)


def _draw_starts(
    dim: int, obstacles: list, n: int, low: float, high: float, margin: float, seed: int
) -> list[list[float]]:
    rng = np.random.default_rng(seed)
    centers = np.array([c for c, _ in obstacles])
    radii = np.array([r for _, r in obstacles])
    starts: list[list[float]] = []
    while len(starts) < n:
        p = rng.uniform(low, high, size=dim)
        if np.all(np.linalg.norm(centers - p, axis=1) > radii + margin):
            starts.append([round(float(v), 4) for v in p])
    return starts


def _build(name: str, dim: int, obstacles: list, goal: tuple, n_starts: int) -> Scenario:
    return Scenario(
        name=name,
        dim=dim,
        bounds=[(0.0, 10.0)] * dim,
        obstacles=[{"center": list(c), "radius": r} for c, r in obstacles],
        goal={"center": list(goal[0]), "radius": goal[1]},
        starts=_draw_starts(dim, obstacles, n_starts, 0.3, 3.2, 0.15, seed=2024 + dim),
    )


def default_2d(n_starts: int = 100) -> Scenario:
    """The default 2-D map: 10×10 arena, 11 discs, goal disc in the far corner, 100 starts."""
    return _build("default-2d", 2, _OBSTACLES_2D, _GOAL_2D, n_starts)


def default_3d(n_starts: int = 100) -> Scenario:
    """The 3-D counterpart: 10×10×10 arena, 11 spheres, goal sphere in the far corner."""
    return _build("default-3d", 3, _OBSTACLES_3D, _GOAL_3D, n_starts)


def random_2d(seed: int, n_starts: int = 100) -> Scenario:
    """A 2-D map of the default's kind drawn from ``seed``: 11 discs of radius 0.6–1.0 at least
    0.3 apart (from each other and the walls), none on the start corner or the goal, the same
    goal disc, 100 starts in the lower-left corner region."""
    rng = np.random.default_rng(10_000 + seed)
    goal_c, goal_r = np.array(_GOAL_2D[0]), _GOAL_2D[1]
    obstacles: list[tuple[tuple[float, ...], float]] = []
    while len(obstacles) < len(_OBSTACLES_2D):
        r = round(float(rng.uniform(0.6, 1.0)), 2)
        c = np.round(rng.uniform(r + 0.3, 10.0 - r - 0.3, size=2), 2)
        apart = all(np.linalg.norm(c - np.array(oc)) >= r + orr + 0.3 for oc, orr in obstacles)
        if apart and np.linalg.norm(c - goal_c) >= r + goal_r + 0.3 and not (c < 2.5).all():
            obstacles.append((tuple(float(v) for v in c), r))
    return _build(f"random-2d-{seed}", 2, obstacles, _GOAL_2D, n_starts)


# name → factory of the map with n starts (100 by default; the first 100 of any n are the same)
BUILTIN_SCENARIOS: dict[str, Callable[..., Scenario]] = {
    "default-2d": default_2d,
    "default-3d": default_3d,
    # other maps of the same kind (the 2-D learning target is checked on these too)
    "random-2d-1": lambda n_starts=100: random_2d(1, n_starts),
    "random-2d-2": lambda n_starts=100: random_2d(2, n_starts),
}


def load_scenario(path_or_name: str | Path, n_starts: int | None = None) -> Scenario:
    """A scenario from a JSON or TOML file, or a built-in by name (``default-2d``...).

    ``n_starts``: a built-in map drawn with that many starts (its first 100 are those of the
    100-start map); a file keeps its own starts."""
    key = str(path_or_name)
    if key in BUILTIN_SCENARIOS and not Path(key).exists():
        return BUILTIN_SCENARIOS[key](n_starts or 100)
    if not Path(key).is_file():
        raise ScenarioError(
            f"{key}: no such file, and not a built-in scenario ({', '.join(BUILTIN_SCENARIOS)})"
        )
    return read_scenario_file(key)
