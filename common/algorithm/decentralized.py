"""The state of the decentralized stage (Algorithm 1, lines 30–39; DESIGN.md §4) for K agents
in one process, and its checkpoint. What one episode does is ``algorithm1.decentralized_episode``.

Agent ``k`` flies the UAVs ``starts[k]`` (one UAV in the paper's swarm; or all starts for a
single agent), appends its rollouts to its own buffer (a view over the shared common buffer
plus its own transitions), samples by eq. 10 and trains. All K agents are one ensemble.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from common.algorithm.guide import Guide, NewRows, NullGuide, guide_columns
from common.algorithm.swarm_guide import SwarmGuide
from common.checkpoint import load_checked, run_identity, save_checkpoint
from common.config import RunConfig
from common.learning import precision
from common.learning.agent import EnsembleDDPG
from common.learning.replay import MixedReplay, SwarmReplay
from common.learning.transition_store import TransitionStore
from common.roadmap import Roads
from common.sim.eval_file import EvalFile, eval_file_from_rollout
from common.sim.evaluation import Rollout, fly, step_transitions
from common.sim.scenario import Scenario
from common.types import Guidance, Outcome

# config fields a decentralized-stage checkpoint does not depend on (a resume may extend the
# episodes or change how often it checkpoints, or the device)
DECENTRALIZED_DROP = (
    "decentralized.episodes",
    "decentralized.checkpoint_every",
    "decentralized.eval_every",
    "decentralized.keep_best",
    "decentralized.stop_patience",
    "decentralized.stop_tol",
    "decentralized.stop_margin",
    "agent.device",
    "agent.precision",
    "tensorboard",
)
# per-UAV arrays of the keep-best state and the stop rules
KEPT = (
    "best_completeness",
    "best_return",
    "best_length",
    "kept_at",
    "calm",
    "stopped_at",
    "stop_why",
)
LENGTH, STALLED = 1, 2  # ``stop_why``: within stop_margin of the graph's route; stop_patience
TRAIN_LOG = "train.jsonl"


def swarm_replay(
    config: RunConfig, dim: int, k: int, common: TransitionStore | None
) -> SwarmReplay | MixedReplay:
    """Each agent's buffer ``B_j``: ``B ∪ own`` (line 33), or with ``own_fraction`` a fixed
    share of each batch from its own transitions."""
    rc, own_fraction = config.replay, config.decentralized.own_fraction
    if own_fraction is None or common is None:
        return SwarmReplay.from_config(rc, dim, k, common)
    mine = SwarmReplay.from_config(rc, dim, k)
    return MixedReplay(SwarmReplay.from_config(rc, dim, k, common), mine, own_fraction)


def swarm_guide(
    scenario: Scenario,
    config: RunConfig,
    common: TransitionStore | None,
    guidance: Guidance | None,
    replay: SwarmReplay | MixedReplay,
) -> Guide:
    """The stage's guide: the graph's (``guidance.swarm``, with the server's guidance of the
    common rows), else the null guide."""
    if config.guidance.swarm and common is not None and guidance is not None:
        return SwarmGuide(scenario, config, common, guidance, replay)
    return NullGuide(lambda: 0 if common is None else common.size, scenario.dim + 1)


class DecentralizedStage:
    """K agents, their shared-common replay, their guide, the keep-best state and counters."""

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
        self.replay = swarm_replay(config, d, k, common)
        self.owner = np.repeat(np.arange(k), m)
        self.guide = swarm_guide(scenario, config, common, guidance, self.replay)
        self.rng = np.random.default_rng(seed)
        self.episodes = 0
        self.updates = 0
        self.env_steps = 0
        # each UAV's best greedy evaluation so far (keep_best) and its stop rule (stop_patience)
        self.best_completeness = np.full(k, -1.0)
        self.best_return = np.full(k, -np.inf)
        self.kept_at = np.full(k, -1, np.int64)  # episode of the kept networks; -1: none yet
        self.best_length = np.full(k, np.inf)  # the kept greedy paths' length (sum over M)
        self.calm = np.zeros(k, np.int64)  # evaluations in a row without progress
        self.stopped_at = np.full(k, -1, np.int64)  # episode it stopped learning; -1: learning
        self.stop_why = np.zeros(k, np.int8)  # LENGTH or STALLED once stopped
        self.kept: list[torch.Tensor] | None = None
        self.route = self._graph_routes(common)

    def _graph_routes(self, common: TransitionStore | None) -> np.ndarray:
        """Per agent, the graph's shortest route from its starts (summed; NaN: none, or no
        stop_margin): what stop_margin compares the kept greedy paths with."""
        k, m, d = self.starts.shape
        if self.config.decentralized.stop_margin is None or common is None:
            return np.full(k, np.nan)
        roads = Roads.of_transitions(common.view(), self.scenario, self.config.env)
        if roads is None:
            return np.full(k, np.nan)
        flat = roads.lengths(self.scenario, self.config.env, self.starts.reshape(-1, d))
        return flat.reshape(k, m).sum(1)

    @property
    def stopped(self) -> np.ndarray:
        return self.stopped_at >= 0

    @property
    def done(self) -> bool:
        """Every UAV has stopped learning (a stop rule): the stage ends before its episodes."""
        return bool(self.config.decentralized.stops and self.stopped.all())

    @property
    def complete(self) -> bool:
        return self.done or self.episodes >= self.config.decentralized.episodes

    def store(self, obs: np.ndarray, act: np.ndarray, step) -> None:
        """A step of the rollout: the UAVs that moved add their transitions to their buffers,
        and the guide sees them."""
        moved = step_transitions(self.scenario, self.config.env, obs, act, step)
        if moved is None:
            return
        a, t = moved
        self.replay.add(self.owner[a], t)
        self.guide.observe(NewRows(t, self.episodes + 1, next_states=step.result.next_state[a]))
        self.env_steps += int(a.sum())

    @property
    def progress(self) -> int:
        return self.episodes

    def judge(self, completeness: np.ndarray, returns: np.ndarray, lengths: np.ndarray) -> None:
        """After a greedy evaluation (per agent: share of its starts reached, mean return, path
        length summed): keep the networks of each UAV that flew its best yet; stop those whose
        kept paths reach the goal within stop_margin of the graph's routes, or without progress
        for stop_patience evaluations (they take their kept networks back); at the end of the
        stage give every UAV its kept networks."""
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
        self.best_length = np.where(better, lengths, self.best_length)
        self.calm = np.where(learning, np.where(progress, 0, self.calm + 1), self.calm)
        home = learning & (self.best_completeness >= 1.0)
        close = np.zeros_like(learning)
        if dc.stop_margin is not None:
            with np.errstate(invalid="ignore"):
                close = home & (self.best_length <= (1.0 + dc.stop_margin) * self.route)
        stalled = (
            home & ~close & (self.calm >= dc.stop_patience)
            if dc.stop_patience
            else np.zeros_like(learning)
        )
        stop = close | stalled
        self.stopped_at[stop] = self.episodes
        self.stop_why[close], self.stop_why[stalled] = LENGTH, STALLED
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
            "greedy_mean_step": float(roll.step_lengths.mean()),  # the actors' Δs (issue 27)
            "greedy_length": roll.lengths.reshape(k, -1).sum(1).tolist(),
        }

    def stop_counts(self) -> dict[str, int]:
        """UAVs stopped by each rule, and those still learning."""
        return {
            "stopped_length": int((self.stop_why == LENGTH).sum()),
            "stopped_stalled": int((self.stop_why == STALLED).sum()),
            "learning": int((~self.stopped).sum()),
        }

    def stop_reason(self) -> str:
        """Why the stage ended (or where it stands), in words, for the log and the summary."""
        dc, c = self.config.decentralized, self.stop_counts()
        rules = (
            f"{c['stopped_length']} with paths within {dc.stop_margin:.0%} of the graph's"
            f" routes, {c['stopped_stalled']} no longer improving"
            if dc.stop_margin is not None
            else f"{c['stopped_stalled']} no longer improving"
        )
        if self.done:
            return f"every UAV stopped learning by episode {self.episodes}: {rules}"
        away = int((~self.stopped & (self.best_completeness < 1.0)).sum())
        if self.episodes >= dc.episodes:
            return (
                f"the maximum of {dc.episodes} episodes (decentralized.episodes):"
                f" {c['learning']} UAVs still learning, {away} of them not at the goal; {rules}"
            )
        return (
            f"episode {self.episodes} of at most {dc.episodes}: {c['learning']} learning; {rules}"
        )

    def bytes_per_uav(self) -> dict[str, float]:
        """What each UAV holds alone: its replay's priorities, ranks and own rows, and its
        agent (networks, targets, Adam moments)."""
        k = self.starts.shape[0] * self.starts.shape[1]
        return {
            "replay_bytes_per_uav": self.replay.bytes_per_agent() * self.agent.k / k,
            "agent_bytes_per_uav": self.agent.nbytes() / k,
        }

    # ------------------------------------------------------------ persistence
    def _replays(self) -> dict[str, SwarmReplay]:
        if isinstance(self.replay, MixedReplay):
            return {"common": self.replay.common, "own": self.replay.own}
        return {"common": self.replay}

    def save(self, folder: Path) -> None:
        """Checkpoint agents, own transitions, priorities and RNG (not the shared common rows)."""
        state: dict[str, Any] = {"agent": self.agent.state_dict()} | self.guide.state_dict()
        for name, rep in self._replays().items():
            state |= {f"{name}.{k}": v for k, v in rep.state_dict(include_common=False).items()}
        state |= {f"kept.{k}": getattr(self, k) for k in KEPT}
        if self.kept is not None:
            state["kept.networks"] = self.kept
        meta = (
            self._identity()
            | {
                "stage": "decentralized",
                "episodes": self.episodes,
                "updates": self.updates,
                "env_steps": self.env_steps,
                "rng": self.rng.bit_generator.state,
                "agents": int(self.starts.shape[0]),
            }
            | precision.checkpoint_meta(self.agent)
        )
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
        self.guide.load_state_dict(guide_columns(self.guide, state))
        for name, rep in self._replays().items():
            part = {
                k.removeprefix(f"{name}."): v.numpy()
                for k, v in state.items()
                if k.startswith(f"{name}.")
            }
            rep.load_state_dict(part)
        if "kept.calm" in state:  # written before keep_best: nothing kept yet
            for k in KEPT:  # best_length and stop_why: absent before stop_margin
                if f"kept.{k}" in state:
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
            "mean_step": float(roll.step_lengths.mean()),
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
    return eval_file_from_rollout(
        roll, starts, name, stage.config.variant, stage.uav_ids, stage.config.reading.value
    )
