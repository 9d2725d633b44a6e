"""The messages of a plan query (``Keys.plan``, ``Keys.node_plan``): the request a client
sends as the query's payload and the service's reply, validated like every message
(``common.wire.messages``)."""

from __future__ import annotations

from typing import ClassVar

from pydantic import Field, model_validator

from common.wire.keys import MAX_CHUNK
from common.wire.messages import Array, Message

MAX_PLAN_STARTS = 10_000  # starts of one plan query: bounds a query's work and reply


class PlanRequestMsg(Message):
    """A query for plans: the starts, and the policy to fly them (``Swarm.plan``)."""

    kind: ClassVar[str] = "plan_request"
    starts: Array = Field(description=f"(N, d) float64, N ≤ {MAX_PLAN_STARTS}.")
    policy: str = Field("best", max_length=32, description="best[:N], nearest, uav:J or common.")
    straighten: bool = Field(False, description="Cut each reaching plan's corners where free.")

    @model_validator(mode="after")
    def _starts(self) -> PlanRequestMsg:
        shape = self.starts.shape
        if (
            len(shape) != 2
            or not 1 <= shape[0] <= MAX_PLAN_STARTS
            or self.starts.dtype != "float64"
        ):
            raise ValueError(
                f"starts: {shape} of {self.starts.dtype}, need (N ≤ {MAX_PLAN_STARTS}, d) float64"
            )
        if not self.starts.finite():
            raise ValueError("starts: NaN or inf")
        return self


class PlanReplyMsg(Message):
    """The plans of a query, in the order of its starts (``error`` instead, if refused): every
    path's points concatenated (``points``), ``sizes`` saying how many belong to each."""

    kind: ClassVar[str] = "plan_reply"
    source: str = Field("", max_length=MAX_CHUNK, description="Who planned: 'server' or a node id.")
    error: str = Field("", max_length=500, description="Why the query was refused; empty: planned.")
    points: Array | None = Field(None, description="(P, d) float64: every path's points.")
    sizes: list[int] = Field([], max_length=MAX_PLAN_STARTS, description="Points of each path.")
    outcome: list[str] = Field([], max_length=MAX_PLAN_STARTS, description="goal, collision, ...")
    length: list[float] = Field([], max_length=MAX_PLAN_STARTS, description="Travelled length.")
    ret: list[float] = Field(
        [], max_length=MAX_PLAN_STARTS, description="Return (eq. 16), re-scored."
    )
    flown_return: list[float] = Field(
        [], max_length=MAX_PLAN_STARTS, description="Return as flown."
    )
    policy: list[str] = Field([], max_length=MAX_PLAN_STARTS, description="Who flew each path.")

    @model_validator(mode="after")
    def _aligned(self) -> PlanReplyMsg:
        n = len(self.sizes)
        if any(
            len(x) != n
            for x in (self.outcome, self.length, self.ret, self.flown_return, self.policy)
        ):
            raise ValueError(f"per-path lists of another length than sizes ({n})")
        if any(x < 1 for x in self.sizes):
            raise ValueError("a path without points")
        if n and (
            self.points is None
            or len(self.points.shape) != 2
            or self.points.shape[0] != sum(self.sizes)
            or not self.points.finite()
        ):
            raise ValueError(f"points do not hold {sum(self.sizes)} finite points")
        return self  # fmt: skip
