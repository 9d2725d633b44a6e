"""The common stage of a variant without the RVSDRL framework (``common.kind = 'online'``,
DESIGN.md §5): one shared agent flies every UAV of the swarm with exploration noise, all their
transitions go into one buffer ``B`` (no RRG samples), and the agent is updated after each
episode. The decentralized stage then starts from copies of that agent and buffer, as it does
after the RRG stage. Its budget is the RRG stage's number of updates.

One iteration of this stage is one episode of the swarm. Resumable like ``CommonStage``.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from common.checkpoint import load_checked, numpy_of, run_identity, save_checkpoint
from common.config import RunConfig
from common.learning import precision
from common.learning.agent import EnsembleDDPG
from common.learning.replay import SwarmReplay
from common.sim.evaluation import fly, step_transitions
from common.sim.scenario import Scenario
from common.types import Guidance, Outcome


def online_episodes(config: RunConfig) -> int:
    """Episodes of the online stage: the RRG stage's updates, ``online_updates_per_episode``
    after each episode."""
    cs = config.common
    return max(
        1, math.ceil(cs.iterations * cs.updates_per_iteration / cs.online_updates_per_episode)
    )


class OnlineCommonStage:
    """State and one-episode step of the online common stage."""

    def __init__(
        self, scenario: Scenario, config: RunConfig, agent: EnsembleDDPG, drop: tuple[str, ...]
    ) -> None:  # fmt: skip
        self.scenario, self.config, self.agent, self._drop = scenario, config, agent, drop
        self.replay = SwarmReplay.from_config(config.replay, scenario.dim)
        self.starts = scenario.start_points[None]  # (1, M, d): the one agent flies every UAV
        self.rng = np.random.default_rng(config.seed)
        self.iteration = 0
        self.updates = 0
        self.env_steps = 0
        self.collisions = 0

    @property
    def progress(self) -> int:
        return self.iteration

    def _store(self, obs: np.ndarray, act: np.ndarray, step) -> None:
        moved = step_transitions(self.scenario, self.config.env, obs, act, step)
        if moved is not None:
            a, t = moved
            self.replay.add(np.zeros(int(a.sum()), np.int64), t)
            self.env_steps += int(a.sum())

    def step(self) -> dict[str, Any]:
        """One exploring episode of the whole swarm into ``B``, then the updates."""
        cs = self.config.common
        roll = fly(self.scenario, self.config.env, self.agent, self.starts, self.rng, self._store)
        goal = roll.outcome == Outcome.GOAL
        self.collisions += int((roll.outcome == Outcome.COLLISION).sum())
        metrics: dict[str, Any] = {
            "iteration": self.iteration + 1, "transitions": int(self.replay.size[0]),
            "swarm_return": float(roll.returns.mean()), "swarm_completeness": float(goal.mean()),
        }  # fmt: skip
        if self.replay.size[0] >= max(cs.warmup_transitions, 1):
            losses = []
            for _ in range(cs.online_updates_per_episode):
                batch = self.replay.sample(self.config.agent.batch_size, self.rng)
                st = self.agent.update(batch)
                self.replay.update_priorities(batch, st.td_error)
                losses.append(float(st.critic_loss[0]))
                self.updates += 1
            metrics["critic_loss"] = float(np.mean(losses))
        metrics |= {"updates": self.updates, "env_steps": self.env_steps}
        self.iteration += 1
        return metrics

    def guidance(self) -> Guidance:
        """No graph: no target and no best action for any row (NaN)."""
        n, a = self.replay.store.size, self.scenario.dim + 1
        return Guidance(np.full(n, np.nan, np.float32), np.full((n, a), np.nan, np.float32))

    # ------------------------------------------------------------ persistence
    def _identity(self) -> dict[str, Any]:
        return run_identity(self.config, self.scenario, self._drop)

    def save(self, folder: Path) -> None:
        state = self.replay.state_dict() | {"agent": self.agent.state_dict()}
        meta = self._identity() | {
            "stage": "common-online", "iteration": self.iteration, "updates": self.updates,
            "env_steps": self.env_steps, "collisions": self.collisions,
            "rng": self.rng.bit_generator.state,
        } | precision.checkpoint_meta(self.agent)  # fmt: skip
        save_checkpoint(folder, state, meta)

    def restore(self, folder: Path) -> bool:
        """Load the checkpoint in ``folder`` if there is one; False if there is none."""
        found = load_checked(folder, self._identity(), self._drop)
        if found is None:
            return False
        state, meta = found
        self.replay.load_state_dict(numpy_of(state, "replay.") | numpy_of(state, "store."))
        self.agent.load_state_dict(state["agent"])
        precision.resume(self.agent, meta)
        self.rng.bit_generator.state = meta["rng"]
        self.iteration, self.updates = meta["iteration"], meta["updates"]
        self.env_steps, self.collisions = meta["env_steps"], meta["collisions"]
        return True
