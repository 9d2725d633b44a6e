"""The step budget that follows the map (common/sim/routes.py, ``env.route_step``)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.config import EnvConfig
from common.sim.env import SwarmEnv
from common.sim.eval_file import EvalUAV
from common.sim.path_score import path_return
from common.sim.routes import budget_words, episode_steps, longest_route
from common.sim.scenario import Scenario
from ground_server.eval_check import check_uav

GRID_SLACK = 1.09  # the grid's 8-neighbour metric: at most 8 % over the straight line in 2-D


def _box(dim: int, obstacles: list | None = None) -> Scenario:
    return Scenario(
        dim=dim, bounds=[(0.0, 10.0)] * dim, obstacles=obstacles or [],
        goal={"center": [9.0] * dim, "radius": 0.5}, starts=[[1.0] * dim],
    )  # fmt: skip


@pytest.mark.parametrize("dim", [2, 3])
def test_the_longest_route_of_an_empty_box_is_the_far_corner(dim: int) -> None:
    exact = math.sqrt(dim) * 9.0 - 0.5  # from the corner at the origin to the goal's boundary
    found = longest_route(_box(dim))
    assert exact * 0.97 <= found <= exact * GRID_SLACK


def test_a_wall_makes_the_route_go_round() -> None:
    """A wall of discs from y = 0 to y = 8.6 at x = 5, the goal behind it: the farthest point,
    the origin, has to cross x = 5 above y = 8.6 (a lower bound on its route), and the polyline
    over the wall's top through (4.3, 8.75) and (5.7, 8.75) is free (an upper bound)."""
    wall = [{"center": [5.0, float(y)], "radius": 0.6} for y in np.arange(0.0, 8.01, 0.5)]
    sc = Scenario(
        dim=2, bounds=[(0.0, 10.0)] * 2, obstacles=wall,
        goal={"center": [9.0, 1.0], "radius": 0.5}, starts=[[1.0, 1.0]],
    )  # fmt: skip
    goal = np.array([9.0, 1.0])
    lower = np.linalg.norm([5.0, 8.6]) + np.linalg.norm(goal - [5.0, 8.6]) - 0.5
    over = np.array([[0.0, 0.0], [4.3, 8.75], [5.7, 8.75], goal])
    upper = np.linalg.norm(np.diff(over, axis=0), axis=1).sum() - 0.5
    assert lower <= longest_route(sc) <= upper * GRID_SLACK
    assert lower > 1.4 * longest_route(_box(2))  # the straight way would be far shorter


def test_the_budget_is_max_steps_unless_the_routes_need_more() -> None:
    sc = _box(2)
    need = math.ceil(longest_route(sc) / 0.2)
    assert episode_steps(sc, EnvConfig(max_steps=10, route_step=0.2)) == need > 10
    assert episode_steps(sc, EnvConfig(max_steps=500, route_step=0.2)) == 500
    assert episode_steps(sc, EnvConfig(max_steps=10, route_step=None)) == 10
    assert budget_words(sc, EnvConfig(max_steps=10, route_step=0.2)).startswith(
        f"{need} steps (the map's"
    )
    assert budget_words(sc, EnvConfig(max_steps=500)) == "500 steps (env.max_steps)"


def test_the_env_and_the_servers_check_use_the_same_budget() -> None:
    """A UAV may fly more than max_steps steps when the map's routes need them; the server's
    check accepts such a path and refuses one step more than the budget."""
    sc = _box(2)
    env = EnvConfig(max_steps=10, route_step=1.0)
    budget = episode_steps(sc, env)
    assert budget > 10
    swarm = SwarmEnv(sc, env, np.array([[1.0, 1.0]]))
    tiny = np.array([[-1.0, 1.0, 0.0]])  # Δs_min towards +x: never arrives
    steps = [swarm.step(tiny) for _ in range(budget)]
    assert [s.truncated[0] for s in steps] == [False] * (budget - 1) + [True]

    def claim(n: int) -> str | None:
        path = np.array([[1.0 + 0.01 * i, 1.0] for i in range(n + 1)])
        score = path_return(path, sc, env)
        uav = EvalUAV(id=0, start=[1.0, 1.0], path=path.tolist(), outcome="max_steps",
                      length=score.length, return_=score.ret, reward_sum=0.0, steps=n)  # fmt: skip
        return check_uav(uav, sc, env)

    assert claim(budget) is None
    assert "steps" in (claim(budget + 1) or "")
