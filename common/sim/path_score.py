"""The score of any polyline under the SCMDP (eq. 16): return, outcome and the path cut at its
first event, through the environment's own batched step (``common.sim.env.Dynamics``)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from common.config import EnvConfig
from common.sim.env import Dynamics
from common.sim.scenario import Scenario
from common.types import Outcome


class PathScore(NamedTuple):
    """The score of a polyline under the SCMDP (eq. 16)."""

    ret: float  # discounted return R_0 (eq. 16)
    reward_sum: float  # undiscounted sum of step rewards
    outcome: Outcome  # goal / collision / out_of_bounds, or MOVED if the path ends in free space
    path: np.ndarray  # (K'+1, d) the cut path: visited points up to the first event
    length: float  # total travelled length of the cut path
    steps: int  # number of steps taken (up to and including the terminal one)


def path_return(points: np.ndarray, scenario: Scenario, config: EnvConfig) -> PathScore:
    """Score a polyline ``points`` (K+1, d) from any planner: eq. 16 return, outcome, cut path.

    Each segment is one step (no step-range clipping: this scores geometry); zero-length
    segments are skipped. The segments go through the environment's own batched step, and the
    path ends at the first entry into the goal or an obstacle, or exit from the box.
    """
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != scenario.dim or len(pts) < 1:
        raise ValueError(f"points must have shape (K+1, {scenario.dim}), got {pts.shape}")
    if not np.isfinite(pts).all():
        raise ValueError("points must be finite")
    first = pts[:1]
    if (
        not scenario.in_bounds(first)[0]
        or scenario.in_obstacle(first)[0]
        or scenario.in_goal(first)[0]
    ):
        raise ValueError(f"points[0] = {pts[0].tolist()} must lie in free space outside the goal")
    seg = np.diff(pts, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    keep = seg_len > 0
    starts, seg, seg_len = pts[:-1][keep], seg[keep], seg_len[keep]
    if len(seg_len) == 0:
        return PathScore(0.0, 0.0, Outcome.MOVED, first.copy(), 0.0, 0)
    res = Dynamics(scenario, config).move(starts, seg / seg_len[:, None], seg_len)
    n = int(np.argmax(res.terminal)) + 1 if res.terminal.any() else len(seg_len)
    rewards = res.reward[:n]
    weights = np.concatenate([[1.0], np.cumprod(res.discount[: n - 1])])
    path = np.vstack([starts[:n], res.next_state[n - 1 : n]])
    return PathScore(
        ret=float(weights @ rewards),
        reward_sum=float(rewards.sum()),
        outcome=Outcome(int(res.outcome[n - 1])),
        path=path,
        length=float(res.length[:n].sum()),
        steps=n,
    )
