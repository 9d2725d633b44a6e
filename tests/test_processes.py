"""The ground-server and uav-node commands as real processes (file hand-over, tiny budgets)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from common.eval_file import read_eval_file

TINY = ["--set", "common.iterations=200", "--set", "common.warmup_transitions=100",
        "--set", "agent.hidden=[16, 16]", "--set", "agent.batch_size=32"]  # fmt: skip


def run(*args: str, timeout: float = 240) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", args[0], *args[1:]], capture_output=True, text=True,
                          timeout=timeout)  # fmt: skip


def test_server_then_node_train_and_evaluate(tmp_path: Path) -> None:
    server, node = tmp_path / "server", tmp_path / "node"
    res = run("from ground_server.main import run; run()", "--out", str(server), *TINY)
    assert res.returncode == 0, res.stderr
    assert json.loads((server / "checkpoint.json").read_text())["iteration"] == 200
    res = run("from uav_node.main import run; run()", "--server", str(server), "--uav-ids", "3-4,7",
              "--out", str(node), "--set", "decentralized.episodes=3", "--set", "env.max_steps=10")  # fmt: skip
    assert res.returncode == 0, res.stderr
    ev = read_eval_file(node / "eval.json")
    assert [u.id for u in ev.uavs] == [3, 4, 7]
    assert len((node / "train.jsonl").read_text().splitlines()) == 3
    bad = run("from uav_node.main import run; run()", "--server", str(server), "--uav-ids", "98-120",
              "--out", str(node))  # fmt: skip
    assert bad.returncode == 2
    assert "'98-120' is outside 0-99" in bad.stderr
