"""The server's own scoring of a node's evaluation: every claimed path is flown again.

A node reports each UAV's greedy path with its outcome, length and return (FORMATS.md). The
server believes none of it: it re-scores the path with the environment's geometry and reward
(``common.sim.path_score.path_return``, the same batched step the rollouts use) and accepts the UAV only
if the start is that UAV's start, no step is longer than the config allows, and the re-scored
outcome, cut path, length and return agree with the claim.
"""

from __future__ import annotations

import numpy as np

from common.config import EnvConfig, StepMode
from common.sim.eval_file import EvalUAV
from common.sim.path_score import path_return
from common.sim.routes import episode_steps
from common.sim.scenario import Scenario
from common.types import Outcome

RTOL = 1e-5  # float32 actions and float64 geometry: re-scoring agrees to ~1e-9 in practice
ATOL = 1e-6


def check_uav(uav: EvalUAV, scenario: Scenario, env: EnvConfig) -> str | None:
    """Why the server refuses ``uav``'s evaluation, or None if its own scoring agrees."""
    if uav.id >= len(scenario.starts):
        return f"uav {uav.id}: the scenario has {len(scenario.starts)} starts"
    if not np.allclose(uav.start, scenario.start_points[uav.id], rtol=0, atol=1e-9):
        return f"uav {uav.id}: start {uav.start} is not its start {scenario.starts[uav.id]}"
    path = np.asarray(uav.path, dtype=np.float64)
    if path.ndim != 2 or path.shape[1] != scenario.dim or not np.isfinite(path).all():
        return f"uav {uav.id}: the path is not a finite ({scenario.dim}-D) polyline"
    steps = np.linalg.norm(np.diff(path, axis=0), axis=1)
    budget = episode_steps(scenario, env)
    longest = env.fixed_step if env.step_mode is StepMode.FIXED else env.step_max
    if len(steps) > budget or (len(steps) and steps.max() > longest * (1 + RTOL)):
        return f"uav {uav.id}: {len(steps)} steps, longest {steps.max(initial=0):.4g} > {longest}"
    try:
        score = path_return(path, scenario, env)
    except ValueError as err:
        return f"uav {uav.id}: {err}"
    outcome = score.outcome.label
    if score.outcome == Outcome.MOVED and score.steps == budget:
        outcome = "max_steps"  # truncated in free space
    if outcome != uav.outcome:
        return f"uav {uav.id}: claims {uav.outcome}, the path ends in {outcome}"
    if score.path.shape != path.shape or not np.allclose(score.path, path, RTOL, ATOL):
        return f"uav {uav.id}: the path goes on after its first event"
    if not np.isclose(score.length, uav.length, RTOL, ATOL):
        return f"uav {uav.id}: length {uav.length} but the path measures {score.length}"
    if not np.isclose(score.ret, uav.return_, RTOL, ATOL * 100):
        return f"uav {uav.id}: return {uav.return_} but the path earns {score.ret}"
    return None
