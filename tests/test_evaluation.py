"""Evaluation of a hand-made policy gives known outcomes, lengths and a valid FORMATS.md file."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from pydantic import ValidationError

from common.config import EnvConfig
from common.sim.eval_file import EvalFile, eval_file_from_rollout, read_eval_file, write_eval_file
from common.sim.evaluation import fly
from common.sim.path_score import path_return
from common.sim.scenario import Scenario


class Scripted:
    """A stand-in for the actor: one fixed actor-space action per agent."""

    def __init__(self, actions: np.ndarray) -> None:
        self.actions = np.asarray(actions, np.float32)  # (K, d+1)

    def act(self, obs: np.ndarray) -> np.ndarray:
        return np.repeat(self.actions[:, None, :], obs.shape[1], axis=1)


def test_hand_made_policy_has_known_outcomes(tmp_path: Path) -> None:
    sc = Scenario(
        name="hand",
        dim=2,
        bounds=[(0, 10), (0, 10)],
        obstacles=[{"center": [5, 5], "radius": 1}],
        goal={"center": [1, 9], "radius": 0.5},
        starts=[[1, 1], [1, 5], [1, 2], [4, 9]],
    )
    cfg = EnvConfig(max_steps=7, route_step=None)
    right, left, creep_up = [1, 1, 0], [1, -1, 0], [-1, 0, 1]  # Δs = 2, 2, 0.01
    roll = fly(sc, cfg, Scripted([right, right, creep_up, left]), sc.start_points[:, None, :])
    labels = [int(o) for o in roll.outcome]
    assert labels == [3, 2, 4, 1]  # out of bounds, collision, max_steps, goal
    np.testing.assert_allclose(roll.lengths, [9.0, 3.0, 0.07, 2.5])
    assert roll.steps.tolist() == [5, 2, 7, 2]
    ev = eval_file_from_rollout(roll, sc.start_points, "hand", "scripted")
    assert ev.summary.completeness == 0.25
    assert ev.summary.mean_length_feasible == pytest.approx(2.5)
    for u in ev.uavs:  # every returned path re-scores to the same return with path_return
        score = path_return(np.array(u.path), sc, cfg)
        assert score.ret == pytest.approx(u.return_, rel=1e-9)
    path = write_eval_file(ev, tmp_path / "eval.json")
    raw = json.loads(path.read_text())
    assert set(raw) >= {"scenario", "variant", "uavs", "summary"}
    assert set(raw["uavs"][0]) >= {
        "id",
        "start",
        "outcome",
        "path",
        "length",
        "return",
        "reward_sum",
        "steps",
    }
    assert read_eval_file(path).model_dump() == ev.model_dump()


def test_eval_file_rejects_inconsistent_entries() -> None:
    good = {
        "id": 0,
        "start": [0, 0],
        "outcome": "goal",
        "path": [[0, 0], [3, 4]],
        "length": 5.0,
        "return": 1.0,
        "reward_sum": 1.0,
        "steps": 1,
    }
    summary = {"completeness": 1.0, "mean_return": 1.0, "mean_length_feasible": 5.0}
    EvalFile.model_validate({"scenario": "s", "variant": "v", "uavs": [good], "summary": summary})
    for bad, msg in [
        ({"outcome": "crashed"}, "outcome"),
        ({"length": 4.0}, "path measures 5.0"),
        ({"start": [1, 1]}, "is not start"),
    ]:
        with pytest.raises(ValidationError, match=msg):
            EvalFile.model_validate(
                {"scenario": "s", "variant": "v", "uavs": [good | bad], "summary": summary}
            )
