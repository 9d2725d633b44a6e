"""Scripted-policy rollouts of the whole swarm (a sanity check of map and environment)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from common.config import EnvConfig
from common.sim.evaluation import Rollout, fly
from common.sim.scenario import Scenario
from common.types import Outcome

Policy = Callable[[np.ndarray], np.ndarray]  # positions (N, d) → actor-space actions (N, d+1)


class _ScriptedActor:
    """Lets ``fly`` (which hands normalised observations to an actor) run a world-space policy."""

    def __init__(self, scenario: Scenario, policy: Policy) -> None:
        self.scenario, self.policy = scenario, policy

    def act(self, obs: np.ndarray) -> np.ndarray:
        sc = self.scenario
        pos = sc.low + (obs.astype(np.float64) + 1.0) / 2.0 * (sc.high - sc.low)
        return np.stack([self.policy(p) for p in pos])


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


def rollout(scenario: Scenario, config: EnvConfig, policy: Policy) -> Rollout:
    """Run one episode for every start of the scenario with the same loop as the evaluation."""
    return fly(scenario, config, _ScriptedActor(scenario, policy), scenario.start_points[None])


def outcome_counts(outcomes: np.ndarray) -> dict[str, int]:
    """How many UAVs ended in each outcome (FORMATS.md labels)."""
    return {o.label: int((outcomes == o).sum()) for o in Outcome if o is not Outcome.MOVED}
