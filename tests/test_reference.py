"""Reference planners against known optima."""

from __future__ import annotations

import math

import numpy as np
import pytest

from common.sim.scenario import Scenario
from rvsdrl.reference import exact_shortest_2d, rrt_star


def one_disc(goal_r: float = 0.5) -> Scenario:
    return Scenario(
        dim=2,
        bounds=[(-2, 12), (-5, 5)],
        obstacles=[{"center": [5, 0], "radius": 1}],
        goal={"center": [10, 0], "radius": goal_r},
        starts=[[0, 0]],
    )


def test_exact_shortest_path_around_one_disc() -> None:
    sc = one_disc()
    ref = exact_shortest_2d(sc, np.array([0.0, 0.0]))
    d, r = 5.0, 1.0
    optimum = 2 * math.sqrt(d * d - r * r) + r * (math.pi - 2 * math.acos(r / d)) - 0.5
    assert ref.length == pytest.approx(optimum, rel=1e-12)
    seg = np.linalg.norm(np.diff(ref.path, axis=0), axis=1).sum()
    assert seg == pytest.approx(optimum, rel=2e-3)  # the drawn polyline samples the arc
    assert np.linalg.norm(ref.path[-1] - sc.goal_center) == pytest.approx(0.5)


def test_exact_shortest_path_in_free_space_and_between_two_discs() -> None:
    free = Scenario(
        dim=2, bounds=[(0, 10), (0, 10)], goal={"center": [9, 9], "radius": 0.5}, starts=[[1, 1]]
    )
    assert exact_shortest_2d(free, np.array([1.0, 1.0])).length == pytest.approx(
        8 * math.sqrt(2) - 0.5
    )
    # a gap between two discs on the straight line: the straight line is optimal through it
    gap = Scenario(
        dim=2,
        bounds=[(0, 10), (-5, 5)],
        goal={"center": [9, 0], "radius": 0.5},
        starts=[[1, 0]],
        obstacles=[{"center": [5, 1.2], "radius": 1}, {"center": [5, -1.2], "radius": 1}],
    )
    assert exact_shortest_2d(gap, np.array([1.0, 0.0])).length == pytest.approx(7.5)


def test_exact_shortest_path_stays_in_the_box_where_discs_reach_out_of_it() -> None:
    """A wall of discs from face to face with one gap: the path goes through the gap, not round
    the wall outside the box (where the graph without the box found its shortest path)."""
    ys = np.linspace(0, 10, 25)  # centred on both faces, overlapping
    wall = [{"center": [5.0, float(y)], "radius": 0.35} for y in ys if abs(y - 7.5) > 1.0]
    sc = Scenario(
        dim=2,
        bounds=[(0, 10), (0, 10)],
        obstacles=wall,
        goal={"center": [9, 0.8], "radius": 0.5},
        starts=[[1, 0.8]],
    )
    ref = exact_shortest_2d(sc, np.array([1.0, 0.8]))
    assert ref is not None
    assert np.all(sc.in_bounds(ref.path))
    # start and goal lie mirrored about x = 5: the optimum is two tangents to the disc below the
    # gap, C = (5, 6.25), and the arc over its top between them
    d, r = math.dist((1, 0.8), (5, 6.25)), 0.35
    over_top = 2 * math.pi - 2 * math.atan2(4, 5.45)  # the angle from CA to CB over the top
    optimum = 2 * math.sqrt(d * d - r * r) + r * (over_top - 2 * math.acos(r / d)) - 0.5
    assert ref.length == pytest.approx(optimum, rel=1e-12)


def test_rrt_star_approaches_the_optimum_and_is_checked_exactly() -> None:
    sc = one_disc()
    exact = exact_shortest_2d(sc, np.array([0.0, 0.0])).length
    ref = rrt_star(sc, np.array([0.0, 0.0]), time_budget=0.5, seed=1)
    assert ref is not None
    assert exact <= ref.length < 1.1 * exact
    assert np.linalg.norm(ref.path[-1] - sc.goal_center) == pytest.approx(0.5, abs=1e-9)
