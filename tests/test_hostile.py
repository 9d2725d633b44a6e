"""A client on the swarm's router that speaks the wire contract, with no credentials: what it
sends changes nothing (one test per attack; real processes on loopback)."""

from __future__ import annotations

import json
from pathlib import Path

import msgpack
import numpy as np
import pytest
import zenoh

from common.checkpoint import load_checkpoint
from common.config import AgentConfig, EnvConfig
from common.learning.agent import EnsembleDDPG
from common.sim.default_scenarios import load_scenario
from common.sim.eval_file import EvalUAV, read_eval_file
from common.wire.messages import (
    BufferInfoMsg,
    ControlMsg,
    Drop,
    EvalMsg,
    FinalWeightsMsg,
    StageMsg,
    WeightsMsg,
    decode,
    encode,
    state_digest,
    tree_to_wire,
)
from common.wire.transport import ZenohOptions, open_session, query
from ground_server.eval_check import check_uav
from tests.swarm import LONG, LONG_EPISODES, TINY, Swarm, wait_until

pytestmark = pytest.mark.timeout(300)
BLOCK = zenoh.CongestionControl.BLOCK


@pytest.fixture
def swarm(tmp_path: Path):
    s = Swarm(tmp_path)
    yield s
    s.stop_all()


def stage_of(session, swarm: Swarm) -> tuple[StageMsg, int]:
    """The server's stage by query, and the size of its encoded message."""
    try:
        return wait_until(lambda: _stage(session, swarm), 30, "a stage reply")
    except AssertionError as err:  # say why: the server's own log
        raise AssertionError(f"{err}; server log:\n{swarm.procs[0].text()[-3000:]}") from None


def _stage(session, swarm: Swarm) -> tuple[StageMsg, int] | None:
    for reply in session.get(swarm.keys.stage, timeout=2.0):
        if reply.ok is not None:
            raw = reply.ok.payload.to_bytes()
            return decode(raw, StageMsg, swarm.keys.prefix), len(raw)
    return None


def forged_goal_eval(swarm: Swarm, epoch: str, node: str = "ghost") -> bytes:
    """Every UAV "at the goal" on a straight line from its start, through the obstacle."""
    sc = load_scenario(str(swarm.scenario))
    uavs = []
    for i, start in enumerate(sc.start_points):
        path = [start.tolist(), sc.goal_center.tolist()]
        length = float(np.linalg.norm(sc.goal_center - start))
        uavs.append(
            {
                "id": i,
                "start": start.tolist(),
                "outcome": "goal",
                "path": path,
                "length": length,
                "return": 99.0,
                "reward_sum": 99.0,
                "steps": 1,
            }
        )
    ev = {
        "scenario": "tiny",
        "variant": "rvsddpg",
        "uavs": uavs,
        "summary": {"completeness": 1.0, "mean_return": 99.0, "mean_length_feasible": 4.0},
    }
    return encode(EvalMsg(run=swarm.keys.prefix, node=node, epoch=epoch, evaluation=ev))


def node_episodes(swarm: Swarm, node: str) -> int:
    path = swarm.tmp / node / "train.jsonl"
    return len(path.read_text().splitlines()) if path.exists() else 0


