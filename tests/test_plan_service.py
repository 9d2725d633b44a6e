"""A trained distributed swarm keeps answering plan queries (the plan service's other tests,
on a run folder, are in test_plan.py)."""

from __future__ import annotations

import signal
from pathlib import Path

from common.plan_service import ask_plan
from common.wire.transport import ZenohOptions, open_session
from rvsdrl import Swarm
from tests.swarm import TINY, wait_until
from tests.swarm import Swarm as ProcSwarm
from tests.test_plan import _answered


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

            remote = wait_until(lambda: (r := ask(swarm.keys.plan)) and r[0].policy != "common"
                                and r, 60, "the swarm's plans")  # fmt: skip
            local = Swarm.load(out)  # assembled before the server served the swarm's plans
            assert Swarm.load(tmp_path).uavs.k == 3  # a launch folder (OUT/server) loads too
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
