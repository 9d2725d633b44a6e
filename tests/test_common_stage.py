"""The common stage runs, logs, checkpoints, and resumes bit-identically."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from common.algorithm.algorithm1 import run_common_stage
from common.checkpoint import CheckpointMismatch
from common.config import RunConfig
from common.config_files import build_config
from common.sim.default_scenarios import default_2d

SMALL = [
    "common.iterations=120",
    "common.warmup_transitions=200",
    "common.checkpoint_every=40",
    "common.updates_per_iteration=2",
    "agent.hidden=[16, 16]",
    "agent.batch_size=32",
    "seed=4",
]


def small_config(*extra: str) -> RunConfig:
    cfg = build_config(RunConfig, overrides=SMALL + list(extra))
    return cfg


def test_resumed_stage_is_bit_identical(tmp_path: Path) -> None:
    sc, cfg = default_2d(10), small_config()
    straight = run_common_stage(sc, cfg, tmp_path / "a")
    run_common_stage(sc, cfg, tmp_path / "b", stop_after=80)  # "killed" after its checkpoint at 80
    resumed = run_common_stage(sc, cfg, tmp_path / "b")
    assert resumed.iteration == straight.iteration == 120
    np.testing.assert_array_equal(resumed.rrg.vertices, straight.rrg.vertices)
    for a, b in zip(
        straight.agent.actor.parameters(), resumed.agent.actor.parameters(), strict=True
    ):
        assert torch.equal(a, b)
    for a, b in zip(
        straight.agent.critics.parameters(), resumed.agent.critics.parameters(), strict=True
    ):
        assert torch.equal(a, b)
    n = int(straight.replay.size[0])
    assert int(resumed.replay.size[0]) == n
    np.testing.assert_array_equal(straight.replay.prio[:, :n], resumed.replay.prio[:, :n])
    la = (tmp_path / "a" / "common.jsonl").read_text().splitlines()
    lb = (tmp_path / "b" / "common.jsonl").read_text().splitlines()
    strip = lambda lines: [{k: v for k, v in json.loads(x).items() if k != "wall_s"} for x in lines]  # noqa: E731
    assert strip(la) == strip(lb)
    assert [json.loads(x)["iteration"] for x in lb] == list(range(1, 121))


def test_checkpoint_of_another_config_is_refused(tmp_path: Path) -> None:
    sc = default_2d(10)
    run_common_stage(sc, small_config(), tmp_path, stop_after=40)
    with pytest.raises(CheckpointMismatch, match="another config"):
        run_common_stage(sc, small_config("env.gamma0=0.95"), tmp_path)
    fresh = run_common_stage(
        sc, small_config("env.gamma0=0.95"), tmp_path, fresh=True, stop_after=40
    )
    assert fresh.iteration == 40


@pytest.mark.parametrize(("first", "then"), [("fp32", "bf16"), ("bf16", "fp32")])
def test_a_stage_checkpointed_in_one_precision_resumes_in_the_other(
    first: str, then: str, tmp_path: Path
) -> None:
    """Checkpoints hold fp32 tensors whatever the products ran in (DESIGN.md §8), so a change of
    ``agent.precision`` resumes the stage instead of refusing its checkpoint."""
    sc = default_2d(10)
    before = run_common_stage(sc, small_config(f"agent.precision={first}"), tmp_path, stop_after=40)
    resumed = run_common_stage(sc, small_config(f"agent.precision={then}"), tmp_path)
    assert resumed.iteration == 120 and resumed.updates > before.updates
    assert all(torch.isfinite(p).all() for p in resumed.agent.actor.parameters())
    lines = (tmp_path / "common.jsonl").read_text().splitlines()
    assert [json.loads(x)["iteration"] for x in lines] == list(range(1, 121))


def test_stage_trains_on_collision_and_goal_transitions(tmp_path: Path) -> None:
    stage = run_common_stage(default_2d(10), small_config(), tmp_path)
    t = stage.replay.store.view()
    assert stage.updates > 0
    assert t.terminal.any()
    assert stage.collisions > 0
    assert np.isfinite(t.reward).all()


def test_graph_backup_targets_are_the_graph_values(tmp_path: Path) -> None:
    from common.algorithm.graph_values import graph_backup

    cfg = small_config("guidance.graph_targets=true", "guidance.backup_every=30")
    stage = run_common_stage(default_2d(10), cfg, tmp_path)
    t = stage.replay.store.view()
    assert len(stage.guide.row_targets) > 0
    assert len(stage.guide.edge_src) == t.reward.shape[0]
    v = graph_backup(
        stage.guide.edge_src, stage.guide.edge_dst, t.reward, t.discount, t.terminal, stage.rrg.n
    )
    # fixed point: V(v) = max_e r_e + γ_e V(dst_e); the goal vertex's neighbours see C_goal
    n = len(stage.guide.row_targets)
    y = np.where(
        t.terminal[:n], t.reward[:n], t.reward[:n] + t.discount[:n] * v[stage.guide.edge_dst[:n]]
    )
    best = np.full(stage.rrg.n, -np.inf)
    np.maximum.at(best, stage.guide.edge_src[:n], y)
    reached = v > -1e8
    np.testing.assert_allclose(best[reached], v[reached], rtol=1e-5, atol=1e-4)
    assert v[reached].max() > 50  # paths into the goal earn C_goal


def test_checkpoint_from_before_a_new_config_field_still_resumes(tmp_path: Path) -> None:
    """A field the checkpoint's config lacks (added to the code later) counts as its default;
    a field set away from its default still refuses the checkpoint."""
    sc = default_2d(10)
    run_common_stage(sc, small_config(), tmp_path, stop_after=40)
    meta_file = tmp_path / "checkpoint.json"
    manifest = json.loads(meta_file.read_text())
    del manifest["meta"]["config"]["agent"]["critic_input"]
    meta_file.write_text(json.dumps(manifest))
    assert run_common_stage(sc, small_config(), tmp_path, stop_after=80).iteration == 80
    with pytest.raises(CheckpointMismatch, match="critic_input"):
        run_common_stage(sc, small_config("agent.critic_input=displacement"), tmp_path)


def test_the_online_common_stage_learns_from_the_swarm_alone_and_resumes(tmp_path: Path) -> None:
    """kind = 'online' (the baselines' common stage): no RRG; the swarm's own exploring
    episodes fill B; as many updates as the RRG stage would make; resumable bit for bit."""
    from common.algorithm.algorithm1 import common_iterations
    from common.algorithm.online_stage import OnlineCommonStage

    sc = default_2d(6)
    cfg = small_config(
        "common.kind=online",
        "common.online_updates_per_episode=8",
        "common.checkpoint_every=5",
        "env.max_steps=15",
        "env.route_step=null",
    )
    assert common_iterations(cfg) == 30  # 120 iterations × 2 updates / 8 per episode
    straight = run_common_stage(sc, cfg, tmp_path / "a")
    assert isinstance(straight, OnlineCommonStage) and straight.iteration == 30
    assert straight.updates == 8 * sum(
        json.loads(x).get("critic_loss") is not None
        for x in (tmp_path / "a" / "common.jsonl").read_text().splitlines()
    )
    assert int(straight.replay.size[0]) == straight.env_steps  # B holds the swarm's steps only
    assert straight.env_steps <= 30 * 6 * 15
    run_common_stage(sc, cfg, tmp_path / "b", stop_after=20)
    resumed = run_common_stage(sc, cfg, tmp_path / "b")
    for a, b in zip(
        straight.agent.actor.parameters(), resumed.agent.actor.parameters(), strict=True
    ):
        assert torch.equal(a, b)
    assert resumed.env_steps == straight.env_steps and resumed.updates == straight.updates