def test_a_hostile_client_cannot_write_forge_bloat_or_stop_the_swarm(swarm: Swarm) -> None:
    server = swarm.server(LONG)
    k, run, out = swarm.keys, swarm.keys.prefix, swarm.tmp / "server"
    with (
        swarm.observer() as obs,
        open_session(ZenohOptions(mode="client", connect=[swarm.endpoint])) as s,
    ):
        wait_until(lambda: stage_of(s, swarm)[0].stage == "serving", 120, "the server serving")
        # 1. 3,500 junk puts, each with another 20 kB kind (before the nodes: however long the
        # flood takes on a loaded machine, the swarm's run has not begun)
        for i in range(3500):
            junk = {"kind": f"{i}-" + "k" * 20_000, "v": 1, "run": run}
            s.put(k.metrics("na"), msgpack.packb(junk), congestion_control=BLOCK)
        wait_until(
            lambda: stage_of(s, swarm)[0].dropped.get(Drop.WRONG_KIND, 0) >= 3500,
            120,
            "the server counting the junk",
        )
        stage, size = stage_of(s, swarm)
        assert size < 2048, size  # bounded, whatever was received
        assert set(stage.dropped) <= set(Drop)

        nodes = [swarm.node("0", "na"), swarm.node("1-2", "nb")]
        wait_until(lambda: obs.update().alive_nodes() == ["na", "nb"], 120, "both nodes alive")
        wait_until(
            lambda: all(node_episodes(swarm, n) >= 2 for n in ("na", "nb")),
            120,
            "both nodes training",
        )
        # 2. a stop command that the server never sent
        s.put(k.control, encode(ControlMsg(run=run, command="stop", reason="hostile")))
        # 3. final weights whose node names a path outside the server folder
        state = {"actor": {}, "critics": {}}
        for node in ("../../../../" + str(swarm.tmp / "evil").lstrip("/"), "../common"):
            raw = FinalWeightsMsg.model_construct(
                run=run, node=node, uav_ids=[0], epoch=stage.epoch, state=state
            )
            s.put(k.final_weights("na"), encode(raw))
        # ... or the name of a real node on another's key, or a node that never joined
        s.put(
            k.final_weights("na"),
            encode(
                FinalWeightsMsg(run=run, node="nb", uav_ids=[1], epoch=stage.epoch, state=state)
            ),
        )
        # (a stranger never holds a token; the ghost's token comes later, and the server may
        # see it before messages sent earlier: no order between two subscriptions)
        s.put(
            k.final_weights("stranger"),
            encode(
                FinalWeightsMsg(
                    run=run, node="stranger", uav_ids=[0], epoch=stage.epoch, state=state
                )
            ),
        )
        # 4. a forged evaluation (never joined; then joined but claiming others' UAVs)
        s.put(k.evaluation("stranger"), forged_goal_eval(swarm, stage.epoch, node="stranger"))
        token = s.liveliness().declare_token(k.alive_node("ghost"))
        forged = forged_goal_eval(swarm, stage.epoch)

        def counted() -> dict:
            # sent again until counted: the server may see it before the ghost's token, which
            # counts it as not joined
            s.put(k.evaluation("ghost"), forged)
            drops = stage_of(s, swarm)[0].dropped
            need = (Drop.INVALID, Drop.WRONG_NODE, Drop.NOT_JOINED, Drop.NOT_ASSIGNED)
            return drops if all(drops.get(r, 0) for r in need) else {}

        wait_until(counted, 60, "the server counting every forgery", every=0.5)
        token.undeclare()
        # the forged evaluations were refused: only UAVs of nodes done training are in
        stage, _ = stage_of(s, swarm)
        done = {0} if node_episodes(swarm, "na") == LONG_EPISODES else set()
        done |= {1, 2} if node_episodes(swarm, "nb") == LONG_EPISODES else set()
        assert set(stage.evaluated) <= done

        def refused_stop() -> bool:
            snap = obs.update(0.1).snapshot()
            return all(
                snap["nodes"].get(n, {}).get("dropped", {}).get(Drop.NOT_THE_SERVER)
                for n in ("na", "nb")
            )

        wait_until(refused_stop, 30, "the nodes refusing the unconfirmed stop")
    assert server.wait(240) == 0, server.text()[-3000:]
    for n in nodes:
        assert n.wait(60) == 0, n.text()[-3000:]
    for n in ("na", "nb"):  # never stopped by the foreign command: every episode flown
        assert node_episodes(swarm, n) == LONG_EPISODES
        assert "stopped" not in (swarm.tmp / f"{n}.0.log").read_text().splitlines()[-1]
    assert not (swarm.tmp / "evil").exists() and not Path("/evil").exists()
    assert sorted(p.name for p in (out / "final").iterdir()) == ["na", "nb"]
    assert load_checkpoint(out / "common") is not None  # its own checkpoint intact
    ev = read_eval_file(out / "eval.json")  # the real nodes' evaluation, taken at the end
    assert [u.id for u in ev.uavs] == [0, 1, 2]
    assert all(len(u.path) > 2 for u in ev.uavs)  # flown, not the forged straight lines


