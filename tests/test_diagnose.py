"""``rvsdrl diagnose``: every failing UAV explained against the graph's own path."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from common.algorithm.algorithm1 import run_training
from common.config import RunConfig
from common.config_files import build_config
from common.sim.eval_file import read_eval_file
from tests.swarm import TINY
from tests.test_train import small_map


def test_diagnose_explains_every_failing_uav(tmp_path: Path) -> None:
    run = tmp_path / "run"
    sc = small_map(6)
    run_training(sc, build_config(RunConfig, overrides=TINY), run)
    res = subprocess.run(
        [sys.executable, "-m", "rvsdrl.cli", "diagnose", str(run)],
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert res.returncode == 0, res.stderr[-2000:]
    failing = [u for u in read_eval_file(run / "eval.json").uavs if u.outcome != "goal"]
    assert failing, "the tiny budget leaves failures to explain"
    rows = json.loads((run / "diagnosis" / "diagnosis.json").read_text())
    assert [r["uav"] for r in rows] == [u.id for u in failing]
    for r, u in zip(rows, failing, strict=True):
        assert r["outcome"] == u.outcome and r["cause"]
        assert r["at"] in u.path  # the failure point is a state the UAV flew through
        assert 0 < r["actor_step"] <= 2.0 + 1e-9
    table = (run / "diagnosis" / "diagnosis.md").read_text()
    assert sum(int(line.rsplit("|", 2)[1]) for line in table.splitlines()[4:]) == len(failing)
    assert (run / "diagnosis" / "diagnosis.png").stat().st_size > 0
    assert "| cause | UAVs |" in res.stdout
    graph = json.loads((run / "diagnosis" / "graph_paths.json").read_text())
    assert len(graph["reaches"]) == len(graph["length"]) == len(sc.starts)
    for r in rows:  # the failing UAVs' graph paths are those of every start's
        assert graph["reaches"][r["uav"]] == r["graph_reaches_goal"]
        assert graph["length"][r["uav"]] == r["graph_length"]
    assert any(graph["reaches"]), "the graph reaches the goal from some start"
    for start, reaches, length in zip(
        sc.start_points, graph["reaches"], graph["length"], strict=True
    ):
        assert (length is None) == (not reaches)
        if reaches:  # no shorter than the straight line to the goal disc
            gap = np.linalg.norm(start - sc.goal_center) - sc.goal.radius
            assert length >= gap - 1e-6


def test_the_graph_path_starts_at_the_start_and_ends_in_the_goal(tmp_path: Path) -> None:
    from rvsdrl.diagnose import diagnose

    run = tmp_path / "run"
    sc = small_map(6)
    run_training(sc, build_config(RunConfig, overrides=TINY), run)
    failures, flown, graph = diagnose(run)
    for f, gp in zip(failures, graph, strict=True):
        np.testing.assert_allclose(gp[0], sc.start_points[f.uav])
        if f.graph_reaches_goal:
            assert sc.in_goal(gp[-1:], sc.stored_tol)[0]
            assert f.graph_length == np.linalg.norm(np.diff(gp, axis=0), axis=1).sum()


def test_steps_draws_q_against_the_step_at_starts_or_where_failing_uavs_ended(
    tmp_path: Path,
) -> None:
    """``rvsdrl steps``: Q(s, (Δs, d)) over Δs_min..Δs_max at the first UAVs' starts, or with
    ``--failing`` at the ends of the greedy paths that missed the goal."""
    run = tmp_path / "run"
    sc = small_map(6)
    run_training(sc, build_config(RunConfig, overrides=TINY), run)
    failing = [u for u in read_eval_file(run / "eval.json").uavs if u.outcome != "goal"]
    assert failing, "the tiny budget leaves failures to look at"
    from rvsdrl.step_analysis import write_step_analysis

    write_step_analysis(run, tmp_path / "starts")  # the first UAVs' starts, in this process
    res = subprocess.run(  # the command, at the failing UAVs
        [sys.executable, "-m", "rvsdrl.cli", "steps", str(run), "-o", str(tmp_path / "failing"),
         "--failing", "--states", "2"],
        capture_output=True, text=True, timeout=240,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr[-2000:]
    for out in ("starts", "failing"):
        assert (tmp_path / out / "steps.png").stat().st_size > 0
    starts = json.loads((tmp_path / "starts" / "steps.json").read_text())
    assert [s["uav"] for s in starts["states"]] == [0, 1, 2, 3]
    for s in starts["states"]:
        np.testing.assert_allclose(s["state"], sc.start_points[s["uav"]])
    ends = json.loads((tmp_path / "failing" / "steps.json").read_text())
    assert [s["uav"] for s in ends["states"]] == [u.id for u in failing[:2]]
    for s, u in zip(ends["states"], failing, strict=False):
        assert s["state"] == u.path[-1] and u.outcome in s["where"]
    env = build_config(RunConfig, overrides=TINY).env
    lengths = np.array(ends["lengths"])
    assert lengths[0] == env.step_min and lengths[-1] == env.step_max
    assert np.all(np.diff(lengths) > 0)
    for s in starts["states"] + ends["states"]:
        assert len(s["q_uav"]) == len(lengths) and np.isfinite(s["q_uav"]).all()
        assert env.step_min - 1e-9 <= s["greedy_step"] <= env.step_max + 1e-9
        assert abs(np.linalg.norm(s["direction"]) - 1) < 1e-6
