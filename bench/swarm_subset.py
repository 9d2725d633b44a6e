"""The decentralized stage for a subset of the swarm's UAVs, from a finished common stage.

Agents of the ensemble are independent, so every ``--every``-th UAV trained alone learns as it
would in the full swarm, in a fraction of the time: a quick probe of decentralized-stage
settings. Greedy completeness of the subset is printed every ``--eval-every`` episodes.

    python bench/swarm_subset.py RUN [--every 10] [--set decentralized.episodes=300 ...]

RUN is a ``rvsdrl train`` folder whose ``common/`` stage is complete (its config is used,
``--set`` overrides the decentralized-stage and agent fields for this probe).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from common.algorithm.algorithm1 import decentralized_episode, run_common_stage
from common.algorithm.decentralized import DecentralizedStage
from common.config import RunConfig
from common.config_files import build_config
from common.sim.default_scenarios import load_scenario
from common.sim.env import normalize_states
from common.sim.evaluation import fly


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", type=Path)
    ap.add_argument("--every", type=int, default=10, help="Train UAVs 0, every, 2·every, …")
    ap.add_argument("--eval-every", type=int, default=50)
    ap.add_argument("--set", dest="sets", action="append", default=[])
    args = ap.parse_args()
    base = json.loads((args.run / "config.json").read_text())
    config = build_config(RunConfig, overrides=args.sets, base=base)
    scenario = load_scenario(args.run / "scenario.json")
    common_cfg = RunConfig.model_validate(base)  # the common stage exactly as it was run
    common = run_common_stage(scenario, common_cfg, args.run / "common")
    ids = np.arange(0, len(scenario.starts), args.every)
    guidance = common.guide.rows() if config.guidance.swarm else None
    swarm = common.agent.replicate(len(ids), seed=config.seed, terms=config.swarm_terms())
    starts = scenario.start_points[ids, None, :]
    stage = DecentralizedStage(
        scenario,
        config,
        swarm,
        starts,
        common=common.replay.store,
        seed=config.seed + 1,
        guidance=guidance,
    )
    print(f"{len(ids)} UAVs {ids.tolist()}, overrides {args.sets}")
    t0 = time.perf_counter()

    def report() -> None:
        roll = fly(scenario, config.env, swarm, starts)
        v = swarm.value(normalize_states(scenario, starts).astype(np.float32)).mean()
        print(
            f"episode {stage.episodes:4d}  {time.perf_counter() - t0:7.1f} s  greedy "
            f"{roll.completeness:.2f}  outcomes {np.bincount(roll.outcome, minlength=5).tolist()}"
            f"  mean step {roll.step_lengths.mean():.3f}  V(start) {v:.1f}",
            flush=True,
        )

    report()
    while stage.episodes < config.decentralized.episodes:
        m = decentralized_episode(stage)
        if stage.episodes % args.eval_every == 0:
            print(f"   exploring completeness {m['swarm_completeness']:.2f}", end="")
            report()


if __name__ == "__main__":
    main()
