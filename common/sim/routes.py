"""How long a map's routes are: the step budget that follows the map (``env.route_step``).

A fixed ``env.max_steps`` holds a route of length L only at steps longer than L / max_steps; on
a maze whose routes reach 26 that is 0.26, about the greedy step the guided reading learns
there. So the budget grows with the map: an episode may take ⌈L_max / route_step⌉ steps, where
L_max is the longest shortest path to the goal from any free point, estimated on a grid.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from common.config import EnvConfig
from common.sim.grid import ball_boxes
from common.sim.scenario import Scenario

GRID_CELLS = 100_000  # cells of the distance grid (200 × 200 in 2-D, 46³ in 3-D)
MAX_SIDE = 200  # cells along the longest axis, at most
_KNOWN: dict[bytes, float] = {}  # longest route per map geometry: every env of a map asks


def map_route(scenario: Scenario) -> float:
    """``longest_route``, computed once per map geometry (box, obstacles, goal)."""
    key = b"".join(
        np.ascontiguousarray(a, np.float64).tobytes()
        for a in (scenario.low, scenario.high, scenario.obstacle_centers,
                  scenario.obstacle_radii, scenario.goal_center, [scenario.goal.radius])
    )  # fmt: skip
    if key not in _KNOWN:
        if len(_KNOWN) >= 256:
            _KNOWN.clear()
        _KNOWN[key] = longest_route(scenario)
    return _KNOWN[key]


def longest_route(scenario: Scenario) -> float:
    """The longest shortest path to the goal over the free cells connected to it (0: none).

    Dijkstra on a grid whose cells join their 3^d − 1 neighbours through free cell centres; the
    grid's metric is at most 8 % longer than the straight line in 2-D, so the estimate errs on
    the long side, which is the safe side for a step budget.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import dijkstra

    d = scenario.dim
    extent = scenario.high - scenario.low
    side = min(MAX_SIDE, max(2, int(GRID_CELLS ** (1.0 / d))))
    h = float(extent.max()) / side
    shape = tuple(max(1, math.ceil(float(e) / h - 1e-9)) for e in extent)
    free = ~_covered(scenario, scenario.obstacle_centers, scenario.obstacle_radii, h, shape)
    goal = _covered(scenario, scenario.goal_center[None], [scenario.goal.radius], h, shape)
    goal &= free
    if not goal.any():  # a goal smaller than a cell: the cell holding its centre
        cell = ((scenario.goal_center - scenario.low) / h).astype(int)
        goal[tuple(np.clip(cell, 0, np.array(shape) - 1))] = True
        free = free | goal
    index = np.arange(free.size).reshape(shape)
    rows, cols, weights = [], [], []
    for off in itertools.product((-1, 0, 1), repeat=d):
        if next((o for o in off if o), 0) <= 0:  # each undirected pair once
            continue
        a = tuple(slice(max(0, -o), n - max(0, o)) for o, n in zip(off, shape, strict=True))
        b = tuple(slice(max(0, o), n - max(0, -o)) for o, n in zip(off, shape, strict=True))
        ok = free[a] & free[b]
        rows.append(index[a][ok])
        cols.append(index[b][ok])
        weights.append(np.full(int(ok.sum()), h * math.sqrt(sum(o * o for o in off))))
    n = free.size
    graph = coo_matrix(
        (np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)
    ).tocsr()
    dist = dijkstra(graph, directed=False, indices=np.flatnonzero(goal), min_only=True)
    reached = dist[np.isfinite(dist)]
    return float(reached.max()) if len(reached) else 0.0


def _covered(
    scenario: Scenario, centres: np.ndarray, radii, h: float, shape: tuple[int, ...]
) -> np.ndarray:
    """The grid cells whose centre lies in one of the balls."""
    out = np.zeros(shape, bool)
    for box, sq, r in ball_boxes(scenario.low, h, shape, centres, radii):
        out[box] |= sq <= r * r
    return out


def episode_steps(scenario: Scenario, env: EnvConfig) -> int:
    """The steps an episode may take on ``scenario``: ``env.max_steps``, raised to hold the
    map's longest route at steps of ``env.route_step`` (None: ``env.max_steps`` alone)."""
    if env.route_step is None:
        return env.max_steps
    return max(env.max_steps, math.ceil(map_route(scenario) / env.route_step))


def budget_words(scenario: Scenario, env: EnvConfig) -> str:
    """The step budget and where it comes from, for a log line."""
    n = episode_steps(scenario, env)
    if n == env.max_steps:
        return f"{n} steps (env.max_steps)"
    return f"{n} steps (the map's longest route, {map_route(scenario):.1f}, at {env.route_step})"
