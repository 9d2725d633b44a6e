"""Scenario files (the map): arena box, ball obstacles, goal ball, UAV start points.

The format is the public contract of ``docs/FORMATS.md``: JSON (or TOML with the same keys),
any ``dim >= 1``. Every rule is checked on load and a violation names the field and the value,
e.g. ``starts[3] = [2.0, 2.0] lies inside obstacles[7]``.
"""

from __future__ import annotations

import json
import math
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

IN_OBSTACLE_CELLS = 1 << 22  # point-obstacle pairs per pass of in_obstacle (~100 MB in 3-D)


class ScenarioError(ValueError):
    """A scenario that breaks a rule of FORMATS.md; the message names the field and the value."""


def _fmt(values: Any) -> str:
    if isinstance(values, list | tuple):
        return "[" + ", ".join(_fmt(v) for v in values) + "]"
    if isinstance(values, float):
        return repr(round(values, 12))
    return repr(values)


def _finite(values: list[float]) -> list[float]:
    if not all(math.isfinite(v) for v in values):
        raise ValueError("must hold finite numbers")  # reported as "<field> = <value>: ..."
    return values


class Ball(BaseModel):
    """A closed ball (disc in 2-D, sphere in 3-D)."""

    model_config = ConfigDict(frozen=True, extra="allow")

    center: list[float] = Field(description="Centre, one coordinate per dimension.")
    radius: float = Field(description="Radius, a finite number > 0.")

    @field_validator("center")
    @classmethod
    def _center_finite(cls, v: list[float]) -> list[float]:
        return _finite(v)

    @field_validator("radius")
    @classmethod
    def _radius_positive(cls, v: float) -> float:
        if not (math.isfinite(v) and v > 0):
            raise ValueError("must be a finite number > 0")  # reported as "<field> = <value>: ..."
        return v


