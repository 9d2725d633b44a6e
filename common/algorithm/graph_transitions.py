"""RRG edges → replay transitions through the real environment step (Algorithm 1, lines 16–25).

An edge (s, s') gives the action of eqs. 7–8, ``Δs = clip(‖s' − s‖, Δs_min, Δs_max)``,
``d = (s' − s)/‖s' − s‖``, and one batched ``Dynamics.move`` call sweeps, cuts and rewards all
of them. Edges that start inside an obstacle, the goal or (with a sampling margin) outside the box
give no transition (no UAV is ever there); edges that run into an obstacle give collision transitions, valuable negatives.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from common.sim.env import Dynamics, normalize_states
from common.types import Outcome, Transitions


class EdgeStats(NamedTuple):
    transitions: int
    kept: np.ndarray  # (E,) bool: which of the given edges became transitions, in order
    skipped: int  # edges starting inside an obstacle or the goal (or of zero length)
    collisions: int
    out_of_bounds: int
    goal: int


def edge_transitions(
    dynamics: Dynamics, verts: np.ndarray, src: np.ndarray, dst: np.ndarray
) -> tuple[Transitions, EdgeStats]:
    """Transitions of the directed edges src → dst (all in one batched step)."""
    sc = dynamics.scenario
    starts, ends = verts[src], verts[dst]
    vec = ends - starts
    dist = np.linalg.norm(vec, axis=1)
    keep = ~(sc.in_obstacle(starts) | sc.in_goal(starts)) & sc.in_bounds(starts) & (dist > 0)
    starts, vec, dist = starts[keep], vec[keep], dist[keep]
    dirs = vec / dist[:, None]
    lengths = np.clip(dist, dynamics.config.step_min, dynamics.config.step_max)
    res = dynamics.move(starts, dirs, lengths)
    t = Transitions(
        obs=normalize_states(sc, starts).astype(np.float32),
        action=dynamics.encode(dirs, lengths).astype(np.float32),
        reward=res.reward.astype(np.float32),
        next_obs=normalize_states(sc, res.next_state).astype(np.float32),
        discount=res.discount.astype(np.float32),
        terminal=res.terminal.copy(),
    )
    out = res.outcome
    stats = EdgeStats(
        len(dist),
        keep,
        int((~keep).sum()),
        int((out == Outcome.COLLISION).sum()),
        int((out == Outcome.OUT_OF_BOUNDS).sum()),
        int((out == Outcome.GOAL).sum()),
    )
    return t, stats
