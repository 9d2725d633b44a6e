"""Peer run (issue 4): Stable-Baselines3 TD3 through the gymnasium wrapper, for a wall-time budget.

One SB3 agent for all starts (``UavEnv`` draws a start per episode), this task's reward (the
SCMDP env config of the run), then evaluated greedily from every start by the project's own
evaluation code (``common.sim.evaluation.fly``), exactly as our agents are.

    pip install -e .[bench]        # stable-baselines3 (not a runtime dependency)
    python bench/peer_sb3.py [--minutes 5] [--scenario default-2d] [--set section.key=value ...]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from common.config import RunConfig
from common.config_files import build_config
from common.sim.default_scenarios import load_scenario
from common.sim.evaluation import fly
from common.sim.gym_env import UavEnv
from common.types import Outcome


class SB3Agent:
    """Adapter: the (K, M, d) → (K, M, d+1) greedy ``act`` that ``fly`` expects."""

    def __init__(self, model) -> None:
        self.model = model

    def act(self, obs: np.ndarray) -> np.ndarray:
        k, m, d = obs.shape
        action, _ = self.model.predict(obs.reshape(k * m, d), deterministic=True)
        return np.asarray(action, np.float32).reshape(k, m, -1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=5.0)
    ap.add_argument("--scenario", default="default-2d")
    ap.add_argument("--set", action="append", default=[], help="RunConfig override (repeatable).")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    try:
        from stable_baselines3 import TD3
        from stable_baselines3.common.callbacks import BaseCallback
        from stable_baselines3.common.noise import NormalActionNoise
    except ImportError:
        raise SystemExit("stable-baselines3 is not installed: pip install -e .[bench]") from None

    sc = load_scenario(args.scenario)
    cfg = build_config(RunConfig, overrides=args.set)
    env = UavEnv(sc, cfg.env)
    d = sc.dim
    noise = NormalActionNoise(np.zeros(d + 1), cfg.agent.noise_std * np.ones(d + 1))
    model = TD3(
        "MlpPolicy",
        env,
        action_noise=noise,
        seed=args.seed,
        verbose=0,
        policy_kwargs={"net_arch": list(cfg.agent.hidden)},
        batch_size=cfg.agent.batch_size,
        learning_rate=cfg.agent.actor_lr,
        tau=cfg.agent.tau,
    )

    class WallClock(BaseCallback):
        def __init__(self, seconds: float) -> None:
            super().__init__()
            self.end = time.perf_counter() + seconds

        def _on_step(self) -> bool:
            return time.perf_counter() < self.end

    t0 = time.perf_counter()
    model.learn(total_timesteps=10**9, callback=WallClock(60 * args.minutes))
    wall = time.perf_counter() - t0
    roll = fly(sc, cfg.env, SB3Agent(model), sc.start_points[None])
    goal = roll.outcome == Outcome.GOAL
    report = {
        "peer": "stable-baselines3 TD3",
        "minutes": args.minutes,
        "wall_s": round(wall, 1),
        "env_steps": int(model.num_timesteps),
        "greedy_completeness": roll.completeness,
        "mean_return": float(roll.returns.mean()),
        "mean_step": float(roll.step_lengths.mean()),
        "outcomes": {
            o.label: int((roll.outcome == o).sum()) for o in Outcome if (roll.outcome == o).any()
        },
        "mean_length_feasible": float(roll.lengths[goal].mean()) if goal.any() else None,
    }
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
