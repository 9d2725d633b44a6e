"""Reward and discount of the SCMDP (eq. 12–16), read as in DESIGN.md §2.

Two deliberate deviations from the paper's eq. 13, both required for the SCMDP property:

* the density integrates the moving point ``s`` along the step: ``ρ(s) = −C_ρ‖s − g‖/D_ref``
  (the paper writes ``s_k``, the step's start, inside the norm: with it the integral would not
  be path-consistent);
* it is normalised by a scenario constant ``D_ref`` (default the arena diagonal) instead of the
  episode start's distance ``‖s_0 − g‖``, so that the reward is Markov in ``s`` and RRG
  transitions, which have no episode start, get the same reward as rollouts.

The region reward of eq. 14 is an impulse where the path first enters the region (``+C_goal``
for the goal, ``−C_obs`` for an obstacle or leaving the box), discounted like the density at
that point; eq. 19 then holds exactly: the return of a path is the discounted line integral of
ρ along it plus the discounted impulse, whatever the step sizes.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from common.config import DiscountMode, EnvConfig, RewardMode
from common.scenario import Scenario
from common.types import Outcome


class RewardModel:
    """Reward and discount constants of one scenario and config (DESIGN.md §2)."""

    def __init__(self, scenario: Scenario, config: EnvConfig) -> None:
        self.scenario = scenario
        self.config = config
        self.d_ref = config.d_ref if config.d_ref is not None else scenario.diagonal
        self.rho_scale = config.c_rho / self.d_ref
        self.decay = -math.log(config.gamma0) / config.kappa  # λ: γ0^(u/κ) = exp(−λu)
        self.pointwise = config.reward_mode is RewardMode.POINTWISE
        self.fixed_discount = config.discount_mode is DiscountMode.FIXED

    def density(self, points: np.ndarray) -> np.ndarray:
        """ρ(s) of eq. 13 (DESIGN.md reading) without the region part; points (..., d)."""
        return -self.rho_scale * np.linalg.norm(points - self.scenario.goal_center, axis=-1)

    def discount(self, lengths: np.ndarray) -> np.ndarray:
        """γ_k of steps: γ0^(L/κ) (eq. 15) with the travelled length, or the fixed γ."""
        if self.fixed_discount:
            return np.full(np.shape(lengths), self.config.gamma_fixed)
        return np.exp(-self.decay * np.asarray(lengths))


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
    from common.env import Dynamics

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
