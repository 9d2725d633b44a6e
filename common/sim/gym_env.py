"""A single-UAV ``gymnasium.Env`` over the same ``Dynamics``, for other RL libraries.

Observation: the position normalised to [-1, 1]^d (float32). Action: the actor space
[-1, 1]^(d+1) of DESIGN.md §2. ``info`` carries the SCMDP step discount ``discount`` (γ_k),
which a library with a fixed γ ignores, the ``outcome`` label and the travelled ``length``.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from common.config import EnvConfig
from common.sim.env import Dynamics, normalize_states
from common.sim.scenario import Scenario
from common.types import Outcome


class UavEnv(gym.Env):
    """One UAV: reset picks one of the scenario's starts (or ``options={'start_index': i}``)."""

    metadata = {"render_modes": []}  # noqa: RUF012 (gymnasium's own convention)

    def __init__(self, scenario: Scenario, config: EnvConfig | None = None) -> None:
        self.scenario = scenario
        self.config = config or EnvConfig()
        self.dynamics = Dynamics(scenario, self.config)
        d = scenario.dim
        self.observation_space = gym.spaces.Box(-1.0, 1.0, shape=(d,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(d + 1,), dtype=np.float32)
        self._pos = scenario.start_points[0].copy()
        self._steps = 0

    def _obs(self) -> np.ndarray:
        return np.clip(normalize_states(self.scenario, self._pos), -1.0, 1.0).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        starts = self.scenario.start_points
        if options and "start_index" in options:
            idx = int(options["start_index"])
        else:
            idx = int(self.np_random.integers(len(starts)))
        self._pos = starts[idx].copy()
        self._steps = 0
        return self._obs(), {"start_index": idx}

    def step(self, action):
        res = self.dynamics.step(self._pos[None, :], np.asarray(action, dtype=np.float64)[None, :])
        self._pos = res.next_state[0]
        self._steps += 1
        terminated = bool(res.terminal[0])
        truncated = not terminated and self._steps >= self.config.max_steps
        outcome = Outcome.MAX_STEPS if truncated else Outcome(int(res.outcome[0]))
        info = {
            "discount": float(res.discount[0]),
            "outcome": outcome.label,
            "length": float(res.length[0]),
        }
        return self._obs(), float(res.reward[0]), terminated, truncated, info
