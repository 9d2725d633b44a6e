"""V_G: one straight step into the graph, then the graph's best path (common/algorithm/graph_lookahead.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from common.algorithm.algorithm1 import decentralized_episode, run_common_stage
from common.algorithm.decentralized import DecentralizedStage
from common.algorithm.graph_lookahead import GraphLookahead
from common.algorithm.graph_transitions import edge_transitions
from common.algorithm.graph_values import edge_targets, graph_backup
from common.config import EnvConfig
from common.sim.default_scenarios import default_2d
from common.sim.env import Dynamics, world_states
from common.sim.path_score import path_return
from common.sim.scenario import Scenario
from common.types import Guidance
from tests.test_common_stage import small_config


def corridor(dim: int, obstacles: list[dict] | None = None) -> tuple[Scenario, np.ndarray]:
    """A box [0, 10]^d, goal at (8, 5, …), and graph vertices on the line from (1, 5, …) to it."""
    goal = np.full(dim, 5.0)
    goal[0] = 8.0
    start = np.full(dim, 5.0)
    start[0] = 1.0
    sc = Scenario(
        dim=dim,
        bounds=[(0.0, 10.0)] * dim,
        obstacles=obstacles or [],
        goal={"center": goal.tolist(), "radius": 0.5},
        starts=[start.tolist()],
    )
    verts = start + np.linspace(0.0, 1.0, 24)[:, None] * (goal - start)  # 0.30 apart
    return sc, verts


def lookahead_of(sc: Scenario, verts: np.ndarray, env: EnvConfig, k: int = 16) -> GraphLookahead:
    """The lookahead over the graph i → i+1, i → i+2 (both ways), as a node receives it."""
    n = len(verts)
    fwd = [(i, j) for i in range(n) for j in (i + 1, i + 2) if j < n]
    src, dst = (np.array(x) for x in zip(*(fwd + [(j, i) for i, j in fwd]), strict=True))
    t, stats = edge_transitions(Dynamics(sc, env), verts, src, dst)
    src, dst = src[stats.kept], dst[stats.kept]
    v = graph_backup(src, dst, t.reward, t.discount, t.terminal, n)
    target = edge_targets(v, dst, t.reward, t.discount, t.terminal)
    guidance = Guidance(target, np.full((len(target), sc.dim + 1), np.nan, np.float32))
    return GraphLookahead(sc, env, t, guidance, neighbours=k)


@pytest.mark.parametrize("dim", [2, 3])
def test_value_is_the_straight_path_return_off_the_vertices(dim: int) -> None:
    """On the corridor every continuation ahead is the same straight path (SCMDP): V_G(s) is its
    eq. 16 return, and the best step points along the corridor."""
    env = EnvConfig()
    sc, verts = corridor(dim)
    look = lookahead_of(sc, verts, env)
    goal = np.asarray(sc.goal.center)
    direction = (goal - verts[0]) / np.linalg.norm(goal - verts[0])
    states = verts[0] + np.array([0.37, 1.9, 4.05, 6.11])[:, None] * direction
    value, action = look(states)
    expected = [path_return(np.stack([s, goal]), sc, env).ret for s in states]
    np.testing.assert_allclose(value, expected, rtol=1e-5)
    dirs, lengths = Dynamics(sc, env).decode(action)
    assert (dirs @ direction > 0.999).all()
    assert ((lengths > 0) & (lengths <= env.step_max)).all()


@pytest.mark.parametrize("dim", [2, 3])
def test_every_goal_entry_is_a_terminal_candidate(dim: int) -> None:
    """Edges into the goal are cut at its boundary, and stored in float32 their ends may lie a
    rounding outside it: each still counts as a goal end (value 0), none is lost."""
    env = EnvConfig()
    sc, verts = corridor(dim)
    # edges from points around the goal into it: each enters at a different boundary point
    rng = np.random.default_rng(3)
    ring = rng.normal(size=(40, dim))
    around = np.asarray(sc.goal.center) + 1.5 * ring / np.linalg.norm(ring, axis=1)[:, None]
    pts = np.concatenate([verts, around])
    n = len(verts)
    src = np.arange(n, len(pts))
    dst = np.full(len(src), n - 1)  # into the goal's centre vertex
    t, stats = edge_transitions(Dynamics(sc, env), pts, src, dst)
    assert t.terminal.all() and stats.transitions == len(src)
    ends = world_states(sc, t.next_obs)
    assert not sc.in_goal(ends).all()  # the float32 rounding this test is about
    guidance = Guidance(np.full(len(src), -1.0, np.float32), np.full((len(src), dim + 1), np.nan))
    look = GraphLookahead(sc, env, t, guidance)
    assert (look.values == 0).sum() == len(np.unique(t.next_obs, axis=0))


def test_no_free_step_into_the_graph_gives_nan() -> None:
    """Behind an obstacle (every segment to the graph cut) or beyond Δs_max: no value."""
    sc, verts = corridor(2, obstacles=[{"center": [4.0, 5.9], "radius": 0.7}])
    look = lookahead_of(sc, verts, EnvConfig(), k=64)
    value, action = look(np.array([[4.0, 6.8], [4.0, 9.5], [3.0, 5.4]]))
    assert np.isnan(value[:2]).all() and np.isnan(action[:2]).all()
    assert np.isfinite(value[2]) and np.isfinite(action[2]).all()


def test_own_rows_get_graph_targets_and_actions(tmp_path: Path) -> None:
    """guidance.own_targets / own_behaviour reach the update: own rows of a batch get
    r + (1 − terminal)·γ·V_G(s') and the graph's best action at s; 'bootstrap' leaves them NaN."""
    sc = default_2d(2)
    cfg = small_config(
        "decentralized.warmup_transitions=1",
        "decentralized.updates_per_episode=2",
        "guidance.own_behaviour=true",
        "guidance.own_behaviour_length=true",
    )
    common = run_common_stage(sc, cfg, tmp_path)
    store, guidance = common.replay.store, common.guide.rows()

    def stage(config) -> DecentralizedStage:  # two UAVs from the common agent, seed 1
        return DecentralizedStage(
            sc, config, common.agent.replicate(2), sc.start_points[:, None, :], store,
            seed=1, guidance=guidance,
        )  # fmt: skip

    dec = stage(cfg)
    for _ in range(3):
        decentralized_episode(dec)
    batch = dec.replay.sample(64, dec.rng)
    target, action, _ = dec.guide.targets(batch)
    own = dec.replay.own_rows(batch) >= 0
    assert own.any() and (~own).any()
    d = batch.data
    look = GraphLookahead(sc, cfg.env, store.view(), guidance)
    v, _ = look(world_states(sc, d.next_obs[own]))
    expected = np.where(d.terminal[own], d.reward[own], d.reward[own] + d.discount[own] * v)
    np.testing.assert_allclose(target[own], expected, rtol=1e-4, atol=1e-4)
    _, best = look(world_states(sc, d.obs[own]))
    np.testing.assert_allclose(action[own], best, atol=1e-4)

    plain = small_config("guidance.own_targets=bootstrap")
    boot = stage(plain)
    assert boot.guide.lookahead is None
    decentralized_episode(boot)
    b = boot.replay.sample(64, boot.rng)
    t_boot, _, _ = boot.guide.targets(b)
    assert np.isnan(t_boot[boot.replay.own_rows(b) >= 0]).all()

    direction = small_config(
        "decentralized.warmup_transitions=1",
        "guidance.own_behaviour=true",
        "guidance.own_behaviour_length=false",
    )
    only = stage(direction)
    decentralized_episode(only)
    o = only.replay.sample(64, only.rng)
    _, a_dir, _ = only.guide.targets(o)
    mine = only.replay.own_rows(o) >= 0
    _, best = look(world_states(sc, o.data.obs[mine]))
    assert np.isnan(a_dir[mine][:, 0]).all()  # the step length is left to the actor's loss
    np.testing.assert_allclose(a_dir[mine][:, 1:], best[:, 1:], atol=1e-4)