class Scenario(BaseModel):
    """A path planning problem (χ_free, χ_init, χ_goal) in a d-dimensional box."""

    model_config = ConfigDict(frozen=True, extra="allow")

    dim: int = Field(ge=1, description="Number of spatial dimensions d >= 1.")
    bounds: list[tuple[float, float]] = Field(description="d pairs [low, high], low < high.")
    obstacles: list[Ball] = Field(default_factory=list, description="Closed obstacle balls.")
    goal: Ball = Field(description="Goal ball, inside the bounds.")
    starts: list[list[float]] = Field(description="One start point per UAV.")
    name: str | None = Field(None, description="Optional human-readable name.")

    @model_validator(mode="after")
    def _check_rules(self) -> Scenario:
        for problem in _rule_violations(self):
            raise ValueError(problem)
        return self

    # Numpy views used by the hot paths; computed once per (frozen) scenario.
    @cached_property
    def low(self) -> np.ndarray:
        return np.array([b[0] for b in self.bounds], dtype=np.float64)

    @cached_property
    def high(self) -> np.ndarray:
        return np.array([b[1] for b in self.bounds], dtype=np.float64)

    @cached_property
    def obstacle_centers(self) -> np.ndarray:
        return np.array([o.center for o in self.obstacles], dtype=np.float64).reshape(-1, self.dim)

    @cached_property
    def obstacle_radii(self) -> np.ndarray:
        return np.array([o.radius for o in self.obstacles], dtype=np.float64)

    @cached_property
    def goal_center(self) -> np.ndarray:
        return np.array(self.goal.center, dtype=np.float64)

    @cached_property
    def start_points(self) -> np.ndarray:
        return np.array(self.starts, dtype=np.float64).reshape(-1, self.dim)

    @property
    def diagonal(self) -> float:
        """Length of the arena's diagonal (the default reward normaliser D_ref)."""
        return float(np.linalg.norm(self.high - self.low))

    def in_obstacle(self, points: np.ndarray) -> np.ndarray:
        """Boolean mask of points inside (or on) any obstacle ball; points has shape (..., d)."""
        if not self.obstacles:
            return np.zeros(points.shape[:-1], dtype=bool)
        flat = np.asarray(points).reshape(-1, self.dim)
        out = np.empty(len(flat), dtype=bool)
        rows = max(1, IN_OBSTACLE_CELLS // len(self.obstacles))  # points × obstacles at a time
        for i in range(0, len(flat), rows):
            diff = flat[i : i + rows, None, :] - self.obstacle_centers
            out[i : i + rows] = (
                np.einsum("nmd,nmd->nm", diff, diff) <= self.obstacle_radii**2
            ).any(-1)
        return out.reshape(np.shape(points)[:-1])

    def in_goal(self, points: np.ndarray, tol: float = 0.0) -> np.ndarray:
        """Boolean mask of points inside (or on) the goal ball, grown by ``tol``."""
        diff = points - self.goal_center
        return np.einsum("...d,...d->...", diff, diff) <= (self.goal.radius + tol) ** 2

    @property
    def stored_tol(self) -> float:
        """How far a stored (float32, normalized) state may lie from where it was: a step cut
        at the goal's boundary is stored up to this far outside it."""
        return 1e-5 * float(np.max(self.high - self.low))

    def in_bounds(self, points: np.ndarray) -> np.ndarray:
        """Boolean mask of points inside the closed arena box."""
        return ((points >= self.low) & (points <= self.high)).all(-1)

    def free_volume_estimate(self, samples: int = 200_000, seed: int = 0) -> float:
        """Monte-Carlo estimate of μ(χ_free): box volume minus obstacles (clipped to the box)."""
        rng = np.random.default_rng(seed)
        pts = rng.uniform(self.low, self.high, size=(samples, self.dim))
        box = float(np.prod(self.high - self.low))
        return box * float(1.0 - self.in_obstacle(pts).mean())


def _rule_violations(sc: Scenario):
    """Yield one message per broken FORMATS.md rule (the validator raises the first)."""
    d = sc.dim
    if len(sc.bounds) != d:
        yield f"bounds has {len(sc.bounds)} pairs but dim = {d}"
        return
    for i, (lo, hi) in enumerate(sc.bounds):
        if not (math.isfinite(lo) and math.isfinite(hi)):
            yield f"bounds[{i}] = {_fmt([lo, hi])} must be finite"
        if not lo < hi:
            yield f"bounds[{i}] = {_fmt([lo, hi])} needs low < high"
    for i, ob in enumerate(sc.obstacles):
        if len(ob.center) != d:
            yield f"obstacles[{i}].center = {_fmt(ob.center)} has {len(ob.center)} coordinates, dim = {d}"
    if len(sc.goal.center) != d:
        yield f"goal.center = {_fmt(sc.goal.center)} has {len(sc.goal.center)} coordinates, dim = {d}"
        return
    low = np.array([b[0] for b in sc.bounds])
    high = np.array([b[1] for b in sc.bounds])
    gc, gr = np.array(sc.goal.center), sc.goal.radius
    if np.any(gc - gr < low) or np.any(gc + gr > high):
        yield (
            f"goal = {{center {_fmt(sc.goal.center)}, radius {_fmt(gr)}}} is not inside "
            f"bounds = {_fmt([list(b) for b in sc.bounds])}"
        )
    if not sc.starts:
        yield "starts is empty: give one start point per UAV"
    for j, s in enumerate(sc.starts):
        if len(s) != d:
            yield f"starts[{j}] = {_fmt(s)} has {len(s)} coordinates, dim = {d}"
            continue
        if not all(math.isfinite(v) for v in s):
            yield f"starts[{j}] = {_fmt(s)} must hold finite numbers"
            continue
        p = np.array(s)
        if np.any(p < low) or np.any(p > high):
            yield f"starts[{j}] = {_fmt(s)} lies outside bounds = {_fmt([list(b) for b in sc.bounds])}"
        for i, ob in enumerate(sc.obstacles):
            if np.linalg.norm(p - np.array(ob.center)) <= ob.radius:
                yield f"starts[{j}] = {_fmt(s)} lies inside obstacles[{i}]"
        if np.linalg.norm(p - gc) <= gr:
            yield f"starts[{j}] = {_fmt(s)} lies inside goal"


def _format_validation_error(err: ValidationError) -> str:
    lines = []
    for e in err.errors():
        loc = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in e["loc"]).lstrip(".")
        msg = e["msg"].removeprefix("Value error, ")
        if e["type"] == "missing":
            lines.append(f"{loc}: missing (required)")
        elif loc:
            lines.append(f"{loc} = {_fmt(e.get('input'))}: {msg}")
        else:
            lines.append(msg)
    return "; ".join(lines)


def scenario_from_dict(data: dict[str, Any], source: str = "<dict>") -> Scenario:
    """Validate a decoded scenario; raise ScenarioError naming the field and the value."""
    try:
        return Scenario.model_validate(data)
    except ValidationError as err:
        raise ScenarioError(f"{source}: {_format_validation_error(err)}") from None


def read_scenario_file(path: str | Path) -> Scenario:
    """Load a scenario from a JSON or TOML file (built-in names: ``default_scenarios``)."""
    from common.config_files import read_mapping

    data = read_mapping(path, ScenarioError)
    sc = scenario_from_dict(data, str(path))
    if sc.name is None:
        sc = sc.model_copy(update={"name": Path(path).stem})
    return sc


def save_scenario(sc: Scenario, path: str | Path) -> None:
    """Write a scenario as JSON (FORMATS.md layout)."""
    data = sc.model_dump(exclude_none=True)
    data["bounds"] = [list(b) for b in data["bounds"]]
    Path(path).write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
