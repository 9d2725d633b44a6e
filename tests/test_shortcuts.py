"""The graph's best action for a variable-step agent: the longest lossless straight cut."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from common.algorithm.algorithm1 import run_common_stage
from common.algorithm.graph_transitions import edge_transitions
from common.algorithm.graph_values import graph_backup, greedy_edges, shortcut_actions
from common.config import EnvConfig
from common.sim.default_scenarios import default_2d
from common.sim.env import Dynamics
from common.types import Outcome
from tests.test_common_stage import small_config
from tests.test_graph_lookahead import corridor


def test_straight_corridor_cuts_to_the_longest_step() -> None:
    """On a straight graph path the cut goes as far as Δs_max allows, along the path."""
    env = EnvConfig()
    sc, verts = corridor(2)
    n = len(verts)
    src = np.array([i for i in range(n - 1)] + [i + 1 for i in range(n - 1)])
    dst = np.array([i + 1 for i in range(n - 1)] + [i for i in range(n - 1)])
    dyn = Dynamics(sc, env)
    t, stats = edge_transitions(dyn, verts, src, dst)
    src, dst = src[stats.kept], dst[stats.kept]
    v = graph_backup(src, dst, t.reward, t.discount, t.terminal, n)
    best = greedy_edges(v, src, dst, t.reward, t.discount, t.terminal, n)
    one_edge = np.linalg.norm(verts[1] - verts[0])
    actions = shortcut_actions(dyn, verts, v, best, dst, hops=16)
    dirs, lengths = dyn.decode(actions[:10])
    assert (lengths > env.step_max - one_edge - 1e-9).all() and (lengths <= env.step_max).all()
    assert (dirs[:, 0] > 0.999).all()
    single = shortcut_actions(dyn, verts, v, best, dst, hops=1)
    np.testing.assert_allclose(dyn.decode(single[:10])[1], one_edge, rtol=1e-6)


def test_cuts_stay_free_and_lose_no_value(tmp_path: Path) -> None:
    """On a real RRG every vertex's cut stays in free space (or enters the goal) and its
    one-step value r + γ·V(end) is at least the vertex's graph value."""
    sc = default_2d(5)
    stage = run_common_stage(sc, small_config("common.iterations=300"), tmp_path)
    stage.guide.refresh()
    acts = stage.guide.best_actions
    ok = np.isfinite(acts[:, 0])
    assert ok.sum() > 100
    dyn = stage.dynamics
    res = dyn.step(stage.rrg.vertices[ok], acts[ok])
    assert np.isin(res.outcome, [Outcome.MOVED, Outcome.GOAL]).all()
    from scipy.spatial import cKDTree

    dist, end = cKDTree(stage.rrg.vertices).query(res.next_state)
    moved = res.outcome == Outcome.MOVED
    assert dist[moved].max() < 1e-6  # a cut ends on a vertex of the greedy path
    v = stage.guide.vertex_values
    q = res.reward + np.where(res.terminal, 0.0, res.discount * v[end])
    v_u = v[ok]
    assert (q >= v_u - 1e-3 * np.abs(v_u) - 1e-6).all()
    _, lengths = dyn.decode(acts[ok])
    t = stage.replay.store.view()
    edge_len = np.linalg.norm(
        stage.rrg.vertices[stage.guide.edge_dst] - stage.rrg.vertices[stage.guide.edge_src], axis=1
    )
    assert np.median(lengths) > np.median(edge_len)  # longer than the graph's edges
    assert t.reward.size >= len(stage.guide.edge_src)
