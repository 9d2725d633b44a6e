"""RRG invariants (DESIGN.md §3) and the grid index against a brute-force scan, 2-D and 3-D."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest

from common.algorithm.graph_transitions import edge_transitions
from common.algorithm.rrg import RRG, kf_zeta, near_radius
from common.config import EnvConfig
from common.sim.env import Dynamics
from tests.conftest import random_scenario


def grown(dim: int, n: int, seed: int, brute: bool = False) -> RRG:
    rng = np.random.default_rng(seed)
    sc = random_scenario(rng, dim)
    g = RRG(sc, 0.01, 2.0, kf_zeta(sc), brute=brute)
    pts, steps = g.sample(n, np.random.default_rng(seed + 1))
    g.grow(pts[: n // 2], steps[: n // 2])  # two calls: growth is incremental
    g.grow(pts[n // 2 :], steps[n // 2 :])
    return g


@pytest.mark.parametrize("dim", [2, 3])
def test_graph_invariants(dim: int) -> None:
    g = grown(dim, 1500, seed=dim)
    np.testing.assert_array_equal(g.vertices[0], g.scenario.goal_center)
    src, dst = g.edges
    pairs = set(zip(src.tolist(), dst.tolist(), strict=True))
    assert all((b, a) in pairs for a, b in pairs)  # two-way
    assert not any(a == b for a, b in pairs)
    # every vertex is reachable from the root
    adj = [[] for _ in range(g.n)]
    for a, b in pairs:
        adj[a].append(b)
    seen, todo = {0}, deque([0])
    while todo:
        for b in adj[todo.popleft()]:
            if b not in seen:
                seen.add(b)
                todo.append(b)
    assert len(seen) == g.n


@pytest.mark.parametrize("dim", [2, 3])
def test_each_vertex_links_to_its_nearest_and_all_within_the_radius(dim: int) -> None:
    g = grown(dim, 600, seed=10 + dim)
    v = g.vertices
    src, dst = g.edges
    for i in range(1, g.n, 7):
        earlier = v[:i]
        linked = set(src[(dst == i) & (src < i)].tolist())
        dist = np.linalg.norm(earlier - v[i], axis=1)
        r = near_radius(i, g.zeta, g.step_max, dim)
        within = set(np.flatnonzero(dist <= r).tolist())
        assert within <= linked
        assert len(linked - within) <= 1  # plus s_nearest when it lies beyond the radius
        assert all(dist[j] <= g.step_max + 1e-9 for j in linked)


def test_near_radius_formula() -> None:
    assert near_radius(1, 12.0, 2.0, 2) == 2.0
    assert near_radius(10_000, 12.0, 2.0, 2) == pytest.approx(12.0 * (np.log(1e4) / 1e4) ** 0.5)
    assert near_radius(50, 12.0, 2.0, 3) == 2.0  # capped at Δs_max


@pytest.mark.parametrize("dim", [2, 3])
def test_index_equals_brute_force(dim: int) -> None:
    fast, slow = grown(dim, 3000, seed=20 + dim), grown(dim, 3000, seed=20 + dim, brute=True)
    np.testing.assert_array_equal(fast.vertices, slow.vertices)
    np.testing.assert_array_equal(fast.edges[0], slow.edges[0])
    np.testing.assert_array_equal(fast.edges[1], slow.edges[1])
    rng = np.random.default_rng(0)
    for p in rng.uniform(fast.scenario.low, fast.scenario.high, size=(200, dim)):
        assert fast.nearest(p) == slow.nearest(p)
        r = rng.uniform(0.05, 2.0)
        np.testing.assert_array_equal(fast.near(p, r), slow.near(p, r))


def test_state_dict_round_trip_continues_identically() -> None:
    a = grown(2, 800, seed=5)
    b = RRG(a.scenario, a.step_min, a.step_max, a.zeta)
    b.load_state_dict(a.state_dict())
    pts, steps = a.sample(300, np.random.default_rng(9))
    ea, eb = a.grow(pts, steps), b.grow(pts, steps)
    np.testing.assert_array_equal(ea.src, eb.src)
    np.testing.assert_array_equal(a.vertices, b.vertices)


def test_edges_become_environment_transitions() -> None:
    g = grown(2, 1000, seed=3)
    sc, cfg = g.scenario, EnvConfig()
    dyn = Dynamics(sc, cfg)
    src, dst = g.edges
    t, stats = edge_transitions(dyn, g.vertices, src, dst)
    starts = g.vertices[src]
    skipped = sc.in_obstacle(starts) | sc.in_goal(starts)
    assert stats.skipped == int(skipped.sum())
    assert len(t.reward) == len(src) - stats.skipped
    # actions follow eq. 7-8: clipped edge length, unit direction towards the other end
    dirs, lengths = dyn.decode(t.action)
    keep = ~skipped
    vec = g.vertices[dst[keep]] - starts[keep]
    np.testing.assert_allclose(lengths, np.clip(np.linalg.norm(vec, axis=1), 0.01, 2.0), rtol=1e-5)
    np.testing.assert_allclose(dirs, vec / np.linalg.norm(vec, axis=1, keepdims=True), atol=1e-5)
    assert stats.collisions > 0 and stats.collisions == int((t.terminal & (t.reward < -50)).sum())


def test_sampling_margin_shows_the_walls() -> None:
    rng = np.random.default_rng(8)
    sc = random_scenario(rng, 2)
    counts = []
    for margin in (0.0, 0.1):
        g = RRG(sc, 0.01, 2.0, kf_zeta(sc), margin=margin)
        pts, steps = g.sample(1500, np.random.default_rng(1))
        edges = g.grow(pts, steps)
        t, stats = edge_transitions(Dynamics(sc, EnvConfig()), g.vertices, edges.src, edges.dst)
        assert np.all(sc.in_bounds(g.vertices[edges.src][stats.kept]))  # no UAV starts outside
        counts.append(stats.out_of_bounds)
    assert counts[0] <= 2
    assert counts[1] > 50
