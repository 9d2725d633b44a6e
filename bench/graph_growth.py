"""How the common stage's graph converges while it grows: for trained runs, the graph's own
shortest routes from the training starts (free edges only, a free straight join from the start,
as ``Roads``) in the graph of its first n vertices, for growing n. The RRG adds one vertex per
iteration and never removes one, so the first n vertices and the edges between them are the graph
after n iterations. Printed per run and n: the share of starts with a route, and the mean route
length over the final graph's (over the starts both reach). Tells whether ``common.iterations``
is longer than a map needs (routes final long before the end) or shorter (still shrinking).

    python bench/graph_growth.py RUN [RUN ...] [--points 10] [--out FILE.json]
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from common.algorithm.common_stage import CommonStage
from common.roadmap import Roads
from common.run_folder import load_run_config
from common.sim.default_scenarios import load_scenario


def growth(run: Path, points: int) -> dict:
    """The route figures of ``run`` after each of ``points`` graph sizes up to the final one."""
    sc, cfg = load_scenario(run / "scenario.json"), load_run_config(run)
    stage = CommonStage(sc, cfg)
    if not stage.restore(run / "common"):
        raise SystemExit(f"{run}: no common-stage checkpoint")
    verts = stage.rrg.vertices
    src, dst = stage.rrg.edges
    n_all = len(verts)
    sizes = np.unique(np.linspace(n_all / points, n_all, points).astype(int))
    lengths = []
    for n in sizes:
        keep = (src < n) & (dst < n)
        roads = Roads.of_graph(verts[:n], src[keep], dst[keep], sc, cfg.env)
        none = np.full(len(sc.start_points), np.nan)
        lengths.append(none if roads is None else roads.lengths(sc, cfg.env, sc.start_points))
    final = lengths[-1]
    rows = []
    for n, got in zip(sizes, lengths, strict=True):
        both = np.isfinite(got) & np.isfinite(final)
        ratio = float(np.mean(got[both] / final[both])) if both.any() else None
        rows.append({"vertices": int(n), "reach": float(np.isfinite(got).mean()), "ratio": ratio})
    return {"run": str(run), "scenario": sc.name, "rows": rows}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path, help="Run folders with a common checkpoint.")
    ap.add_argument("--points", type=int, default=10, help="Graph sizes per run.")
    ap.add_argument("--out", type=Path, help="Also write the figures to this JSON file.")
    args = ap.parse_args()
    out = []
    for run in args.runs:
        t0 = time.perf_counter()
        g = growth(run, args.points)
        print(f"{g['scenario']}  ({time.perf_counter() - t0:.1f} s)")
        print("  vertices  starts with a route  route / final route")
        for r in g["rows"]:
            ratio = "—" if r["ratio"] is None else f"{r['ratio']:.4f}"
            print(f"  {r['vertices']:8d}  {r['reach']:19.2f}  {ratio:>19}")
        out.append(g)
    if args.out:
        args.out.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
