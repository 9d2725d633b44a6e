"""A trained swarm plans from starts it was not trained on: ``Swarm.load`` + ``plan``, in
Python and on the command line; every path is re-scored by ``path_return``."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from common.algorithm.algorithm1 import run_common_stage, run_training
from common.config_files import variant_config
from common.plan_service import PlanError, PlanService, ask_plan
from common.sim.path_score import path_return
from common.wire.keys import Keys
from common.wire.messages import Drop
from common.wire.transport import ZenohOptions, open_session
from rvsdrl import Swarm
from rvsdrl.launch import free_port
from tests.swarm import Proc, wait_until
from tests.test_train import TINY, small_map

NEW_STARTS = [[1.0, 2.5], [4.5, 1.0], [0.6, 5.0], [2.0, 0.4]]  # none is a training start


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("plan") / "run"
    cfg = variant_config("rvsddpg", overrides=[*TINY, "env.max_steps=30", "env.route_step=null"])
    run_training(small_map(3), cfg, out)
    return out


def test_plans_from_new_starts_are_scored_as_they_were_flown(run: Path) -> None:
    swarm = Swarm.load(run)
    assert swarm.uavs is not None and swarm.uavs.k == 3 and swarm.common is not None
    assert not list(run.rglob("events.out.tfevents.*"))  # tensorboard = false: no events
    one = swarm.plan([1.0, 2.5])  # one point
    batch = swarm.plan(np.array(NEW_STARTS))  # an array of points
    assert len(one) == 1 and len(batch) == len(NEW_STARTS)
    assert one[0].path == batch[0].path  # the same start, the same plan
    for p, start in zip(batch, NEW_STARTS, strict=True):
        assert p.start == start and p.path[0] == start
        scored = path_return(np.array(p.path), swarm.scenario, swarm.config.env)
        assert scored.ret == pytest.approx(p.ret, rel=1e-9, abs=1e-9)
        assert p.ret == pytest.approx(p.flown_return, rel=1e-6, abs=1e-6)
        assert p.policy.startswith(("uav:", "join:", "graph"))
        if p.outcome == "goal":
            assert scored.outcome.label == "goal"


def test_best_of_n_is_never_worse_than_the_nearest_uav_alone(run: Path) -> None:
    swarm = Swarm.load(run)
    best, nearest = swarm.plan(NEW_STARTS, "best:3"), swarm.plan(NEW_STARTS, "nearest")
    for b, n in zip(best, nearest, strict=True):
        assert (b.outcome == "goal") >= (n.outcome == "goal")
        if b.outcome == n.outcome == "goal":
            assert b.length <= n.length + 1e-9
    fixed = swarm.plan(NEW_STARTS, "uav:2")
    assert {p.policy for p in fixed} == {"uav:2"}
    assert {p.policy for p in swarm.plan(NEW_STARTS, "common")} == {"common"}
    assert swarm.act(NEW_STARTS).shape == (len(NEW_STARTS), 3)


@pytest.mark.parametrize(
    ("starts", "policy", "message"),
    [
        ([1.0, 2.0, 3.0], "best", "the map is 2-D"),
        ([3.0, 3.0], "best", "inside an obstacle"),
        ([7.0, 1.0], "best", "outside the box"),
        ([5.2, 5.2], "best", "inside the goal"),
        ([1.0, 2.5], "uav:3", "UAVs 0–2"),
        ([1.0, 2.5], "fastest", "use best"),
    ],
)
def test_bad_starts_and_policies_are_named(run: Path, starts, policy, message) -> None:
    with pytest.raises(ValueError, match=message):
        Swarm.load(run).plan(starts, policy)


def test_a_train_common_folder_plans_with_the_common_agent(tmp_path: Path) -> None:
    cfg = variant_config("rvsddpg", overrides=TINY)
    run_common_stage(small_map(3), cfg, tmp_path)
    swarm = Swarm.load(tmp_path)
    assert swarm.uavs is None and swarm.common is not None
    assert swarm.config.common.iterations == cfg.common.iterations
    assert [p.policy for p in swarm.plan(NEW_STARTS, "common")] == ["common"] * len(NEW_STARTS)
    with pytest.raises(ValueError, match="common agent only"):
        swarm.plan(NEW_STARTS)
    with pytest.raises(FileNotFoundError, match="not a run folder"):
        Swarm.load(tmp_path.parent)


def test_rvsdrl_plan_writes_one_entry_per_start_in_order(run: Path, tmp_path: Path) -> None:
    starts = tmp_path / "starts.json"
    starts.write_text(json.dumps(NEW_STARTS[1:]))
    out = tmp_path / "paths.json"
    args = [sys.executable, "-m", "rvsdrl.cli", "plan", str(run), "--start", "1,2.5",
            "--starts", str(starts), "--random", "5", "--out", str(out)]  # fmt: skip
    res = subprocess.run(args, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    entries = json.loads(out.read_text())
    assert [e["start"] for e in entries[:4]] == NEW_STARTS and len(entries) == 9
    assert set(entries[0]) == {"start", "path", "outcome", "length", "return", "policy"}
    bad = subprocess.run([*args[:5], "--start", "3,3"], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "inside an obstacle" in bad.stderr


def test_best_falls_back_to_further_uavs_and_its_work_is_bounded(run: Path) -> None:
    """best:1 flies the nearest UAV first and, where it fails, the next 2, then 4, ...: it
    reaches the goal wherever the nearest does; with max_flights = one round it is the nearest
    UAV's plan, or where that fails a join onto the swarm's paths or graph (no more flights)."""
    swarm = Swarm.load(run)
    starts = np.array([[x, y] for x in (0.4, 1.5, 2.6, 4.4) for y in (0.3, 1.8, 4.2)])
    starts = starts[~swarm.scenario.in_obstacle(starts) & ~swarm.scenario.in_goal(starts)]
    nearest = swarm.plan(starts, "nearest")
    one_round = swarm.plan(starts, "best:1", max_flights=len(starts))
    for o, n in zip(one_round, nearest, strict=True):  # returns re-scored in another batch
        same = (o.path, o.outcome, o.policy) == (n.path, n.outcome, n.policy)
        assert (same and o.ret == pytest.approx(n.ret, rel=1e-12)) or (
            n.outcome != "goal" and o.policy.startswith(("join:", "graph"))
        )
    cascade = swarm.plan(starts, "best:1")
    every = swarm.plan(starts, "best:3")  # all three UAVs at once
    for c, n, e in zip(cascade, nearest, every, strict=True):
        assert (c.outcome == "goal") >= (n.outcome == "goal")
        assert (c.outcome == "goal") == (e.outcome == "goal")  # all tried where needed


# ------------------------------------------------------------------ plans over Zenoh
def test_a_plan_query_over_loopback_returns_the_local_plans(run: Path) -> None:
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
            for a, b in zip(local, remote, strict=True):  # float64 as raw bytes: bit-identical
                assert np.array_equal(np.array(a.path), np.array(b.path))
        assert ask(NEW_STARTS[0])[0].as_dict() == swarm.plan(NEW_STARTS[0])[0].as_dict()
        cut = ask_plan(client, keys.plan, keys.prefix, NEW_STARTS, timeout=10, straighten=True)
        assert [p.as_dict() for p in cut] == [
            p.as_dict() for p in swarm.plan(NEW_STARTS, straighten=True)
        ]
        with pytest.raises(PlanError, match="inside an obstacle"):
            ask([3.0, 3.0])
        with pytest.raises(PlanError, match="use best"):
            ask(NEW_STARTS, "fastest")
        # a malformed query: the reason comes back, the service counts it and goes on
        got = client.get(keys.plan, payload=b"\x93garbage", timeout=10)
        reply = [r.ok.payload.to_bytes() for r in got if r.ok is not None]
        assert len(reply) == 1 and b"not_msgpack" in reply[0]
        assert service.dropped[Drop.NOT_MSGPACK] == 1
        assert service.answered == 6  # 4 policies, 1 point, 1 straightened; refusals are not
        service.close()


def _answered(ask, starts):
    """A query that reached the service: a PlanError of the service itself is raised."""
    try:
        return ask(starts)
    except PlanError as err:
        if "no plan service answered" in str(err) or "common agent only" in str(err):
            return None  # not up yet, or (a server) still planning with the common agent
        raise


def test_rvsdrl_serve_answers_rvsdrl_plan_connect(run: Path, tmp_path: Path) -> None:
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
        assert server.wait(30) == 128 + signal.SIGTERM
        assert "plan queries answered" in server.text()
    finally:
        server.stop()


def test_a_start_no_policy_brings_home_joins_a_uavs_own_path() -> None:
    """Untrained policies reach nothing; a start with a free line to a point of a UAV's path
    that reached the goal gets that straight segment and the rest of the path (policy join:J),
    scored as flown; a path that did not reach the goal is never joined."""
    from common.config import RunConfig
    from common.learning.agent import EnsembleDDPG

    sc = small_map(3)
    cfg = RunConfig()
    untrained = EnsembleDDPG(3, 2, 3, cfg.agent, seed=1)
    swarm = Swarm(sc, cfg, untrained, None)
    road = np.array([[0.5, 4.0], [2.0, 5.0], [3.5, 5.2], [4.9, 5.2]])  # ends in the goal disc
    swarm.use_paths([road[:2] * 0.9, road, road], [False, True, False])
    (plan,) = swarm.plan([0.4, 5.5])
    assert plan.outcome == "goal" and plan.policy == "join:1"
    joined = np.array(plan.path)
    assert (
        joined[0].tolist() == [0.4, 5.5]
        and sc.in_goal(joined[-1:] + 1e-9 * (sc.goal_center - joined[-1]))[0]
    )
    on_road = [i for i, p in enumerate(joined.tolist()) if p in road.tolist()]
    lead = joined[: on_road[0] + 1] if on_road else joined  # the straight segment: collinear
    d = lead - lead[0]
    assert np.allclose(d[:, 0] * d[-1, 1] - d[:, 1] * d[-1, 0], 0, atol=1e-9)
    assert all(np.linalg.norm(np.diff(lead, axis=0), axis=1) <= cfg.env.step_max + 1e-9)
    scored = path_return(joined, sc, cfg.env)
    assert scored.ret == pytest.approx(plan.ret, rel=1e-9) and scored.outcome.label == "goal"
    assert swarm.plan([0.4, 5.5], "nearest")[0].outcome != "goal"  # the policies alone fail
    swarm.use_paths([road, road, road], [False, False, False])  # no path reached the goal
    assert not swarm.plan([0.4, 5.5])[0].policy.startswith("join")


def test_a_start_no_uav_path_reaches_joins_the_common_graph(run: Path) -> None:
    """Where neither a policy nor a UAV's path brings a start home, it joins the common stage's
    graph: a free straight segment to a vertex, then the vertex's shortest graph route to the
    goal (policy "graph"), scored as flown; an edge through the disc (shorter) is no road."""
    from common.config import RunConfig
    from common.learning.agent import EnsembleDDPG

    sc = small_map(3)
    cfg = RunConfig()
    swarm = Swarm(sc, cfg, EnsembleDDPG(3, 2, 3, cfg.agent, seed=1), None)
    verts = np.array([[5.2, 5.2], [4.0, 5.0], [2.0, 4.5], [1.0, 3.0], [0.8, 0.7], [0.7, 0.9]])
    a, b = np.array([0, 1, 2, 4, 4]), np.array([1, 2, 3, 5, 0])  # 4-0 runs through the disc
    swarm.use_graph(verts, np.r_[a, b], np.r_[b, a])  # both ways, as the RRG grows them
    (plan,) = swarm.plan([0.6, 0.6])
    assert plan.outcome == "goal" and plan.policy == "graph"
    path = np.array(plan.path)
    on_graph = [p for p in verts[:4].tolist() if p in path.tolist()]
    assert [2.0, 4.5] in on_graph and [0.8, 0.7] not in path.tolist()
    assert all(np.linalg.norm(np.diff(path, axis=0), axis=1) <= cfg.env.step_max + 1e-9)
    scored = path_return(path, sc, cfg.env)
    assert scored.ret == pytest.approx(plan.ret, rel=1e-9) and scored.outcome.label == "goal"
    # a run folder's swarm carries its common stage's graph: a start the UAVs' policies and
    # paths do not serve still gets a path (here: every policy and path taken away)
    loaded = Swarm.load(run)
    assert loaded._graph is not None and len(loaded._graph.points) > 1
    loaded.uavs = EnsembleDDPG(3, 2, 3, cfg.agent, seed=1)
    loaded.use_paths([], [])
    far = loaded._graph.points[np.argsort(-loaded._graph.rest)[:2]]  # the farthest vertices
    got = loaded.plan(far)
    assert [(p.outcome, p.policy) for p in got] == [("goal", "graph")] * 2
    assert all(
        p.path[0] == s.tolist() and p.path[1] != p.path[0] for p, s in zip(got, far, strict=True)
    )


def test_evaluate_also_flies_random_starts_the_swarm_was_not_trained_on(run: Path) -> None:
    from common.sim.map_families import GoalReach
    from common.unseen import random_free_starts, read_unseen

    sc = Swarm.load(run).scenario
    starts = random_free_starts(sc, 200, seed=0, reachable=True)
    assert len(starts) == 200 and GoalReach(sc)(starts).all()
    assert not sc.in_obstacle(starts).any() and not sc.in_goal(starts).any()
    assert (random_free_starts(sc, 200, seed=0, reachable=True) == starts).all()  # seeded
    args = [sys.executable, "-m", "rvsdrl.cli", "evaluate", str(run), "--unseen", "200"]
    res = subprocess.run(args, capture_output=True, text=True, timeout=180)
    assert res.returncode == 0, res.stderr
    assert "200 random starts not trained on: nearest UAV" in res.stdout
    got = read_unseen(run)
    assert got["starts"] == 200 and set(got) >= {"nearest", "best"}
    swarm = Swarm.load(run)
    nearest = [p.outcome == "goal" for p in swarm.plan(starts, "nearest")]
    assert got["nearest"]["completeness"] == sum(nearest) / 200
    assert got["best"]["completeness"] >= got["nearest"]["completeness"]


def test_a_straightened_path_cuts_every_free_corner_and_keeps_clear_of_the_disc() -> None:
    from common.config import RunConfig
    from common.roadmap import straightened

    sc, env = small_map(3), RunConfig().env
    # a zigzag below the disc (centre (3, 3), radius 0.8), then up its right side to the goal
    zigzag = np.array([[0.5, 0.8], [1.0, 1.4], [1.5, 0.8], [2.0, 1.4], [2.5, 0.8], [3.0, 1.4],
                       [4.3, 1.6], [4.6, 3.0], [5.0, 4.4], [5.2, 5.2]])  # fmt: skip
    got = straightened(zigzag, sc, env)
    seg = np.diff(got, axis=0)
    length = np.linalg.norm(seg, axis=1)
    assert np.allclose(got[0], zigzag[0]) and (length <= env.step_max + 1e-9).all()
    assert length.sum() < 0.85 * np.linalg.norm(np.diff(zigzag, axis=0), axis=1).sum()
    scored = path_return(got, sc, env)
    assert scored.outcome.label == "goal", "every cut is free and the last one enters the goal"
    assert np.linalg.norm(got[-1] - sc.goal_center) == pytest.approx(sc.goal.radius, abs=1e-6)
    # the corner at the disc stays: no straight line from the start to the goal is free
    assert len(got) > 2 and not np.allclose(seg[0] / length[0], seg[-1] / length[-1])
    assert straightened(zigzag[:1], sc, env).shape == (1, 2)


def test_a_wide_detour_is_pulled_taut_round_the_disc() -> None:
    """A path that passes the disc 0.7 away (1.32 × the exact shortest) comes out within 3 % of
    the exact shortest, which wraps an arc of the disc that chords can only circumscribe: the
    cuts start and end anywhere on the path's segments, not only at its points."""
    from common.config import RunConfig
    from common.roadmap import path_length, straightened
    from rvsdrl.reference import exact_shortest_2d

    sc, env = small_map(3), RunConfig().env
    wide = np.array([[0.5, 0.8], [4.5, 1.0], [5.1, 5.0]])
    exact = exact_shortest_2d(sc, wide[0]).length
    assert path_length(wide) > 1.3 * exact
    got = straightened(wide, sc, env)
    assert path_length(got) < 1.03 * exact
    assert path_return(got, sc, env).outcome.label == "goal"
    assert np.array_equal(got, straightened(wide, sc, env))  # seeded: the same every time


def test_plans_straightened_on_request_are_never_longer(run: Path) -> None:
    swarm = Swarm.load(run)
    flown = swarm.plan(NEW_STARTS)
    cut = swarm.plan(NEW_STARTS, straighten=True)
    for f, c in zip(flown, cut, strict=True):
        assert c.outcome == f.outcome and c.path[0] == f.path[0]
        if f.outcome == "goal":
            assert c.length <= f.length + 1e-9
            scored = path_return(np.array(c.path), swarm.scenario, swarm.config.env)
            assert scored.ret == pytest.approx(c.ret, rel=1e-9) and scored.outcome.label == "goal"
        else:
            assert c.path == f.path
