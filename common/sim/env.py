"""The batched SCMDP environment: N UAVs (or N graph edges) stepped at once with numpy.

``Dynamics.step`` is stateless and is the single code path for every transition the project
makes: UAV rollouts, RRG edges and ``path_return`` all go through ``sweep`` + ``RewardModel``.
``SwarmEnv`` adds episode state (positions, per-UAV done flags, step counters, returns).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from common.config import EnvConfig, StepMode
from common.sim.kernels import decode_actions, step_batch
from common.sim.reward import RewardModel
from common.sim.routes import episode_steps
from common.sim.scenario import Scenario
from common.types import Outcome, StepResult


def normalize_states(scenario: Scenario, states: np.ndarray) -> np.ndarray:
    """World positions → [-1, 1]^d (what the networks see)."""
    return 2.0 * (states - scenario.low) / (scenario.high - scenario.low) - 1.0


def world_states(scenario: Scenario, obs: np.ndarray) -> np.ndarray:
    """[-1, 1]^d → world positions (the inverse of ``normalize_states``)."""
    return scenario.low + (np.asarray(obs, np.float64) + 1.0) * 0.5 * (scenario.high - scenario.low)


class Dynamics:
    """Action mapping (DESIGN.md §2, eq. 4–5) and the swept, rewarded step."""

    def __init__(self, scenario: Scenario, config: EnvConfig) -> None:
        self.scenario = scenario
        self.config = config
        self.reward = RewardModel(scenario, config)
        self.dim = scenario.dim
        self.action_dim = scenario.dim + 1

    def decode(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Actor space [-1, 1]^(d+1) → (unit directions (N, d), step lengths (N,)).

        The first component maps affinely to [Δs_min, Δs_max] (ignored in fixed-step mode); the
        rest is normalised into the direction (a zero vector maps to the first axis).
        """
        cfg = self.config
        fixed = cfg.step_mode is StepMode.FIXED
        return decode_actions(
            np.ascontiguousarray(actions, dtype=np.float64),
            cfg.step_min,
            cfg.step_max,
            fixed,
            cfg.fixed_step,
        )

    def encode(self, dirs: np.ndarray, lengths: np.ndarray) -> np.ndarray:
        """(directions, lengths) → actor space; the inverse of ``decode`` (eq. 7–8 for edges)."""
        cfg = self.config
        span = cfg.step_max - cfg.step_min
        clipped = np.clip(lengths, cfg.step_min, cfg.step_max)
        first = 2.0 * (clipped - cfg.step_min) / span - 1.0 if span > 0 else np.zeros(len(dirs))
        return np.concatenate([np.asarray(first)[:, None], dirs], axis=1)

    def move(self, states: np.ndarray, dirs: np.ndarray, lengths: np.ndarray) -> StepResult:
        """Sweep, cut and reward steps given in world terms (unit dirs, lengths)."""
        sc, rm = self.scenario, self.reward
        res = StepResult(
            *step_batch(
                np.ascontiguousarray(states, dtype=np.float64),
                np.ascontiguousarray(dirs, dtype=np.float64),
                np.ascontiguousarray(lengths, dtype=np.float64),
                sc.obstacle_centers,
                sc.obstacle_radii,
                sc.goal_center,
                float(sc.goal.radius),
                sc.low,
                sc.high,
                rm.rho_scale,
                rm.decay,
                float(self.config.c_goal),
                float(self.config.c_obs),
                rm.pointwise,
                rm.fixed_discount,
                float(self.config.gamma_fixed),
            )
        )
        if self.config.step_cost:  # outside the SCMDP: every step costs the same
            res.reward[:] -= self.config.step_cost
        return res

    def step(self, states: np.ndarray, actions: np.ndarray) -> StepResult:
        """One batched step from ``states`` (N, d) with actor-space ``actions`` (N, d+1)."""
        dirs, lengths = self.decode(actions)
        return self.move(np.asarray(states, dtype=np.float64), dirs, lengths)


class SwarmStep(NamedTuple):
    """A ``SwarmEnv.step``: the step of every UAV plus episode bookkeeping."""

    result: StepResult  # per UAV; finished UAVs have reward 0, discount 1, no movement
    active: np.ndarray  # (N,) bool: UAVs that actually moved this step (store only these)
    truncated: np.ndarray  # (N,) bool: reached max_steps on this step (not terminal)
    done: np.ndarray  # (N,) bool: finished after this step (stays True until reset)


class SwarmEnv:
    """N UAVs, each with its own start, stepped together; finished UAVs stay finished."""

    def __init__(self, scenario: Scenario, config: EnvConfig, starts: np.ndarray | None = None):
        self.dynamics = Dynamics(scenario, config)
        self.scenario = scenario
        self.config = config
        self.max_steps = episode_steps(scenario, config)
        self.starts = np.array(
            scenario.start_points if starts is None else starts, dtype=np.float64
        )
        self.n = len(self.starts)
        self.reset()

    def reset(self, starts: np.ndarray | None = None) -> np.ndarray:
        """Put every UAV back on its start (or on new ``starts``); return the positions."""
        if starts is not None:
            self.starts = np.array(starts, dtype=np.float64)
            self.n = len(self.starts)
        self.positions = self.starts.copy()
        self.done = np.zeros(self.n, dtype=bool)
        self.outcome = np.full(self.n, Outcome.MOVED, dtype=np.int8)
        self.steps = np.zeros(self.n, dtype=np.int64)
        self.returns = np.zeros(self.n)  # eq. 16, accumulated
        self.reward_sums = np.zeros(self.n)
        self.lengths = np.zeros(self.n)
        self._discount_acc = np.ones(self.n)
        return self.positions.copy()

    def step(self, actions: np.ndarray) -> SwarmStep:
        """Step every unfinished UAV; ``actions`` is (N, d+1) in actor space."""
        active = ~self.done
        idx = np.flatnonzero(active)  # only the unfinished UAVs are stepped
        res = self.dynamics.step(self.positions[idx], np.asarray(actions)[idx])
        reward, discount, length = np.zeros(self.n), np.ones(self.n), np.zeros(self.n)
        reward[idx], discount[idx], length[idx] = res.reward, res.discount, res.length
        nxt = self.positions.copy()
        nxt[idx] = res.next_state
        terminal = np.zeros(self.n, bool)
        terminal[idx] = res.terminal
        outcome = self.outcome.copy()
        outcome[idx] = res.outcome

        self.returns += self._discount_acc * reward
        self._discount_acc *= discount
        self.reward_sums += reward
        self.lengths += length
        self.steps += active
        truncated = active & ~terminal & (self.steps >= self.max_steps)
        outcome[truncated] = Outcome.MAX_STEPS
        self.positions = nxt
        self.outcome = outcome
        self.done = self.done | terminal | truncated
        result = StepResult(nxt.copy(), reward, discount, terminal, outcome.copy(), length)
        return SwarmStep(result, active, truncated, self.done.copy())

    @property
    def observation(self) -> np.ndarray:
        """Current positions normalised to [-1, 1]^d."""
        return normalize_states(self.scenario, self.positions)
