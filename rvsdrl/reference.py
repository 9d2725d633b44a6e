"""Reference planners for the path-difference metric (DESIGN.md §6).

* ``rrt_star``: OMPL's RRT* (the registry's ``ompl`` wheel) with a stated time budget. OMPL's
  motion checks are discrete, so the returned path is re-checked exactly with the project's
  own swept-segment test and clipped where it first enters the goal ball.
* ``exact_shortest_2d``: for 2-D disc maps, the exact shortest path to the goal disc by the
  tangent (visibility) graph with arcs: straight tangent segments between discs and arcs along
  them, searched by Dijkstra, inside the box (tangent points and arcs outside it are left
  out). Exact when the goal disc meets no obstacle (otherwise None).
"""

from __future__ import annotations

import heapq
import itertools
import math
from typing import NamedTuple

import numpy as np

from common.config import EnvConfig
from common.sim.path_score import path_return
from common.sim.scenario import Scenario
from common.types import Outcome


class ReferencePath(NamedTuple):
    length: float  # length to where the path first enters the goal ball
    path: np.ndarray  # (K, d) polyline (arcs sampled for the exact planner)


# ------------------------------------------------------------------- RRT* (OMPL)
_OMPL_SEEDED = False
BOX_TOL = 1e-9  # a tangent point on a face of the box counts as inside


def rrt_star(
    scenario: Scenario, start: np.ndarray, time_budget: float = 1.0, seed: int = 0
) -> ReferencePath | None:
    """OMPL RRT* from ``start`` to the goal ball, minimising path length, for ``time_budget`` s.

    ``seed`` seeds OMPL's generator on the first call of the process (OMPL cannot be reseeded).
    """
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    global _OMPL_SEEDED
    ou.setLogLevel(ou.LOG_ERROR)
    if not _OMPL_SEEDED:  # OMPL takes a seed only before its first random number
        ou.RNG.setSeed(seed)
        _OMPL_SEEDED = True
    d = scenario.dim
    space = ob.RealVectorStateSpace(d)
    bounds = ob.RealVectorBounds(d)
    for i, (lo, hi) in enumerate(scenario.bounds):
        bounds.setLow(i, lo)
        bounds.setHigh(i, hi)
    space.setBounds(bounds)
    ss = og.SimpleSetup(space)
    centers, radii = scenario.obstacle_centers, scenario.obstacle_radii

    def valid(state) -> bool:
        p = np.array([state[i] for i in range(d)])
        return bool(np.all(np.linalg.norm(centers - p, axis=1) > radii)) if len(radii) else True

    ss.setStateValidityChecker(valid)
    s, g = space.allocState(), space.allocState()
    for i in range(d):
        s[i], g[i] = float(start[i]), float(scenario.goal_center[i])
    ss.setStartAndGoalStates(s, g, float(scenario.goal.radius))
    si = ss.getSpaceInformation()
    si.setStateValidityCheckingResolution(0.002)
    ss.setPlanner(og.RRTstar(si))
    ss.setOptimizationObjective(ob.PathLengthOptimizationObjective(si))
    if not ss.solve(time_budget) or not ss.haveExactSolutionPath():
        return None
    sol = ss.getSolutionPath()
    pts = np.array([[sol.getState(k)[i] for i in range(d)] for k in range(sol.getStateCount())])
    score = path_return(pts, scenario, EnvConfig())  # exact sweep; cut at the goal entry
    if score.outcome is not Outcome.GOAL:
        return None
    return ReferencePath(score.length, score.path)


# -------------------------------------------------- exact shortest path (2-D discs)
def _blocked(a: np.ndarray, b: np.ndarray, centers: np.ndarray, radii: np.ndarray) -> bool:
    """Does the open segment a–b pass strictly inside a disc? (tangency allowed)"""
    if len(radii) == 0:
        return False
    ab = b - a
    L2 = float(ab @ ab)
    t = np.clip(((centers - a) @ ab) / L2, 0.0, 1.0) if L2 > 0 else np.zeros(len(radii))
    closest = a + t[:, None] * ab
    return bool(np.any(np.linalg.norm(centers - closest, axis=1) < radii * (1 - 1e-9) - 1e-12))


def _point_tangents(p: np.ndarray, c: np.ndarray, r: float) -> list[np.ndarray]:
    v = p - c
    dist = float(np.linalg.norm(v))
    if dist <= r:
        return []
    base = math.atan2(v[1], v[0])
    a = math.acos(r / dist)
    return [c + r * np.array([math.cos(base + s * a), math.sin(base + s * a)]) for s in (1, -1)]


def _circle_tangents(c1, r1, c2, r2) -> list[tuple[np.ndarray, np.ndarray]]:
    """Outer and inner common tangent segments between two circles (as point pairs)."""
    out = []
    v = c2 - c1
    dist = float(np.linalg.norm(v))
    base = math.atan2(v[1], v[0])
    for sign2 in (1, -1):  # outer (+1) and inner (−1) tangents
        rr = (r1 - sign2 * r2) / dist
        if abs(rr) > 1:
            continue
        a = math.acos(rr)
        for s in (1, -1):
            n = np.array([math.cos(base + s * a), math.sin(base + s * a)])
            out.append((c1 + r1 * n, c2 + sign2 * r2 * n))
    return out


