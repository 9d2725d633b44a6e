"""Seeded map families beyond the built-in maps (``rvsdrl scenario generate``) and the fixed suite
of tuning and held-out maps (``SUITE``, ``scenarios/suite/``).

Kinds, in any dimension ≥ 2 of a box ``[0, size]^d``, all ball obstacles (the scenario format):

* ``discs``: random balls, from sparse to dense by ``obstacles``; the goal in a random corner;
* ``walls``: walls across axis 0, each a row (2-D) or a lattice (3-D) of overlapping balls with
  gaps, the goal beyond the last wall: most straight lines are blocked and paths detour;
* hard kinds (``common.sim.hard_maps``): ``dense`` discs with passages down to 0.2, ``maze``
  walls whose gaps alternate ends, a ``cup`` around the goal open away from the starts.

The box may be other than a cube (``extent``, e.g. 16 × 10). Starts are ``spread`` over the
free space, ``clustered`` around one free point, or ``far``: beyond 0.6 of the box's diagonal
from the goal with the straight line to it blocked. Every start
is checked to reach the goal: a flood fill over a grid of free cells, each cell's centre at
least its own half-diagonal away from every obstacle (so a grid path is a free path; a passage
narrower than a cell may be judged closed, never the other way round).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from common.sim import hard_maps
from common.sim.grid import ball_boxes
from common.sim.scenario import Scenario

KINDS = ("discs", "walls", "dense", "maze", "cup")
STARTS = ("spread", "clustered", "far")


class GoalReach:
    """Free cells of a grid (conservatively) connected to the goal, face to face."""

    def __init__(self, sc: Scenario, cells: int | None = None) -> None:
        from scipy import ndimage

        d = sc.dim
        extent = sc.high - sc.low
        self.low, self.h = sc.low, float(extent.max()) / (cells or (200 if d == 2 else 48))
        self.shape = tuple(math.ceil(float(e) / self.h - 1e-9) for e in extent)
        axes = [sc.low[i] + self.h * (np.arange(n) + 0.5) for i, n in enumerate(self.shape)]
        pts = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, d)
        half = 0.5 * self.h * math.sqrt(d)
        shape = self.shape
        free = np.ones(shape, bool)  # centre farther than r + half from every ball
        for box, sq, grown in ball_boxes(sc.low, self.h, shape, sc.obstacle_centers,
                                         sc.obstacle_radii + half):  # fmt: skip
            free[box] &= np.sqrt(sq) > grown
        labels, _ = ndimage.label(free)
        goal_labels = np.unique(labels[sc.in_goal(pts).reshape(shape) & free])
        self.reach = np.isin(labels, goal_labels[goal_labels > 0])

    def __call__(self, points: np.ndarray) -> np.ndarray:
        """Whether each point's cell is connected to the goal through free cells."""
        idx = np.clip(((np.asarray(points) - self.low) / self.h).astype(int), 0,
                      np.array(self.shape) - 1)  # fmt: skip
        return self.reach[tuple(idx.T)]


@dataclass(frozen=True)
class MapSpec:
    """One generated map: kind, dimension, seed, obstacle count (discs) or walls, starts."""

    kind: str = "discs"
    dim: int = 2
    seed: int = 0
    obstacles: int = 11  # discs: number of balls; walls: number of walls
    starts: str = "spread"
    n_starts: int = 100
    size: float = 10.0
    extent: tuple[float, ...] = ()  # the box's side per axis; () is ``size`` on every axis

    @property
    def box(self) -> tuple[float, ...]:
        return self.extent or (self.size,) * self.dim

    @property
    def name(self) -> str:
        shape = "x".join(f"{v:g}" for v in self.extent) + "-" if self.extent else ""
        return f"{self.kind}-{self.obstacles}-{self.starts}-{shape}{self.dim}d-s{self.seed}"


