"""The hard kinds of the map families (issue 26): dense discs with narrow passages, mazes of
walls whose gaps alternate ends, concave cups open away from the starts; and ``far`` starts.

Each generator takes the map's ``MapSpec`` (duck-typed: ``dim``, ``obstacles``, ``box``) and a
seeded generator and returns ``(obstacles, goal)`` as lists of ``(centre, radius)``; the starts
are drawn and checked by ``map_families``.
"""

from __future__ import annotations

import math

import numpy as np

MIN_PASSAGE = 0.2  # dense: two discs overlap or leave at least this much between them
FAR = 0.6  # far starts: beyond this share of the arena's diagonal from the goal


def dense(spec, rng: np.random.Generator) -> tuple[list, tuple]:
    """``obstacles`` discs of radius 0.3-0.6; any two overlap or leave ≥ ``MIN_PASSAGE``."""
    box = np.asarray(spec.box)
    goal_c = box - 1.1
    goal = (goal_c, 0.5 if spec.dim == 2 else 0.6)
    obstacles: list = []
    for _ in range(200 * spec.obstacles):
        if len(obstacles) >= spec.obstacles:
            break
        r = rng.uniform(0.3, 0.6)
        c = rng.uniform(0, box)
        if np.linalg.norm(c - goal_c) <= r + goal[1] + 0.3:
            continue
        gaps = [np.linalg.norm(c - c2) - r - r2 for c2, r2 in obstacles]
        if all(g < 0 or g >= MIN_PASSAGE for g in gaps):
            obstacles.append((c, r))
    return obstacles, goal


def maze(spec, rng: np.random.Generator) -> tuple[list, tuple]:
    """``obstacles`` walls across axis 0, each closed but for one gap at an end of the other
    axes, the ends alternating: a path must wind from the first gap to the next."""
    d, box = spec.dim, np.asarray(spec.box)
    r = 0.35 if d == 2 else 0.8
    xs = np.linspace(0, box[0], spec.obstacles + 2)[1:-1]
    axes = [np.linspace(0, box[i], int(np.ceil(box[i] / (1.2 * r))) + 1) for i in range(1, d)]
    lattice = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, d - 1)
    far_end = box[1:] - 1.2 - r
    near_end = np.full(d - 1, 1.2 + r)
    obstacles = []
    for k, x in enumerate(xs):
        gap = (far_end if k % 2 == 0 else near_end) + rng.uniform(-0.3, 0.3, d - 1)
        keep = np.linalg.norm(lattice - gap, axis=1) > 0.6 + r
        obstacles += [(np.r_[x, p], r) for p in lattice[keep]]
    side = near_end if spec.obstacles % 2 == 1 else far_end  # the goal away from the last gap
    goal = (np.r_[box[0] - 0.8, side], 0.5)
    return obstacles, goal


def cup(spec, rng: np.random.Generator) -> tuple[list, tuple]:
    """A cup of overlapping discs around the goal (about three quarters of a ring, or of a
    sphere's belt in 3-D), open towards +x, away from the starts on the low-x side; plus
    ``obstacles`` discs scattered between."""
    d, box = spec.dim, np.asarray(spec.box)
    goal_c = np.r_[box[0] - 3.0, box[1:] / 2]
    goal = (goal_c, 0.5)
    ring_r, r = 1.8, 0.35
    obstacles = []
    for a in np.linspace(0.3 * math.pi, 1.7 * math.pi, 26):  # the opening faces +x
        if d == 2:
            obstacles.append((goal_c + ring_r * np.array([math.cos(a), math.sin(a)]), r))
        else:
            for b in np.linspace(-0.35 * math.pi, 0.35 * math.pi, 7):
                u = np.array([math.cos(a) * math.cos(b), math.sin(a) * math.cos(b), math.sin(b)])
                obstacles.append((goal_c + ring_r * u, r + 0.1))
    while len(obstacles) < 26 * (1 if d == 2 else 7) + spec.obstacles:
        c = rng.uniform([1.5, *([0.0] * (d - 1))], [box[0] - 5.5, *box[1:]])
        obstacles.append((c, rng.uniform(0.4, 0.9)))
    return obstacles, goal


def far_and_blocked(points: np.ndarray, sc) -> np.ndarray:
    """Points beyond ``FAR`` of the diagonal from the goal whose straight line to the goal's
    centre passes through an obstacle."""
    g = sc.goal_center
    far = np.linalg.norm(points - g, axis=1) > FAR * float(np.linalg.norm(sc.high - sc.low))
    seg = g - points
    length2 = np.maximum((seg * seg).sum(1), 1e-12)
    blocked = np.zeros(len(points), bool)
    for c, r in zip(sc.obstacle_centers, sc.obstacle_radii, strict=True):
        t = np.clip(((c - points) * seg).sum(1) / length2, 0, 1)
        blocked |= np.linalg.norm(points + t[:, None] * seg - c, axis=1) < r
    return far & blocked