def test_a_node_takes_nothing_from_queryables_that_are_not_its_server(swarm: Swarm) -> None:
    """Foreign queryables answer stage, weights and buffer info while the real server is in
    its common stage: the node waits for its server and trains from that server's weights."""
    k, run = swarm.keys, swarm.keys.prefix
    agent = EnsembleDDPG(1, 2, 3, AgentConfig(hidden=[16, 16]), seed=123)
    state = tree_to_wire(agent.state_dict())
    fake = state_digest(state)
    server = swarm.server([*TINY, "common.iterations=1500", "common.checkpoint_every=500"])
    with (
        swarm.observer() as obs,
        open_session(ZenohOptions(mode="client", connect=[swarm.endpoint])) as s,
    ):
        zid = str(s.zid())
        answers = {
            k.stage: encode(
                StageMsg(
                    run=run, stage="serving", weights_version=1, epoch=fake, server=zid, n_uavs=3
                )
            ),
            k.weights: encode(WeightsMsg(run=run, version=1, epoch=fake, state=state)),
            k.buffer_info: encode(
                BufferInfoMsg(run=run, version=1, epoch=fake, size=0, chunk_rows=10)
            ),
        }
        handles = [
            s.declare_queryable(key, lambda q, raw=raw: q.reply(q.key_expr, raw))
            for key, raw in answers.items()
        ]

        def real_stage() -> str:
            got = query(s, k.stage, StageMsg, run, timeout=1.0, repliers=lambda z: z != zid)
            return got[0].msg.stage if got else ""

        wait_until(lambda: real_stage() == "common", 60, "the server in its common stage")
        node = swarm.node("0-2", "nall")

        def refused() -> int:
            snap = obs.update(0.1).snapshot()
            return snap["nodes"].get("nall", {}).get("dropped", {}).get(Drop.NOT_THE_SERVER, 0)

        wait_until(refused, 60, "the node refusing the foreign replies")
        assert real_stage() == "common"  # it did so while its server was still busy
        assert server.wait(240) == 0, server.text()[-3000:]
        for h in handles:
            h.undeclare()
    assert node.wait(60) == 0, node.text()[-3000:]
    fetched = json.loads((swarm.tmp / "nall" / "fetched" / "checkpoint.json").read_text())["meta"]
    assert fetched["epoch"] != fake and fetched["server"] != zid
    assert f"joined server {fetched['server']}" in node.text()
    ev = read_eval_file(swarm.tmp / "server" / "eval.json")  # of the served epoch, so accepted
    assert [u.id for u in ev.uavs] == [0, 1, 2]


def test_the_server_rescoring_accepts_flown_paths_and_refuses_forged_ones(tmp_path: Path) -> None:
    from common.sim.eval_file import eval_file_from_rollout
    from common.sim.evaluation import fly

    swarm = Swarm(tmp_path)
    sc = load_scenario(str(swarm.scenario))
    env = EnvConfig(max_steps=30, route_step=None)
    agent = EnsembleDDPG(3, 2, 3, AgentConfig(hidden=[16, 16]), seed=0)
    roll = fly(sc, env, agent, sc.start_points[:, None, :], np.random.default_rng(0))
    flown = eval_file_from_rollout(roll, sc.start_points, "tiny", "rvsddpg").uavs
    assert {u.outcome for u in flown} - {"goal"}  # not only easy cases
    assert [check_uav(u, sc, env) for u in flown] == [None, None, None]

    msg = decode(forged_goal_eval(swarm, "ab"), EvalMsg, swarm.keys.prefix)
    straight = [EvalUAV.model_validate(u) for u in msg.evaluation["uavs"]]
    assert all("longest" in check_uav(u, sc, env) for u in straight)  # one 4-unit step
    u = straight[0]  # the same line cut into steps that the config allows: it hits the disc
    cut = np.linspace(u.start, u.path[-1], 5)
    length = float(np.linalg.norm(np.diff(cut, axis=0), axis=1).sum())
    short_steps = u.model_copy(update={"path": cut.tolist(), "length": length, "steps": 4})
    assert "claims goal, the path ends in collision" in check_uav(short_steps, sc, env)
    f = flown[0]
    assert "return" in check_uav(f.model_copy(update={"return_": f.return_ + 1.0}), sc, env)
    other = f.model_copy(update={"id": 1})
    assert "is not its start" in check_uav(other, sc, env)
    moved = f.model_copy(update={"outcome": "goal" if f.outcome != "goal" else "collision"})
    assert "claims" in check_uav(moved, sc, env)
