"""Graph guidance (beyond the paper): its flags reach the updates they switch."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from common.algorithm.algorithm1 import decentralized_episode, run_common_stage
from common.algorithm.decentralized import DecentralizedStage
from common.algorithm.guide import NullGuide
from common.config import AgentConfig
from common.learning.agent import EnsembleDDPG
from common.learning.replay import MixedReplay, SwarmReplay
from common.learning.transition_store import TransitionStore
from common.sim.default_scenarios import default_2d
from common.types import Guidance, GuideOutput, Transitions
from tests.test_agent import random_batch
from tests.test_common_stage import small_config


def test_behaviour_term_pulls_the_actor_to_the_given_actions(rng) -> None:
    agent = EnsembleDDPG(2, 2, 3, AgentConfig(hidden=[16, 16]), seed=0)
    target = np.array([0.5, -0.3, 0.8], np.float32)
    for _ in range(400):
        batch = random_batch(rng, 2, 64)
        bc = np.broadcast_to(target, (2, 64, 3)).copy()
        bc[1] = np.nan  # agent 1 has no guidance: it must not move towards the target
        agent.update(batch, GuideOutput(None, bc, 50.0))
    obs = rng.uniform(-1, 1, (2, 100, 2)).astype(np.float32)
    act = agent.act(obs)
    assert np.abs(act[0] - target).max() < 0.1
    assert np.abs(act[1] - target).max() > 0.2


def test_a_nan_length_guides_the_direction_only(rng) -> None:
    """A behaviour target whose step length is NaN (guidance.own_behaviour_length = false)
    pulls the direction outputs and leaves the length output to the rest of the loss."""
    agents = [EnsembleDDPG(1, 2, 3, AgentConfig(hidden=[16, 16]), seed=0) for _ in range(2)]
    target = np.array([0.5, -0.3, 0.8], np.float32)
    for _ in range(400):
        batch = random_batch(rng, 1, 64)
        bc = np.broadcast_to(target, (1, 64, 3)).copy()
        agents[0].update(batch, GuideOutput(None, bc, 50.0))
        bc[..., 0] = np.nan
        agents[1].update(batch, GuideOutput(None, bc, 50.0))
    obs = rng.uniform(-1, 1, (1, 100, 2)).astype(np.float32)
    full, direction = agents[0].act(obs)[0], agents[1].act(obs)[0]
    assert np.abs(full - target).mean() < 0.05
    assert np.abs(direction[:, 1:] - target[1:]).mean() < 0.05
    assert np.abs(direction[:, 0] - target[0]).mean() > 0.2


def test_guidance_rows_map_common_indices_only() -> None:
    g = Guidance(np.arange(4, dtype=np.float32), np.arange(12, dtype=np.float32).reshape(4, 3))
    target, action = g.at(np.array([[0, 3, -1, 7]]))
    assert target[0, :2].tolist() == [0, 3] and np.isnan(target[0, 2:]).all()
    assert action[0, 1].tolist() == [9, 10, 11] and np.isnan(action[0, 2:]).all()
    store = TransitionStore(2, 3)
    store.append(
        Transitions(
            np.zeros((5, 2), np.float32),
            np.zeros((5, 3), np.float32),
            np.zeros(5, np.float32),
            np.zeros((5, 2), np.float32),
            np.ones(5, np.float32),
            np.zeros(5, bool),
        )
    )
    rep = SwarmReplay(2, 3, 1, common=store)
    assert rep.common_rows(np.array([[1, 4, 5, 9]])).tolist() == [[1, 4, -1, -1]]
    mixed = MixedReplay(rep, SwarmReplay(2, 3, 1), 0.5)
    mixed.add(np.zeros(3, np.int64), Transitions(*(x[0] for x in store.gather(np.arange(3)[None]))))
    batch = mixed.sample(4, np.random.default_rng(0))
    assert batch.split == 2  # the first two columns of the batch come from the common part
    rows = mixed.common_rows(batch)
    assert (rows[0, :2] == batch.index[0, :2]).all() and (rows[0, 2:] == -1).all()
    assert (mixed.own_rows(batch)[0, :2] == -1).all() and (mixed.own_rows(batch)[0, 2:] >= 0).all()


def test_graph_bc_reaches_the_common_stage_actor(tmp_path: Path) -> None:
    """With a strong graph behaviour term the actor copies the graph's best actions."""
    cfg = small_config(
        "guidance.graph_targets=true",
        "guidance.backup_every=20",
        "guidance.behaviour_weight=50",
        "common.iterations=200",
    )
    stage = run_common_stage(default_2d(10), cfg, tmp_path)
    g = stage.guide.rows()
    ok = np.isfinite(g.action[:, 0])
    obs = stage.replay.store.view().obs[ok][None]
    err = np.abs(stage.agent.act(obs)[0] - g.action[ok]).mean()
    plain = run_common_stage(default_2d(10), small_config("common.iterations=200"), tmp_path / "p")
    err_plain = np.abs(plain.agent.act(obs)[0] - g.action[ok]).mean()
    assert err < 0.5 * err_plain


