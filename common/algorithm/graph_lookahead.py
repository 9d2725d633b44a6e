"""The graph's value anywhere in free space: one straight step into the graph, then its best path.

``V_G(s) = max over the k graph vertices v nearest to s (‖v − s‖ ≤ Δs_max) of
r(s → v) + (1 − terminal)·γ(s → v)·V(v)``, with the step rewarded and discounted by the real
environment step and ``V(v)`` the graph's own Bellman values (``common.algorithm.graph_values``).
Beyond the paper: it gives the decentralized stage critic targets for the UAVs' own transitions,
``r + (1 − terminal)·γ·V_G(s')``, that never bootstrap from the critic itself. (Bootstrapped
targets of steps of length → 0 carry the critic's own over-estimate back with discount → 1, and
the step length collapses to Δs_min.)

Everything comes from the common buffer and its graph guidance as a UAV node receives them: the
vertices are the distinct start states of the graph transitions and ``V(v)`` the largest graph
target of a transition leaving ``v``; transitions that enter the goal add their end points as
terminal candidates.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from common.config import EnvConfig
from common.sim.env import Dynamics, world_states
from common.sim.scenario import Scenario
from common.types import Guidance, Outcome, Transitions


class GraphLookahead:
    """``V_G(s)`` for batches of world states (NaN where no step into the graph stays free)."""

    def __init__(
        self,
        scenario: Scenario,
        env: EnvConfig,
        common: Transitions,
        guidance: Guidance,
        neighbours: int = 16,
    ) -> None:
        self.dynamics = Dynamics(scenario, env)
        self.neighbours = neighbours
        ok = np.isfinite(guidance.target)
        verts, inverse = np.unique(common.obs[ok], axis=0, return_inverse=True)
        value = np.full(len(verts), -np.inf)
        np.maximum.at(value, inverse.ravel(), guidance.target[ok].astype(np.float64))
        goal_ends = common.next_obs[
            common.terminal
            & scenario.in_goal(world_states(scenario, common.next_obs), scenario.stored_tol)
        ]
        goal_ends = np.unique(goal_ends, axis=0)
        self.points = world_states(scenario, np.concatenate([verts, goal_ends]))
        self.values = np.concatenate([value, np.zeros(len(goal_ends))])
        self.tree = cKDTree(self.points)

    def __call__(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``V_G`` of world states (N, d) → (N,), and the best step's action (N, d+1) (NaN rows
        where no step into the graph stays in free space)."""
        states = np.asarray(states, np.float64)
        n, dim = states.shape
        value = np.full(n, np.nan)
        action = np.full((n, dim + 1), np.nan, np.float32)
        if n == 0 or len(self.points) == 0:
            return value, action
        k = min(self.neighbours, len(self.points))
        cfg = self.dynamics.config
        dist, idx = self.tree.query(states, k=k, distance_upper_bound=cfg.step_max)
        dist, idx = dist.reshape(n, k), idx.reshape(n, k)
        row, col = np.nonzero(np.isfinite(dist) & (dist > 0))
        if len(row) == 0:
            return value, action
        cand = idx[row, col]
        d = dist[row, col]
        dirs = (self.points[cand] - states[row]) / d[:, None]
        lengths = np.clip(d, cfg.step_min, cfg.step_max)
        res = self.dynamics.move(states[row], dirs, lengths)
        q = res.reward + np.where(res.terminal, 0.0, res.discount * self.values[cand])
        free = (res.outcome == Outcome.MOVED) | (res.outcome == Outcome.GOAL)
        q = np.where(free, q, -np.inf)
        order = np.lexsort((-q, row))  # by state, best candidate first
        first = order[np.r_[True, row[order][1:] != row[order][:-1]]]
        ok = np.isfinite(q[first])
        best, at = first[ok], row[first[ok]]
        value[at] = q[best]
        action[at] = self.dynamics.encode(dirs[best], lengths[best])
        return value, action
