"""Plans from 1,000 random free starts that were not training starts, per trained run: the
default policy's completeness beside the nearest UAV's (and the training starts' own greedy
figure from eval.json), the mean length of the reaching paths and, on 2-D disc maps, its ratio
to the exact shortest from the same starts. A uniform free start can be walled off from the goal
by overlapping obstacles (no path exists): the share connected to the goal (``GoalReach``) is
printed, and each completeness is given over all starts and over the connected ones. Every path is re-scored by ``path_return`` (the
re-scored return must equal the one paid while it was flown).

    python bench/plan_random.py RUN [RUN ...] [--starts 1000] [--seed 0] [--out FILE.json]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from common.cli.options import set_threads
from common.sim.eval_file import read_eval_file
from common.sim.map_families import GoalReach
from common.sim.path_score import path_return
from common.unseen import random_free_starts
from rvsdrl import Swarm
from rvsdrl.reference import exact_shortest_2d

POLICIES = ("best", "nearest")


def measure(run: Path, n: int, seed: int, exact_upto: int) -> dict:
    swarm = Swarm.load(run)
    starts = random_free_starts(swarm.scenario, n, seed)
    connected = GoalReach(swarm.scenario)(starts)
    exact = None
    if swarm.scenario.dim == 2 and len(swarm.scenario.obstacles) <= exact_upto:
        exact = [
            (r.length if (r := exact_shortest_2d(swarm.scenario, s)) else None) for s in starts
        ]
    row = {"run": str(run), "map": swarm.scenario.name, "uavs": swarm.uavs.k, "starts": n,
           "training_starts_completeness": read_eval_file(run / "eval.json").summary.completeness,
           "connected": float(connected.mean())}  # fmt: skip
    for policy in POLICIES:
        t0 = time.perf_counter()
        paths = swarm.plan(starts, policy)
        took = time.perf_counter() - t0
        for p in paths:  # every path re-scored
            scored = path_return(np.array(p.path), swarm.scenario, swarm.config.env)
            assert abs(scored.ret - p.ret) <= 1e-9 * max(1.0, abs(p.ret)), (run, p.start)
            assert abs(p.ret - p.flown_return) <= 1e-6 * max(1.0, abs(p.ret)), (run, p.start)
        reached = [i for i, p in enumerate(paths) if p.outcome == "goal"]
        ratios = [paths[i].length / exact[i] for i in reached if exact and exact[i]]
        row[policy] = {
            "completeness": len(reached) / n,
            "completeness_connected": float(np.mean([paths[i].outcome == "goal"
                                                     for i in np.flatnonzero(connected)])),
            "mean_length_reaching": float(np.mean([paths[i].length for i in reached])) if reached else None,
            "length_over_exact": float(np.mean(ratios)) if ratios else None,
            "seconds": round(took, 2),
            "by_uav_join_graph": [sum(p.policy.startswith(k) for p in paths)
                                  for k in ("uav:", "join:", "graph")],
        }  # fmt: skip
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--starts", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path)
    ap.add_argument("--exact-upto", type=int, default=20,
                    help="exact shortest lengths only on maps of at most this many obstacles"
                    " (its tangent graph takes about a second a start with 40 discs)")  # fmt: skip
    ap.add_argument("--threads", type=int, default=1, help="CPU threads (torch, numba)")
    args = ap.parse_args()
    set_threads(args.threads)  # two torch threads beside a busy core: ~15x slower plans here
    rows = [measure(run, args.starts, args.seed, args.exact_upto) for run in args.runs]
    print(
        "| map | UAVs | training starts (greedy) | connected to the goal"
        " | random starts: default (best:4 …), all / connected | nearest UAV, all / connected"
        " | length / exact, default | default: flown / joined a UAV path / joined the graph"
        " | seconds for 1,000, default / nearest |"
    )
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        b, n = r["best"], r["nearest"]
        ratio = f"{b['length_over_exact']:.3f}" if b["length_over_exact"] else "—"
        print(f"| {r['map']} | {r['uavs']} | {r['training_starts_completeness']:.3f} |"
              f" {r['connected']:.3f} | {b['completeness']:.3f} / **{b['completeness_connected']:.3f}** |"
              f" {n['completeness']:.3f} / {n['completeness_connected']:.3f} | {ratio} |"
              f" {' / '.join(map(str, b['by_uav_join_graph']))} |"
              f" {b['seconds']:.1f} / {n['seconds']:.1f} |")  # fmt: skip
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
