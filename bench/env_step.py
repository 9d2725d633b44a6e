"""Batched environment throughput: UAV-steps/s for N UAVs on the default 2-D map, reward included.

Baseline, in the same command: a plain per-UAV Python loop over the same maths (the same kernel
functions, run by the interpreter: NUMBA_DISABLE_JIT=1 in a child process). Both run pinned to
one core. Prints both rates and their ratio.

    python bench/env_step.py [--uavs 100] [--seconds 3]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np


def pin_one_core() -> None:
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})


def measure(mode: str, n: int, seconds: float) -> float:
    """UAV-steps per second; UAVs that finish are put back on their start."""
    from common.config import EnvConfig
    from common.sim.default_scenarios import default_2d
    from common.sim.env import Dynamics

    sc = default_2d(n)
    dyn = Dynamics(sc, EnvConfig())
    rng = np.random.default_rng(0)
    pos = sc.start_points.copy()
    actions = rng.uniform(-1, 1, size=(4096, n, sc.dim + 1))
    dyn.step(pos, actions[0])  # compile / warm up
    steps, i, t0 = 0, 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        if mode == "batched":
            res = dyn.step(pos, actions[i % 4096])
            nxt, terminal = res.next_state, res.terminal
        else:
            nxt, terminal = loop_step(dyn, pos, actions[i % 4096])
        pos = np.where(terminal[:, None], sc.start_points, nxt)
        steps += n
        i += 1
    return steps / (time.perf_counter() - t0)


def loop_step(dyn, pos: np.ndarray, actions: np.ndarray):
    """One UAV at a time: decode, sweep, reward and discount, as scalar Python."""
    from common.sim import kernels as k

    sc, rm, cfg = dyn.scenario, dyn.reward, dyn.config
    nxt = np.empty_like(pos)
    terminal = np.zeros(len(pos), dtype=bool)
    for j in range(len(pos)):
        dirs, lengths = k.decode_actions(actions[j : j + 1], cfg.step_min, cfg.step_max, False, 0.0)
        d, length = dirs[0], lengths[0]
        cut, out = k.sweep(
            pos[j],
            d,
            length,
            sc.obstacle_centers,
            sc.obstacle_radii,
            sc.goal_center,
            sc.goal.radius,
            sc.low,
            sc.high,
        )
        k.step_reward(
            pos[j],
            d,
            cut,
            out,
            sc.goal_center,
            rm.rho_scale,
            rm.decay,
            cfg.c_goal,
            cfg.c_obs,
            False,
        )
        _ = np.exp(-rm.decay * cut)
        nxt[j] = pos[j] + cut * d
        terminal[j] = out != k.MOVED
    return nxt, terminal


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--uavs", type=int, default=100)
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--child", choices=["loop"], help=argparse.SUPPRESS)
    args = ap.parse_args()
    pin_one_core()
    if args.child:
        print(json.dumps({"rate": measure("loop", args.uavs, args.seconds)}))
        return
    batched = measure("batched", args.uavs, args.seconds)
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    out = subprocess.run(
        [
            sys.executable,
            __file__,
            "--child",
            "loop",
            "--uavs",
            str(args.uavs),
            "--seconds",
            str(args.seconds),
        ],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    loop = json.loads(out.stdout.strip().splitlines()[-1])["rate"]
    print(f"N = {args.uavs} UAVs, default 2-D map, path-integral reward, one core")
    print(f"batched (numba kernel):  {batched:12,.0f} UAV-steps/s   (target ≥ 500,000)")
    print(f"per-UAV Python loop:     {loop:12,.0f} UAV-steps/s")
    print(f"ratio:                   {batched / loop:12.1f} ×          (target ≥ 30 ×)")


if __name__ == "__main__":
    main()
