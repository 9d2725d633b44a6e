"""Per-agent learning: an agent that is not updated does not change at all, an agent that starts
later follows the agent it would be alone, and each UAV's warm-up is its own."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from common.algorithm.algorithm1 import decentralized_episode
from common.algorithm.decentralized import DecentralizedStage
from common.algorithm.guide import GuideOutput
from common.config import AgentConfig, RunConfig
from common.config_files import build_config
from common.learning.agent import EnsembleDDPG
from common.learning.agent_state import map_stacked
from common.learning.stacked_adam import StackedAdam
from common.sim.scenario import Scenario
from tests.test_agent import random_batch, take


def test_stacked_adam_follows_a_lone_torch_adam_per_agent() -> None:
    """All agents in step first (torch's fused kernel), then agent 1 pauses until step 3 and
    agent 2 steps every other time: every agent's weights are those of its own
    torch.optim.Adam stepped only when it was active."""
    gen = torch.Generator().manual_seed(0)
    w = torch.randn(3, 4, 5, generator=gen, requires_grad=True)
    opt = StackedAdam([w], 3, lr=0.01)
    lone = [w[j].detach().clone().requires_grad_() for j in range(3)]
    lone_opt = [torch.optim.Adam([p], lr=0.01) for p in lone]
    for step in range(8):
        g = torch.randn(3, 4, 5, generator=gen)
        active = torch.tensor([True, step < 2 or step >= 3, step < 2 or step % 2 == 0])
        w.grad = g.clone()
        opt.step(active)
        for j in range(3):
            if active[j]:
                lone[j].grad = g[j].clone()
                lone_opt[j].step()
        for j in range(3):
            torch.testing.assert_close(w[j].detach(), lone[j].detach(), rtol=1e-5, atol=1e-6)
    assert opt.steps.tolist() == [8, 7, 5]


def test_an_inactive_agent_does_not_change_and_a_late_one_learns_as_alone(rng) -> None:
    cfg = AgentConfig(hidden=[16, 16])
    ens = EnsembleDDPG(3, 2, 3, cfg, seed=1)
    start = map_stacked(ens.state_dict(), 3, lambda t: t.clone())
    lone = EnsembleDDPG(1, 2, 3, cfg, seed=9)  # agent 2, alone, from the same weights
    lone.load_state_dict(
        map_stacked(start, 3, lambda t: t[2:3].clone()) | {"noise_gen": lone.noise_gen.get_state()}
    )
    for step in range(6):
        batch = random_batch(rng, 3, 32)
        active = np.array([True, False, step >= 2])
        ens.update(batch, active=active)
        if active[2]:
            lone.update(take(batch, 2))
    now = ens.state_dict()
    for net in ("actor", "critics", "actor_target", "critic_targets"):
        for name, t0 in start[net].items():
            assert torch.equal(now[net][name][1], t0[1]), (net, name)  # agent 1: untouched
            torch.testing.assert_close(
                now[net][name][2:3], lone.state_dict()[net][name], rtol=1e-5, atol=1e-6
            )
    assert ens.agent_updates.tolist() == [6, 0, 4]
    assert ens.critic_opt.steps.tolist() == [6, 0, 4]


@pytest.mark.parametrize(
    "cfg",
    [
        AgentConfig(hidden=[16, 16], fourier_octaves=2),
        AgentConfig(hidden=[16, 16], twin_critic=True, actor_delay=2, target_noise=0.2),
    ],
    ids=["ddpg", "td3"],
)
def test_a_partial_update_is_the_update_of_the_active_agents_alone(cfg, rng) -> None:
    """With agents 0 and 2 of 4 active, each step (critic targets and behaviour actions of a
    guide included) gives them what an ensemble of those two agents alone gets from the same
    batches, their step counts included; agents 1 and 3 do not change at all."""
    k, idx = 4, np.array([0, 2])
    ens = EnsembleDDPG(k, 2, 3, cfg, seed=1)
    for _ in range(3):  # all four in step for a while, so the pair starts from trained state
        ens.update(random_batch(rng, k, 32))
    pair = EnsembleDDPG(2, 2, 3, cfg, seed=5)
    pair.load_state_dict(
        map_stacked(ens.state_dict(), k, lambda t: t[idx].clone())
        | {"noise_gen": ens.noise_gen.get_state()}
    )
    start = map_stacked(ens.state_dict(), k, lambda t: t.clone())
    rows = EnsembleDDPG(k, 2, 3, cfg, seed=6)  # fed batches of the active agents' rows only
    rows.load_state_dict(start | {"noise_gen": ens.noise_gen.get_state()})
    active = np.array([True, False, True, False])
    for _ in range(5):
        batch = random_batch(rng, k, 32)
        target = np.where(rng.random((k, 32)) < 0.5, rng.normal(size=(k, 32)), np.nan)
        action = np.where(rng.random((k, 32, 1)) < 0.5, rng.uniform(-1, 1, (k, 32, 3)), np.nan)
        guide = GuideOutput(target.astype(np.float32), action.astype(np.float32), 0.5)
        st = ens.update(batch, guide, active=active)
        some = GuideOutput(guide.target[idx], guide.action[idx], 0.5)
        st3 = rows.update(batch.of_agents(idx)._replace(agents=idx), some)
        np.testing.assert_array_equal(st3.td_error, st.td_error)
        st2 = pair.update(
            batch.of_agents(idx), GuideOutput(guide.target[idx], guide.action[idx], 0.5)
        )
        np.testing.assert_allclose(st.td_error[idx], st2.td_error, rtol=1e-5, atol=1e-6)
        assert np.isnan(st.critic_loss[[1, 3]]).all() and (st.td_error[[1, 3]] == 0).all()
    now, alone = ens.state_dict(), pair.state_dict()
    for net in ("actor", "critics"):
        for name, t in rows.state_dict()[net].items():
            assert torch.equal(t, now[net][name]), (net, name)
    for net in ("actor", "critics", "actor_target", "critic_targets"):
        for name, t0 in start[net].items():
            for j in (1, 3):
                assert torch.equal(now[net][name][j], t0[j]), (net, name, j)
            torch.testing.assert_close(now[net][name][idx], alone[net][name], rtol=1e-5, atol=1e-6)
    for opt in ("actor_opt", "critic_opt"):
        for key in ("exp_avg", "exp_avg_sq"):
            for t, t0, t2 in zip(now[opt][key], start[opt][key], alone[opt][key], strict=True):
                assert torch.equal(t[[1, 3]], t0[[1, 3]])
                torch.testing.assert_close(t[idx], t2, rtol=1e-5, atol=1e-7)
    assert ens.agent_updates.tolist() == [8, 3, 8, 3]
    assert ens.critic_opt.steps.tolist() == [8, 3, 8, 3]
    assert ens.actor_opt.steps[idx].tolist() == pair.actor_opt.steps.tolist()
    assert ens.actor_opt.steps[[1, 3]].tolist() == start["actor_opt"]["steps"][[1, 3], 0].tolist()


def test_each_uav_starts_learning_when_its_own_buffer_is_warm() -> None:
    """Plain DDPG (no common buffer): a UAV's agent is updated in exactly the episodes after
    which its own buffer holds the warm-up size, whatever the others hold."""
    sc = Scenario(
        dim=1, bounds=[(0, 10)], goal={"center": [9.0], "radius": 0.5}, starts=[[0.5], [8.0], [3.0]]
    )
    cfg = build_config(
        RunConfig,
        overrides=[
            "agent.hidden=[16, 16]",
            "agent.batch_size=16",
            "decentralized.updates_per_episode=3",
            "decentralized.warmup_transitions=25",
            "env.max_steps=10",
            "env.route_step=null",
            "seed=0",
        ],
    )
    agent = EnsembleDDPG(3, 1, 2, cfg.agent, seed=0)
    stage = DecentralizedStage(sc, cfg, agent, sc.start_points[:, None], seed=0)
    expected = np.zeros(3, np.int64)
    sizes = []
    for _ in range(12):
        decentralized_episode(stage)
        size = stage.replay.size.copy()
        sizes.append(size)
        expected += 3 * (size >= 25)
        assert stage.agent.agent_updates.tolist() == expected.tolist()
    first = [int(np.argmax([s[k] >= 25 for s in sizes])) for k in range(3)]
    assert len(set(first)) > 1, (first, sizes)  # the UAVs did warm up at different episodes


def test_a_torch_adam_state_of_an_older_checkpoint_loads() -> None:
    """Checkpoints written before per-agent step counts hold a torch.optim.Adam state: every
    agent resumes at its step with its moments."""
    gen = torch.Generator().manual_seed(1)
    params = [
        torch.randn(3, 4, 5, generator=gen, requires_grad=True),
        torch.randn(3, 1, 5, generator=gen, requires_grad=True),
    ]
    old = torch.optim.Adam(params, lr=0.01)
    for _ in range(4):
        for p in params:
            p.grad = torch.randn(p.shape, generator=gen)
        old.step()
    new = StackedAdam([p.detach().clone() for p in params], 3, lr=0.01)
    new.load_state_dict(old.state_dict())
    assert new.steps.tolist() == [4, 4, 4]
    for i, p in enumerate(params):
        assert torch.equal(new.exp_avg[i], old.state[p]["exp_avg"])
        assert torch.equal(new.exp_avg_sq[i], old.state[p]["exp_avg_sq"])
