"""Rapidly-exploring Random Graph rooted at the goal (Algorithm 1, lines 4–15; DESIGN.md §3).

``V ← {goal centre}``; each iteration samples ``s_rand ~ U(χ_free)`` and
``Δs_rand ~ U[Δs_min, Δs_max]``, steers from ``Nearest(V, s_rand)`` by at most ``Δs_rand``,
and links the new vertex two-way to its nearest vertex and to every vertex within
``min{Δs_max, ζ_RRG·(ln n / n)^(1/d)}`` (n = card(V) before the insertion). No collision
checks while building: the edges become transitions through the real environment step.

Nearest and Near are answered by a uniform grid (linked lists per cell, any dimension) whose
cell size follows the shrinking near radius: it is rebuilt whenever the graph has doubled,
so a query touches O(1) cells of O(log n) vertices each. ``brute=True`` scans every vertex
instead (the reference of the tests and of ``bench/rrg.py``).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from common.config import StepDist
from common.sim.scenario import Scenario

MAX_CELLS = 1 << 22


def kf_zeta(scenario: Scenario) -> float:
    """Karaman–Frazzoli's RRG/PRM* bound 2·(1 + 1/d)^(1/d)·(μ(χ_free)/ζ_d)^(1/d)."""
    d = scenario.dim
    unit_ball = math.pi ** (d / 2) / math.gamma(d / 2 + 1)
    return (
        2.0
        * (1.0 + 1.0 / d) ** (1.0 / d)
        * (scenario.free_volume_estimate() / unit_ball) ** (1.0 / d)
    )


@njit(cache=True)
def near_radius(n: int, zeta: float, step_max: float, dim: int) -> float:
    """min{Δs_max, ζ·(ln n / n)^(1/d)} (Algorithm 1, line 10); Δs_max while n = 1. Compiled:
    the graph's growth kernel calls it too."""
    if n <= 1:
        return step_max
    return min(step_max, zeta * (math.log(n) / n) ** (1.0 / dim))


@njit(cache=True)
def _cell_index(p, low, h, ncell, strides):
    idx = 0
    for i in range(p.shape[0]):
        c = int((p[i] - low[i]) / h)
        c = min(max(c, 0), ncell[i] - 1)
        idx += c * strides[i]
    return idx


@njit(cache=True)
def _rebuild(verts, n, low, h, ncell, strides, total):
    head = np.full(total, -1, np.int64)
    nxt = np.full(verts.shape[0], -1, np.int64)
    for v in range(n):
        c = _cell_index(verts[v], low, h, ncell, strides)
        nxt[v] = head[c]
        head[c] = v
    return head, nxt


@njit(cache=True)
def _dist2(a, b):
    acc = 0.0
    for i in range(a.shape[0]):
        q = a[i] - b[i]
        acc += q * q
    return acc


@njit(cache=True)
def _scan_box(p, radius_cells, ring_only, verts, head, nxt, low, h, ncell, strides, out, n_out, r2):
    """Visit cells within ``radius_cells`` of p's cell (only the outer shell if ring_only).

    With ``r2 >= 0`` append vertices within sqrt(r2) to ``out``; with ``r2 < 0`` return the
    nearest vertex seen as (index, squared distance) in out[0] / the return value.
    """
    d = p.shape[0]
    base = np.empty(d, np.int64)
    for i in range(d):
        base[i] = min(max(int((p[i] - low[i]) / h), 0), ncell[i] - 1)
    off = np.full(d, -radius_cells, np.int64)
    best, best_d2 = -1, np.inf
    while True:
        inside, shell = True, False
        for i in range(d):
            c = base[i] + off[i]
            if c < 0 or c >= ncell[i]:
                inside = False
            if abs(off[i]) == radius_cells:
                shell = True
        if inside and (shell or not ring_only):
            idx = 0
            for i in range(d):
                idx += (base[i] + off[i]) * strides[i]
            v = head[idx]
            while v >= 0:
                dd = _dist2(p, verts[v])
                if r2 >= 0.0:
                    if dd <= r2:
                        out[n_out] = v
                        n_out += 1
                elif dd < best_d2 or (dd == best_d2 and v < best):
                    best, best_d2 = v, dd
                v = nxt[v]
        i = 0
        while i < d:
            off[i] += 1
            if off[i] <= radius_cells:
                break
            off[i] = -radius_cells
            i += 1
        if i == d:
            break
    if r2 >= 0.0:
        return n_out, 0.0
    out[0] = best
    return best, best_d2