def _discs(spec: MapSpec, rng: np.random.Generator) -> tuple[list, tuple]:
    d, box = spec.dim, np.asarray(spec.box)
    goal_c = box - 1.1
    goal = (goal_c, 0.5 if d == 2 else 0.6)
    obstacles = []
    while len(obstacles) < spec.obstacles:
        r = rng.uniform(0.4, 1.2)
        c = rng.uniform(0, box)
        if np.linalg.norm(c - goal_c) > r + goal[1] + 0.3:
            obstacles.append((c, r))
    return obstacles, goal


def _walls(spec: MapSpec, rng: np.random.Generator) -> tuple[list, tuple]:
    d, size = spec.dim, spec.size
    r = 0.35 if d == 2 else 0.8  # in 3-D fewer, larger balls: ~140 a wall
    xs = np.linspace(0, size, spec.obstacles + 2)[1:-1]
    # overlapping balls at most 1.2 r apart, centred on the box's faces at both ends: no
    # straight line through a wall, and no opening (a tangent point, a slit) along a face
    grid = np.linspace(0, size, int(np.ceil(size / (1.2 * r))) + 1)
    obstacles = []
    for x in xs:
        lattice = np.stack(np.meshgrid(*([grid] * (d - 1)), indexing="ij"), -1).reshape(-1, d - 1)
        gap = rng.uniform(1.5, size - 1.5, d - 1)  # one gap per wall, at least 1.2 units wide
        keep = np.linalg.norm(lattice - gap, axis=1) > 0.6 + r
        obstacles += [(np.r_[x, p], r) for p in lattice[keep]]
    goal = (np.r_[size - 0.8, rng.uniform(1.0, size - 1.0, d - 1)], 0.5)
    return obstacles, goal


def generate(spec: MapSpec) -> Scenario:
    """The map ``spec`` describes; its starts all reach the goal (``GoalReach``)."""
    if spec.kind not in KINDS:
        raise ValueError(f"kind = {spec.kind!r}: use one of {', '.join(KINDS)}")
    if spec.starts not in STARTS:
        raise ValueError(f"starts = {spec.starts!r}: use one of {', '.join(STARTS)}")
    if spec.dim < 2:
        raise ValueError(f"dim = {spec.dim}: map families need dim ≥ 2")
    if spec.extent and len(spec.extent) != spec.dim:
        raise ValueError(f"extent = {spec.extent}: give one side per axis ({spec.dim})")
    if spec.extent and spec.kind == "walls":
        raise ValueError("extent: walls need a cube (size); maze takes an extent")
    rng = np.random.default_rng(spec.seed)
    make = {"discs": _discs, "walls": _walls, "dense": hard_maps.dense, "maze": hard_maps.maze,
            "cup": hard_maps.cup}[spec.kind]  # fmt: skip
    obstacles, goal = make(spec, rng)
    # the format needs one valid start to build the map; the real ones are drawn below
    scan = np.stack(np.meshgrid(*[np.arange(0.3, b, 0.25) for b in spec.box], indexing="ij"), -1)
    scan = scan.reshape(-1, spec.dim)
    clear = np.ones(len(scan), bool)
    for c, r in obstacles:
        clear &= np.linalg.norm(scan - c, axis=1) > r + 0.05
    clear &= np.linalg.norm(scan - goal[0], axis=1) > goal[1] + 0.05
    sc = Scenario(
        name=spec.name,
        dim=spec.dim,
        bounds=[(0.0, b) for b in spec.box],
        obstacles=[
            {"center": [round(float(v), 4) for v in c], "radius": round(float(r), 4)}
            for c, r in obstacles
        ],
        goal={"center": [round(float(v), 4) for v in goal[0]], "radius": goal[1]},
        starts=[scan[np.argmax(clear)].tolist()],
    )
    return sc.model_copy(update={"starts": _starts(sc, spec, rng)})


