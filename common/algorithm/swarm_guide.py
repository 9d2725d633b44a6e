"""The decentralized stage's guide (beyond the paper; DESIGN.md §10).

Common rows of a batch keep the graph targets and best actions the server sent with the
buffer (``guidance.swarm``). With ``guidance.own_targets = graph`` a UAV's own transitions get
the critic target ``r + (1 − terminal)·γ·V_G(s')`` of the graph lookahead (one straight step
from ``s'`` into the RRG, then the graph's best path), computed once when the transition is
stored; with ``guidance.own_behaviour`` they also get the graph's best step from ``s``.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from common.algorithm.graph_lookahead import GraphLookahead
from common.algorithm.guide import NewRows
from common.config import OwnTargets, RunConfig
from common.learning.replay import MixedReplay, SwarmReplay
from common.learning.transition_store import TransitionStore
from common.sim.env import world_states
from common.sim.scenario import Scenario
from common.types import Batch, Guidance, GuideOutput


class _Column:
    """An append-only float32 column: appended every step, read (concatenated) per batch."""

    def __init__(self, width: tuple[int, ...], values: np.ndarray | None = None) -> None:
        self.width = width
        self._parts = [np.zeros((0, *width), np.float32) if values is None else values]

    def append(self, rows: np.ndarray) -> None:
        self._parts.append(np.asarray(rows, np.float32))

    @property
    def values(self) -> np.ndarray:
        if len(self._parts) > 1:
            self._parts = [np.concatenate(self._parts)]
        return self._parts[0]


class SwarmGuide:
    """Graph targets and behaviour actions for the batches of K agents."""

    columns = ("own_value", "own_action")

    def __init__(
        self,
        scenario: Scenario,
        config: RunConfig,
        common: TransitionStore,
        guidance: Guidance,
        replay: SwarmReplay | MixedReplay,
    ) -> None:
        self.scenario, self.config, self.guidance, self.replay = scenario, config, guidance, replay
        g = config.guidance
        self.lookahead = (
            GraphLookahead(scenario, config.env, common.view(), guidance, g.lookahead_neighbours)
            if g.own_targets is OwnTargets.GRAPH
            else None
        )
        self._own_value = _Column(())  # V_G(s') of each own transition, in add order
        self._own_action = _Column((scenario.dim + 1,))  # the graph's best action at s

    def observe(self, new: NewRows) -> None:
        """Own transitions just stored (``next_states``: their end points in world terms)."""
        t, next_states = new.transitions, new.next_states
        if self.lookahead is None or not len(t.reward):
            return
        v = np.full(len(t.reward), np.nan, np.float32)
        go_on = ~t.terminal
        v[go_on] = self.lookahead(next_states[go_on])[0]
        self._own_value.append(v)
        if self.config.guidance.own_behaviour:
            _, act_g = self.lookahead(world_states(self.scenario, t.obs))
            if not self.config.guidance.own_behaviour_length:
                act_g[:, 0] = np.nan  # the behaviour term then skips the length output
            self._own_action.append(act_g)

    def targets(self, batch: Batch) -> GuideOutput:
        """Common rows: the graph's targets (with ``graph_targets``) and best actions; own rows,
        with the lookahead: ``r + (1 − terminal)·γ·V_G(s')`` (and its best action)."""
        g = self.config.guidance
        target, action = self.guidance.at(self.replay.common_rows(batch))
        if not g.graph_targets:
            target = None
        if self.lookahead is not None:
            pos = self.replay.own_rows(batch)
            mine = pos >= 0
            safe = np.where(mine, pos, 0)
            v = np.where(mine, self._own_value.values[safe], np.nan)
            d = batch.data
            own_y = np.where(d.terminal, d.reward, d.reward + d.discount * v)
            own_y = np.where(mine, own_y, np.nan).astype(np.float32)
            target = own_y if target is None else np.where(mine, own_y, target)
            if g.own_behaviour:
                action = np.where(mine[..., None], self._own_action.values[safe], action)
        return GuideOutput(target, action, g.behaviour_weight)

    def rows(self) -> Guidance:
        """The common rows' guidance, as the server sent it."""
        return self.guidance

    # ------------------------------------------------------------ persistence
    def state_dict(self) -> dict[str, np.ndarray]:
        return {"own_value": self._own_value.values, "own_action": self._own_action.values}

    def load_state_dict(self, state: Mapping[str, np.ndarray]) -> None:
        if "own_value" in state:
            self._own_value = _Column((), np.array(state["own_value"], np.float32))
            self._own_action = _Column(
                self._own_action.width, np.array(state["own_action"], np.float32)
            )