@njit(cache=True)
def _nearest(p, verts, n, head, nxt, low, h, ncell, strides, brute, tmp):
    if brute:
        best, best_d2 = -1, np.inf
        for v in range(n):
            dd = _dist2(p, verts[v])
            if dd < best_d2:
                best, best_d2 = v, dd
        return best
    best, best_d2 = -1, np.inf
    max_ring = 0
    for i in range(ncell.shape[0]):
        max_ring = max(max_ring, ncell[i])
    for k in range(max_ring + 1):
        v, dd = _scan_box(p, k, True, verts, head, nxt, low, h, ncell, strides, tmp, 0, -1.0)
        if v >= 0 and (dd < best_d2 or (dd == best_d2 and v < best)):
            best, best_d2 = v, dd
        # every vertex in a ring beyond k is at least k·h away from p
        if best >= 0 and best_d2 <= (k * h) ** 2:
            break
    return best


@njit(cache=True)
def _near(p, r, verts, n, head, nxt, low, h, ncell, strides, brute, out):
    if brute:
        m = 0
        r2 = r * r
        for v in range(n):
            if _dist2(p, verts[v]) <= r2:
                out[m] = v
                m += 1
        return m
    cells = math.ceil(r / h)
    m, _ = _scan_box(p, cells, False, verts, head, nxt, low, h, ncell, strides, out, 0, r * r)
    # grid order is not vertex order: sort so that index and brute force agree exactly
    out[:m] = np.sort(out[:m])
    return m


@njit(cache=True)
def _grow(
    verts,
    n,
    head,
    nxt,
    src,
    dst,
    n_edges,
    s_rand,
    steps,
    zeta,
    step_max,
    low,
    h,
    ncell,
    strides,
    brute,
    rebuild_at,
):
    """Run iterations until done (reason 0), the grid needs a rebuild (1) or edges are full (2)."""
    d = verts.shape[1]
    tmp = np.empty(verts.shape[0], np.int64)
    new_v = np.empty(d)
    it = 0
    while it < s_rand.shape[0]:
        if n >= rebuild_at:
            return n, n_edges, it, 1
        s = s_rand[it]
        near_v = _nearest(s, verts, n, head, nxt, low, h, ncell, strides, brute, tmp)
        dist = math.sqrt(_dist2(s, verts[near_v]))
        t = 1.0 if dist <= steps[it] else steps[it] / dist
        for i in range(d):
            new_v[i] = verts[near_v, i] + t * (s[i] - verts[near_v, i])
        r = near_radius(n, zeta, step_max, d)
        m = _near(new_v, r, verts, n, head, nxt, low, h, ncell, strides, brute, tmp)
        if n_edges + 2 * (m + 1) > src.shape[0]:
            return n, n_edges, it, 2
        verts[n] = new_v
        if not brute:
            c = _cell_index(new_v, low, h, ncell, strides)
            nxt[n] = head[c]
            head[c] = n
        src[n_edges], dst[n_edges] = near_v, n
        src[n_edges + 1], dst[n_edges + 1] = n, near_v
        n_edges += 2
        for j in range(m):
            u = tmp[j]
            if u == near_v:
                continue
            src[n_edges], dst[n_edges] = u, n
            src[n_edges + 1], dst[n_edges + 1] = n, u
            n_edges += 2
        n += 1
        it += 1
    return n, n_edges, it, 0


class EdgeBatch(NamedTuple):
    """Directed edges added by one ``grow`` call (both directions of each link)."""

    src: np.ndarray  # (E,) vertex indices
    dst: np.ndarray  # (E,)


