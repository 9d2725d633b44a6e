"""Greedy evaluation of K agents, each flying its own UAVs from their starts (DESIGN.md §6)."""

from __future__ import annotations

from typing import NamedTuple, Protocol

import numpy as np

from common.config import EnvConfig
from common.sim.env import SwarmEnv, normalize_states
from common.sim.scenario import Scenario
from common.types import Outcome, Transitions


class Policy(Protocol):
    """What flies the UAVs: K agents acting on observations (K, M, d) (``EnsembleDDPG``)."""

    def act(self, obs: np.ndarray) -> np.ndarray: ...

    def explore(self, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray: ...


class Rollout(NamedTuple):
    """Per-UAV results of one episode of the whole swarm (UAVs in agent-major order)."""

    outcome: np.ndarray  # (N,) Outcome codes
    returns: np.ndarray  # (N,) eq. 16
    reward_sums: np.ndarray
    lengths: np.ndarray
    steps: np.ndarray
    paths: list[np.ndarray]  # (steps+1, d) each
    step_lengths: np.ndarray  # (N,) mean travelled step length

    @property
    def completeness(self) -> float:
        return float((self.outcome == Outcome.GOAL).mean())


def fly(
    scenario: Scenario,
    env_config: EnvConfig,
    agent: Policy,
    starts: np.ndarray,
    rng: np.random.Generator | None = None,
    on_step=None,
) -> Rollout:
    """One episode: agent k flies the UAVs ``starts[k]`` ((K, M, d)); greedy if ``rng`` is None.

    ``on_step(obs, actions, step)`` sees every step (for storing transitions).
    """
    k, m, d = starts.shape
    env = SwarmEnv(scenario, env_config, starts.reshape(k * m, d))
    trace = [env.positions.copy()]
    while not env.done.all():
        obs = normalize_states(scenario, env.positions).astype(np.float32).reshape(k, m, d)
        act = agent.act(obs) if rng is None else agent.explore(obs, rng)
        step = env.step(act.reshape(k * m, d + 1))
        if on_step is not None:
            on_step(obs.reshape(k * m, d), act.reshape(k * m, d + 1), step)
        trace.append(env.positions.copy())
    stacked = np.stack(trace, axis=1)
    paths = [stacked[j, : env.steps[j] + 1] for j in range(env.n)]
    mean_step = env.lengths / np.maximum(env.steps, 1)
    return Rollout(
        env.outcome.copy(),
        env.returns.copy(),
        env.reward_sums.copy(),
        env.lengths.copy(),
        env.steps.copy(),
        paths,
        mean_step,
    )


def step_transitions(
    scenario: Scenario, env_config: EnvConfig, obs: np.ndarray, act: np.ndarray, step
) -> tuple[np.ndarray, Transitions] | None:
    """The transitions of one ``fly`` step (its ``on_step`` arguments): the UAVs that moved
    (a mask over all UAVs) and what they did; None if none moved."""
    a = step.active
    if not a.any():
        return None
    res = step.result
    terminal = res.terminal | (step.truncated & env_config.timeout_terminal)
    return a, Transitions(
        obs[a],
        act[a].astype(np.float32),
        res.reward[a].astype(np.float32),
        normalize_states(scenario, res.next_state[a]).astype(np.float32),
        res.discount[a].astype(np.float32),
        terminal[a],
    )
