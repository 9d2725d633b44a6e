"""Ensemble DDPG: K agents in one batched call equal K separate agents; the target is right."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from common.config import AgentConfig
from common.learning.agent import EnsembleDDPG
from common.learning.agent_state import map_stacked
from common.types import Batch, Transitions


def random_batch(rng, k: int, b: int, d: int = 2) -> Batch:
    t = Transitions(
        rng.uniform(-1, 1, (k, b, d)).astype(np.float32),
        rng.uniform(-1, 1, (k, b, d + 1)).astype(np.float32),
        rng.normal(size=(k, b)).astype(np.float32),
        rng.uniform(-1, 1, (k, b, d)).astype(np.float32),
        rng.uniform(0.5, 1, (k, b)).astype(np.float32),
        rng.random((k, b)) < 0.2,
    )
    return Batch(t, rng.uniform(0.2, 1, (k, b)).astype(np.float32), np.zeros((k, b), np.int64))


def next_and_current_q(agent: EnsembleDDPG, batch: Batch) -> tuple[np.ndarray, np.ndarray]:
    """Agent 0's target value Q'(s', μ'(s')) and its critic's Q(s, a) on ``batch``."""
    d = batch.data
    with torch.no_grad():
        nxt = agent.features(torch.as_tensor(d.next_obs))  # the networks' view of s'
        q_next = agent.critic_targets[0](torch.cat([nxt, agent.actor_target(nxt)], -1))
        obs = agent.features(torch.as_tensor(d.obs))
        q = agent.critics[0](torch.cat([obs, torch.as_tensor(d.action)], -1))
    return q_next.squeeze(-1).numpy(), q.squeeze(-1).numpy()


def take(batch: Batch, j: int) -> Batch:
    return batch.of_agents(np.array([j]))


@pytest.mark.parametrize(
    "cfg",
    [
        AgentConfig(hidden=[32, 32]),
        AgentConfig(hidden=[16, 16], twin_critic=True, actor_delay=2, bc_weight=0.5),
        AgentConfig(hidden=[16, 16], critic_input="displacement"),
        AgentConfig(hidden=[16, 16], fourier_octaves=3),
    ],
    ids=["ddpg", "td3-bc", "displacement", "fourier"],
)
def test_ensemble_equals_separate_agents(cfg: AgentConfig, rng) -> None:
    k = 4
    ens = EnsembleDDPG(k, 2, 3, cfg, seed=3)
    singles = []
    for j in range(k):
        one = EnsembleDDPG(1, 2, 3, cfg, seed=100 + j)
        state = ens.state_dict()
        one.load_state_dict(_slice(state, j, k) | {"noise_gen": one.noise_gen.get_state()})
        singles.append(one)
    for _ in range(6):
        batch = random_batch(rng, k, 64)
        stats = ens.update(batch)
        for j, one in enumerate(singles):
            s1 = one.update(take(batch, j))
            np.testing.assert_allclose(s1.td_error[0], stats.td_error[j], rtol=1e-4, atol=1e-5)
    for j, one in enumerate(singles):
        for (name, p_ens), p_one in zip(
            ens.actor.named_parameters(), one.actor.parameters(), strict=True
        ):
            torch.testing.assert_close(p_ens[j : j + 1], p_one, rtol=1e-4, atol=1e-5, msg=name)
        for p_ens, p_one in zip(ens.critics.parameters(), one.critics.parameters(), strict=True):
            torch.testing.assert_close(p_ens[j : j + 1], p_one, rtol=1e-4, atol=1e-5)
        for p_ens, p_one in zip(
            ens.critic_targets.parameters(), one.critic_targets.parameters(), strict=True
        ):
            torch.testing.assert_close(p_ens[j : j + 1], p_one, rtol=1e-4, atol=1e-5)


def _slice(state, j: int, k: int):
    return map_stacked(state, k, lambda t: t[j : j + 1].clone())


def test_critic_target_uses_per_transition_discount_and_terminal(rng) -> None:
    cfg = AgentConfig(hidden=[8], critic_lr=1e-9, actor_lr=1e-9)
    agent = EnsembleDDPG(1, 2, 3, cfg)
    batch = random_batch(rng, 1, 32)
    d = batch.data
    q_next, q = next_and_current_q(agent, batch)
    expected_td = d.reward + (~d.terminal) * d.discount * q_next - q
    stats = agent.update(batch)
    np.testing.assert_allclose(stats.td_error, expected_td, rtol=1e-5, atol=1e-6)


def test_critic_targets_are_clipped_at_target_max(rng) -> None:
    """No return exceeds c_goal: with ``target_max`` the next state's value Q' is cut to it
    before it is discounted (a target then stays below it), a lower one is left as it is."""
    cfg = AgentConfig(hidden=[8], critic_lr=1e-9, actor_lr=1e-9)
    batch = random_batch(rng, 1, 64)
    d = batch.data
    q_next, q = next_and_current_q(EnsembleDDPG(1, 2, 3, cfg), batch)
    bound = float(np.median(q_next))  # half the next values above it, half below
    agent = EnsembleDDPG(1, 2, 3, cfg.model_copy(update={"target_max": bound}))  # same weights
    y = d.reward + (~d.terminal) * d.discount * np.minimum(q_next, bound)
    stats = agent.update(batch)
    np.testing.assert_allclose(stats.td_error, y - q, rtol=1e-5, atol=1e-6)
    unclipped = d.reward + (~d.terminal) * d.discount * q_next - q
    assert not np.allclose(stats.td_error, unclipped, atol=1e-4)


def test_replicate_copies_the_common_agent(rng) -> None:
    common = EnsembleDDPG(1, 3, 4, AgentConfig(hidden=[8, 8]), seed=1)
    common.update(random_batch(rng, 1, 16, d=3))
    swarm = common.replicate(5)
    obs = rng.uniform(-1, 1, (1, 7, 3)).astype(np.float32)
    a0 = common.act(obs)
    a = swarm.act(np.repeat(obs, 5, axis=0))
    np.testing.assert_allclose(a, np.repeat(a0, 5, axis=0), rtol=1e-6)
    assert a.shape == (5, 7, 4)
    assert np.all(np.abs(a) <= 1)


def test_displacement_critic_sees_all_directions_of_a_vanishing_step_alike(rng) -> None:
    """critic_input = displacement: Q(s, ℓ → 0, u) is the same for every direction u (the
    SCMDP's limit), Q still depends on u for longer steps, and the actor gets dQ/du from it."""
    agent = EnsembleDDPG(2, 3, 4, AgentConfig(hidden=[16, 16], critic_input="displacement"))
    s = torch.as_tensor(rng.uniform(-1, 1, (2, 1, 3)), dtype=torch.float32).expand(2, 50, 3)
    s = agent.features(s)  # what the critic sees of the state
    u = torch.as_tensor(rng.normal(size=(2, 50, 3)), dtype=torch.float32)

    def q(first: float, dirs: torch.Tensor) -> torch.Tensor:
        a = torch.cat([torch.full((2, 50, 1), first), dirs], -1)
        return agent.critics[0](agent.critic_input(s, a)).squeeze(-1)

    with torch.no_grad():
        shortest = q(-1.0, u)  # ℓ share 0: the step of length Δs_min
        assert torch.allclose(shortest, shortest[:, :1].expand(2, 50), atol=1e-6)
        assert torch.allclose(q(-1.0, 3.0 * u), shortest, atol=1e-6)  # only u's direction counts
        assert (q(1.0, u).std(1) > 1e-3).all()
        plain = EnsembleDDPG(2, 3, 4, AgentConfig(hidden=[16, 16]))
        a = torch.cat([torch.full((2, 50, 1), -1.0), u], -1)
        assert (plain.critics[0](plain.critic_input(s, a)).std(1) > 1e-3).all()
    u.requires_grad_(True)
    q(0.0, u).sum().backward()
    assert u.grad is not None and u.grad.abs().sum() > 0


def test_fourier_features_are_the_position_and_its_octaves(rng) -> None:
    """fourier_octaves = L: the networks see [s, sin(π·2^j·s), cos(π·2^j·s)] (j < L) in place of
    s; the state round-trips (the observation size is read back through the feature width)."""
    cfg = AgentConfig(hidden=[8, 8], fourier_octaves=3)
    agent = EnsembleDDPG(2, 3, 4, cfg, seed=1)
    s = torch.as_tensor(rng.uniform(-1, 1, (2, 5, 3)), dtype=torch.float32)
    f = agent.features(s)
    assert f.shape == (2, 5, 3 * 7)
    torch.testing.assert_close(f[..., :3], s)
    j = 2  # the third octave of coordinate 1: sin at 9·… (coordinate-major, octave-minor)
    torch.testing.assert_close(f[..., 3 + 1 * 3 + j], torch.sin(torch.pi * 4.0 * s[..., 1]))
    torch.testing.assert_close(f[..., 3 + 9 + 1 * 3 + j], torch.cos(torch.pi * 4.0 * s[..., 1]))
    assert agent.actor.weights[0].shape[1] == 21 and agent.critics[0].weights[0].shape[1] == 25
    agent.update(random_batch(rng, 2, 32, d=3))
    back = EnsembleDDPG.from_state(agent.state_dict(), cfg)
    assert back.obs_dim == 3
    obs = rng.uniform(-1, 1, (2, 4, 3)).astype(np.float32)
    np.testing.assert_array_equal(back.act(obs), agent.act(obs))
    np.testing.assert_array_equal(back.value(obs), agent.value(obs))
