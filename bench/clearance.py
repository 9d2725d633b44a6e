"""How much of a 2-D swarm's extra length is the clearance it keeps from the obstacles: per run,
the closest approach of each greedy path that reaches the goal to any obstacle, and the mean
flown length over the exact shortest path that keeps a clearance c from every obstacle (the
discs grown by c, ``reference.exact_shortest_2d``), for several c. The exact shortest path
(c = 0) touches the discs it bends round; a policy whose collisions end its episode keeps off
them, and each half turn round a wall's end at clearance c costs about π·c.

    python bench/clearance.py RUN [RUN ...] [--clearances 0 0.05 0.1 0.2] [--out FILE.json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from common.roadmap import path_length
from common.sim.default_scenarios import load_scenario
from common.sim.eval_file import read_eval_file
from common.sim.scenario import Ball, Scenario
from rvsdrl.reference import exact_shortest_2d


def grown(sc: Scenario, c: float) -> Scenario:
    """The same map with every disc's radius grown by ``c`` (not validated: starts may lie in
    a grown disc; those have no path)."""
    balls = [Ball(center=o.center, radius=o.radius + c) for o in sc.obstacles]
    return Scenario.model_construct(dim=sc.dim, bounds=sc.bounds, obstacles=balls, goal=sc.goal,
                                    starts=sc.starts, name=sc.name)  # fmt: skip


def closest_approach(path: np.ndarray, sc: Scenario) -> float:
    """The smallest distance of the path's points to an obstacle's surface."""
    if not sc.obstacles:
        return float("inf")
    d = np.linalg.norm(path[:, None, :] - sc.obstacle_centers[None], axis=-1) - sc.obstacle_radii
    return float(d.min())


def clearance(run: Path, cs: list[float]) -> dict:
    """The run's reaching greedy paths against the shortest paths that keep each clearance."""
    sc = load_scenario(run / "scenario.json")
    if sc.dim != 2:
        raise SystemExit(f"{run}: the exact shortest path is for 2-D disc maps only")
    paths = {u.id: np.array(u.path) for u in read_eval_file(run / "eval.json").uavs
             if u.outcome == "goal"}  # fmt: skip
    approach = [closest_approach(p, sc) for p in paths.values()]
    row: dict = {"run": str(run), "scenario": sc.name, "uavs": len(paths),
                 "closest_approach_median": float(np.median(approach)),
                 "closest_approach_p10": float(np.percentile(approach, 10)), "ratio": {}}  # fmt: skip
    for c in cs:
        g = grown(sc, c)
        ratios = []
        for i, p in paths.items():
            ref = exact_shortest_2d(g, sc.start_points[i])
            if ref is not None and ref.length > 0:
                ratios.append(path_length(p) / ref.length)
        row["ratio"][str(c)] = {"mean": float(np.mean(ratios)) if ratios else None,
                                "median": float(np.median(ratios)) if ratios else None,
                                "starts": len(ratios)}  # fmt: skip
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path, help="Run folders with eval.json (2-D maps).")
    ap.add_argument("--clearances", nargs="+", type=float, default=[0.0, 0.05, 0.1, 0.2],
                    help="Clearances c to grow the discs by.")  # fmt: skip
    ap.add_argument("--out", type=Path, help="Also write the figures to this JSON file.")
    args = ap.parse_args()
    rows = [clearance(r, args.clearances) for r in args.runs]
    head = "  ".join(f"c={c:<5g}" for c in args.clearances)
    print(f"{'map':<30} UAVs  closest approach (median, p10)  flown / shortest keeping c: {head}")
    for r in rows:
        cells = "  ".join(
            "   —   " if (m := r["ratio"][str(c)]["mean"]) is None else f"{m:7.3f}"
            for c in args.clearances
        )
        print(f"{r['scenario']:<30} {r['uavs']:4d}  {r['closest_approach_median']:.3f}, "
              f"{r['closest_approach_p10']:.3f}{'':19}{cells}")  # fmt: skip
    if args.out:
        args.out.write_text(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
