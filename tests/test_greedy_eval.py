"""Greedy evaluation during training: logged every ``eval_every`` episodes and after the last,
equal to the greedy evaluation of the agents at that episode, and merged across nodes."""

from __future__ import annotations

import json

import numpy as np

from common.algorithm.algorithm1 import decentralized_episode
from common.algorithm.decentralized import DecentralizedStage, evaluate
from common.config import RunConfig
from common.config_files import build_config
from common.learning.agent import EnsembleDDPG
from common.sim.scenario import Scenario
from common.wire.messages import MetricsMsg
from ground_server.results import METRICS_LOG, write_swarm_curve


def test_greedy_metrics_every_eval_every_episodes_and_after_the_last() -> None:
    sc = Scenario(
        dim=1, bounds=[(0, 10)], goal={"center": [9.0], "radius": 0.5}, starts=[[0.5], [8.0], [3.0]]
    )
    cfg = build_config(
        RunConfig,
        overrides=[
            "agent.hidden=[16, 16]",
            "agent.batch_size=16",
            "decentralized.updates_per_episode=2",
            "decentralized.warmup_transitions=20",
            "env.max_steps=10",
            "env.route_step=null",
            "decentralized.episodes=7",
            "decentralized.eval_every=3",
            "decentralized.keep_best=false",
            "decentralized.stop_patience=0",  # the live policy at each evaluation: tests/test_keep_best.py
        ],
    )
    stage = DecentralizedStage(sc, cfg, EnsembleDDPG(3, 1, 2, cfg.agent), sc.start_points[:, None])
    logged = []
    for _ in range(7):
        m = decentralized_episode(stage)
        if "greedy_completeness" in m:
            logged.append(m["episode"])  # episodes done, this one included
            ev = evaluate(stage)  # the same greedy flight, as the final evaluation flies it
            assert m["greedy_completeness"] == [float(u.outcome == "goal") for u in ev.uavs]
            np.testing.assert_allclose(m["greedy_return"], [u.return_ for u in ev.uavs])
            assert m["greedy_swarm_completeness"] == ev.summary.completeness
    assert logged == [3, 6, 7]


def test_the_swarm_curve_holds_greedy_points_where_every_uav_was_evaluated(tmp_path) -> None:
    def msg(node, ids, episode, greedy):
        return MetricsMsg(
            run="r",
            node=node,
            uav_ids=ids,
            episode=episode,
            returns=[1.0] * len(ids),
            completeness=[0.0] * len(ids),
            updates=0,
            env_steps=0,
            wall_s=0.0,
            greedy_returns=[2.0] * len(ids) if greedy else None,
            greedy_completeness=[1.0] * len(ids) if greedy else None,
        )

    lines = [
        msg("a", [0], 1, True),
        msg("b", [1, 2], 1, True),  # all three: a greedy point
        msg("a", [0], 2, True),
        msg("b", [1, 2], 2, False),
    ]  # one node only: none
    (tmp_path / METRICS_LOG).write_text("".join(m.model_dump_json() + "\n" for m in lines))
    curve = [json.loads(x) for x in write_swarm_curve(tmp_path).read_text().splitlines()]
    assert curve[0]["greedy_swarm_completeness"] == 1.0 and curve[0]["greedy_swarm_return"] == 2.0
    assert "greedy_swarm_completeness" not in curve[1]
