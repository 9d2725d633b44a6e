"""Plans per second of a trained swarm (``Swarm.plan``) for 1, 100 and 10,000 random free starts,
with the default policy (best of the 4 nearest UAVs' policies, all flown) and the nearest UAV's.

    python bench/plan.py RUN [--sizes 1 100 10000] [--repeat 3]
"""

from __future__ import annotations

import argparse
import time

from rvsdrl import Swarm
from rvsdrl.plan_command import random_free_starts


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", help="a run folder (rvsdrl train, launch or an experiment's run)")
    ap.add_argument("--sizes", type=int, nargs="+", default=[1, 100, 10_000])
    ap.add_argument("--repeat", type=int, default=3, help="best of this many calls")
    args = ap.parse_args()
    swarm = Swarm.load(args.run)
    print(f"{args.run}: {swarm.uavs.k} UAVs, {swarm.scenario.dim}-D")
    for policy in ("best", "nearest"):
        for n in args.sizes:
            starts = random_free_starts(swarm, n, seed=n)
            best = float("inf")
            for _ in range(args.repeat):
                t0 = time.perf_counter()
                paths = swarm.plan(starts, policy)
                best = min(best, time.perf_counter() - t0)
            reached = sum(p.outcome == "goal" for p in paths) / n
            print(
                f"  {policy:8s} {n:6d} starts: {best * 1e3:9.1f} ms, {n / best:9.0f} starts/s,"
                f" completeness {reached:.3f}"
            )


if __name__ == "__main__":
    main()
