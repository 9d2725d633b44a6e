"""A single-UAV ``gymnasium.Env`` over the same ``Dynamics``, for other RL libraries:
``gymnasium.make("rvsdrl/Uav-v0", scenario="default-2d")`` once ``rvsdrl`` is imported (it
registers the id), or ``gymnasium.make("rvsdrl:rvsdrl/Uav-v0", ...)``.

Observation: the position normalised to [-1, 1]^d (float32). Action: the actor space
[-1, 1]^(d+1) of DESIGN.md §2. ``info`` carries the SCMDP step discount ``discount`` (γ_k),
which a library with a fixed γ ignores, the ``outcome`` label and the travelled ``length``.
``reset(options={"start": point})`` starts there, ``{"start_index": i}`` at the scenario's
start i, else at a random one of its starts; ``render_mode="rgb_array"`` draws the map and the
UAV's path so far.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from common.config import EnvConfig
from common.sim.env import Dynamics, normalize_states
from common.sim.routes import episode_steps
from common.sim.scenario import Scenario
from common.types import Outcome

ENV_ID = "rvsdrl/Uav-v0"


class UavEnv(gym.Env):
    """One UAV on a scenario (a ``Scenario``, a file or a built-in name)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}  # noqa: RUF012 (gymnasium's)

    def __init__(
        self, scenario: Scenario | str = "default-2d", config: EnvConfig | dict | None = None,
        render_mode: str | None = None,
    ) -> None:  # fmt: skip
        if not isinstance(scenario, Scenario):
            from common.sim.default_scenarios import load_scenario

            scenario = load_scenario(scenario)
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode {render_mode!r}: use 'rgb_array' or None")
        self.scenario, self.render_mode = scenario, render_mode
        self.config = EnvConfig.model_validate(config) if isinstance(config, dict) else (
            config or EnvConfig())  # fmt: skip
        self.dynamics = Dynamics(scenario, self.config)
        self.max_steps = episode_steps(scenario, self.config)
        d = scenario.dim
        self.observation_space = gym.spaces.Box(-1.0, 1.0, shape=(d,), dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(d + 1,), dtype=np.float32)
        self._pos = scenario.start_points[0].copy()
        self._steps = 0
        self._trail = [self._pos.copy()]

    def _obs(self) -> np.ndarray:
        return np.clip(normalize_states(self.scenario, self._pos), -1.0, 1.0).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        starts, options = self.scenario.start_points, options or {}
        idx: int | None
        if "start" in options:
            self._pos, idx = self._free_point(options["start"]), None
        else:
            idx = int(options.get("start_index", self.np_random.integers(len(starts))))
            self._pos = starts[idx].copy()
        self._steps = 0
        self._trail = [self._pos.copy()]
        return self._obs(), {"start_index": idx, "start": self._pos.tolist()}

    def _free_point(self, point: Any) -> np.ndarray:
        p = np.asarray(point, dtype=np.float64).reshape(-1)
        sc = self.scenario
        if p.shape != (sc.dim,) or not np.isfinite(p).all():
            raise ValueError(f"start {point!r}: give {sc.dim} finite coordinates")
        for bad, what in ((not sc.in_bounds(p[None])[0], "outside the box"),
                          (sc.in_obstacle(p[None])[0], "inside an obstacle"),
                          (sc.in_goal(p[None])[0], "inside the goal region")):  # fmt: skip
            if bad:
                raise ValueError(f"start {p.tolist()} is {what}")
        return p

    def render(self) -> np.ndarray | None:
        """The map, the UAV's path so far and where it is, as an RGB array (rgb_array)."""
        if self.render_mode != "rgb_array":
            return None
        from common.sim.drawing import draw_paths, draw_scenario, new_axes

        fig, ax = new_axes(self.scenario, size=4.0)
        draw_scenario(ax, self.scenario, starts=False)
        draw_paths(ax, [np.array(self._trail)])
        fig.canvas.draw()
        rgb = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
        import matplotlib.pyplot as plt

        plt.close(fig)
        return rgb

    def step(self, action):
        res = self.dynamics.step(self._pos[None, :], np.asarray(action, dtype=np.float64)[None, :])
        self._pos = res.next_state[0]
        self._steps += 1
        self._trail.append(self._pos.copy())
        terminated = bool(res.terminal[0])
        truncated = not terminated and self._steps >= self.max_steps
        outcome = Outcome.MAX_STEPS if truncated else Outcome(int(res.outcome[0]))
        info = {
            "discount": float(res.discount[0]),
            "outcome": outcome.label,
            "length": float(res.length[0]),
        }
        return self._obs(), float(res.reward[0]), terminated, truncated, info