class RRG:
    """The growing graph: vertices (n, d), directed edges, and the grid index."""

    def __init__(
        self,
        scenario: Scenario,
        step_min: float,
        step_max: float,
        zeta: float,
        brute: bool = False,
        margin: float = 0.0,
    ) -> None:
        self.scenario, self.step_min, self.step_max, self.zeta = scenario, step_min, step_max, zeta
        self.margin = margin  # s_rand from the box grown by this share of its extent on each side
        self.brute = brute
        self.dim = scenario.dim
        self.verts = np.zeros((1024, self.dim))
        self.verts[0] = scenario.goal_center
        self.n = 1
        self.src = np.zeros(8192, np.int64)
        self.dst = np.zeros(8192, np.int64)
        self.n_edges = 0
        self._build_grid()

    # ------------------------------------------------------------------ index
    def _build_grid(self) -> None:
        sc = self.scenario
        extent = sc.high - sc.low
        r = near_radius(max(2 * self.n, 16), self.zeta, self.step_max, self.dim)
        h = max(r, float(np.prod(extent) / MAX_CELLS) ** (1.0 / self.dim))
        self.h = h
        self.ncell = np.maximum(np.ceil(extent / h).astype(np.int64), 1)
        self.strides = np.concatenate([[1], np.cumprod(self.ncell)[:-1]]).astype(np.int64)
        total = int(np.prod(self.ncell))
        self.head, self.nxt = _rebuild(
            self.verts, self.n, sc.low, h, self.ncell, self.strides, total
        )
        self._rebuild_at = max(2 * self.n, 16)

    def _reserve(self, n_vertices: int) -> None:
        if n_vertices > len(self.verts):
            cap = max(2 * len(self.verts), n_vertices)
            verts = np.zeros((cap, self.dim))
            verts[: self.n] = self.verts[: self.n]
            self.verts = verts
            nxt = np.full(cap, -1, np.int64)
            nxt[: len(self.nxt)] = self.nxt
            self.nxt = nxt

    def _grow_edges(self) -> None:
        cap = 2 * len(self.src)
        for name in ("src", "dst"):
            arr = np.zeros(cap, np.int64)
            arr[: self.n_edges] = getattr(self, name)[: self.n_edges]
            setattr(self, name, arr)

    # --------------------------------------------------------------- queries
    def _index(self) -> tuple:
        """The grid index as the kernels take it: heads, links, origin, cell size, cells,
        strides, and whether to scan every vertex instead."""
        return (self.head, self.nxt, self.scenario.low, self.h, self.ncell, self.strides,
                self.brute)  # fmt: skip

    def nearest(self, p: np.ndarray) -> int:
        """Index of the vertex nearest to p (ties: lowest index)."""
        tmp = np.empty(len(self.verts), np.int64)
        return int(_nearest(np.asarray(p, float), self.verts, self.n, *self._index(), tmp))

    def near(self, p: np.ndarray, r: float) -> np.ndarray:
        """Sorted indices of the vertices within r of p."""
        out = np.empty(len(self.verts), np.int64)
        m = _near(np.asarray(p, float), r, self.verts, self.n, *self._index(), out)
        return out[:m].copy()

    # ----------------------------------------------------------------- grow
    def sample(self, count: int, rng: np.random.Generator, step_dist: StepDist = StepDist.UNIFORM):
        """Draw ``count`` (s_rand ~ U(χ_free), Δs_rand) pairs; χ_free = box minus obstacles.

        With ``margin`` > 0, s_rand comes from the box grown by that share of its extent: the
        vertices outside it give out-of-bounds transitions (edges starting there are skipped).
        """
        sc = self.scenario
        grow = self.margin * (sc.high - sc.low)
        pts = np.empty((0, self.dim))
        while len(pts) < count:
            size = (max(2 * (count - len(pts)), 8), self.dim)
            cand = rng.uniform(sc.low - grow, sc.high + grow, size=size)
            pts = np.concatenate([pts, cand[~sc.in_obstacle(cand)]])
        if step_dist == StepDist.UNIFORM:
            steps = rng.uniform(self.step_min, self.step_max, size=count)
        elif step_dist == StepDist.LOGUNIFORM:
            steps = np.exp(
                rng.uniform(math.log(self.step_min), math.log(self.step_max), size=count)
            )
        else:
            raise ValueError(f"step_dist = {step_dist!r}: use uniform or loguniform")
        return pts[:count], steps

    def grow(self, s_rand: np.ndarray, steps: np.ndarray) -> EdgeBatch:
        """Run one iteration per (s_rand, Δs_rand) row; return the directed edges they added."""
        first_edge = self.n_edges
        done = 0
        self._reserve(self.n + len(steps))
        while done < len(steps):
            self.n, self.n_edges, it, reason = _grow(
                self.verts,
                self.n,
                self.head,
                self.nxt,
                self.src,
                self.dst,
                self.n_edges,
                s_rand[done:],
                steps[done:],
                self.zeta,
                self.step_max,
                self.scenario.low,
                self.h,
                self.ncell,
                self.strides,
                self.brute,
                self._rebuild_at if not self.brute else 1 << 62,
            )
            done += it
            if reason == 1:
                self._build_grid()
            elif reason == 2:
                self._grow_edges()
        return EdgeBatch(
            self.src[first_edge : self.n_edges].copy(), self.dst[first_edge : self.n_edges].copy()
        )

    @property
    def vertices(self) -> np.ndarray:
        return self.verts[: self.n]

    @property
    def edges(self) -> tuple[np.ndarray, np.ndarray]:
        return self.src[: self.n_edges], self.dst[: self.n_edges]

    def state_dict(self) -> dict[str, np.ndarray]:
        return {
            "rrg.verts": self.vertices.copy(),
            "rrg.src": self.edges[0].copy(),
            "rrg.dst": self.edges[1].copy(),
        }

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        verts = np.asarray(state["rrg.verts"], float)
        self.n = len(verts)
        self.verts = np.zeros((max(1024, 2 * self.n), self.dim))
        self.verts[: self.n] = verts
        self.n_edges = len(state["rrg.src"])
        self.src = np.zeros(max(8192, 2 * self.n_edges), np.int64)
        self.dst = np.zeros_like(self.src)
        self.src[: self.n_edges], self.dst[: self.n_edges] = state["rrg.src"], state["rrg.dst"]
        self.nxt = np.full(len(self.verts), -1, np.int64)
        self._rebuild_at = 0
        self._build_grid()
