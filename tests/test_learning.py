"""DDPG through the decentralized-stage loop learns a tiny 1-D reach-the-goal task."""

from __future__ import annotations

import numpy as np

from common.algorithm.algorithm1 import decentralized_episode
from common.algorithm.decentralized import DecentralizedStage
from common.config import RunConfig
from common.config_files import build_config
from common.learning.agent import EnsembleDDPG
from common.sim.evaluation import fly
from common.sim.scenario import Scenario
from common.types import Outcome


def test_ddpg_learns_to_reach_the_goal_in_1d() -> None:
    sc = Scenario(
        dim=1,
        bounds=[(0, 10)],
        goal={"center": [9.0], "radius": 0.5},
        starts=[[0.5], [1.5], [3.0], [4.5], [6.0], [2.2]],
    )
    cfg = build_config(
        RunConfig,
        overrides=[
            "agent.hidden=[32, 32]",
            "agent.batch_size=64",
            "decentralized.updates_per_episode=30",
            "decentralized.warmup_transitions=64",
            "env.max_steps=30",
            "env.route_step=null",
            "seed=0",
            # no graph here: without its critic targets the step length is the bootstrapped
            # critic's bias to decide (Δs_min, docs/RESULTS.md, issue 27); the bonus decides it
            "guidance.length_bonus=0.1",
        ],
    )
    agent = EnsembleDDPG(1, 1, 2, cfg.agent, seed=0, terms=cfg.common_terms())
    before = fly(sc, cfg.env, agent, sc.start_points[None])
    assert not np.any(before.outcome == Outcome.GOAL)  # the untrained actor does not get there
    stage = DecentralizedStage(sc, cfg, agent, sc.start_points[None], seed=0)
    for _ in range(50):
        decentralized_episode(stage)
    after = fly(sc, cfg.env, agent, sc.start_points[None])
    assert np.all(after.outcome == Outcome.GOAL), after.outcome
    assert after.returns.mean() > before.returns.mean() + 10
    # and it learned to take long steps towards the goal: few steps per path
    assert after.steps.max() <= 8
