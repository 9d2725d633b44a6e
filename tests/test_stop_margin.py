"""The decentralized stage's evidence stop (``decentralized.stop_margin``): a UAV stops learning
once its kept greedy path reaches the goal within a margin of the graph's own route from its
start, the graph being what the common buffer's free transitions span; the stage says why it
ended."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from common.algorithm.algorithm1 import run_decentralized_stage
from common.algorithm.decentralized import LENGTH, STALLED, DecentralizedStage
from common.algorithm.graph_transitions import edge_transitions
from common.config import RunConfig
from common.config_files import build_config
from common.learning.agent import EnsembleDDPG
from common.learning.transition_store import TransitionStore
from common.roadmap import Roads
from common.sim.env import Dynamics
from common.sim.scenario import Scenario

DISC = Scenario(
    name="disc",
    dim=2,
    bounds=[(0, 6), (0, 6)],
    obstacles=[{"center": [3, 3], "radius": 0.8}],
    goal={"center": [5.2, 5.2], "radius": 0.4},
    starts=[[0.6, 0.6], [0.7, 1.2], [1.5, 0.5]],
)
# a graph around the disc's top-left, and a shorter way 4 → 6 → 7 → 8 → 0 whose edge 6 → 7
# runs through the disc; every edge at most Δs_max = 2 long, as the RRG's
VERTS = np.array([[5.2, 5.2], [4.0, 5.0], [2.2, 4.4], [1.0, 3.0], [0.8, 1.2], [0.7, 0.9],
                  [2.2, 2.2], [3.6, 3.6], [4.4, 4.4]])  # fmt: skip
A, B = np.array([0, 1, 2, 3, 4, 4, 6, 7, 8]), np.array([1, 2, 3, 4, 5, 6, 7, 8, 0])
SRC, DST = np.r_[A, B], np.r_[B, A]  # both ways, as the RRG grows them


def buffer(cfg: RunConfig) -> TransitionStore:
    """The graph's edges as the common stage stores them: each a step through the real
    environment (the one through the disc a collision, the one into the goal cut at its edge)."""
    t, _ = edge_transitions(Dynamics(DISC, cfg.env), VERTS, SRC, DST)
    store = TransitionStore(2, 3)
    store.append(t)
    return store


def test_the_roads_of_a_buffer_are_its_free_transitions() -> None:
    cfg = RunConfig()
    roads = Roads.of_transitions(buffer(cfg).view(), DISC, cfg.env)
    graph = Roads.of_graph(VERTS, SRC, DST, DISC, cfg.env)
    assert roads is not None and graph is not None
    got = roads.lengths(DISC, cfg.env, DISC.start_points)
    want = graph.lengths(DISC, cfg.env, DISC.start_points)
    # the same route around the disc; the buffer's last step ends where it enters the goal,
    # the graph's at the goal's centre: one goal radius shorter along the radial last edge
    np.testing.assert_allclose(got, want - DISC.goal.radius, atol=1e-5)
    straight = np.linalg.norm(DISC.start_points - DISC.goal_center, axis=1) - DISC.goal.radius
    assert (got > straight + 0.5).all(), "the edge through the disc is no road"


def stage_of(*sets: str, store: bool = True) -> DecentralizedStage:
    cfg = build_config(RunConfig, overrides=["agent.hidden=[16, 16]", *sets])
    agent = EnsembleDDPG(3, 2, 3, cfg.agent, seed=3)
    common = buffer(cfg) if store else None
    return DecentralizedStage(DISC, cfg, agent, DISC.start_points[:, None], common, seed=5)


def test_a_uav_home_within_the_margin_of_the_graph_route_stops_at_once() -> None:
    stage = stage_of("decentralized.stop_margin=0.05", "decentralized.stop_patience=1")
    route = stage.route.copy()
    assert np.isfinite(route).all() and (route > 4).all()
    returns = np.array([10.0, 10.0, 10.0])
    # UAV 0 home within 5 %, UAV 1 home but 20 % long, UAV 2 not home although short
    stage.judge(np.array([1.0, 1.0, 0.0]), returns, route * np.array([1.04, 1.2, 1.0]))
    assert stage.stop_why.tolist() == [LENGTH, 0, 0]
    assert stage.stopped.tolist() == [True, False, False]
    assert "1 with paths within 5% of the graph's routes, 0 no longer improving" in (
        stage.stop_reason()
    )
    # no progress at the next evaluation: UAV 1 stops by patience, UAV 2 learns on (not home)
    stage.judge(np.array([1.0, 1.0, 0.0]), returns, route * np.array([1.04, 1.2, 1.0]))
    assert stage.stop_why.tolist() == [LENGTH, STALLED, 0]
    assert not stage.done
    assert stage.stop_counts() == {"stopped_length": 1, "stopped_stalled": 1, "learning": 1}
    # the kept path's length is what counts: a better evaluation shortens it, then it stops
    stage.judge(np.array([1.0, 1.0, 1.0]), returns + 1, route * np.array([1.0, 1.0, 1.01]))
    assert stage.stop_why.tolist() == [LENGTH, STALLED, LENGTH] and stage.done
    assert stage.stop_reason().startswith("every UAV stopped learning by episode 0: 2 with paths")


def test_without_a_margin_or_a_common_buffer_only_patience_stops() -> None:
    for stage in (stage_of("decentralized.stop_margin=null"), stage_of(store=False)):
        assert np.isnan(stage.route).all()
        stage.judge(np.ones(3), np.full(3, 10.0), np.full(3, 1.0))
        assert not stage.stopped.any()
        assert "with paths within" not in stage.stop_reason() or stage.route.size


def test_the_stage_ends_at_its_maximum_and_says_so_in_its_log(tmp_path: Path) -> None:
    sets = ["decentralized.episodes=4", "decentralized.eval_every=2",
            "decentralized.warmup_transitions=5", "decentralized.updates_per_episode=2",
            "agent.batch_size=8", "env.max_steps=5", "env.route_step=null"]  # fmt: skip
    stage = run_decentralized_stage(stage_of(*sets), tmp_path)
    lines = [json.loads(x) for x in (tmp_path / "train.jsonl").read_text().splitlines()]
    assert [r["episode"] for r in lines] == [1, 2, 3, 4]
    last = lines[-1]
    assert last["stop_reason"] == stage.stop_reason()
    # five steps of at most Δs_max = 2 do not reach the goal from 6 away: every UAV learns on
    assert last["stop_reason"].startswith("the maximum of 4 episodes (decentralized.episodes):")
    assert last["learning"] == 3 and "stop_reason" not in lines[0]
    assert len(last["greedy_length"]) == 3 and all(x > 0 for x in last["greedy_length"])


def test_old_run_configs_read_as_they_ran_without_the_margin() -> None:
    from common.config_migrations import saved_run_config

    old = RunConfig().model_dump(mode="json")
    del old["decentralized"]["stop_margin"]
    assert saved_run_config(old)["decentralized"]["stop_margin"] is None
    assert RunConfig(**saved_run_config(old)).decentralized.stop_margin is None


@pytest.mark.parametrize("reading", ["as_written"])
def test_algorithm1_as_written_has_no_stop_rule(reading: str) -> None:
    cfg = build_config(RunConfig, overrides=[f"reading={reading}"])
    assert cfg.decentralized.stop_margin is None and not cfg.decentralized.stops


def test_the_maps_table_says_why_each_stage_ended() -> None:
    from rvsdrl.experiment_tables import stop_cell

    done = {"episode": 70, "learning": 0, "stopped_length": 21, "stopped_stalled": 79}
    assert stop_cell([done], 300) == "all stopped at 70 (21 margin, 79 patience)"
    assert stop_cell([{**done, "episode": 300, "learning": 2}], 300) == "max 300 (2 learning)"
    # logged before the stop reasons: told by the episode count against the maximum
    assert stop_cell([{"episode": 60}], 150) == "all stopped at 60"
    assert stop_cell([{"episode": 150}], 150) == "max 150"
    assert stop_cell([], 150) == "—"
