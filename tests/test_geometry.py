"""Swept-segment collision tests: thin obstacles, clipped edges, tangents, walls, priorities."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.config import EnvConfig
from common.sim.env import Dynamics
from common.sim.scenario import Scenario
from common.types import Outcome


def one_ball(dim: int, center, radius) -> Scenario:
    goal = [9.0] * dim
    return Scenario(
        dim=dim,
        bounds=[(0, 10)] * dim,
        obstacles=[{"center": center, "radius": radius}],
        goal={"center": goal, "radius": 0.5},
        starts=[[1.0] * dim],
    )


def move(sc: Scenario, start, direction, length):
    d = np.asarray(direction, float)
    res = Dynamics(sc, EnvConfig()).move(
        np.array([start], float), (d / np.linalg.norm(d))[None, :], np.array([length], float)
    )
    return Outcome(int(res.outcome[0])), res.next_state[0], res.length[0]


@pytest.mark.parametrize("dim", [2, 3])
def test_step_through_a_thin_obstacle_collides_at_its_surface(dim: int) -> None:
    c = [5.0] * dim
    sc = one_ball(dim, c, 0.01)
    start = [4.0] + [5.0] * (dim - 1)
    outcome, end, length = move(sc, start, [1.0] + [0.0] * (dim - 1), 2.0)  # both ends are free
    assert outcome is Outcome.COLLISION
    assert length == pytest.approx(0.99, abs=1e-12)
    np.testing.assert_allclose(end, [4.99] + [5.0] * (dim - 1), atol=1e-12)


@pytest.mark.parametrize("dim", [2, 3])
def test_step_clipping_the_edge_collides_where_it_enters(dim: int) -> None:
    sc = one_ball(dim, [5.0] * dim, 1.0)
    offset = 0.9
    start = [4.0, 5.0 + offset] + [5.0] * (dim - 2)
    outcome, end, length = move(sc, start, [1.0] + [0.0] * (dim - 1), 2.0)
    assert outcome is Outcome.COLLISION
    assert length == pytest.approx(1.0 - math.sqrt(1.0 - offset**2), abs=1e-12)
    assert np.linalg.norm(end - np.array([5.0] * dim)) == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("dim", [2, 3])
def test_tangent_step_is_not_a_collision(dim: int) -> None:
    sc = one_ball(dim, [5.0] * dim, 1.0)
    start = [4.0, 6.0] + [5.0] * (dim - 2)
    outcome, end, length = move(sc, start, [1.0] + [0.0] * (dim - 1), 2.0)
    assert outcome is Outcome.MOVED
    assert length == 2.0
    np.testing.assert_allclose(end, [6.0, 6.0] + [5.0] * (dim - 2))


def test_step_stopping_short_of_an_obstacle_moves_freely() -> None:
    sc = one_ball(2, [5.0, 5.0], 1.0)
    assert move(sc, [2.0, 5.0], [1, 0], 1.999)[0] is Outcome.MOVED
    assert (
        move(sc, [2.0, 5.0], [1, 0], 2.0)[0] is Outcome.COLLISION
    )  # touching a closed ball head-on


def test_leaving_the_box_is_cut_at_the_wall() -> None:
    sc = one_ball(2, [5.0, 5.0], 1.0)
    outcome, end, length = move(sc, [9.5, 2.0], [1, 1], 2.0)
    assert outcome is Outcome.OUT_OF_BOUNDS
    assert length == pytest.approx(0.5 * math.sqrt(2))
    np.testing.assert_allclose(end, [10.0, 2.5])
    assert move(sc, [9.5, 2.0], [1, 0], 0.4999)[0] is Outcome.MOVED
    assert move(sc, [9.5, 2.0], [1, 0], 0.5)[0] is Outcome.OUT_OF_BOUNDS  # reaching the wall counts
    assert move(sc, [10.0, 2.0], [0, 1], 2.0)[0] is Outcome.MOVED  # sliding along the wall does not


def test_first_event_wins_and_ties_go_to_collision() -> None:
    sc = Scenario(
        dim=2,
        bounds=[(0, 10), (0, 10)],
        obstacles=[{"center": [5, 5], "radius": 1}],
        goal={"center": [8, 5], "radius": 1},
        starts=[[1, 5]],
    )
    assert move(sc, [2.0, 5.0], [1, 0], 8.0)[0] is Outcome.COLLISION  # obstacle before goal
    assert (
        move(sc, [9.5, 5.0], [-1, 0], 8.0)[0] is Outcome.GOAL
    )  # from the other side the goal comes first
    tie = Scenario(
        dim=2,
        bounds=[(0, 10), (0, 10)],
        obstacles=[{"center": [5, 4], "radius": 1}],
        goal={"center": [5, 6], "radius": 1},
        starts=[[1, 5]],
    )
    # both balls touch the line y = 5 only at x = 5: tangent to both → no event
    assert move(tie, [4.0, 5.0], [1, 0], 2.0)[0] is Outcome.MOVED
    overlap = Scenario(
        dim=2,
        bounds=[(0, 10), (0, 10)],
        obstacles=[{"center": [5, 4.5], "radius": 1}],
        goal={"center": [5, 5.5], "radius": 1},
        starts=[[1, 5]],
    )
    assert move(overlap, [3.0, 5.0], [1, 0], 3.0)[0] is Outcome.COLLISION  # same entry point


def test_batch_equals_one_by_one(rng) -> None:
    from tests.conftest import random_scenario

    sc = random_scenario(rng, 3)
    dyn = Dynamics(sc, EnvConfig())
    states = rng.uniform(0, 10, size=(200, 3))
    actions = rng.uniform(-1, 1, size=(200, 4))
    batch = dyn.step(states, actions)
    for i in range(0, 200, 17):
        one = dyn.step(states[i : i + 1], actions[i : i + 1])
        for a, b in zip(batch, one, strict=True):
            np.testing.assert_array_equal(a[i : i + 1], b)
