"""Record types that flow between stages, defined once (NamedTuples with fixed fields)."""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import NamedTuple

import numpy as np


class Outcome(IntEnum):
    """How a step (or an episode) ended. ``label`` is the FORMATS.md spelling."""

    MOVED = 0  # the step ran its full length in free space
    GOAL = 1
    COLLISION = 2
    OUT_OF_BOUNDS = 3
    MAX_STEPS = 4  # episode truncation: not terminal, bootstrap through it

    @property
    def label(self) -> str:
        return "moved" if self is Outcome.MOVED else self.name.lower()

    @classmethod
    def from_label(cls, label: str) -> Outcome:
        return cls.MOVED if label == "moved" else cls[label.upper()]


TERMINAL_OUTCOMES = (Outcome.GOAL, Outcome.COLLISION, Outcome.OUT_OF_BOUNDS)


class StepResult(NamedTuple):
    """One batched environment step for N UAVs (or N graph edges)."""

    next_state: np.ndarray  # (N, d) float64, the cut end point
    reward: np.ndarray  # (N,) float64
    discount: np.ndarray  # (N,) float64, γ_k of this step
    terminal: np.ndarray  # (N,) bool: goal, collision or out of bounds
    outcome: np.ndarray  # (N,) int8 Outcome values
    length: np.ndarray  # (N,) float64, travelled (cut) length


class Transitions(NamedTuple):
    """A set of transitions (s, a, r, s', γ_k, terminal); leading shape (N,) or (K, B)."""

    obs: np.ndarray  # (..., d) float32, normalised to [-1, 1]^d
    action: np.ndarray  # (..., d+1) float32, actor space
    reward: np.ndarray  # (...,) float32
    next_obs: np.ndarray  # (..., d) float32
    discount: np.ndarray  # (...,) float32, the per-transition γ_k (eq. 15, or the fixed γ)
    terminal: np.ndarray  # (...,) bool: no bootstrap (goal, collision, out of bounds)


class Batch(NamedTuple):
    """A replay sample for K agents: transitions (K, B, ...), IS weights and buffer indices."""

    data: Transitions
    weight: np.ndarray  # (K, B) float32 importance-sampling weights (1 for uniform replay)
    index: np.ndarray  # (K, B) int64 per-agent buffer indices, for the priority update
    split: int | None = None  # MixedReplay: columns [:split] come from the common part
    agents: np.ndarray | None = None  # the agent of each row; None: all K, in order
    common_tail: np.ndarray | None = None  # MixedReplay: rows whose [split:] are common too

    def of_agents(self, idx: np.ndarray) -> Batch:
        """The rows of the agents ``idx`` (positions in this batch's K rows)."""
        tail = None if self.common_tail is None else self.common_tail[idx]
        return self._replace(
            data=Transitions(*(x[idx] for x in self.data)),
            weight=self.weight[idx],
            index=self.index[idx],
            common_tail=tail,
        )


class Guidance(NamedTuple):
    """The graph's guidance for the common buffer's rows (NaN where it has none).

    ``target``: the critic target of each row from the graph's Bellman backup; ``action``: the
    graph's best action at the row's start vertex (actor space), for the behaviour term.
    """

    target: np.ndarray  # (N,) float32
    action: np.ndarray  # (N, d+1) float32

    @classmethod
    def empty(cls, n: int, action_dim: int) -> Guidance:
        """No target and no best action for any of ``n`` rows."""
        return cls(np.full(n, np.nan, np.float32), np.full((n, action_dim), np.nan, np.float32))

    def at(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(targets, actions) for store rows (K, B); rows < 0 (own transitions) get NaN."""
        ok = (rows >= 0) & (rows < len(self.target))
        safe = np.where(ok, rows, 0)
        target = np.where(ok, self.target[safe], np.nan).astype(np.float32)
        action = np.where(ok[..., None], self.action[safe], np.nan).astype(np.float32)
        return target, action


class GuideOutput(NamedTuple):
    """What a guide adds to one update of K agents (``EnsembleDDPG.update``)."""

    target: np.ndarray | None  # (K, B) critic targets where finite; bootstrapped elsewhere
    action: np.ndarray | None  # (K, B, d+1) behaviour actions where finite
    weight: float = 0.0  # weight of the behaviour term (0: none)


NO_GUIDANCE = GuideOutput(None, None, 0.0)  # Algorithm 1's update: bootstrapped, plain actor


class ActorTerms(NamedTuple):
    """Terms of an actor loss beyond DDPG's ``−Q(s, μ(s))`` (DESIGN.md §10; 0: off)."""

    length_bonus: float = 0.0  # minus this times the mean step-length output
    action_reg: float = 0.0  # plus this times the mean squared pre-tanh output


NO_TERMS = ActorTerms()  # the plain DDPG actor loss


@dataclass
class PlannedPath:
    """One start's plan: the visited points, how it ended, and who flew it."""

    start: list[float]
    path: list[list[float]]
    outcome: str
    length: float
    ret: float  # eq. 16, re-scored by path_return
    flown_return: float  # the return the environment paid while it was flown
    policy: str  # "uav:J" or "common"

    def as_dict(self) -> dict:
        return {"start": self.start, "path": self.path, "outcome": self.outcome,
                "length": self.length, "return": self.ret, "policy": self.policy}  # fmt: skip
