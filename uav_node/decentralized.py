"""The decentralized stage (Algorithm 1, lines 30–39; DESIGN.md §4) for K agents in one process.

Agent ``k`` flies the UAVs ``starts[k]`` (one UAV in the paper's swarm; or all starts for a
single agent), appends its rollouts to its own buffer (a view over the shared common buffer
plus its own transitions), samples by eq. 10 and trains. All K agents are one ensemble.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from common.checkpoint import load_checked, run_identity, save_checkpoint
from common.config import RunConfig
from common.learning import precision
from common.learning.agent import EnsembleDDPG
from common.learning.replay import MixedReplay, SwarmReplay
from common.learning.run_loop import run_resumable
from common.learning.transition_store import TransitionStore
from common.sim.eval_file import EvalFile, eval_file_from_rollout
from common.sim.evaluation import Rollout, fly, step_transitions
from common.sim.scenario import Scenario
from common.types import Guidance, Outcome
from uav_node.swarm_guide import SwarmGuide

# config fields a decentralized-stage checkpoint does not depend on (a resume may extend the
# episodes or change how often it checkpoints, or the device)
DECENTRALIZED_DROP = (
    "decentralized.episodes", "decentralized.checkpoint_every", "decentralized.eval_every",
    "decentralized.keep_best", "decentralized.stop_patience", "decentralized.stop_tol",
    "agent.device", "agent.precision",
)  # fmt: skip
KEPT = ("best_completeness", "best_return", "kept_at", "calm", "stopped_at")  # per-UAV arrays


class DecentralizedStage:
    """K agents, their shared-common replay, and one episode + updates per ``episode()``."""

    @classmethod
    def from_common(
        cls, scenario: Scenario, config: RunConfig, common: dict[str, Any],
        uav_ids: list[int], store: TransitionStore | None = None,
        guidance: Guidance | None = None,
    ) -> DecentralizedStage:  # fmt: skip
        """The stage of UAVs ``uav_ids``, each agent a copy of the common agent's state
        ``common`` (Algorithm 1 line 29); the one seed rule of the swarm, wherever it runs.
        ``store`` and ``guidance``: what the common stage left (ignored without one)."""
        agent = EnsembleDDPG.from_state(common, config.agent, seed=config.seed)
        swarm = agent.replicate(len(uav_ids), seed=config.seed, config=config.swarm_agent())
        starts = scenario.start_points[uav_ids][:, None, :]
        has_common = config.common.enabled and store is not None and store.size > 0
        return cls(scenario, config, swarm, starts, store if has_common else None,
                   seed=config.seed + 1 + uav_ids[0], guidance=guidance, uav_ids=uav_ids)  # fmt: skip

    def __init__(
        self,
        scenario: Scenario,
        config: RunConfig,
        agent: EnsembleDDPG,
        starts: np.ndarray,
        common: TransitionStore | None = None,
        seed: int = 0,
        guidance: Guidance | None = None,
        uav_ids: list[int] | None = None,
    ) -> None:
        self.scenario, self.config, self.agent = scenario, config, agent
        self.starts = np.asarray(starts, np.float64)  # (K, M, d)
        k, m, d = self.starts.shape
        self.uav_ids = list(range(k * m)) if uav_ids is None else list(uav_ids)
        rc, own_fraction = config.replay, config.decentralized.own_fraction
        if own_fraction is None or common is None:  # line 33: B_j = B ∪ own
            self.replay: SwarmReplay | MixedReplay = SwarmReplay.from_config(rc, d, k, common)
        else:
            mine = SwarmReplay.from_config(rc, d, k)
            self.replay = MixedReplay(SwarmReplay.from_config(rc, d, k, common), mine, own_fraction)
        self.owner = np.repeat(np.arange(k), m)
        guided = config.guidance.swarm and common is not None and guidance is not None
        self.guide = SwarmGuide(scenario, config, common, guidance, self.replay) if guided else None
        self.rng = np.random.default_rng(seed)
        self.episodes = 0
        self.updates = 0
        self.env_steps = 0
        # each UAV's best greedy evaluation so far (keep_best) and its stop rule (stop_patience)
        self.best_completeness = np.full(k, -1.0)
        self.best_return = np.full(k, -np.inf)
        self.kept_at = np.full(k, -1, np.int64)  # episode of the kept networks; -1: none yet
        self.calm = np.zeros(k, np.int64)  # evaluations in a row without progress
        self.stopped_at = np.full(k, -1, np.int64)  # episode it stopped learning; -1: learning
        self.kept: list[torch.Tensor] | None = None

    @property
    def stopped(self) -> np.ndarray:
        return self.stopped_at >= 0

    @property
    def done(self) -> bool:
        """Every UAV has stopped learning (stop_patience): the stage ends before its episodes."""
        return bool(self.config.decentralized.stop_patience and self.stopped.all())

    @property
    def complete(self) -> bool:
        return self.done or self.episodes >= self.config.decentralized.episodes

    def _store(self, obs: np.ndarray, act: np.ndarray, step) -> None:
        moved = step_transitions(self.scenario, self.config.env, obs, act, step)
        if moved is None:
            return
        a, t = moved
        self.replay.add(self.owner[a], t)
        if self.guide is not None:
            self.guide.observe(t, step.result.next_state[a])
        self.env_steps += int(a.sum())

    @property
    def progress(self) -> int:
        return self.episodes

    def step(self) -> dict[str, Any]:
        """One episode (``episode``): the run loop's step."""
        return self.episode()

    def episode(self) -> dict[str, Any]:
        """One pass of lines 32–38 for all K agents at once (one ensemble): roll out every UAV
        with exploration noise into its own buffer (line 34), then train every agent."""
        t0 = time.perf_counter()
        roll = fly(self.scenario, self.config.env, self.agent, self.starts, self.rng, self._store)
        t1 = time.perf_counter()
        dc = self.config.decentralized
        losses = []
        # each UAV's agent learns once its own buffer holds the warm-up size, until it stops:
        # its updates do not depend on which UAVs share this process
        active = (self.replay.size >= dc.warmup_transitions) & ~self.stopped
        if dc.own_until_goal and isinstance(self.replay, MixedReplay):
            self.replay.common_only = self.best_completeness >= 1.0
        if active.any():
            some = None if active.all() else np.flatnonzero(active)  # sampled for these only
            for _ in range(dc.updates_per_episode):
                batch = self.replay.sample(self.config.agent.batch_size, self.rng, some)  # 35–36
                warm = self.episodes < dc.actor_warmup_episodes
                guide = self.guide.targets(batch) if self.guide is not None else None
                st = self.agent.update(batch, guide, train_actor=not warm, active=active)  # 37
                self.replay.update_priorities(batch, st.td_error, active)
                losses.append(st.critic_loss[active])  # the others' are NaN
                self.updates += 1
        self.episodes += 1
        m = self.metrics(roll, losses)
        t2 = time.perf_counter()
        m |= {"rollout_s": round(t1 - t0, 4), "update_s": round(t2 - t1, 4)}
        every = dc.eval_every
        if every and (self.episodes % every == 0 or self.episodes == dc.episodes):
            m |= self.greedy_metrics()
            self._judge(np.array(m["greedy_completeness"]), np.array(m["greedy_return"]))
            m |= {"kept_swarm_completeness": float(np.clip(self.best_completeness, 0, 1).mean()),
                  "stopped": int(self.stopped.sum()), "eval_s": round(time.perf_counter() - t2, 4)}  # fmt: skip
        return m

    def _judge(self, completeness: np.ndarray, returns: np.ndarray) -> None:
        """After a greedy evaluation: keep the networks of each UAV that flew its best yet, stop
        the UAVs without progress for stop_patience evaluations (they take their kept networks
        back), and at the end of the stage give every UAV its kept networks."""
        dc = self.config.decentralized
        learning = ~self.stopped
        same = completeness == self.best_completeness
        better = learning & (
            (completeness > self.best_completeness) | (same & (returns > self.best_return))
        )
        rise = dc.stop_tol * np.abs(np.where(np.isfinite(self.best_return), self.best_return, 0.0))
        progress = (completeness > self.best_completeness) | (
            same & (returns > self.best_return + rise)
        )
        if dc.keep_best and better.any():
            self.kept = self.agent.keep(self.kept, better)
            self.kept_at[better] = self.episodes
        self.best_completeness = np.where(better, completeness, self.best_completeness)
        self.best_return = np.where(better, returns, self.best_return)
        self.calm = np.where(learning, np.where(progress, 0, self.calm + 1), self.calm)
        stop = np.zeros_like(learning)
        if dc.stop_patience:
            stop = learning & (self.best_completeness >= 1.0) & (self.calm >= dc.stop_patience)
            self.stopped_at[stop] = self.episodes
        # those that stop take their kept networks back, at the end every UAV; not the ones
        # whose kept networks are the ones just evaluated
        ending = np.ones_like(stop) if self.complete else stop
        back = ending & (self.kept_at >= 0) & (self.kept_at != self.episodes)
        if dc.keep_best and back.any():
            self.agent.restore_kept(self.kept, back)

    def greedy_metrics(self) -> dict[str, Any]:
        """Every UAV's greedy episode from its start (no noise, nothing stored)."""
        roll = fly(self.scenario, self.config.env, self.agent, self.starts)
        k = self.starts.shape[0]
        goal = roll.outcome == Outcome.GOAL
        return {
            "greedy_return": roll.returns.reshape(k, -1).mean(1).tolist(),
            "greedy_completeness": goal.reshape(k, -1).mean(1).tolist(),
            "greedy_swarm_return": float(roll.returns.mean()),
            "greedy_swarm_completeness": float(goal.mean()),
        }

    def bytes_per_uav(self) -> dict[str, float]:
        """What each UAV holds alone: its replay's priorities, ranks and own rows, and its
        agent (networks, targets, Adam moments)."""
        k = self.starts.shape[0] * self.starts.shape[1]
        return {"replay_bytes_per_uav": self.replay.bytes_per_agent() * self.agent.k / k,
                "agent_bytes_per_uav": self.agent.nbytes() / k}  # fmt: skip

    # ------------------------------------------------------------ persistence
    def _replays(self) -> dict[str, SwarmReplay]:
        if isinstance(self.replay, MixedReplay):
            return {"common": self.replay.common, "own": self.replay.own}
        return {"common": self.replay}

    def save(self, folder: Path) -> None:
        """Checkpoint agents, own transitions, priorities and RNG (not the shared common rows)."""
        state: dict[str, Any] = {"agent": self.agent.state_dict()}
        if self.guide is not None:
            state |= self.guide.state_dict()
        for name, rep in self._replays().items():
            state |= {f"{name}.{k}": v for k, v in rep.state_dict(include_common=False).items()}
        state |= {f"kept.{k}": getattr(self, k) for k in KEPT}
        if self.kept is not None:
            state["kept.networks"] = self.kept
        meta = self._identity() | {
            "stage": "decentralized", "episodes": self.episodes, "updates": self.updates,
            "env_steps": self.env_steps, "rng": self.rng.bit_generator.state,
            "agents": int(self.starts.shape[0]),
        } | precision.checkpoint_meta(self.agent)  # fmt: skip
        save_checkpoint(folder, state, meta)

    def _identity(self) -> dict[str, Any]:
        return run_identity(self.config, self.scenario, DECENTRALIZED_DROP)

    def restore(self, folder: Path) -> bool:
        """Continue from the checkpoint in ``folder`` (False if none)."""
        found = load_checked(folder, self._identity(), DECENTRALIZED_DROP)
        if found is None:
            return False
        state, meta = found
        if meta.get("agents") != self.starts.shape[0]:
            raise ValueError(
                f"{folder}: checkpoint of {meta.get('agents')} agents, this stage has {self.starts.shape[0]}"
            )
        self.agent.load_state_dict(state["agent"])
        precision.resume(self.agent, meta)
        if self.guide is not None:
            self.guide.load_state_dict(state)
        for name, rep in self._replays().items():
            part = {
                k.removeprefix(f"{name}."): v.numpy()
                for k, v in state.items()
                if k.startswith(f"{name}.")
            }
            rep.load_state_dict(part)
        if "kept.calm" in state:  # written before keep_best: nothing kept yet
            for k in KEPT:
                setattr(self, k, state[f"kept.{k}"].numpy().copy())
            self.kept = state.get("kept.networks")
        self.rng.bit_generator.state = meta["rng"]
        self.episodes, self.updates, self.env_steps = (
            meta["episodes"],
            meta["updates"],
            meta["env_steps"],
        )
        return True

    def metrics(self, roll: Rollout, losses: list[np.ndarray]) -> dict[str, Any]:
        k = self.starts.shape[0]
        goal = (roll.outcome == Outcome.GOAL).reshape(k, -1)
        return {
            "episode": self.episodes,
            "return": roll.returns.reshape(k, -1).mean(1).tolist(),
            "completeness": goal.mean(1).tolist(),
            "swarm_return": float(roll.returns.mean()),
            "swarm_completeness": float(goal.mean()),
            "critic_loss": float(np.mean(np.concatenate(losses))) if losses else None,
            "updates": self.updates,
            "agent_updates": self.agent.agent_updates.tolist(),
            "env_steps": self.env_steps,
        }


