"""Map families and the fixed suite: seeded, valid, every start reaching the goal."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from common.sim.default_scenarios import load_scenario
from common.sim.map_families import SUITE, GoalReach, MapSpec, generate

ROOT = Path(__file__).resolve().parents[1]
SPECS = [(part, spec) for part, specs in SUITE.items() for spec in specs]


@pytest.mark.parametrize(("part", "spec"), SPECS, ids=[s.name for _, s in SPECS])
def test_the_committed_suite_is_what_the_code_generates(part: str, spec: MapSpec) -> None:
    committed = load_scenario(ROOT / "scenarios" / "suite" / part / f"{spec.name}.json")
    again = generate(spec)
    assert committed.model_dump() == again.model_dump()
    assert len(committed.starts) == spec.n_starts
    assert GoalReach(committed)(committed.start_points).all()


@pytest.mark.parametrize(("gap", "open_"), [(0.02, False), (0.6, True)])
def test_the_grid_check_is_conservative_in_narrow_gaps(gap: float, open_: bool) -> None:
    """A wall of discs across the box with one gap: a gap narrower than a cell counts as closed
    (never a false passage), a wide one as open."""
    from common.sim.scenario import Scenario

    r = 0.5  # overlapping discs 0.9 apart, the two beside the gap exactly ``gap`` apart
    lower = np.arange(5 - gap / 2 - r, -r, -0.9)
    upper = np.arange(5 + gap / 2 + r, 10 + r, 0.9)
    wall = [{"center": [5.0, float(y)], "radius": r} for y in np.r_[lower, upper]]
    sc = Scenario(
        dim=2,
        bounds=[(0, 10), (0, 10)],
        obstacles=wall,
        goal={"center": [9, 5], "radius": 0.5},
        starts=[[1, 5]],
    )
    assert GoalReach(sc)(sc.start_points).tolist() == [open_]


@pytest.mark.parametrize(("dim", "seed"), [(2, 1), (2, 2), (3, 1)])
def test_a_wall_is_closed_but_for_its_gap_away_from_the_faces(dim: int, seed: int) -> None:
    """On each wall's plane the free points (outside every ball, touching one counts as free)
    lie in one opening that touches none of the box's faces: no path slips along a face past
    a wall (the walls once ended tangent to one face and 0.06 short of the other,
    and the exact shortest paths ran along the face under them)."""
    sc = generate(MapSpec(kind="walls", dim=dim, seed=seed, obstacles=2, n_starts=5))
    centers, radii = sc.obstacle_centers, sc.obstacle_radii
    size = sc.bounds[1][1]
    axis = np.linspace(0, size, 401 if dim == 2 else 101)
    plane = np.stack(np.meshgrid(*[axis] * (dim - 1), indexing="ij"), -1).reshape(-1, dim - 1)
    for x in np.unique(centers[:, 0]):
        pts = np.c_[np.full(len(plane), x), plane]
        dist = np.linalg.norm(pts[:, None] - centers[None], axis=-1)
        free = plane[(dist >= radii[None] - 1e-9).all(1)]
        assert len(free), f"wall at x = {x}: no gap"
        assert free.min() > 0 and free.max() < size, (x, free.min(), free.max())
        r = radii.max()  # one opening around the gap, no other: within 0.6 + 2.2 r of its middle
        assert np.linalg.norm(free - free.mean(0), axis=1).max() < 0.6 + 2.2 * r, (x, free)


def test_the_suite_holds_the_required_kinds() -> None:
    held = SUITE["held-out"]
    assert len(held) >= 6
    kinds = {(s.kind, s.dim, s.starts) for s in held}
    assert {("discs", 2, "spread"), ("walls", 2, "spread"), ("discs", 3, "spread")} <= kinds
    assert sum(s.dim == 3 for s in held) >= 2
    assert {s.obstacles for s in held if s.kind == "discs" and s.dim == 2} >= {11, 40}
    assert not {s.seed for s in held} & {s.seed for s in SUITE["tuning"]}


def test_the_grid_check_refuses_a_start_walled_off_from_the_goal() -> None:
    from common.sim.scenario import Scenario

    ring = [
        {"center": [5 + 2 * np.cos(a), 5 + 2 * np.sin(a)], "radius": 0.4}
        for a in np.linspace(0, 2 * np.pi, 24, endpoint=False)
    ]
    sc = Scenario(
        dim=2,
        bounds=[(0, 10), (0, 10)],
        obstacles=ring,
        goal={"center": [9, 9], "radius": 0.5},
        starts=[[5, 5], [1, 1]],
    )
    assert GoalReach(sc)(sc.start_points).tolist() == [False, True]


def test_generate_is_seeded_and_refuses_bad_arguments(tmp_path: Path) -> None:
    args = [sys.executable, "-m", "rvsdrl.cli", "scenario", "generate"]
    for name in ("a", "b"):
        res = subprocess.run(
            [
                *args,
                str(tmp_path / f"{name}.json"),
                "--kind",
                "walls",
                "--dim",
                "3",
                "--seed",
                "5",
                "--uavs",
                "20",
            ],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert res.returncode == 0, res.stderr
    assert (tmp_path / "a.json").read_text() == (tmp_path / "b.json").read_text()
    assert len(load_scenario(tmp_path / "a.json").starts) == 20
    bad = subprocess.run(
        [*args, str(tmp_path / "c.json"), "--starts", "everywhere"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert bad.returncode == 2 and "starts = 'everywhere'" in bad.stderr


def test_the_suite_holds_the_hard_family_with_six_held_out_maps() -> None:
    hard = [s for s in SUITE["held-out"] if s.starts == "far"]
    assert len(hard) >= 6
    assert {"dense", "maze", "cup", "walls"} <= {s.kind for s in hard}
    assert {s.obstacles for s in hard if s.kind == "maze"} >= {2, 3}
    assert any(s.extent and len(set(s.extent)) > 1 for s in hard)  # a box that is not square
    assert any(s.dim == 3 and s.kind == "walls" for s in hard)
    assert any(s.starts == "far" for s in SUITE["tuning"])


@pytest.mark.parametrize(
    ("kind", "obstacles"), [("dense", 40), ("maze", 3), ("cup", 6), ("discs", 11)]
)
def test_far_starts_are_far_and_their_straight_lines_blocked(kind: str, obstacles: int) -> None:
    extent = (16.0, 10.0) if kind == "cup" else ()
    sc = generate(MapSpec(kind, 2, seed=7, obstacles=obstacles, starts="far", n_starts=40,
                          extent=extent))  # fmt: skip
    starts = np.array(sc.starts)
    diag = np.linalg.norm(sc.high - sc.low)
    assert (np.linalg.norm(starts - sc.goal_center, axis=1) > 0.6 * diag).all()
    t = np.linspace(0, 1, 2001)[:, None]
    for s in starts:  # every straight line to the goal's centre passes through an obstacle
        line = s + t * (sc.goal_center - s)
        hit = np.linalg.norm(line[:, None] - sc.obstacle_centers[None], axis=-1) < sc.obstacle_radii
        assert hit.any()
    assert GoalReach(sc)(starts).all()
    assert sc.bounds[0][1] == (16.0 if kind == "cup" else 10.0)


def test_dense_discs_overlap_or_leave_a_passage_of_at_least_0_2() -> None:
    sc = generate(MapSpec("dense", 2, seed=3, obstacles=60, starts="far", n_starts=10))
    c, r = sc.obstacle_centers, sc.obstacle_radii
    gaps = np.linalg.norm(c[:, None] - c[None], axis=-1) - r[:, None] - r[None]
    gaps = gaps[np.triu_indices(len(r), 1)]
    assert len(r) == 60 and ((gaps < 0) | (gaps >= 0.2 - 1e-3)).all()
    assert ((gaps >= 0.2 - 1e-3) & (gaps < 0.5)).any()  # narrow passages exist
    assert ((r >= 0.3 - 1e-3) & (r <= 0.6 + 1e-3)).all()


def test_maze_gaps_alternate_ends_and_the_cup_opens_away_from_the_starts() -> None:
    sc = generate(MapSpec("maze", 2, seed=5, obstacles=3, starts="far", n_starts=10))
    c, r = sc.obstacle_centers, sc.obstacle_radii
    ends = []
    for x in np.unique(np.round(c[:, 0], 6)):
        ys = np.linspace(0, 10, 1001)
        on = np.abs(c[:, 0] - x) < 1e-6
        free = ys[(np.abs(ys[:, None] - c[on, 1][None]) >= r[on][None]).all(1)]
        ends.append(free.mean() > 5)
    assert ends == [True, False, True]
    cupmap = generate(MapSpec("cup", 2, seed=5, obstacles=6, starts="far", n_starts=10,
                              extent=(16.0, 10.0)))  # fmt: skip
    g = cupmap.goal_center
    for direction, open_ in (((1, 0), True), ((-1, 0), False), ((0, 1), False), ((0, -1), False)):
        ray = g + np.linspace(0.6, 2.5, 200)[:, None] * np.array(direction)
        d = np.linalg.norm(ray[:, None] - cupmap.obstacle_centers[None], axis=-1)
        assert (d < cupmap.obstacle_radii).any() != open_, direction
    assert (np.array(cupmap.starts)[:, 0] < g[0] - 8).all()