def _starts(sc: Scenario, spec: MapSpec, rng: np.random.Generator) -> list[list[float]]:
    """Free points outside the goal that reach it: spread, or around one free point."""
    d, box, reach = spec.dim, np.asarray(spec.box), GoalReach(sc)
    centre = None
    out: list[list[float]] = []
    for _ in range(1000):
        if len(out) >= spec.n_starts:
            break
        if spec.starts == "clustered" and centre is None:
            c = rng.uniform(0.5, box * 0.4)
            centre = c if _ok(sc, reach, c[None])[0] else None
            continue
        n = 4 * spec.n_starts
        if centre is None:
            p = rng.uniform(0.2, box - 0.2, (n, d))
        else:
            p = centre + rng.normal(0, 0.6, (n, d))
        ok = _ok(sc, reach, p)
        if spec.starts == "far":
            ok &= hard_maps.far_and_blocked(p, sc)
        p = p[ok]
        out += [[round(float(v), 4) for v in q] for q in p[: spec.n_starts - len(out)]]
    if len(out) < spec.n_starts:
        raise ValueError(f"{spec.name}: found only {len(out)} starts that reach the goal")
    return out


def _ok(sc: Scenario, reach: GoalReach, p: np.ndarray) -> np.ndarray:
    """Inside the box, 0.1 clear of every obstacle, outside the goal, and reaching it."""
    ok = np.all((p > sc.low + 0.05) & (p < sc.high - 0.05), axis=1) & ~sc.in_goal(p)
    for c, r in zip(sc.obstacle_centers, sc.obstacle_radii, strict=True):
        ok &= np.linalg.norm(p - c, axis=1) > r + 0.1
    return ok & reach(p)


# The fixed suite (scenarios/suite/): settings are chosen on ``tuning`` maps only; the
# ``held-out`` maps give the final figures and never decide a setting.
SUITE: dict[str, list[MapSpec]] = {
    "tuning": [
        MapSpec("discs", 2, seed=101, obstacles=11, starts="spread"),
        MapSpec("discs", 2, seed=102, obstacles=40, starts="spread"),
        MapSpec("walls", 2, seed=103, obstacles=2, starts="spread"),
        MapSpec("discs", 3, seed=104, obstacles=16, starts="spread"),
        # hard (issue 26): every start far from the goal and its straight line blocked
        MapSpec("dense", 2, seed=111, obstacles=40, starts="far"),
        MapSpec("maze", 2, seed=112, obstacles=2, starts="far"),
        # long routes (21-26 on the held-out 3-wall maze): what max_steps has to hold
        MapSpec("maze", 2, seed=113, obstacles=3, starts="far"),
        # routes beyond the held-out ones (up to 33): what a step budget that follows the map
        # (env.route_step) is chosen on
        MapSpec("maze", 2, seed=117, obstacles=4, starts="far"),
        MapSpec("cup", 2, seed=114, obstacles=6, starts="far", extent=(16.0, 10.0)),
        MapSpec("walls", 3, seed=116, obstacles=2, starts="far"),
    ],
    "held-out": [
        MapSpec("discs", 2, seed=201, obstacles=11, starts="spread"),
        MapSpec("discs", 2, seed=202, obstacles=40, starts="spread"),
        MapSpec("discs", 2, seed=203, obstacles=20, starts="clustered"),
        MapSpec("walls", 2, seed=204, obstacles=3, starts="spread"),
        MapSpec("discs", 3, seed=205, obstacles=16, starts="spread"),
        MapSpec("walls", 3, seed=206, obstacles=2, starts="spread"),
        # hard (issue 26)
        MapSpec("discs", 2, seed=211, obstacles=11, starts="far"),
        MapSpec("dense", 2, seed=212, obstacles=40, starts="far"),
        MapSpec("dense", 2, seed=213, obstacles=60, starts="far"),
        MapSpec("maze", 2, seed=214, obstacles=2, starts="far"),
        MapSpec("maze", 2, seed=215, obstacles=3, starts="far"),
        MapSpec("cup", 2, seed=216, obstacles=6, starts="far", extent=(16.0, 10.0)),
        MapSpec("walls", 3, seed=217, obstacles=2, starts="far"),
    ],
}
