"""Roads to the goal that a start joins with one straight free segment (``Swarm.plan``'s last
resorts, where no policy brings a start home).

A road is a set of points, each with a known route from it to the goal:

- the UAVs' greedy paths from their training starts (``Roads.of_paths``): the rest of a path
  from one of its points is what that UAV's deterministic greedy policy flies from there;
- the common stage's graph (``Roads.of_graph``): from each vertex, the shortest route inside the
  graph to a vertex in the goal region (Dijkstra over its edges, Euclidean lengths). The graph
  grows from the goal through the free space, so it reaches where no UAV was trained.

A join is the free segment to the point that makes the shortest whole path, cut into steps of at
most Δs_max, then the point's route; the caller re-scores it with ``path_score``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from common.config import EnvConfig
from common.sim.env import Dynamics, world_states
from common.sim.scenario import Scenario
from common.types import Outcome, Transitions

GRAPH = -1  # the member code of the graph's routes (members of the UAVs' paths are ≥ 0)
CANDIDATES = 512  # nearest road points tried per start


@dataclass
class Joined:
    """Per start: the joined path (the start alone where no free segment reaches a road), whether
    it joined, and the member code whose route it follows."""

    paths: list[np.ndarray]
    joined: np.ndarray
    member: np.ndarray


class Roads:
    """Points with a route to the goal from each (``route(j)``: the points from point j on)."""

    def __init__(
        self,
        points: np.ndarray,
        rest: np.ndarray,
        member: np.ndarray,
        route: Callable[[int], np.ndarray],
    ) -> None:
        self.points, self.rest, self.member, self.route = points, rest, member, route
        self.tree = cKDTree(points)

    @classmethod
    def of_paths(cls, paths: list[np.ndarray], members: list[int]) -> Roads:
        """The points of paths that reached the goal; ``members[i]`` flies path i's rest."""
        sizes = [len(p) for p in paths]
        path_of = np.repeat(np.arange(len(paths)), sizes)
        index = np.concatenate([np.arange(n) for n in sizes])
        rest = np.concatenate([_rest_lengths(p) for p in paths])
        return cls(
            np.concatenate(paths),
            rest,
            np.repeat(np.asarray(members, np.int64), sizes),
            lambda j: paths[path_of[j]][index[j] :],
        )

    @classmethod
    def of_graph(
        cls, verts: np.ndarray, src: np.ndarray, dst: np.ndarray, scenario: Scenario,
        env: EnvConfig,
    ) -> Roads | None:  # fmt: skip
        """The graph's vertices that reach a goal vertex along free edges, each with its
        shortest such route; None where none does. The RRG keeps every edge it grew (those into
        obstacles become collision transitions): only the free ones are roads."""
        verts = np.asarray(verts, np.float64)
        src, dst = np.asarray(src, np.int64), np.asarray(dst, np.int64)
        goal = np.flatnonzero(scenario.in_goal(verts))
        a, b = verts[src], verts[dst]
        w = np.linalg.norm(b - a, axis=1)
        inner = ~(scenario.in_obstacle(verts) | scenario.in_goal(verts)) & scenario.in_bounds(verts)
        ok = inner[src] & (w > 0)  # an edge leaves a free vertex outside the goal
        res = Dynamics(scenario, env).move(a[ok], (b[ok] - a[ok]) / w[ok, None], w[ok])
        ok[ok] = (res.outcome == Outcome.MOVED) | (res.outcome == Outcome.GOAL)
        if not len(goal) or not ok.any():
            return None
        n = len(verts)  # reversed edges: Dijkstra from the goal gives each vertex's way there
        graph = coo_matrix((w[ok], (dst[ok], src[ok])), shape=(n, n)).tocsr()
        dist, pred, _ = dijkstra(
            graph, directed=True, indices=goal, min_only=True, return_predecessors=True
        )
        keep = np.flatnonzero(np.isfinite(dist))

        def route(j: int) -> np.ndarray:
            v, chain = int(keep[j]), []
            while v >= 0:
                chain.append(v)
                v = int(pred[v])
            return verts[chain]

        return cls(verts[keep], dist[keep], np.full(len(keep), GRAPH, np.int64), route)

    @classmethod
    def of_transitions(cls, data: Transitions, scenario: Scenario, env: EnvConfig) -> Roads | None:
        """The graph that a buffer of transitions spans (what a UAV node holds of the common
        stage: its rows, not the RRG): every distinct position a vertex, every row an edge
        from its state to its next state; ``of_graph`` keeps the free ones."""
        both = np.ascontiguousarray(np.concatenate([data.obs, data.next_obs]))
        if not len(both):
            return None
        rows = both.view(np.dtype((np.void, both.dtype.itemsize * both.shape[1]))).ravel()
        _, first, inverse = np.unique(rows, return_index=True, return_inverse=True)
        n = len(data.obs)
        verts = world_states(scenario, both[first])
        return cls.of_graph(verts, inverse[:n], inverse[n:], scenario, env)

    def lengths(self, scenario: Scenario, env: EnvConfig, pts: np.ndarray) -> np.ndarray:
        """The length of the shortest joined path from each point (NaN where none joins)."""
        j = self.join(scenario, env, pts)
        out = np.array([path_length(p) for p in j.paths])
        return np.where(j.joined, out, np.nan)

    def join(self, scenario: Scenario, env: EnvConfig, pts: np.ndarray) -> Joined:
        """From each start: the free straight segment to the road point that makes the shortest
        whole path, in steps of at most Δs_max, then that point's route."""
        k = min(CANDIDATES, len(self.points))
        dist, idx = self.tree.query(pts, k=k)
        dist, idx = dist.reshape(len(pts), k), idx.reshape(len(pts), k)
        seg = self.points[idx] - pts[:, None, :]
        flat = dist.ravel() > 0
        free = np.ones(dist.size, bool)
        res = Dynamics(scenario, env).move(
            np.repeat(pts, k, 0)[flat],
            seg.reshape(-1, pts.shape[1])[flat] / dist.ravel()[flat, None],
            dist.ravel()[flat],
        )
        free[flat] = (res.outcome == Outcome.MOVED) | (res.outcome == Outcome.GOAL)
        total = np.where(free.reshape(dist.shape), dist + self.rest[idx], np.inf)
        choice = total.argmin(1)
        joined = np.isfinite(total[np.arange(len(pts)), choice])
        paths, member = [], np.zeros(len(pts), np.int64)
        for i, c in enumerate(choice):
            if not joined[i]:
                paths.append(pts[i : i + 1].copy())
                continue
            j = int(idx[i, c])
            cuts = int(np.ceil(dist[i, c] / env.step_max))  # 0: the start is the road point
            lead = pts[i] + np.linspace(0, 1, cuts + 1)[:-1, None] * seg[i, c]
            paths.append(stepped(np.vstack([lead, self.route(j)]), env.step_max))
            member[i] = self.member[j]
        return Joined(paths, joined, member)


