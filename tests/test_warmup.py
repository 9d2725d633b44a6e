"""Per-agent learning: an agent that is not updated does not change at all, an agent that starts
later follows the agent it would be alone, and each UAV's warm-up is its own."""

from __future__ import annotations

import numpy as np
import torch

from common.config import AgentConfig, RunConfig
from common.config_files import build_config
from common.learning.agent import EnsembleDDPG, map_stacked
from common.learning.stacked_adam import StackedAdam
from common.sim.scenario import Scenario
from tests.test_agent import random_batch, take
from uav_node.decentralized import DecentralizedStage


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
    lone.load_state_dict(map_stacked(start, 3, lambda t: t[2:3].clone())
                         | {"noise_gen": lone.noise_gen.get_state()})  # fmt: skip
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
            torch.testing.assert_close(now[net][name][2:3], lone.state_dict()[net][name],
                                       rtol=1e-5, atol=1e-6)  # fmt: skip
    assert ens.agent_updates.tolist() == [6, 0, 4]
    assert ens.critic_opt.steps.tolist() == [6, 0, 4]


def test_each_uav_starts_learning_when_its_own_buffer_is_warm() -> None:
    """Plain DDPG (no common buffer): a UAV's agent is updated in exactly the episodes after
    which its own buffer holds the warm-up size, whatever the others hold."""
    sc = Scenario(dim=1, bounds=[(0, 10)], goal={"center": [9.0], "radius": 0.5},
                  starts=[[0.5], [8.0], [3.0]])  # fmt: skip
    cfg = build_config(RunConfig, overrides=[
        "agent.hidden=[16, 16]", "agent.batch_size=16", "decentralized.updates_per_episode=3",
        "decentralized.warmup_transitions=25", "env.max_steps=10", "seed=0",
    ])  # fmt: skip
    agent = EnsembleDDPG(3, 1, 2, cfg.agent, seed=0)
    stage = DecentralizedStage(sc, cfg, agent, sc.start_points[:, None], seed=0)
    expected = np.zeros(3, np.int64)
    sizes = []
    for _ in range(12):
        stage.episode()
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
    params = [torch.randn(3, 4, 5, generator=gen, requires_grad=True),
              torch.randn(3, 1, 5, generator=gen, requires_grad=True)]  # fmt: skip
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
