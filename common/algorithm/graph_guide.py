"""The common stage's guide (beyond the paper; DESIGN.md §10): what the RRG itself knows.

Every stored transition is a graph edge. Every ``guidance.backup_every`` iterations the graph
is backed up (``graph_values.graph_backup``: ``V(v) = max_e r_e + γ_e·V(dst_e)``), which gives
each edge a critic target ``r + (1 − terminal)·γ·V(dst)`` and each vertex its best action. The
common agent's updates then use those targets (``guidance.graph_targets``) and pull its actor
towards the best action at the edge's start vertex (``guidance.behaviour_weight``); the swarm
receives both per buffer row (``rows``).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from common.algorithm.graph_values import (
    edge_targets,
    graph_backup,
    greedy_edges,
    shortcut_actions,
)
from common.algorithm.guide import NewRows
from common.algorithm.rrg import RRG
from common.config import GuidanceConfig
from common.learning.replay import SwarmReplay
from common.sim.env import Dynamics
from common.types import NO_GUIDANCE, Batch, Guidance, GuideOutput


class GraphGuide:
    """Edges of the stored transitions, the graph's values, edge targets and best actions."""

    columns = (
        "graph.edge_src",
        "graph.edge_dst",
        "graph.values",
        "graph.targets",
        "graph.best_actions",
    )

    def __init__(
        self, config: GuidanceConfig, dynamics: Dynamics, replay: SwarmReplay, rrg: RRG
    ) -> None:
        self.config, self.dynamics, self.replay, self.rrg = config, dynamics, replay, rrg
        self.action_dim = dynamics.action_dim
        self._edge_chunks: list[tuple[np.ndarray, np.ndarray]] = []  # merged on demand
        self._edges = (np.zeros(0, np.int64), np.zeros(0, np.int64))
        self._target_src = np.zeros(0, np.int64)  # edge_src as of the last backup
        self.vertex_values = np.zeros(0)
        self.row_targets = np.zeros(0, np.float32)  # per stored transition, as of the last backup
        self.best_actions = np.zeros((0, self.action_dim), np.float32)  # per vertex

    def observe(self, new: NewRows) -> None:
        """The edges of the transitions just stored, in store order; a backup when due."""
        if len(new.transitions.reward):
            self._edge_chunks.append((new.src, new.dst))
        if self.due(new.iteration):
            self.refresh()

    def due(self, iteration: int) -> bool:
        """Whether the graph is backed up after ``iteration`` (1-based) iterations."""
        return self.config.graph_targets and iteration % self.config.backup_every == 0

    def _merged_edges(self) -> tuple[np.ndarray, np.ndarray]:
        """(src, dst) vertex of every stored transition (appending per iteration is O(1))."""
        if self._edge_chunks:
            src, dst = zip(*self._edge_chunks, strict=True)
            self._edges = (
                np.concatenate([self._edges[0], *src]),
                np.concatenate([self._edges[1], *dst]),
            )
            self._edge_chunks = []
        return self._edges

    @property
    def edge_src(self) -> np.ndarray:
        return self._merged_edges()[0]

    @property
    def edge_dst(self) -> np.ndarray:
        return self._merged_edges()[1]

    def refresh(self) -> None:
        """Back up the graph (warm-started from the last values) and recompute edge targets."""
        t, rrg = self.replay.store.view(), self.rrg
        n = len(self.edge_src)
        r, g, term = t.reward[:n], t.discount[:n], t.terminal[:n]
        self.vertex_values = graph_backup(
            self.edge_src, self.edge_dst, r, g, term, rrg.n, self.vertex_values
        )
        self.row_targets = edge_targets(self.vertex_values, self.edge_dst, r, g, term)
        best = greedy_edges(self.vertex_values, self.edge_src, self.edge_dst, r, g, term, rrg.n)
        if self.config.shortcut_hops > 0:
            actions = shortcut_actions(
                self.dynamics,
                rrg.vertices,
                self.vertex_values,
                best,
                self.edge_dst,
                self.config.shortcut_hops,
            )
        else:
            actions = np.full((rrg.n, self.action_dim), np.nan, np.float32)
            actions[best >= 0] = t.action[best[best >= 0]]
        self.best_actions = actions
        self._target_src = self.edge_src.copy()

    def targets(self, batch: Batch) -> GuideOutput:
        """Graph targets of the sampled rows and the best actions at their start vertices."""
        if not self.config.graph_targets or not len(self.row_targets):
            return NO_GUIDANCE
        idx = batch.index
        known = idx < len(self.row_targets)
        safe = np.minimum(idx, len(self.row_targets) - 1)
        fixed = np.where(known, self.row_targets[safe], np.nan)
        weight, bc = self.config.behaviour_weight, None
        if weight > 0 and len(self.best_actions):
            v = self._target_src[safe]
            bc = np.where(
                (known & (v < len(self.best_actions)))[..., None],
                self.best_actions[np.minimum(v, len(self.best_actions) - 1)],
                np.nan,
            )
        return GuideOutput(fixed, bc, weight)

    def greedy_edges(self) -> tuple[np.ndarray, np.ndarray]:
        """Each vertex's best out-edge under the last backup (−1: none; a stored row index),
        and the end vertex of every stored edge: the graph's own best paths."""
        t, n = self.replay.store.view(), len(self.edge_src)
        best = greedy_edges(
            self.vertex_values,
            self.edge_src,
            self.edge_dst,
            t.reward[:n],
            t.discount[:n],
            t.terminal[:n],
            self.rrg.n,
        )
        return best, self.edge_dst

    def rows(self) -> Guidance:
        """The graph's target and best action of every stored row (a fresh backup first)."""
        if len(self.row_targets) < self.replay.store.size:
            self.refresh()
        n = self.replay.store.size
        action = np.full((n, self.action_dim), np.nan, np.float32)
        if len(self.best_actions):
            action[: len(self._target_src)] = self.best_actions[self._target_src]
        target = np.full(n, np.nan, np.float32)
        target[: len(self.row_targets)] = self.row_targets
        return Guidance(target, action)

    # ------------------------------------------------------------ persistence
    def state_dict(self) -> dict[str, np.ndarray]:
        return {
            "graph.edge_src": self.edge_src,
            "graph.edge_dst": self.edge_dst,
            "graph.values": self.vertex_values,
            "graph.targets": self.row_targets,
            "graph.best_actions": self.best_actions,
        }

    def load_state_dict(self, g: Mapping[str, np.ndarray]) -> None:
        self._edges, self._edge_chunks = (g["graph.edge_src"], g["graph.edge_dst"]), []
        self.vertex_values, self.row_targets = g["graph.values"], g["graph.targets"]
        self.best_actions = g["graph.best_actions"]
        self._target_src = self._edges[0][: len(self.row_targets)].copy()
