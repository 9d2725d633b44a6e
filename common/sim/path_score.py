"""The score of any polyline under the SCMDP (eq. 16): return, outcome and the path cut at its
first event, through the environment's own batched step (``common.sim.env.Dynamics``)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from common.config import EnvConfig
from common.sim.env import Dynamics
from common.sim.scenario import Scenario
from common.types import Outcome

_OUTCOMES = {int(o): o for o in Outcome}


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


def path_returns(paths: list[np.ndarray], scenario: Scenario, config: EnvConfig) -> list[PathScore]:
    """``path_return`` of many polylines through one batched step: the same scores, for the
    planner's thousands of paths at once."""
    pts = [np.asarray(p, dtype=np.float64) for p in paths]
    if not pts:
        return []
    sizes = np.array([len(p) if p.ndim == 2 else 0 for p in pts])
    if (sizes < 1).any() or any(p.shape[1] != scenario.dim for p in pts):
        return [path_return(p, scenario, config) for p in pts]  # names the bad one
    flat = np.concatenate(pts)
    head = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    firsts = flat[head]
    bad = ~scenario.in_bounds(firsts) | scenario.in_obstacle(firsts) | scenario.in_goal(firsts)
    if not np.isfinite(flat).all() or bad.any():
        return [path_return(p, scenario, config) for p in pts]  # names the bad one
    # segments: consecutive points of one path, zero-length ones skipped
    owner_pt = np.repeat(np.arange(len(pts)), sizes)
    inner = np.flatnonzero(owner_pt[1:] == owner_pt[:-1])
    seg = flat[inner + 1] - flat[inner]
    seg_len = np.linalg.norm(seg, axis=1)
    moving = seg_len > 0
    inner, seg, seg_len = inner[moving], seg[moving], seg_len[moving]
    owner = owner_pt[inner]
    count = np.bincount(owner, minlength=len(pts))
    empty = PathScore(0.0, 0.0, Outcome.MOVED, np.empty((0, scenario.dim)), 0.0, 0)
    if not len(seg):
        return [empty._replace(path=p[:1].copy()) for p in pts]
    res = Dynamics(scenario, config).move(flat[inner], seg / seg_len[:, None], seg_len)
    offset = np.concatenate([[0], np.cumsum(count)[:-1]])
    first_end = np.full(len(pts), np.iinfo(np.int64).max)
    ends = np.flatnonzero(res.terminal)
    np.minimum.at(first_end, owner[ends], ends)
    n = np.minimum(first_end - offset, count - 1) + 1  # steps kept (no overflow of int64 max)
    # the discount before each step: the product of its own path's earlier steps' discounts
    log_d = np.log(res.discount)
    before = np.cumsum(log_d) - log_d
    weight = np.exp(before - np.repeat(before[offset.clip(max=len(seg) - 1)], count))
    kept = np.arange(len(seg)) < np.repeat(offset + n, count)

    def total(x: np.ndarray) -> np.ndarray:
        return np.bincount(owner, weights=np.where(kept, x, 0.0), minlength=len(pts))

    ret, rsum, length = total(weight * res.reward), total(res.reward), total(res.length)
    out = []
    for i in range(len(pts)):
        if count[i] == 0:
            out.append(empty._replace(path=pts[i][:1].copy()))
            continue
        a, last = offset[i], offset[i] + n[i] - 1
        path = np.concatenate([flat[inner[a : last + 1]], res.next_state[last : last + 1]])
        out.append(PathScore(float(ret[i]), float(rsum[i]), _OUTCOMES[res.outcome[last]],
                             path, float(length[i]), int(n[i])))  # fmt: skip
    return out
