"""DDPG as an ensemble of K independent agents updated in one batched call.

Each agent has its own actor, critic, target networks and Adam state; their weights are stacked
along a leading K axis and every layer is one batched product (``common.learning.stacked_mlp``). Losses
are summed over agents (each agent's loss is the mean over its own batch), so every agent
receives exactly the gradient it would get alone, and Adam is elementwise: the ensemble gives
the same parameters as K separate agents run one by one on the same batches. One agent is the
ensemble with K = 1.

Critic target (DESIGN.md §2): ``y = r + (1 − terminal)·γ_k·Q'(s', μ'(s'))`` with the stored
per-transition ``γ_k``; the critic loss is importance-weighted for PER, and the update returns
the TD errors for the caller to update priorities.
"""

from __future__ import annotations

import copy
from typing import Any, NamedTuple

import numpy as np
import torch
from torch import nn

from common.config import AgentConfig, CriticInput, Precision
from common.learning import precision
from common.learning.agent_state import tile_state
from common.learning.stacked_adam import StackedAdam, per_agent
from common.learning.stacked_mlp import StackedMLP
from common.types import NO_GUIDANCE, NO_TERMS, ActorTerms, Batch, GuideOutput


class UpdateStats(NamedTuple):
    """What one ensemble update reports, per agent."""

    critic_loss: np.ndarray  # (K,)
    actor_loss: np.ndarray  # (K,) nan when the actor was not updated (actor_delay)
    q_mean: np.ndarray  # (K,) mean Q(s, a) of the batch
    td_error: np.ndarray  # (K, B) δ = y − Q(s, a), for the priority update


def feature_width(obs_dim: int, config: AgentConfig) -> int:
    """Inputs of the networks for observations of ``obs_dim`` (``EnsembleDDPG.features``)."""
    return obs_dim * (1 + 2 * config.fourier_octaves)


