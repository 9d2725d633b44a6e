"""The seam between the paper's learning rule and the graph guidance beyond it (DESIGN.md §10).

A stage asks its guide, if it has one, for each batch; ``EnsembleDDPG.update`` takes the answer
as one optional argument. Without a guide the update is Algorithm 1's: bootstrapped critic
targets (eq. 9) and the plain DDPG actor. The guides: ``ground_server.graph_guide.GraphGuide``
(common stage: the RRG's own Bellman backup) and ``uav_node.swarm_guide.SwarmGuide``
(decentralized stage: the common rows' graph targets and the graph lookahead for own rows).
"""

from __future__ import annotations

from typing import NamedTuple, Protocol

import numpy as np

from common.types import Batch


class GuideOutput(NamedTuple):
    """What a guide adds to one update of K agents."""

    target: np.ndarray | None  # (K, B) critic targets where finite; bootstrapped elsewhere
    action: np.ndarray | None  # (K, B, d+1) behaviour actions where finite
    weight: float = 0.0  # weight of the behaviour term (0: none)


class Guide(Protocol):
    """Graph guidance of a stage's updates."""

    def targets(self, batch: Batch) -> GuideOutput | None:
        """Critic targets and behaviour actions for ``batch``, or None (nothing to add)."""
        ...
