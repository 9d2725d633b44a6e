"""Keep-best and the stop rule of the decentralized stage: each UAV ends with the networks of its
best greedy evaluation, stops learning once that reaches the goal and stops improving, and the
stage ends when every UAV has stopped; all of it resumes bit for bit."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from common.algorithm.algorithm1 import decentralized_episode, run_decentralized_stage
from common.algorithm.decentralized import DecentralizedStage
from common.config import ConfigError, RunConfig
from common.config_files import build_config
from common.learning.agent import EnsembleDDPG
from common.sim.scenario import Scenario

LINE = Scenario(
    dim=1, bounds=[(0, 10)], goal={"center": [9.0], "radius": 0.5}, starts=[[6.0], [7.0], [7.5]]
)
BASE = [
    "agent.hidden=[16, 16]",
    "agent.batch_size=16",
    "decentralized.updates_per_episode=2",
    "decentralized.warmup_transitions=20",
    "env.max_steps=10",
    "env.route_step=null",
    "decentralized.eval_every=2",
]


def stage_of(*sets: str, episodes: int = 16) -> DecentralizedStage:
    cfg = build_config(RunConfig, overrides=[*BASE, f"decentralized.episodes={episodes}", *sets])
    agent = EnsembleDDPG(3, 1, 2, cfg.agent, seed=3)
    return DecentralizedStage(LINE, cfg, agent, LINE.start_points[:, None], seed=5)


def test_keep_and_restore_copy_the_masked_agents_only() -> None:
    agent = stage_of().agent
    kept = agent.keep(None, np.ones(3, bool))
    before = [p.clone() for p in agent.actor.parameters()]
    with torch.no_grad():
        for p in [*agent.actor.parameters(), *agent.critics.parameters()]:
            p.add_(1.0)
    agent.restore_kept(kept, np.array([True, False, True]))
    for p, b in zip(agent.actor.parameters(), before, strict=True):
        torch.testing.assert_close(p[[0, 2]], b[[0, 2]], rtol=0, atol=0)
        torch.testing.assert_close(p[1], b[1] + 1.0, rtol=0, atol=0)
    for t, p in zip(agent.actor_target.parameters(), before, strict=True):
        torch.testing.assert_close(t[0], p[0], rtol=0, atol=0)  # the targets too
    agent.keep(kept, np.array([False, True, False]))  # only agent 1's entries change
    torch.testing.assert_close(kept[0][1], before[0][1] + 1.0, rtol=0, atol=0)
    torch.testing.assert_close(kept[0][0], before[0][0], rtol=0, atol=0)


def test_each_uav_ends_with_the_networks_of_its_best_greedy_evaluation() -> None:
    stage = stage_of("decentralized.stop_patience=0")
    evals = []
    while not stage.complete:
        m = decentralized_episode(stage)
        if "greedy_completeness" in m:
            evals.append((np.array(m["greedy_completeness"]), np.array(m["greedy_return"])))
    assert len(evals) == 8
    final = stage.greedy_metrics()
    for u in range(3):
        best = max((c[u], r[u]) for c, r in evals)  # most starts reached, then the return
        assert final["greedy_completeness"][u] == best[0]
        assert final["greedy_return"][u] == pytest.approx(best[1], rel=1e-6)
    assert np.array_equal(stage.best_return, final["greedy_return"])


def test_the_last_policy_without_keep_best() -> None:
    stage = stage_of("decentralized.stop_patience=0", "decentralized.keep_best=false")
    while not stage.complete:
        m = decentralized_episode(stage)
    assert stage.greedy_metrics()["greedy_return"] == m["greedy_return"]


def test_a_uav_stops_learning_after_patience_evaluations_and_the_stage_ends_early() -> None:
    # a rise of less than 100 × the best return is no progress: a UAV stops at the first
    # evaluation after the one where its kept policy first reached the goal
    stage = stage_of("decentralized.stop_patience=1", "decentralized.stop_tol=100", episodes=400)
    updates = []
    while not stage.complete:
        decentralized_episode(stage)
        updates.append(stage.agent.agent_updates.copy())
    assert stage.done and stage.episodes < 400, "every UAV reached the goal and stopped"
    assert stage.best_completeness.tolist() == [1.0, 1.0, 1.0]
    for u, at in enumerate(stage.stopped_at):
        assert updates[-1][u] == updates[at - 1][u]  # no update after its stop
    assert (updates[-1] > 0).sum() >= 2 and len(set(stage.stopped_at.tolist())) > 1
    assert stage.greedy_metrics()["greedy_completeness"] == [1.0, 1.0, 1.0]


def test_keep_best_and_the_stop_rule_resume_bit_for_bit(tmp_path: Path) -> None:
    sets = ("decentralized.stop_patience=2", "decentralized.checkpoint_every=3")
    straight = stage_of(*sets, episodes=60)
    run_decentralized_stage(straight, tmp_path / "a")
    first = stage_of(*sets, episodes=60)
    run_decentralized_stage(first, tmp_path / "b", stop_after=7)  # after evaluations 2, 4, 6
    assert first.kept is not None
    resumed = stage_of(*sets, episodes=60)
    run_decentralized_stage(resumed, tmp_path / "b")
    assert resumed.episodes == straight.episodes
    for k in ("best_return", "kept_at", "calm", "stopped_at"):
        assert np.array_equal(getattr(resumed, k), getattr(straight, k)), k
    for a, b in zip(
        resumed.agent.actor.parameters(), straight.agent.actor.parameters(), strict=True
    ):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_keep_best_needs_greedy_evaluations() -> None:
    with pytest.raises(ConfigError, match="eval_every = 0 with keep_best = True"):
        build_config(RunConfig, overrides=["decentralized.eval_every=0"])
    build_config(
        RunConfig,
        overrides=[
            "decentralized.eval_every=0",
            "decentralized.keep_best=false",
            "decentralized.stop_patience=0",
            "decentralized.stop_margin=null",
        ],
    )