class EnsembleDDPG:
    """K DDPG agents (optionally TD3-style) trained as one batched ensemble."""

    def __init__(
        self, k: int, obs_dim: int, act_dim: int, config: AgentConfig, seed: int = 0,
        terms: ActorTerms = NO_TERMS,
    ) -> None:  # fmt: skip
        self.k, self.obs_dim, self.act_dim, self.config = k, obs_dim, act_dim, config
        self.terms = terms
        self.device = torch.device(config.device)
        gen = torch.Generator().manual_seed(seed)
        h = list(config.hidden)
        octaves = torch.pi * 2.0 ** torch.arange(config.fourier_octaves, dtype=torch.float32)
        self._freqs = octaves.to(self.device) if config.fourier_octaves else None
        n_in = feature_width(obs_dim, config)
        self.actor = StackedMLP(k, [n_in, *h, act_dim], True, gen).to(self.device)
        n_critics = 2 if config.twin_critic else 1
        self.critics = nn.ModuleList(
            StackedMLP(k, [n_in + act_dim, *h, 1], False, gen) for _ in range(n_critics)
        ).to(self.device)
        self.actor_target = copy.deepcopy(self.actor)
        self.critic_targets = copy.deepcopy(self.critics)
        chosen, self.precision_probe = precision.resolve(
            config.precision, self.device, h,
            lambda: precision.probe(type(self), k, obs_dim, act_dim, config),
        )  # fmt: skip
        self.set_precision(chosen)
        # parameter lists built once (module.parameters() costs ~5 µs a tensor, per call)
        self._pairs = [
            (list(self.actor_target.parameters()), list(self.actor.parameters())),
            (list(self.critic_targets.parameters()), list(self.critics.parameters())),
        ]
        # per-agent step counts: an agent that starts later steps as it would alone
        self.actor_opt = StackedAdam(self.actor.parameters(), k, config.actor_lr)
        self.critic_opt = StackedAdam(self.critics.parameters(), k, config.critic_lr)
        self.noise_gen = torch.Generator(device=self.device).manual_seed(seed + 1)
        self.updates = 0  # update calls of the ensemble
        self.agent_updates = np.zeros(k, np.int64)  # critic updates of each agent
        self._part: EnsembleDDPG | None = None  # the last ensemble ``_update_part`` ran in

    def set_precision(self, p: Precision) -> None:
        """Run the hidden products of every network (and target) in ``p`` from now on."""
        self.precision = p
        for net in (self.actor, *self.critics, self.actor_target, *self.critic_targets):
            net.bf16 = p is Precision.BF16
        self._part = None

    def features(self, obs: torch.Tensor) -> torch.Tensor:
        """What the networks see of an observation: itself, and with ``fourier_octaves = L``
        also ``sin``/``cos`` of each coordinate times ``π·2^j``, ``j < L``."""
        if self._freqs is None:
            return obs
        z = (obs.unsqueeze(-1) * self._freqs).flatten(-2)
        return torch.cat([obs, torch.sin(z), torch.cos(z)], -1)

    # ---------------------------------------------------------------- acting
    @torch.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        """Greedy actions μ(s) for observations (K, M, d) → (K, M, d+1)."""
        x = torch.as_tensor(obs, dtype=torch.float32, device=self.device)
        return self.actor(self.features(x)).cpu().numpy()

    def explore(self, obs: np.ndarray, rng: np.random.Generator, std: float | None = None):
        """μ(s) + Gaussian noise, clipped to the actor space."""
        std = self.config.noise_std if std is None else std
        a = self.act(obs)
        scale = np.full(a.shape[-1], std)
        if self.config.noise_std_length is not None:
            scale[0] = self.config.noise_std_length
        return np.clip(a + rng.normal(0.0, 1.0, size=a.shape) * scale, -1.0, 1.0).astype(np.float32)

    @torch.no_grad()
    def value(self, obs: np.ndarray) -> np.ndarray:
        """V(s) = Q(s, μ(s)) for observations (K, M, d) → (K, M)."""
        x = self.features(torch.as_tensor(obs, dtype=torch.float32, device=self.device))
        return self.critics[0](self.critic_input(x, self.actor(x))).squeeze(-1).cpu().numpy()

    def critic_input(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """What the critic sees of (s, a), ``obs`` as ``features`` gives it: ``[s, a]``, or with ``critic_input = displacement``
        ``[s, a_0, ℓ·u]``, ``ℓ = (a_0 + 1)/2`` the step length's share of its range and ``u`` the
        unit direction, so that every direction of a step of length → 0 is the same input: the
        SCMDP's ``Q(s, ℓ → 0, u) → V(s)`` for all ``u`` holds by continuity, and the actor
        cannot exploit the critic's errors over directions of vanishing steps."""
        if self.config.critic_input is CriticInput.ACTION:
            return torch.cat([obs, act], -1)
        length = (act[..., :1] + 1.0) * 0.5
        u = act[..., 1:]
        u = u * torch.rsqrt((u * u).sum(-1, keepdim=True) + 1e-12)
        return torch.cat([obs, act[..., :1], length * u], -1)

    # -------------------------------------------------------------- learning
    def _tensor(self, a: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(a, device=self.device)

    def update(
        self, batch: Batch, guide: GuideOutput = NO_GUIDANCE, train_actor: bool = True,
        active: np.ndarray | None = None,
    ) -> UpdateStats:  # fmt: skip
        """One critic update (and actor + target update every ``actor_delay``) of all K agents.

        ``guide`` (``common.algorithm.guide``): critic targets replacing the bootstrapped ones
        where finite, and actions the actor is pulled towards (its ``weight``) where finite;
        ``NO_GUIDANCE``: Algorithm 1's update.
        ``train_actor=False``: critic only (actor and target networks left as they are).
        ``active`` (K bools, default all): the agents updated; the others do not change at all
        (networks, targets, optimiser state, update count), as if they had not been called.
        A batch with ``agents`` holds the rows of those agents only, and they are the active
        ones. When only some are active, their slices are updated in an ensemble of their own
        (``_update_part``): the products cost what the active agents cost, not all K.
        """
        if batch.agents is not None:  # a batch of some agents only: those are the active ones
            return self._update_part(np.asarray(batch.agents), batch, guide, train_actor)
        on = np.ones(self.k, bool) if active is None else np.asarray(active, bool)
        if 0 < on.sum() < self.k:
            idx = np.flatnonzero(on)
            return self._update_part(
                idx, batch.of_agents(idx), _take_guide(guide, idx), train_actor
            )
        d = batch.data
        on_t = None if on.all() else torch.as_tensor(on)
        obs, act = self.features(self._tensor(d.obs)), self._tensor(d.action)
        targets, bc_actions, bc_weight = guide
        y = self._critic_target(batch, targets)
        critic_loss, q, td = self._critic_step(obs, act, y, self._tensor(batch.weight), on_t)
        actor_loss = torch.full((self.k,), float("nan"))
        self.updates += 1
        self.agent_updates += on
        actor_on = on & (self.agent_updates % self.config.actor_delay == 0)
        if train_actor and actor_on.any():
            actor_t = None if actor_on.all() else torch.as_tensor(actor_on)
            self._freeze_critics(True)  # the actor loss needs dQ/da only, not the critic's grads
            loss_k = self._actor_loss(obs, act, bc_actions, bc_weight)
            self.actor_opt.zero_grad()
            loss_k.sum().backward()
            self._freeze_critics(False)
            self.actor_opt.step(actor_t)
            actor_loss = torch.where(torch.as_tensor(actor_on), loss_k.detach(), actor_loss)
            self._polyak(actor_t)
        return UpdateStats(
            critic_loss.detach().cpu().numpy(), actor_loss.cpu().numpy(),
            q.detach().mean(1).cpu().numpy(), td.detach().cpu().numpy(),
        )  # fmt: skip

    def _state_tensors(self) -> list[torch.Tensor]:
        """Every per-agent tensor an update changes (networks, targets, Adam moments)."""
        (at, a), (ct, c) = self._pairs
        opts = (self.actor_opt, self.critic_opt)
        return [*a, *c, *at, *ct, *(t for o in opts for t in (*o.exp_avg, *o.exp_avg_sq))]

    def _update_part(
        self, idx: np.ndarray, batch: Batch, guide: GuideOutput, train_actor: bool
    ) -> UpdateStats:
        """``update`` of the agents ``idx`` alone, from ``batch`` and ``guide`` of those agents
        (row q: agent ``idx[q]``): their slices are copied into an ensemble of ``len(idx)``
        agents, updated there and copied back. Each agent's update is the one it
        gets in the full ensemble (its own batch, step counts and Adam state), up to the
        rounding of a product of another batch count; the target noise (TD3) is drawn for the
        active agents only."""
        n = len(idx)
        if self._part is None or self._part.k != n:
            cfg = self.config.model_copy(update={"precision": self.precision})
            self._part = EnsembleDDPG(n, self.obs_dim, self.act_dim, cfg, terms=self.terms)
            self._part.noise_gen = self.noise_gen
        part, t = self._part, torch.as_tensor(idx, device=self.device)
        mine, theirs = self._state_tensors(), part._state_tensors()
        with torch.no_grad():
            for dst, src in zip(theirs, mine, strict=True):
                torch.index_select(src, 0, t, out=dst)
        for o, po in ((self.actor_opt, part.actor_opt), (self.critic_opt, part.critic_opt)):
            po.steps = o.steps[t].clone()
        part.agent_updates = self.agent_updates[idx].copy()
        st = part.update(batch._replace(agents=None), guide, train_actor)
        with torch.no_grad():
            for dst, src in zip(mine, theirs, strict=True):
                dst.index_copy_(0, t, src)
        for o, po in ((self.actor_opt, part.actor_opt), (self.critic_opt, part.critic_opt)):
            o.steps[t] = po.steps
        self.agent_updates[idx] = part.agent_updates
        self.updates += 1

        def full(x: np.ndarray, fill: float) -> np.ndarray:
            out = np.full((self.k, *x.shape[1:]), fill, x.dtype)
            out[idx] = x
            return out

        return UpdateStats(full(st.critic_loss, np.nan), full(st.actor_loss, np.nan),
                           full(st.q_mean, np.nan), full(st.td_error, 0.0))  # fmt: skip

    @torch.no_grad()
    def _critic_target(self, batch: Batch, targets: np.ndarray | None) -> torch.Tensor:
        """``y = r + (1 − terminal)·γ_k·Q'(s', μ'(s'))``: the TD target of eq. 9 with the step's
        own γ_k (eq. 15), the minimum of the target critics with TD3, Q' at most
        ``target_max``; ``targets`` replace it where they are finite."""
        cfg, d = self.config, batch.data
        rew, nxt = self._tensor(d.reward), self.features(self._tensor(d.next_obs))
        disc, term = self._tensor(d.discount), self._tensor(d.terminal)
        next_act = self.actor_target(nxt)
        if cfg.target_noise > 0:
            noise = torch.randn(next_act.shape, generator=self.noise_gen, device=self.device)
            noise = (noise * cfg.target_noise).clamp(-cfg.target_noise_clip, cfg.target_noise_clip)
            next_act = (next_act + noise).clamp(-1.0, 1.0)
        nxt_in = self.critic_input(nxt, next_act)
        q_next = self.critic_targets[0](nxt_in).squeeze(-1)
        for c in self.critic_targets[1:]:
            q_next = torch.minimum(q_next, c(nxt_in).squeeze(-1))
        if cfg.target_max is not None:  # no state is worth more than the largest return:
            q_next = q_next.clamp(max=cfg.target_max)  # then going on is worth less than arriving
        y = rew + (~term).float() * disc * q_next
        if targets is not None:
            fixed = self._tensor(targets)
            y = torch.where(torch.isfinite(fixed), fixed, y)
        return y

    def _critic_step(
        self, obs: torch.Tensor, act: torch.Tensor, y: torch.Tensor, weight: torch.Tensor,
        active: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:  # fmt: skip
        """One Adam step on the importance-weighted squared TD error of every critic; the
        per-agent loss, Q(s, a) of the first critic and the TD errors δ = y − Q(s, a)."""
        sa = self.critic_input(obs, act)
        qs = [c(sa).squeeze(-1) for c in self.critics]
        td = y - qs[0]
        per_agent = sum((weight * (q - y) ** 2).mean(1) for q in qs)
        self.critic_opt.zero_grad()
        per_agent.sum().backward()
        self.critic_opt.step(active)
        return per_agent, qs[0], td

    def _actor_loss(
        self, obs: torch.Tensor, act: torch.Tensor, bc_actions: np.ndarray | None,
        bc_weight: float,
    ) -> torch.Tensor:  # fmt: skip
        """Per-agent actor loss: ``−Q(s, μ(s))`` (the DDPG policy gradient), normalised by the
        batch's mean |Q| when a behaviour term is on, plus the optional terms of AgentConfig
        (TD3+BC) and ``terms``."""
        cfg, terms = self.config, self.terms
        pre = self.actor.preactivation(obs)
        pi = torch.tanh(pre)
        q_pi = self.critics[0](self.critic_input(obs, pi)).squeeze(-1)
        graph_bc = bc_actions is not None and bc_weight > 0
        if cfg.bc_weight > 0 or graph_bc:  # TD3+BC: Q term normalised by its mean |Q|
            scale = q_pi.abs().mean(1, keepdim=True).detach().clamp_min(1e-6)
            loss_k = -(q_pi / scale).mean(1)
        else:
            loss_k = -q_pi.mean(1)
        if cfg.bc_weight > 0:  # behaviour cloning of the batch's own actions
            loss_k = loss_k + cfg.bc_weight * ((pi - act) ** 2).mean((1, 2))
        if graph_bc:
            target_a = self._tensor(bc_actions)
            given = torch.isfinite(target_a)  # per output: a NaN length guides the direction only
            diff = torch.where(given, pi - torch.nan_to_num(target_a), torch.zeros_like(pi))
            rows = given.any(-1).sum(1).clamp_min(1)
            loss_k = loss_k + bc_weight * (diff**2).sum(-1).sum(1) / rows
        if terms.length_bonus > 0:  # tie-break towards longer steps (the return is unchanged)
            loss_k = loss_k - terms.length_bonus * pi[..., 0].mean(1)
        if terms.action_reg > 0:  # keeps the actor out of tanh saturation, where it cannot learn
            loss_k = loss_k + terms.action_reg * (pre**2).mean((1, 2))
        return loss_k

    def _freeze_critics(self, frozen: bool) -> None:
        for p in self._pairs[1][1]:
            p.requires_grad_(not frozen)

    @torch.no_grad()
    def _polyak(self, active: torch.Tensor | None = None) -> None:
        """target ← (1 − τ)·target + τ·online, for the actor and every critic (of the agents in
        ``active``; None: all)."""
        tau = self.config.tau
        for dst, src in self._pairs:
            if active is None:
                torch._foreach_lerp_(dst, src, tau)
            else:
                weights = [per_agent(active.to(p.dtype) * tau, p) for p in dst]
                torch._foreach_lerp_(dst, src, weights)

    # ------------------------------------------------------- kept policies
    @torch.no_grad()
    def keep(self, kept: list[torch.Tensor] | None, mask: np.ndarray) -> list[torch.Tensor]:
        """Copy the online actor and critics of the agents in ``mask`` into ``kept`` (a copy of
        every agent's if None); the other agents' kept entries stay as they were."""
        online = [*self._pairs[0][1], *self._pairs[1][1]]
        if kept is None:
            return [p.detach().clone() for p in online]
        m = torch.as_tensor(mask, device=self.device)
        for dst, src in zip(kept, online, strict=True):
            dst[m] = src[m]
        return kept

    @torch.no_grad()
    def restore_kept(self, kept: list[torch.Tensor], mask: np.ndarray) -> None:
        """The agents in ``mask`` take their kept actor and critics back, as online networks and
        as targets (their optimiser moments stay)."""
        m = torch.as_tensor(mask, device=self.device)
        targets = [*self._pairs[0][0], *self._pairs[1][0]]
        online = [*self._pairs[0][1], *self._pairs[1][1]]
        for src, dst, tgt in zip(kept, online, targets, strict=True):
            dst[m] = src[m]
            tgt[m] = src[m]

    # ----------------------------------------------------------- persistence
    def state_dict(self) -> dict[str, torch.Tensor | dict]:
        """Weights, targets and optimiser states (plain tensors: loads with weights_only)."""
        return {
            "actor": self.actor.state_dict(),
            "critics": self.critics.state_dict(),
            "actor_target": self.actor_target.state_dict(),
            "critic_targets": self.critic_targets.state_dict(),
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "noise_gen": self.noise_gen.get_state(),
            "updates": torch.tensor(self.updates),
            "agent_updates": torch.as_tensor(self.agent_updates).view(-1, 1),  # stacked: (K, 1)
        }

    def nbytes(self) -> int:
        """Bytes of the ensemble's tensors: networks, targets and optimiser moments."""

        def size(tree: Any) -> int:
            if isinstance(tree, torch.Tensor):
                return tree.numel() * tree.element_size()
            if isinstance(tree, dict):
                return sum(size(v) for v in tree.values())
            if isinstance(tree, list | tuple):
                return sum(size(v) for v in tree)
            return 0

        return size(self.state_dict())

    def load_state_dict(self, state: dict) -> None:
        self.actor.load_state_dict(state["actor"])
        self.critics.load_state_dict(state["critics"])
        self.actor_target.load_state_dict(state["actor_target"])
        self.critic_targets.load_state_dict(state["critic_targets"])
        self.actor_opt.load_state_dict(state["actor_opt"])
        self.critic_opt.load_state_dict(state["critic_opt"])
        self.noise_gen.set_state(state["noise_gen"])
        self.updates = int(state["updates"])
        if "agent_updates" in state:
            self.agent_updates = state["agent_updates"].numpy().reshape(-1).astype(np.int64)
        else:  # written before per-agent counts: every agent updated at every call
            self.agent_updates = np.full(self.k, self.updates, np.int64)

    @classmethod
    def from_state(
        cls, state: dict, config: AgentConfig, k: int | None = None, seed: int = 0,
        terms: ActorTerms = NO_TERMS,
    ) -> EnsembleDDPG:  # fmt: skip
        """The ensemble a state dict describes (its shape read from the actor's weights).

        ``k`` (default: the state's own number of agents) may be larger than the state's K
        of 1: every member is then a copy of that agent (Algorithm 1 line 29). A state of the
        networks only (``actor`` and ``critics``, as a node's final weights) loads those.
        """
        first, last = state["actor"]["weights.0"], state["actor"][f"weights.{len(config.hidden)}"]
        k_state, act_dim = first.shape[0], last.shape[2]
        obs_dim = first.shape[1] // feature_width(1, config)
        agent = cls(k_state, obs_dim, act_dim, config, seed, terms)
        if "actor_opt" in state:
            agent.load_state_dict(state)
        else:
            agent.actor.load_state_dict(state["actor"])
            agent.critics.load_state_dict(state["critics"])
        if k is None or k == k_state:
            return agent
        return agent.replicate(k, seed, config, terms)

    def networks(self) -> dict[str, dict]:
        """The online networks alone (what a node sends back: actors and critics)."""
        return {"actor": self.actor.state_dict(), "critics": self.critics.state_dict()}

    def replicate(
        self, k: int, seed: int = 0, config: AgentConfig | None = None,
        terms: ActorTerms | None = None,
    ) -> EnsembleDDPG:  # fmt: skip
        """A K-agent ensemble whose every member is a copy of agent 0 (Agent_j ← Agent_com).

        ``config`` and ``terms`` (default: this agent's) may change hyper-parameters, not the
        network shape.
        """
        new = EnsembleDDPG(k, self.obs_dim, self.act_dim, config or self.config, seed,
                           self.terms if terms is None else terms)  # fmt: skip
        new.load_state_dict(tile_state(self.state_dict(), self.k, k))
        return new


def _take_guide(guide: GuideOutput, idx: np.ndarray) -> GuideOutput:
    """The agents ``idx`` of a guide's output for K agents."""
    pick = [None if x is None else x[idx] for x in guide[:2]]
    return guide._replace(target=pick[0], action=pick[1])
