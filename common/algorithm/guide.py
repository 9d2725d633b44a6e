"""The seam between the paper's learning rule and the graph guidance beyond it (DESIGN.md §10).

Every stage holds one guide and makes the same calls on it: ``observe`` the rows it has just
stored, ``targets`` of each batch (handed to ``EnsembleDDPG.update``), ``rows`` of the common
buffer for the swarm, and ``state_dict`` / ``load_state_dict`` for its checkpoint columns. The
null guide of the as-written reading answers every call with nothing: Algorithm 1's update,
bootstrapped critic targets (eq. 9) and the plain DDPG actor. A new guidance is one new class
with these methods plus its config fields, chosen in ``guide_for_common`` /
``guide_for_swarm`` of the stage modules.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import NamedTuple, Protocol

import numpy as np

from common.types import NO_GUIDANCE, Batch, Guidance, GuideOutput, Transitions


class NewRows(NamedTuple):
    """Rows a stage has just stored (in store order), and where they came from."""

    transitions: Transitions
    iteration: int  # the stage's step count with this step (1-based)
    src: np.ndarray | None = None  # common stage: the graph edge of each row
    dst: np.ndarray | None = None
    next_states: np.ndarray | None = None  # decentralized stage: their end points (world)


class Guide(Protocol):
    """Guidance of a stage's updates."""

    columns: tuple[str, ...]  # the checkpoint entries it owns

    def observe(self, new: NewRows) -> None:
        """Rows just stored (called after every step of the stage, also with no rows)."""
        ...

    def targets(self, batch: Batch) -> GuideOutput:
        """Critic targets and behaviour actions for ``batch`` (``NO_GUIDANCE``: nothing)."""
        ...

    def rows(self) -> Guidance:
        """The guidance of every row of the common buffer, for the swarm (NaN where none)."""
        ...

    def state_dict(self) -> dict[str, np.ndarray]: ...

    def load_state_dict(self, state: Mapping[str, np.ndarray]) -> None: ...


class NullGuide:
    """No guidance: Algorithm 1 as written."""

    columns: tuple[str, ...] = ()

    def __init__(self, n_rows: Callable[[], int], action_dim: int) -> None:
        self.n_rows, self.action_dim = n_rows, action_dim  # n_rows: the common buffer's size

    def observe(self, new: NewRows) -> None:
        return None

    def targets(self, batch: Batch) -> GuideOutput:
        return NO_GUIDANCE

    def rows(self) -> Guidance:
        return Guidance.empty(self.n_rows(), self.action_dim)

    def state_dict(self) -> dict[str, np.ndarray]:
        return {}

    def load_state_dict(self, state: Mapping[str, np.ndarray]) -> None:
        return None


def guide_columns(guide: Guide, state: Mapping[str, object]) -> dict[str, np.ndarray]:
    """The checkpoint entries of ``guide`` in a loaded ``state``, as numpy arrays."""
    return {k: np.asarray(state[k]) for k in guide.columns if k in state}
