"""Learning check of the common stage (issue 3): what the RRG stage gives an agent.

(a) the common agent's greedy completeness right after the common stage, with a diagnosis:
    the critic's value at the starts against the graph's own values (a Bellman backup over the
    graph's transitions), and the step lengths the actor chooses;
(b) then ``--minutes`` of online training of one agent flying all starts (batches from the
    common buffer plus its own transitions, by eq. 10), against the same online training
    from random weights with no RRG stage.

    python bench/learning.py [--iterations 20000] [--minutes 5] [--set section.key=value ...]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from common.algorithm.algorithm1 import decentralized_episode, run_common_stage
from common.algorithm.decentralized import DecentralizedStage
from common.algorithm.graph_values import graph_backup
from common.config import RunConfig
from common.config_files import build_config
from common.learning.agent import EnsembleDDPG
from common.sim.default_scenarios import default_2d
from common.sim.env import normalize_states
from common.sim.evaluation import fly


def graph_values(stage) -> np.ndarray:
    """The graph's own vertex values (Bellman backup over its transitions)."""
    t = stage.replay.store.view()
    n = len(stage.guide.edge_src)
    return graph_backup(
        stage.guide.edge_src,
        stage.guide.edge_dst,
        t.reward[:n],
        t.discount[:n],
        t.terminal[:n],
        stage.rrg.n,
    )


def evaluate(agent, sc, cfg) -> tuple[float, float]:
    roll = fly(sc, cfg.env, agent, sc.start_points[None])
    return roll.completeness, float(roll.step_lengths.mean())


def length_ratio(agent, sc, cfg) -> float | None:
    """Mean over goal-reaching starts of greedy path length / exact shortest path (2-D discs)."""
    from common.types import Outcome
    from rvsdrl.reference import exact_shortest_2d

    roll = fly(sc, cfg.env, agent, sc.start_points[None])
    ratios = []
    for j in np.flatnonzero(roll.outcome == Outcome.GOAL):
        ref = exact_shortest_2d(sc, sc.start_points[j])
        if ref is not None:
            ratios.append(roll.lengths[j] / ref.length)
    return float(np.mean(ratios)) if ratios else None


def online(sc, cfg: RunConfig, agent, common, minutes: float, seed: int, guidance=None) -> dict:
    stage = DecentralizedStage(
        sc, cfg, agent, sc.start_points[None], common=common, seed=seed, guidance=guidance
    )
    t0, best, history = time.perf_counter(), 0.0, []
    while time.perf_counter() - t0 < 60 * minutes:
        decentralized_episode(stage)
        if stage.episodes % 20 == 0:
            c, _ = evaluate(stage.agent, sc, cfg)
            best = max(best, c)
            history.append((round(time.perf_counter() - t0), c))
    final, step = evaluate(stage.agent, sc, cfg)
    return {
        "final": final,
        "best": best,
        "length_over_optimum": length_ratio(stage.agent, sc, cfg),
        "episodes": stage.episodes,
        "updates": stage.updates,
        "env_steps": stage.env_steps,
        "mean_step": step,
        "history": history,
    }


def scratch_run(sc, cfg: RunConfig, minutes: float, report: dict) -> None:
    """The same online training from random weights, with no RRG stage."""
    scratch = EnsembleDDPG(
        1, sc.dim, sc.dim + 1, cfg.agent, seed=cfg.seed + 7, terms=cfg.swarm_terms()
    )
    report["online_from_scratch"] = online(sc, cfg, scratch, None, minutes, 2)
    print(json.dumps({"online_from_scratch": report["online_from_scratch"]}, indent=1), flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=20_000)
    ap.add_argument("--minutes", type=float, default=5.0)
    ap.add_argument("--set", action="append", default=[], help="RunConfig override (repeatable).")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--skip-scratch", action="store_true", help="Skip the no-RRG baseline.")
    ap.add_argument("--only-scratch", action="store_true", help="Only the no-RRG baseline.")
    args = ap.parse_args()
    cfg = build_config(RunConfig, overrides=[f"common.iterations={args.iterations}", *args.set])
    sc = default_2d()
    out = args.out or Path(tempfile.mkdtemp(prefix="rvsdrl-learning-"))
    out.mkdir(parents=True, exist_ok=True)
    report: dict = {}
    if args.only_scratch:
        scratch_run(sc, cfg, args.minutes, report)
        (out / "learning.json").write_text(json.dumps(report, indent=1))
        return
    t0 = time.perf_counter()
    stage = run_common_stage(sc, cfg, out, fresh=True)
    common_s = time.perf_counter() - t0
    comp, step = evaluate(stage.agent, sc, cfg)
    v_graph = graph_values(stage)
    near = [stage.rrg.nearest(p) for p in sc.start_points]
    obs = normalize_states(sc, sc.start_points).astype(np.float32)[None]
    v_critic = stage.agent.value(obs)[0]
    report |= {
        "common": {
            "iterations": stage.iteration,
            "vertices": stage.rrg.n,
            "transitions": int(stage.replay.store.size),
            "updates": stage.updates,
            "collision_share": stage.collisions / max(stage.replay.store.size, 1),
            "wall_s": round(common_s, 1),
            "greedy_completeness": comp,
            "length_over_optimum": length_ratio(stage.agent, sc, cfg),
            "mean_step_chosen": step,
            "critic_value_at_starts": float(v_critic.mean()),
            "graph_value_at_starts": float(v_graph[near].mean()),
        },
    }
    print(json.dumps(report, indent=1), flush=True)
    guidance = stage.guide.rows() if cfg.guidance.swarm else None
    uav = stage.agent.replicate(1, seed=cfg.seed, terms=cfg.swarm_terms())  # Agent_j ← Agent_com
    report["online_after_rrg"] = online(sc, cfg, uav, stage.replay.store, args.minutes, 1, guidance)
    print(json.dumps({"online_after_rrg": report["online_after_rrg"]}, indent=1), flush=True)
    if not args.skip_scratch:
        scratch = EnsembleDDPG(
            1, sc.dim, sc.dim + 1, cfg.agent, seed=cfg.seed + 7, terms=cfg.swarm_terms()
        )
        report["online_from_scratch"] = online(sc, cfg, scratch, None, args.minutes, 2)
        print(
            json.dumps({"online_from_scratch": report["online_from_scratch"]}, indent=1), flush=True
        )
    (out / "learning.json").write_text(json.dumps(report, indent=1))
    print(f"wrote {out / 'learning.json'}")


if __name__ == "__main__":
    main()
