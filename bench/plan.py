"""Plans per second of a trained swarm for 1, 100 and 10,000 random free starts: locally
(``Swarm.plan``, the default policy and the nearest UAV's) and over Zenoh on loopback (a plan
query to a ``PlanService`` in this process, through a router session and a client session),
each the best of ``--repeat`` calls.

    python bench/plan.py RUN [--sizes 1 100 10000] [--repeat 3]
"""

from __future__ import annotations

import argparse
import time

from common.cli.options import set_threads
from common.plan_service import PlanService, ask_plan
from common.unseen import random_free_starts
from common.wire.keys import Keys
from common.wire.transport import ZenohOptions, open_session
from rvsdrl import Swarm
from rvsdrl.launch import free_port


def best_of(repeat: int, call) -> tuple[float, list]:
    best, got = float("inf"), []
    for _ in range(repeat):
        t0 = time.perf_counter()
        got = call()
        best = min(best, time.perf_counter() - t0)
    return best, got


def show(where: str, policy: str, n: int, seconds: float, paths: list) -> None:
    reached = sum(p.outcome == "goal" for p in paths) / n
    print(f"  {where:6s} {policy:8s} {n:6d} starts: {seconds * 1e3:9.1f} ms,"
          f" {n / seconds:9.0f} starts/s, completeness {reached:.3f}")  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", help="a run folder (rvsdrl train, launch or an experiment's run)")
    ap.add_argument("--sizes", type=int, nargs="+", default=[1, 100, 10_000])
    ap.add_argument("--repeat", type=int, default=3, help="best of this many calls")
    ap.add_argument("--threads", type=int, default=1, help="CPU threads (torch, numba)")
    args = ap.parse_args()
    set_threads(args.threads)  # two torch threads beside a busy core: ~15x slower plans here
    swarm = Swarm.load(args.run)
    print(f"{args.run}: {swarm.uavs.k} UAVs, {swarm.scenario.dim}-D")
    starts = {n: random_free_starts(swarm.scenario, n, seed=n) for n in args.sizes}
    for policy in ("best", "nearest"):
        for n in args.sizes:

            def local(pts=starts[n], policy=policy):
                return swarm.plan(pts, policy)

            show("local", policy, n, *best_of(args.repeat, local))
    keys, endpoint = Keys.of_run("bench"), f"tcp/127.0.0.1:{free_port()}"
    with (
        open_session(ZenohOptions(mode="router", listen=[endpoint])) as served,
        open_session(ZenohOptions(mode="client", connect=[endpoint])) as client,
    ):
        service = PlanService(served, keys.plan, keys.prefix, "server")
        service.use(swarm)
        for policy in ("best", "nearest"):
            for n in args.sizes:

                def call(pts=starts[n], policy=policy):
                    return ask_plan(client, keys.plan, keys.prefix, pts, policy)

                call()  # the first query also waits for the queryable's declaration
                show("zenoh", policy, n, *best_of(args.repeat, call))
        service.close()


if __name__ == "__main__":
    main()
