"""The distributed system as real processes on loopback: ground server + UAV nodes over Zenoh."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from common.sim.eval_file import read_eval_file
from common.wire.transport import ZenohOptions, open_session
from tests.swarm import LONG, LONG_EPISODES, TINY, Swarm, wait_until

pytestmark = pytest.mark.timeout(300)


@pytest.fixture
def swarm(tmp_path: Path):
    s = Swarm(tmp_path)
    yield s
    s.stop_all()


def metric_lines(server: Path) -> list[dict]:
    path = server / "metrics.jsonl"
    return [json.loads(x) for x in path.read_text().splitlines()] if path.exists() else []


def episodes_of(server: Path, node: str) -> list[int]:
    return [m["episode"] for m in metric_lines(server) if m["node"] == node]


def assert_every_episode_once(server: Path, uavs: int, episodes: int) -> None:
    """The server's metrics log holds every episode of every UAV exactly once."""
    seen = sorted((uid, m["episode"]) for m in metric_lines(server) for uid in m["uav_ids"])
    assert seen == [(u, e) for u in range(uavs) for e in range(1, episodes + 1)]


NO_DROPS = "dropped messages: none"


def test_nodes_before_server_then_all_finish(swarm: Swarm) -> None:
    nodes = [swarm.node(str(i), f"n{i}") for i in range(3)]
    wait_until(lambda: all("connecting" in n.text() for n in nodes), 60, "nodes waiting")
    assert all(n.running for n in nodes)  # no router yet: they wait instead of failing
    server = swarm.server(TINY)
    assert server.wait(180) == 0, server.text()[-3000:]
    for n in nodes:
        assert n.wait(60) == 0, n.text()[-3000:]
    out = swarm.tmp / "server"
    ev = read_eval_file(out / "eval.json")
    assert [u.id for u in ev.uavs] == [0, 1, 2]
    assert_every_episode_once(out, 3, 6)
    assert NO_DROPS + "; episodes received twice (dropped): 0" in server.text()  # normal start/exit
    assert all(NO_DROPS in n.text() for n in nodes)
    summary = (out / "summary.md").read_text()
    assert "| 3 / 3 |" in summary
    assert "common stage (this server): the 150 iterations of its budget" in summary
    for n in ("n0", "n1", "n2"):  # each node's own words for its stage's end
        assert re.search(rf"decentralized stage of node {n}: (every UAV|the maximum of)", summary)
    assert sorted(p.name for p in (out / "final").iterdir()) == ["n0", "n1", "n2"]


