"""Plans over Zenoh: a served swarm answers plan queries with the paths of the local call, over
real loopback sessions in one process and between ``rvsdrl serve`` and ``rvsdrl plan --connect``
processes; a malformed query is answered with its reason and counted."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from common.plan_service import PlanError, PlanService, ask_plan
from common.wire.keys import Keys
from common.wire.messages import Drop
from common.wire.transport import ZenohOptions, open_session
from rvsdrl import Swarm
from rvsdrl.launch import free_port
from tests.swarm import TINY, Proc, wait_until
from tests.swarm import Swarm as ProcSwarm
from tests.test_plan import NEW_STARTS, run  # noqa: F401  (the module's trained run)


def test_a_plan_query_over_loopback_returns_the_local_plans(run: Path) -> None:  # noqa: F811
    swarm = Swarm.load(run)
    keys = Keys.of_run("plans")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with (
        open_session(ZenohOptions(mode="router", listen=[endpoint])) as served,
        open_session(ZenohOptions(mode="client", connect=[endpoint])) as client,
    ):
        service = PlanService(served, keys.plan, keys.prefix, "server")

        def ask(starts, policy="best"):
            return ask_plan(client, keys.plan, keys.prefix, starts, policy, timeout=10)

        with pytest.raises(PlanError, match="no trained swarm yet"):
            wait_until(lambda: _answered(ask, NEW_STARTS), 30, "the plan queryable")
        service.use(swarm)
        for policy in ("best", "nearest", "uav:1", "common"):
            remote, local = ask(NEW_STARTS, policy), swarm.plan(NEW_STARTS, policy)
            assert [p.as_dict() for p in remote] == [p.as_dict() for p in local], policy
        assert ask(NEW_STARTS[0])[0].as_dict() == swarm.plan(NEW_STARTS[0])[0].as_dict()
        with pytest.raises(PlanError, match="inside an obstacle"):
            ask([3.0, 3.0])
        with pytest.raises(PlanError, match="use best"):
            ask(NEW_STARTS, "fastest")
        # a malformed query: the reason comes back, the service counts it and goes on
        got = client.get(keys.plan, payload=b"\x93garbage", timeout=10)
        reply = [r.ok.payload.to_bytes() for r in got if r.ok is not None]
        assert len(reply) == 1 and b"not_msgpack" in reply[0]
        assert service.dropped[Drop.NOT_MSGPACK] == 1
        assert service.answered == 5  # four policies and one point; refusals are not answers
        service.close()


def _answered(ask, starts):
    """A query that reached the service: a PlanError of the service itself is raised."""
    try:
        return ask(starts)
    except PlanError as err:
        if "no plan service answered" in str(err) or "common agent only" in str(err):
            return None  # not up yet, or (a server) still planning with the common agent
        raise


def test_rvsdrl_serve_answers_rvsdrl_plan_connect(run: Path, tmp_path: Path) -> None:  # noqa: F811
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    server = Proc("serve", ["-m", "rvsdrl.cli", "serve", str(run), "--listen", endpoint,
                            "--run-id", "served"], tmp_path / "serve.log")  # fmt: skip
    try:
        wait_until(lambda: "serving plans" in server.text() or not server.running, 120, "serve")
        assert server.running, server.text()
        out = tmp_path / "remote.json"
        args = [sys.executable, "-m", "rvsdrl.cli", "plan", "--connect", endpoint,
                "--run-id", "served", "--random", "6", "--seed", "4", "--out", str(out)]  # fmt: skip
        res = subprocess.run(args, capture_output=True, text=True, timeout=120)
        assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
        local = tmp_path / "local.json"
        args = [sys.executable, "-m", "rvsdrl.cli", "plan", str(run), "--random", "6",
                "--seed", "4", "--out", str(local)]  # fmt: skip
        assert subprocess.run(args, capture_output=True, timeout=120).returncode == 0
        assert json.loads(out.read_text()) == json.loads(local.read_text())
        bad = subprocess.run([*args[:4], "--connect", endpoint, "--run-id", "served",
                              "--start", "3,3"], capture_output=True, text=True, timeout=120)  # fmt: skip
        assert bad.returncode == 2 and "inside an obstacle" in bad.stderr
        server.signal(signal.SIGTERM)
        assert server.wait(30) == 0
        assert "plan queries answered" in server.text()
    finally:
        server.stop()


def test_paths_survive_the_wire_exactly(run: Path) -> None:  # noqa: F811
    """Float64 points travel as raw bytes: a remote path is bit-identical to the local one."""
    swarm = Swarm.load(run)
    local = swarm.plan(NEW_STARTS)
    keys = Keys.of_run("exact")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with (
        open_session(ZenohOptions(mode="router", listen=[endpoint])) as served,
        open_session(ZenohOptions(mode="client", connect=[endpoint])) as client,
    ):
        service = PlanService(served, keys.plan, keys.prefix, "n0")
        service.use(swarm)
        remote = wait_until(
            lambda: _answered(lambda s, p="best": ask_plan(client, keys.plan, keys.prefix, s, p, 10),
                              NEW_STARTS), 30, "plans")  # fmt: skip
        for a, b in zip(local, remote, strict=True):
            assert np.array_equal(np.array(a.path), np.array(b.path))
        service.close()


def test_a_trained_swarm_keeps_answering_plans_over_zenoh(tmp_path: Path) -> None:
    """ground-server and uav-node with --serve-plans: after training, the server plans from
    the collected swarm and each node from its own UAVs, as the run folder does locally, until
    they are stopped by PID."""
    swarm = ProcSwarm(tmp_path)
    try:
        server = swarm.server(TINY, "--serve-plans")
        nodes = [swarm.node("0-1", "n0", "--serve-plans"), swarm.node("2", "n1", "--serve-plans")]
        out = tmp_path / "server"
        wait_until(lambda: (out / "eval.json").exists() or not server.running, 240, "evaluation")
        assert server.running, server.text()[-3000:]  # serving on: no exit after the linger
        starts = [[0.4, 2.0], [2.5, 0.6], [1.0, 1.5]]
        with open_session(ZenohOptions(mode="client", connect=[swarm.endpoint])) as client:

            def ask(key):
                return _answered(lambda s: ask_plan(client, key, swarm.keys.prefix, s, "nearest",
                                                    10), starts)  # fmt: skip

            local = Swarm.load(out)
            remote = wait_until(lambda: (r := ask(swarm.keys.plan)) and r[0].policy != "common"
                                and r, 60, "the swarm's plans")  # fmt: skip
            assert [p.as_dict() for p in remote] == [p.as_dict() for p in local.plan(starts,
                    "nearest")]  # fmt: skip
            from_n1 = wait_until(lambda: ask(swarm.keys.node_plan("n1")), 60, "n1's plans")
            assert {p.policy for p in from_n1} == {"uav:2"}  # a node plans with its own UAVs
            assert [p.path for p in from_n1] == [p.path for p in local.plan(starts, "uav:2")]
        for p in [server, *nodes]:
            assert p.running, p.text()[-2000:]
            p.signal(signal.SIGTERM)
        for p in [server, *nodes]:
            p.wait(60)
    finally:
        swarm.stop_all()
