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
