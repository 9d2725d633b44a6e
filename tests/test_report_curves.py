"""The learning curves put each log line at its own episode and run to each run's end."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

from rvsdrl.report import by_episode


def test_thinned_logs_keep_their_episodes_and_curves_run_to_the_longest_end() -> None:
    short = [{"episode": e, "swarm_return": 1.0} for e in (1, 5, 10)]  # thinned, 10 episodes
    long = [{"episode": e, "swarm_return": 3.0, **({"greedy_swarm_return": 7.0} if e == 20 else {})}
            for e in (1, 5, 10, 20, 1500)]  # fmt: skip
    ep, mean, std = by_episode([short, long], "swarm_return")
    assert ep.tolist() == [1, 5, 10, 20, 1500]  # the episodes, not the line numbers
    assert mean.tolist() == [2.0, 2.0, 2.0, 3.0, 3.0]  # past 10, the run still logging
    assert np.allclose(std[:3], 1.0) and std[3:].tolist() == [0.0, 0.0]
    at, greedy, _ = by_episode([short, long], "greedy_swarm_return")
    assert at.tolist() == [20] and greedy.tolist() == [7.0]


def _run_folder(folder: Path, overrides: list[str]) -> Path:
    from common.config_files import variant_config
    from common.sim.default_scenarios import load_scenario
    from common.sim.scenario import save_scenario

    folder.mkdir(parents=True)
    cfg = variant_config("rvsddpg", overrides=overrides)
    (folder / "config.json").write_text(cfg.model_dump_json())
    save_scenario(load_scenario("default-2d", 4), folder / "scenario.json")
    return folder


def test_report_refuses_to_pool_runs_that_differ_beyond_the_seed(tmp_path: Path) -> None:
    from rvsdrl.report import pooling_conflicts

    a = _run_folder(tmp_path / "a", ["seed=1"])
    b = _run_folder(tmp_path / "b", ["seed=2", "agent.device=cpu", "tensorboard=true"])
    c = _run_folder(tmp_path / "c", ["seed=3", "common.iterations=99", "decentralized.episodes=7"])
    other = _run_folder(tmp_path / "d", ["reading=as_written", "common.iterations=5"])
    assert pooling_conflicts([a, b, other]) == []  # seeds (and where they ran) pool; readings don't
    (line,) = pooling_conflicts([a, b, c, other])
    assert line == (
        "rvsddpg (guided) on default-2d: 3 runs differ in common.iterations, decentralized.episodes"
    )
    for run in (a, c):  # the command refuses before drawing anything
        (run / "eval.json").write_text("{}")
    args = ["report", str(a), str(c), "--out", str(tmp_path / "report")]
    res = subprocess.run([sys.executable, "-m", "rvsdrl.cli", *args], capture_output=True,
                         text=True, timeout=120)  # fmt: skip
    assert res.returncode == 2 and "--pool-differing" in res.stderr
    assert "Traceback" not in res.stderr and not (tmp_path / "report" / "table.md").exists()
