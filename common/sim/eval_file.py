"""The evaluation file of FORMATS.md: per-UAV greedy results and a swarm summary (JSON)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from common.sim.evaluation import Rollout
from common.types import Outcome

OutcomeLabel = Literal["goal", "collision", "out_of_bounds", "max_steps"]


class EvalUAV(BaseModel):
    """One UAV's greedy test episode."""

    model_config = ConfigDict(extra="allow", populate_by_name=True)

    id: int = Field(ge=0)
    start: list[float]
    outcome: OutcomeLabel
    path: list[list[float]] = Field(min_length=1, description="Every visited state, start first.")
    length: float = Field(ge=0, description="Sum of the path's segment lengths.")
    return_: float = Field(alias="return", description="Discounted return, eq. 16.")
    reward_sum: float
    steps: int = Field(ge=0)

    @model_validator(mode="after")
    def _consistent(self) -> EvalUAV:
        if self.path[0] != self.start:
            raise ValueError(f"uav {self.id}: path[0] = {self.path[0]} is not start = {self.start}")
        seg = np.diff(np.array(self.path), axis=0)
        total = float(np.linalg.norm(seg, axis=1).sum()) if len(seg) else 0.0
        if not math.isclose(total, self.length, rel_tol=1e-6, abs_tol=1e-9):
            raise ValueError(f"uav {self.id}: length = {self.length} but the path measures {total}")
        return self


class EvalSummary(BaseModel):
    model_config = ConfigDict(extra="allow")

    completeness: float = Field(ge=0, le=1)
    mean_return: float
    mean_length_feasible: float | None = Field(
        description="Mean length of goal paths; None if none."
    )


class EvalFile(BaseModel):
    """The whole evaluation file."""

    model_config = ConfigDict(extra="allow")

    scenario: str
    variant: str
    reading: str | None = None  # "as_written" or "guided" (config.Reading); None: not recorded
    uavs: list[EvalUAV]
    summary: EvalSummary

    def label(self) -> str:
        """The variant and, where recorded, its reading: ``rvsddpg (guided)``."""
        return f"{self.variant} ({self.reading})" if self.reading else self.variant


def eval_file_from_rollout(
    roll: Rollout,
    starts: np.ndarray,
    scenario: str,
    variant: str,
    ids: list[int] | None = None,
    reading: str | None = None,
) -> EvalFile:
    """Build the evaluation file of a greedy rollout (UAVs in the rollout's order)."""
    ids = list(range(len(roll.paths))) if ids is None else ids
    uavs = []
    for j, path in enumerate(roll.paths):
        uavs.append(
            EvalUAV(
                id=ids[j],
                start=[float(v) for v in starts[j]],
                outcome=Outcome(int(roll.outcome[j])).label,
                path=path.tolist(),
                length=float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()),
                **{"return": float(roll.returns[j])},
                reward_sum=float(roll.reward_sums[j]),
                steps=int(roll.steps[j]),
            )
        )
    return EvalFile(
        scenario=scenario, variant=variant, reading=reading, uavs=uavs, summary=summarize(uavs)
    )


def summarize(uavs: list[EvalUAV]) -> EvalSummary:
    goal = [u for u in uavs if u.outcome == "goal"]
    return EvalSummary(
        completeness=len(goal) / len(uavs) if uavs else 0.0,
        mean_return=float(np.mean([u.return_ for u in uavs])) if uavs else 0.0,
        mean_length_feasible=float(np.mean([u.length for u in goal])) if goal else None,
    )


def write_eval_file(ev: EvalFile, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(ev.model_dump(by_alias=True), indent=1))
    return path


def read_eval_file(path: str | Path) -> EvalFile:
    return EvalFile.model_validate_json(Path(path).read_text())
