"""Starts a swarm was not trained on: random free starts that reach the goal, flown by the
nearest UAV's policy and by the planner's default (``best``), reported beside the training
starts' greedy completeness (``RUN/unseen.json``).

The starts are uniform in the box, outside obstacles and the goal, and connected to the goal
(``GoalReach``: a start walled off from the goal is not a failure of the swarm). Seeded: the
same run and seed give the same starts.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from common.sim.map_families import GoalReach
from common.sim.scenario import Scenario

UNSEEN_FILE = "unseen.json"
UNSEEN_STARTS = 1000
POLICIES = ("nearest", "best")


def random_free_starts(
    scenario: Scenario, n: int, seed: int, reachable: bool = False
) -> np.ndarray:
    """``n`` uniform starts in the box, outside obstacles and the goal (and, with
    ``reachable``, connected to the goal)."""
    sc, rng, out = scenario, np.random.default_rng(seed), []
    reach = GoalReach(sc) if reachable else None
    while sum(len(x) for x in out) < n:
        pts = rng.uniform(sc.low, sc.high, (4 * n, sc.dim))
        ok = ~sc.in_obstacle(pts) & ~sc.in_goal(pts)
        if reach is not None:
            ok &= reach(pts)
        out.append(pts[ok])
    return np.concatenate(out)[:n]


def evaluate_unseen(swarm, n: int = UNSEEN_STARTS, seed: int = 0) -> dict[str, Any]:
    """Completeness and mean reaching length of each policy of ``POLICIES`` from ``n``
    random reachable starts of the swarm's map."""
    starts = random_free_starts(swarm.scenario, n, seed, reachable=True)
    result: dict[str, Any] = {"starts": n, "seed": seed}
    for policy in POLICIES:
        paths = swarm.plan(starts, policy)
        lengths = [p.length for p in paths if p.outcome == "goal"]
        result[policy] = {
            "completeness": len(lengths) / n,
            "mean_length_reaching": float(np.mean(lengths)) if lengths else None,
        }
    return result


def write_unseen(run: Path, result: dict[str, Any]) -> Path:
    path = run / UNSEEN_FILE
    path.write_text(json.dumps(result, indent=1))
    return path


def read_unseen(run: Path) -> dict[str, Any] | None:
    path = run / UNSEEN_FILE
    return json.loads(path.read_text()) if path.exists() else None


def unseen_line(result: dict[str, Any]) -> str:
    """One line for a summary: the completeness of each policy."""
    return (f"{result['starts']:,} random starts not trained on: nearest UAV "
            f"{result['nearest']['completeness']:.3f}, planner (best) "
            f"{result['best']['completeness']:.3f}")  # fmt: skip