def evaluate(stage: DecentralizedStage) -> EvalFile:
    """Greedy episode of every UAV of the stage from its start: its FORMATS.md evaluation."""
    roll = fly(stage.scenario, stage.config.env, stage.agent, stage.starts)
    starts = stage.starts.reshape(-1, stage.scenario.dim)
    name = stage.scenario.name or "scenario"
    return eval_file_from_rollout(roll, starts, name, stage.config.variant, stage.uav_ids,
                                  stage.config.reading.value)  # fmt: skip


TRAIN_LOG = "train.jsonl"


def run_decentralized_stage(
    stage: DecentralizedStage, out: Path, fresh: bool = False,
    on_episode: Callable[[dict[str, Any]], None] | None = None,
    checkpoint_every: int | None = None, stop_after: int | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> DecentralizedStage:  # fmt: skip
    """Run (or resume from ``out/decentralized``) the episodes, logging to ``out/train.jsonl``.

    ``should_stop`` is asked after every episode; a stop checkpoints the episodes done so far.
    """
    dc = stage.config.decentralized
    total = dc.episodes if stop_after is None else min(dc.episodes, stop_after)
    folder = out / "decentralized"
    run_resumable(stage, folder, out / TRAIN_LOG, "episode", total,
                  checkpoint_every or dc.checkpoint_every, fresh, on_episode, should_stop,
                  done=lambda: stage.done, on_start=lambda: precision.record(folder, stage.agent))  # fmt: skip
    return stage