def test_decentralized_graph_guidance_fixes_common_targets(tmp_path: Path) -> None:
    sc = default_2d(2)
    cfg = small_config(
        "guidance.graph_targets=true",
        "guidance.behaviour_weight=1",
        "guidance.swarm=true",
        "decentralized.warmup_transitions=1",
        "decentralized.updates_per_episode=40",
        "decentralized.own_fraction=none",
    )
    stage = run_common_stage(sc, cfg, tmp_path)
    store = stage.replay.store
    const = Guidance(
        np.full(store.size, 7.0, np.float32), np.full((store.size, 3), np.nan, np.float32)
    )
    agent = stage.agent.replicate(2, seed=0)
    dec = DecentralizedStage(
        sc, cfg, agent, sc.start_points[:, None, :], store, seed=1, guidance=const
    )
    for _ in range(15):
        decentralized_episode(dec)
    obs = torch.as_tensor(np.broadcast_to(store.view().obs[:500], (2, 500, 2)).copy())
    act = torch.as_tensor(np.broadcast_to(store.view().action[:500], (2, 500, 3)).copy())
    with torch.no_grad():
        q = agent.critics[0](agent.critic_input(agent.features(obs), act)).numpy()
    assert abs(np.median(q) - 7.0) < 2.0  # the fixed targets won over the bootstrapped ones
    off = small_config("guidance.swarm=false")
    plain = DecentralizedStage(
        sc, off, stage.agent.replicate(2), sc.start_points[:, None, :], store, guidance=const
    )
    assert isinstance(plain.guide, NullGuide)  # guidance.swarm=false switches it off


def test_actor_warmup_trains_the_critic_only(tmp_path: Path) -> None:
    """decentralized.actor_warmup_episodes: the copied actor is left as it is for that many
    episodes while the critic trains; afterwards both train."""
    sc = default_2d(2)
    cfg = small_config(
        "decentralized.warmup_transitions=1",
        "decentralized.updates_per_episode=3",
        "decentralized.actor_warmup_episodes=2",
    )
    common = run_common_stage(sc, cfg, tmp_path)
    agent = common.agent.replicate(2)
    dec = DecentralizedStage(
        sc,
        cfg,
        agent,
        sc.start_points[:, None, :],
        common.replay.store,
        seed=1,
        guidance=common.guide.rows(),
    )
    actor0 = [p.detach().clone() for p in agent.actor.parameters()]
    critic0 = [p.detach().clone() for p in agent.critics.parameters()]
    for _ in range(2):
        decentralized_episode(dec)
    assert all(torch.equal(a, b) for a, b in zip(actor0, agent.actor.parameters(), strict=True))
    assert not all(
        torch.equal(a, b) for a, b in zip(critic0, agent.critics.parameters(), strict=True)
    )
    decentralized_episode(dec)
    assert not all(torch.equal(a, b) for a, b in zip(actor0, agent.actor.parameters(), strict=True))