def test_killed_node_resumes_from_its_checkpoint(swarm: Swarm) -> None:
    server = swarm.server(LONG)
    a, b = swarm.node("0", "na"), swarm.node("1-2", "nb")
    out = swarm.tmp / "server"
    with swarm.observer() as obs:
        wait_until(lambda: obs.update().alive_nodes() == ["na", "nb"], 120, "both nodes alive")
        wait_until(lambda: len(episodes_of(out, "nb")) >= 8, 120, "nb's first episodes")
        b.signal(signal.SIGKILL)
        b.wait(10)
        wait_until(lambda: obs.update().alive_nodes() == ["na"], 30, "nb leaving the swarm view")
        b2 = swarm.node("1-2", "nb")
        wait_until(lambda: "nb" in obs.update().alive_nodes(), 60, "nb back in the swarm view")
        mon = subprocess.run(
            [
                sys.executable,
                "-m",
                "rvsdrl.cli",
                "monitor",
                "--once",
                "--json",
                "--connect",
                swarm.endpoint,
                "--run-id",
                swarm.run_id,
                "--wait",
                "2",
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert mon.returncode == 0, mon.stderr
        snap = json.loads(mon.stdout)
        assert snap["server_alive"] and snap["stage"] == "serving" and snap["n_uavs"] == 3
        assert snap["nodes_alive"] == ["na", "nb"]
        assert {u["uav_id"] for u in snap["uavs"]} == {0, 1, 2}
    assert server.wait(240) == 0, server.text()[-3000:]
    assert b2.wait(60) == 0 and a.wait(60) == 0
    assert_every_episode_once(
        out, 3, LONG_EPISODES
    )  # the episodes redone after the checkpoint: once
    assert "resumed from episode" in b2.text()
    assert [u.id for u in read_eval_file(out / "eval.json").uavs] == [0, 1, 2]


def test_nodes_survive_a_server_kill_and_rejoin(swarm: Swarm) -> None:
    server = swarm.server(LONG)
    nodes = [swarm.node("0", "na"), swarm.node("1-2", "nb")]
    out = swarm.tmp / "server"
    logs = [swarm.tmp / n / "train.jsonl" for n in ("na", "nb")]
    wait_until(
        lambda: (
            all(len(episodes_of(out, n)) >= 2 for n in ("na", "nb"))
            and all(p.exists() for p in logs)
        ),
        120,
        "first metrics of both nodes at the server",
    )
    server.signal(signal.SIGKILL)
    server.wait(10)
    counts = [len(p.read_text().splitlines()) for p in logs]
    wait_until(
        lambda: all(
            len(p.read_text().splitlines()) > c + 3 for p, c in zip(logs, counts, strict=True)
        ),
        60,
        "the nodes training on without the server",
    )
    assert all(n.running for n in nodes)
    seen = len(metric_lines(out))
    server2 = swarm.server(LONG, name="server2")
    wait_until(lambda: len(metric_lines(out)) > seen, 60, "the restarted server receiving metrics")
    assert server2.wait(240) == 0, server2.text()[-3000:]
    assert "node na joined" in server2.text() and "node nb joined" in server2.text()
    assert [u.id for u in read_eval_file(out / "eval.json").uavs] == [0, 1, 2]
    for n in nodes:
        assert n.wait(60) == 0
        assert "went away" in n.text() and "is there again" in n.text()
    assert_every_episode_once(out, 3, LONG_EPISODES)  # those of the outage sent again, none twice


def test_a_graceful_server_stop_waits_for_every_nodes_last_report(swarm: Swarm) -> None:
    server = swarm.server(LONG)
    nodes = [swarm.node("0", "na"), swarm.node("1-2", "nb")]
    out = swarm.tmp / "server"
    wait_until(lambda: all(len(episodes_of(out, n)) >= 20 for n in ("na", "nb")), 120,
               "both nodes training")  # fmt: skip
    server.signal(signal.SIGTERM)
    assert server.wait(60) == 128 + signal.SIGTERM, server.text()[-3000:]
    assert "every node sent its last report: stopping" in server.text()
    for n in nodes:
        assert n.wait(30) == 0, n.text()[-3000:]
    for name, ids in (("na", [0]), ("nb", [1, 2])):
        own = [json.loads(x)["episode"] for x in (swarm.tmp / name / "train.jsonl").open()]
        assert 20 <= own[-1] < LONG_EPISODES
        assert sorted(episodes_of(out, name)) == list(range(1, own[-1] + 1))  # the last one too
        lines = [m for m in metric_lines(out) if m["node"] == name]
        assert all(m["uav_ids"] == ids for m in lines)


def hostile_payloads(swarm: Swarm) -> list[bytes]:
    """Random bytes, wrong versions, foreign runs, huge or NaN arrays (all must be dropped)."""
    import msgpack

    from common.wire.messages import Array, StageMsg, WeightsMsg, encode

    rng = np.random.default_rng(0)
    run = swarm.keys.prefix
    nan = np.full((4, 4), np.nan, np.float32)
    arr = Array.of(nan).model_dump()
    return [
        rng.bytes(1000),
        b"",
        b"\xc1",
        msgpack.packb([1, 2, 3]),
        msgpack.packb({"kind": "stage", "v": 99, "run": run, "stage": "done"}),
        encode(StageMsg(run="rvsdrl/other", stage="done", evaluated=[0, 1, 2])),
        msgpack.packb(
            {
                "kind": "weights",
                "v": 1,
                "run": run,
                "version": 7,
                "state": {"actor": {"w": {"__array__": arr}}},
            }
        ),
        msgpack.packb(
            {
                "kind": "buffer_chunk",
                "v": 1,
                "run": run,
                "version": 1,
                "index": 0,
                "start": 0,
                "fields": {"obs": {"dtype": "float32", "shape": [10**9, 2], "data": b"1234"}},
            }
        ),
        msgpack.packb(
            {
                "kind": "metrics",
                "v": 1,
                "run": run,
                "node": "x",
                "uav_ids": [0],
                "episode": 1,
                "returns": [float("nan")],
                "completeness": [1.0],
                "updates": 0,
                "env_steps": 0,
                "wall_s": 0.0,
            }
        ),
        msgpack.packb(
            {"kind": "eval", "v": 1, "run": run, "node": "x", "evaluation": {"uavs": [{"id": 99}]}}
        ),
        msgpack.packb({"kind": "control", "v": 1, "run": "rvsdrl/other", "command": "stop"}),
        encode(WeightsMsg(run="rvsdrl/other", version=1, epoch="", state={})),
    ]


def test_hostile_messages_are_dropped_and_change_nothing(swarm: Swarm, tmp_path: Path) -> None:
    """A node hosting all 3 UAVs, flooded with garbage, ends as the single-process run does."""
    import torch

    from common.algorithm.algorithm1 import run_training
    from common.config import RunConfig
    from common.config_files import build_config
    from common.sim.default_scenarios import load_scenario

    cfg = [
        *TINY,
        "guidance.graph_targets=true",
        "guidance.behaviour_weight=1",
        "guidance.swarm=true",
        "decentralized.episodes=30",
    ]
    server = swarm.server(cfg)
    node = swarm.node("0-2", "nall")
    k = swarm.keys
    topics = [
        k.map,
        k.stage,
        k.weights,
        k.buffer_info,
        k.buffer_chunk,
        k.control,
        k.metrics("nall"),
        k.status("nall"),
        k.evaluation("nall"),
        k.final_weights("nall"),
        k.metrics("ghost"),
        k.evaluation("ghost"),
    ]
    with swarm.observer() as obs:
        wait_until(lambda: obs.update().alive_nodes() == ["nall"], 120, "the node alive")
        with open_session(ZenohOptions(mode="client", connect=[swarm.endpoint])) as s:
            s.put(k.metrics("nall"), b"\x00" * (65 * 2**20))  # over MAX_MESSAGE_BYTES
            for _ in range(3):
                for key in topics:
                    for payload in hostile_payloads(swarm):
                        s.put(key, payload)
                list(s.get(f"{k.buffer_chunk}?i=oops", timeout=1.0))
                list(s.get(f"{k.buffer_chunk}?i=-5", timeout=1.0))

        def counted() -> bool:
            snap = obs.update(0.1).snapshot()
            node_drops = sum(snap["nodes"].get("nall", {}).get("dropped", {}).values())
            return sum(snap["server_dropped"].values()) > 20 and node_drops > 5

        wait_until(counted, 60, "the drops counted by the server and by the node")
    assert server.wait(240) == 0, server.text()[-3000:]
    assert node.wait(60) == 0, node.text()[-3000:]
    assert server.running is False and "Traceback" not in server.text() + node.text()
    out = swarm.tmp / "server"
    assert {m["node"] for m in metric_lines(out)} == {"nall"}
    distributed = read_eval_file(out / "eval.json")

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as the node process
    try:
        rc = build_config(RunConfig, overrides=cfg)
        _, single = run_training(load_scenario(str(swarm.scenario)), rc, tmp_path / "single")
    finally:
        torch.set_num_threads(threads)
    assert [u.outcome for u in distributed.uavs] == [u.outcome for u in single.uavs]
    for a, b in zip(distributed.uavs, single.uavs, strict=True):
        np.testing.assert_allclose(a.path, b.path, rtol=1e-6, atol=1e-6)
        assert a.return_ == pytest.approx(b.return_, rel=1e-6, abs=1e-6)


def test_launch_with_tls_runs_the_swarm_and_draws_the_report(tmp_path: Path) -> None:
    from tests.swarm import TINY_SCENARIO, sets

    scenario = tmp_path / "scenario.json"
    scenario.write_text(TINY_SCENARIO)
    out = tmp_path / "launch"
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "rvsdrl.cli",
            "launch",
            "-s",
            str(scenario),
            "--procs",
            "2",
            "--out",
            str(out),
            "--no-live",
            "--timeout",
            "200",
            "--rrt-budget",
            "0.05",
            "--security",
            "tls",  # mutual TLS and the access policy: the swarm runs as it does in the open
            *sets(TINY),
        ],
        capture_output=True,
        text=True,
        timeout=280,
    )
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    assert (out / "secrets" / "node-1" / "cert.pem").is_file()  # made by the launch
    assert "security: tls as node-1" in (out / "logs" / "node-1.log").read_text()
    ev = read_eval_file(out / "eval.json")
    assert [u.id for u in ev.uavs] == [0, 1, 2]
    report = out / "report"
    for name in ("learning_curves.png", "value_map_server.png", "rrg_server.png", "table.md"):
        assert (report / name).stat().st_size > 0, name
    assert "completeness" in res.stdout
    # memory: every process's peak, and what a UAV holds alone (its replay: 9 bytes per common
    # transition at least; its checkpoint never holds the common rows)
    mem = json.loads((out / "memory.json").read_text())
    assert mem["uavs"] == 3 and sorted(mem["peak_rss_bytes"]) == ["node-0", "node-1", "server"]
    assert all(v > 10 * 2**20 for v in mem["peak_rss_bytes"].values())  # python + torch at least
    common_log = (out / "server" / "common" / "common.jsonl").read_text().splitlines()
    n_common = json.loads(common_log[-1])["transitions"]
    assert mem["replay_bytes_per_uav"] >= 9 * n_common
    assert 0 < mem["checkpoint_bytes_per_uav"] < mem["replay_bytes_per_uav"] + 10 * 2**20
    assert "RSS/UAV" in res.stdout
    assert sorted(p.name for p in (out / "logs").iterdir()) == [
        "node-0.log",
        "node-1.log",
        "server.log",
    ]
