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

from common.config import DiscountMode, EnvConfig, RewardMode
from common.sim.scenario import Scenario


class RewardModel:
    """Reward and discount constants of one scenario and config (DESIGN.md §2). The formulas
    themselves are the kernels of ``common.sim.kernels``: ``path_integral`` and ``step_reward``
    (eqs. 12–14, ρ(s) = −rho_scale·‖s − g‖) and ``step_batch`` (eq. 15, γ_k = exp(−decay·L))."""

    def __init__(self, scenario: Scenario, config: EnvConfig) -> None:
        self.scenario = scenario
        self.config = config
        self.d_ref = config.d_ref if config.d_ref is not None else scenario.diagonal
        self.rho_scale = config.c_rho / self.d_ref
        self.decay = -math.log(config.gamma0) / config.kappa  # λ: γ0^(u/κ) = exp(−λu)
        self.pointwise = config.reward_mode is RewardMode.POINTWISE
        self.fixed_discount = config.discount_mode is DiscountMode.FIXED
