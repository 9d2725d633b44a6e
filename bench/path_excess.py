"""Where a trained swarm's greedy paths lose length against its own graph: per run, the mean
length of the UAVs' greedy paths that reach the goal over the graph's own route from the same
start (free edges, Dijkstra, a free straight join: ``Roads``), and the same for each path
straightened where a straight cut is free (``roadmap.straightened``). What straightening removes
is the paths' wiggle; what remains is the route they take.

    python bench/path_excess.py RUN [RUN ...] [--out FILE.json]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from common.algorithm.common_stage import CommonStage
from common.roadmap import Roads, path_length, straightened
from common.run_folder import load_run_config
from common.sim.default_scenarios import load_scenario
from common.sim.eval_file import read_eval_file


def excess(run: Path) -> dict:
    """The run's flown and straightened greedy paths over its graph's routes."""
    sc, cfg = load_scenario(run / "scenario.json"), load_run_config(run)
    stage = CommonStage(sc, cfg)
    if not stage.restore(run / "common"):
        raise SystemExit(f"{run}: no common-stage checkpoint")
    roads = Roads.of_graph(stage.rrg.vertices, *stage.rrg.edges, sc, cfg.env)
    if roads is None:
        raise SystemExit(f"{run}: its graph reaches no goal vertex")
    routes = roads.lengths(sc, cfg.env, sc.start_points)
    flown, straight = [], []
    for u in read_eval_file(run / "eval.json").uavs:
        if u.outcome != "goal" or not np.isfinite(routes[u.id]):
            continue
        path = np.array(u.path)
        flown.append(path_length(path) / routes[u.id])
        straight.append(path_length(straightened(path, sc, cfg.env)) / routes[u.id])
    f, s = np.array(flown), np.array(straight)
    return {
        "run": str(run),
        "scenario": sc.name,
        "uavs": len(f),
        "flown_over_graph": float(f.mean()),
        "straightened_over_graph": float(s.mean()),
        "flown_over_graph_p90": float(np.percentile(f, 90)),
        "straightened_over_graph_p90": float(np.percentile(s, 90)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path, help="Run folders with a common checkpoint.")
    ap.add_argument("--out", type=Path, help="Also write the figures to this JSON file.")
    args = ap.parse_args()
    rows = [excess(r) for r in args.runs]
    print("map                          UAVs  flown/graph (p90)  straightened/graph (p90)")
    for r in rows:
        print(f"{r['scenario']:28s} {r['uavs']:5d}  {r['flown_over_graph']:.3f} "
              f"({r['flown_over_graph_p90']:.3f})      {r['straightened_over_graph']:.3f} "
              f"({r['straightened_over_graph_p90']:.3f})")  # fmt: skip
    if args.out:
        args.out.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