SHORTCUT_ROUNDS, SHORTCUT_PAIRS = 48, 128  # on the hard tuning maps' paths: 1.006–1.008 × exact


def straightened(path: np.ndarray, scenario: Scenario, env: EnvConfig) -> np.ndarray:
    """The path pulled taut where it is free to: first from each kept point the cut to the
    farthest later point it sees (a free sweep, or one that enters the goal), then rounds of
    random shortcuts (each round draws pairs of points along the path, anywhere on its
    segments, and takes the free chord that saves most; seeded, so a path's result is
    reproducible), then in steps of at most Δs_max. Never longer than the path; a path of one
    point is returned as it is."""
    dyn = Dynamics(scenario, env)
    return stepped(_shortcuts(_cut_corners(np.asarray(path, np.float64), dyn), dyn), env.step_max)


def _shortcuts(path: np.ndarray, dyn: Dynamics) -> np.ndarray:
    """``SHORTCUT_ROUNDS`` rounds of the best free chord between random points of the path."""
    rng = np.random.default_rng(0)
    for _ in range(SHORTCUT_ROUNDS if len(path) > 2 else 0):
        cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
        t = np.sort(rng.uniform(0.0, cum[-1], (SHORTCUT_PAIRS, 2)), axis=1)
        (a, ia), (b, ib) = _along(path, cum, t[:, 0]), _along(path, cum, t[:, 1])
        w = np.linalg.norm(b - a, axis=1)
        ok = np.flatnonzero(w > 1e-9)
        res = dyn.move(a[ok], (b - a)[ok] / w[ok, None], w[ok])
        save = np.zeros(len(t))
        save[ok] = np.where(res.outcome == Outcome.MOVED, (t[ok, 1] - t[ok, 0]) - w[ok], 0.0)
        k = int(np.argmax(save))
        if save[k] > 1e-9:
            path = np.vstack([path[: ia[k] + 1], a[k], b[k], path[ib[k] + 1 :]])
    return path


def _along(path: np.ndarray, cum: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The points at arc lengths ``t`` of the polyline, and the segment each lies on."""
    i = np.clip(np.searchsorted(cum, t, side="right") - 1, 0, len(path) - 2)
    seg = cum[i + 1] - cum[i]
    f = np.divide(t - cum[i], seg, out=np.zeros_like(t), where=seg > 0)
    return path[i] + f[:, None] * (path[i + 1] - path[i]), i


def _cut_corners(path: np.ndarray, dyn: Dynamics) -> np.ndarray:
    """The first cuts of ``straightened``: from each kept point the farthest later point it sees."""
    out, i = [path[0]], 0
    while i < len(path) - 1:
        ahead = path[i + 1 :]
        seg = ahead - path[i]
        w = np.linalg.norm(seg, axis=1)
        res = dyn.move(
            np.repeat(path[i : i + 1], len(ahead), 0), seg / np.maximum(w, 1e-12)[:, None], w
        )
        free = (res.outcome == Outcome.MOVED) | (res.outcome == Outcome.GOAL) | (w == 0)
        free[0] = True  # the path's own step
        k = int(np.flatnonzero(free).max())
        out.append(res.next_state[k] if res.outcome[k] == Outcome.GOAL else ahead[k])
        i += k + 1
        if res.outcome[k] == Outcome.GOAL:
            break
    return np.array(out)


def path_length(path: np.ndarray) -> float:
    """The length of a polyline (N, d)."""
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())


def stepped(path: np.ndarray, step_max: float) -> np.ndarray:
    """The same polyline with every segment longer than ``step_max`` cut into equal steps (the
    SCMDP's return does not change; a flown path's steps are short enough already)."""
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    cuts = np.maximum(1, np.ceil(seg / step_max - 1e-9)).astype(int)
    if (cuts == 1).all():
        return path
    parts = [path[i] + np.linspace(0, 1, c + 1)[:-1, None] * (path[i + 1] - path[i])
             for i, c in enumerate(cuts)]  # fmt: skip
    return np.vstack([*parts, path[-1:]])


def _rest_lengths(p: np.ndarray) -> np.ndarray:
    """Length from each point of a path to its end."""
    return np.concatenate(
        [np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1)[::-1])[::-1], [0.0]]
    )
