"""Scripted-policy rollouts of the whole swarm (a sanity check of map and environment)."""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from common.config import EnvConfig
from common.env import SwarmEnv
from common.scenario import Scenario
from common.types import Outcome

Policy = Callable[[np.ndarray], np.ndarray]  # positions (N, d) → actor-space actions (N, d+1)


class RolloutResult(NamedTuple):
    paths: list[np.ndarray]  # per UAV, (K+1, d)
    outcomes: np.ndarray  # (N,) Outcome codes
    returns: np.ndarray  # (N,) eq. 16
    reward_sums: np.ndarray
    lengths: np.ndarray
    steps: np.ndarray


def random_policy(dim: int, rng: np.random.Generator) -> Policy:
    """Uniform actions in the actor space."""
    return lambda pos: rng.uniform(-1.0, 1.0, size=(len(pos), dim + 1))


def straight_policy(scenario: Scenario, config: EnvConfig) -> Policy:
    """Head straight for the goal centre with the longest step (ignores obstacles)."""

    def act(pos: np.ndarray) -> np.ndarray:
        to_goal = scenario.goal_center - pos
        dirs = to_goal / np.maximum(np.linalg.norm(to_goal, axis=1, keepdims=True), 1e-12)
        return np.concatenate([np.ones((len(pos), 1)), dirs], axis=1)

    return act


def rollout(scenario: Scenario, config: EnvConfig, policy: Policy) -> RolloutResult:
    """Run one episode for every start of the scenario; per-UAV paths and outcomes."""
    env = SwarmEnv(scenario, config)
    trace = [env.positions.copy()]
    while not env.done.all():
        env.step(policy(env.positions))
        trace.append(env.positions.copy())
    stacked = np.stack(trace, axis=1)  # (N, T+1, d)
    paths = [stacked[j, : env.steps[j] + 1] for j in range(env.n)]
    return RolloutResult(
        paths, env.outcome.copy(), env.returns, env.reward_sums, env.lengths, env.steps
    )


def outcome_counts(outcomes: np.ndarray) -> dict[str, int]:
    """How many UAVs ended in each outcome (FORMATS.md labels)."""
    return {o.label: int((outcomes == o).sum()) for o in Outcome if o is not Outcome.MOVED}