def exact_shortest_2d(scenario: Scenario, start: np.ndarray) -> ReferencePath | None:
    """Exact shortest path from ``start`` to the goal disc of a 2-D disc map (or None)."""
    if scenario.dim != 2:
        raise ValueError("the exact shortest path is computed for 2-D disc maps only")
    centers, radii = scenario.obstacle_centers, scenario.obstacle_radii
    goal, gr = scenario.goal_center, scenario.goal.radius
    if len(radii) and np.any(np.linalg.norm(centers - goal, axis=1) < radii + gr):
        return None
    g = _TangentGraph(np.asarray(start, float), goal, centers, radii, np.asarray(scenario.bounds))
    dist, prev = _dijkstra(g.edges, 0, 1)
    if 1 not in dist:
        return None
    chain = [1]
    while chain[-1] != 0:
        chain.append(prev[chain[-1]])
    path = g.polyline(chain[::-1])
    if not np.all(scenario.in_bounds(path)):
        return None
    # the last segment points at the goal centre: the goal disc is entered r_g before it
    last = path[-1] - path[-2]
    path[-1] = path[-1] - gr * last / np.linalg.norm(last)
    return ReferencePath(dist[1] - gr, path)


class _TangentGraph:
    """Visibility graph of a disc map: start (node 0), goal centre (1), the free tangent points
    between them and the discs and between discs, and free arcs along each circle, all inside
    the box ``bounds`` (d, 2). The box is convex, so a segment between two points inside it
    stays inside, and a shortest path bends only around discs: the graph holds it even where
    discs reach out of the box (a wall across the map)."""

    def __init__(
        self,
        start: np.ndarray,
        goal: np.ndarray,
        centers: np.ndarray,
        radii: np.ndarray,
        bounds: np.ndarray,
    ) -> None:
        self.centers, self.radii = centers, radii
        self.low, self.high = bounds[:, 0] - BOX_TOL, bounds[:, 1] + BOX_TOL
        self.nodes: list[np.ndarray] = [start, goal]
        self.on_circle: list[int] = [-1, -1]
        self.edges: dict[int, list[tuple[int, float]]] = {0: [], 1: []}
        if not _blocked(start, goal, centers, radii):
            self._link(0, 1, float(np.linalg.norm(goal - start)))
        for k, (c, r) in enumerate(zip(centers, radii, strict=True)):
            for end in (0, 1):
                for t in _point_tangents(self.nodes[end], c, r):
                    if self._inside(t) and not _blocked(self.nodes[end], t, centers, radii):
                        self._link(end, self._add(t, k), float(np.linalg.norm(t - self.nodes[end])))
            for m in range(k + 1, len(radii)):
                for a, b in _circle_tangents(c, r, centers[m], radii[m]):
                    if self._inside(a) and self._inside(b) and not _blocked(a, b, centers, radii):
                        self._link(self._add(a, k), self._add(b, m), float(np.linalg.norm(b - a)))
        for k in range(len(radii)):
            self._arcs(k)

    def _inside(self, p: np.ndarray) -> bool:
        return bool(np.all(p >= self.low) and np.all(p <= self.high))

    def _add(self, p: np.ndarray, circle: int) -> int:
        self.nodes.append(p)
        self.on_circle.append(circle)
        self.edges[len(self.nodes) - 1] = []
        return len(self.nodes) - 1

    def _link(self, i: int, j: int, w: float) -> None:
        self.edges[i].append((j, w))
        self.edges[j].append((i, w))

    def _arcs(self, k: int) -> None:
        """Arcs between angularly adjacent nodes on circle ``k`` that no other disc covers."""
        c, r, centers, radii = self.centers[k], self.radii[k], self.centers, self.radii
        ids = [i for i, ci in enumerate(self.on_circle) if ci == k]
        if len(ids) < 2:
            return
        ang = sorted((math.atan2(*(self.nodes[i] - c)[::-1]), i) for i in ids)
        others = np.delete(np.arange(len(radii)), k)
        for (a1, i1), (a2, i2) in zip(
            ang, [*ang[1:], (ang[0][0] + 2 * math.pi, ang[0][1])], strict=True
        ):
            da = a2 - a1
            mids = c + r * np.stack(
                [
                    np.cos(a1 + da * np.linspace(0.1, 0.9, 5)),
                    np.sin(a1 + da * np.linspace(0.1, 0.9, 5)),
                ],
                1,
            )
            if len(others) and np.any(
                np.linalg.norm(mids[:, None] - centers[others][None], axis=2) < radii[others][None]
            ):
                continue
            if not all(self._inside(m) for m in mids):  # the arc leaves the box
                continue
            self._link(i1, i2, r * da)

    def polyline(self, chain: list[int]) -> np.ndarray:
        """The points of a node chain, arcs sampled."""
        pts = [self.nodes[chain[0]]]
        for a, b in itertools.pairwise(chain):
            k = self.on_circle[a]
            if k >= 0 and k == self.on_circle[b]:  # sample the arc
                c, r = self.centers[k], self.radii[k]
                a1 = math.atan2(*(self.nodes[a] - c)[::-1])
                a2 = math.atan2(*(self.nodes[b] - c)[::-1])
                da = (a2 - a1 + math.pi) % (2 * math.pi) - math.pi
                for t in np.linspace(0, 1, 12)[1:]:
                    pts.append(c + r * np.array([math.cos(a1 + t * da), math.sin(a1 + t * da)]))
            else:
                pts.append(self.nodes[b])
        return np.array(pts)


def _dijkstra(edges: dict[int, list[tuple[int, float]]], src: int, dst: int):
    """Distances from ``src`` (until ``dst`` is settled) and the predecessor of each node."""
    dist, prev = {src: 0.0}, {}
    heap = [(0.0, src)]
    while heap:
        du, u = heapq.heappop(heap)
        if u == dst:
            break
        if du > dist.get(u, math.inf):
            continue
        for v, w in edges[u]:
            if du + w < dist.get(v, math.inf):
                dist[v], prev[v] = du + w, u
                heapq.heappush(heap, (du + w, v))
    return dist, prev