def test_swarm_length_bonus_and_action_reg_reach_the_swarm_only(tmp_path: Path) -> None:
    from common.algorithm.algorithm1 import build_swarm
    from common.types import ActorTerms

    sc = default_2d(2)
    cfg = small_config(
        "guidance.length_bonus=0.1",
        "guidance.swarm_length_bonus=0.7",
        "guidance.action_reg=0",
        "guidance.swarm_action_reg=0.05",
    )
    stage = build_swarm(sc, cfg, tmp_path)
    assert stage.agent.terms == ActorTerms(0.7, 0.05)
    common = run_common_stage(sc, cfg, tmp_path / "common")
    assert common.agent.terms == ActorTerms(0.1, 0.0)
    # the old names: agent.* the common agent's, decentralized.* the swarm's (None: the same)
    same = small_config(
        "agent.length_bonus=0.2",
        "decentralized.length_bonus=none",
        "agent.action_reg=0.3",
        "decentralized.action_reg=none",
    )
    assert same.swarm_terms() == same.common_terms() == ActorTerms(0.2, 0.3)


def test_action_reg_pulls_the_actor_out_of_saturation(rng) -> None:
    """guidance.action_reg penalises the actor's pre-tanh outputs: from a saturated actor, the
    same updates shrink them with the term and leave them saturated without it."""
    from common.types import ActorTerms

    def pre_after(reg: float) -> float:
        cfg = AgentConfig(hidden=[16, 16], actor_lr=0.02)
        agent = EnsembleDDPG(1, 2, 3, cfg, seed=1, terms=ActorTerms(action_reg=reg))
        with torch.no_grad():
            agent.actor.biases[-1] += 6.0  # every output saturated near +1
        gen = np.random.default_rng(0)
        for _ in range(100):
            agent.update(random_batch(gen, 1, 64))
        obs = torch.as_tensor(gen.uniform(-1, 1, (1, 256, 2)), dtype=torch.float32)
        with torch.no_grad():
            return agent.actor.preactivation(agent.features(obs)).abs().mean().item()

    assert pre_after(1.0) < 0.5 * pre_after(0.0)


def test_an_as_written_run_has_no_guidance_one_buffer_and_the_plain_actor_loss(
    tmp_path: Path,
) -> None:
    """reading = as_written is Algorithm 1: both stages hold the null guide, each UAV samples
    one buffer B ∪ own (line 33), and an update is plain DDPG's: the stage's update of a batch
    equals a bare agent's update of it from the same state (no graph targets, no behaviour
    term, no actor terms), and the actor loss is −Q(s, μ(s)) of the raw position."""
    from common.algorithm.algorithm1 import build_swarm
    from common.types import NO_GUIDANCE, NO_TERMS

    sc = default_2d(3)
    cfg = small_config("reading=as_written", "decentralized.warmup_transitions=1")
    swarm = build_swarm(sc, cfg, tmp_path)
    common = run_common_stage(sc, cfg, tmp_path / "common")  # the finished stage, restored
    assert isinstance(common.guide, NullGuide) and isinstance(swarm.guide, NullGuide)
    assert type(swarm.replay) is SwarmReplay  # B_j = B ∪ own, not a mixed replay
    assert common.agent.terms == swarm.agent.terms == NO_TERMS
    assert cfg.agent.bc_weight == 0 and cfg.agent.fourier_octaves == 0
    decentralized_episode(swarm)  # own transitions beside the common ones
    batch = swarm.replay.sample(cfg.agent.batch_size, np.random.default_rng(5))
    assert swarm.guide.targets(batch) is NO_GUIDANCE
    bare = EnsembleDDPG.from_state(
        swarm.agent.state_dict(),
        AgentConfig(
            **{k: getattr(cfg.agent, k) for k in ("hidden", "batch_size", "fourier_octaves")}
        ),
    )
    swarm.agent.update(batch, swarm.guide.targets(batch))
    bare.update(batch)
    for a, b in zip(swarm.agent.actor.parameters(), bare.actor.parameters(), strict=True):
        assert torch.equal(a, b)
    for a, b in zip(swarm.agent.critics.parameters(), bare.critics.parameters(), strict=True):
        assert torch.equal(a, b)
    obs = torch.as_tensor(batch.data.obs)
    agent = swarm.agent
    assert torch.equal(agent.features(obs), obs)  # the raw position
    with torch.no_grad():
        plain = -agent.critics[0](agent.critic_input(obs, agent.actor(obs))).squeeze(-1).mean(1)
        loss = agent._actor_loss(obs, torch.as_tensor(batch.data.action), None, 0.0)
    torch.testing.assert_close(loss, plain)
