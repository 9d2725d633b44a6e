"""Bad command-line input: one ``error: ...`` line on stderr naming the value, exit code 2.

Every command is a real process (``rvsdrl``, ``ground-server``, ``uav-node``,
``rvsdrl router``); they run side by side (each pays the torch import) and must fail before
any work starts: no traceback, no common stage, no waiting for a router that never comes.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import re
import socket
import subprocess
import sys
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import pytest
import torch

from common.sim.scenario import ScenarioError, scenario_from_dict

CUDA = torch.cuda.is_available()
LOG_LINE = re.compile(
    r"^\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d+ \S+ (DEBUG|INFO) "
)  # logging, not errors


@dataclass
class Ctx:
    """What the commands of one run share: a folder, a port in use, free ports, bad files."""

    dir: Path
    busy: int  # a port this test listens on
    free: list[int]  # ports nobody listens on
    bad: str  # a Zenoh JSON5 config with a syntax error
    missing: str  # a path that does not exist


def cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "rvsdrl.cli", *args]


_SERVER_DIRS = itertools.count()


def server(ctx: Ctx, *args: str) -> list[str]:
    out = ctx.dir / f"server-{next(_SERVER_DIRS)}"
    return [
        sys.executable,
        "-m",
        "ground_server.main",
        "--set",
        "common.iterations=10",
        "-o",
        str(out),
        *args,
    ]


def node(*args: str) -> list[str]:
    return [sys.executable, "-m", "uav_node.main", "--uav-ids", "0", *args]


def router(*args: str) -> list[str]:
    return [sys.executable, "-m", "rvsdrl.cli", "router", *args]


def scenario_file(ctx: Ctx, name: str, **change) -> str:
    """A scenario JSON with ``change`` applied (``NaN`` written as JSON's ``NaN``)."""
    data = {
        "dim": 2,
        "bounds": [[0, 10], [0, 10]],
        "obstacles": [{"center": [5, 5], "radius": 1}, {"center": [2, 8], "radius": 1}],
        "goal": {"center": [9, 9], "radius": 0.5},
        "starts": [[1, 1]],
    } | change
    return text_file(ctx, name, json.dumps(data))  # json.dumps writes float("nan") as NaN


NAN = float("nan")
Case = Callable[[Ctx], tuple[list[str], str] | None]  # (command, text its error line must hold)

CASES: dict[str, Case] = {
    # 1. endpoints and ports
    "server --listen nonsense": lambda c: (server(c, "--listen", "nonsense"), "'nonsense'"),
    "server --listen busy port": lambda c: (
        server(c, "--listen", f"tcp/127.0.0.1:{c.busy}"),
        f"tcp/127.0.0.1:{c.busy}",
    ),
    "server --listen no port": lambda c: (
        server(c, "--listen", "tcp/127.0.0.1"),
        "'tcp/127.0.0.1'",
    ),
    "server --listen tls, no key": lambda c: (  # refused by Zenoh itself: ZenohOpenError
        server(c, "--listen", f"tls/127.0.0.1:{c.free[0]}"),
        f"tls/127.0.0.1:{c.free[0]}",
    ),
    "server --connect nonsense": lambda c: (server(c, "--connect", "nonsense"), "'nonsense'"),
    "node --connect nonsense": lambda c: (node("--connect", "nonsense"), "'nonsense'"),
    "node --connect foo/": lambda c: (node("--connect", "foo/1.2.3.4:5"), "'foo/1.2.3.4:5'"),
    "monitor --connect nonsense": lambda c: (
        cli("monitor", "--once", "--connect", "nonsense"),
        "'nonsense'",
    ),
    "monitor, no router": lambda c: (
        cli("monitor", "--once", "--connect", f"tcp/127.0.0.1:{c.free[1]}"),
        f"tcp/127.0.0.1:{c.free[1]}",
    ),
    "router --listen nonsense": lambda c: (router("--listen", "nonsense"), "'nonsense'"),
    "router --listen busy port": lambda c: (
        router("--listen", f"tcp/127.0.0.1:{c.busy}"),
        f"tcp/127.0.0.1:{c.busy}",
    ),
    "router --listen quic, no key": lambda c: (
        router("--listen", f"quic/127.0.0.1:{c.free[2]}"),
        f"quic/127.0.0.1:{c.free[2]}",
    ),
    # 2. --zenoh-config: a missing file, a JSON5 syntax error
    "server --zenoh-config missing": lambda c: (server(c, "--zenoh-config", c.missing), c.missing),
    "server --zenoh-config bad": lambda c: (server(c, "--zenoh-config", c.bad), c.bad),
    "node --zenoh-config missing": lambda c: (node("--zenoh-config", c.missing), c.missing),
    "node --zenoh-config bad": lambda c: (node("--zenoh-config", c.bad), c.bad),
    "monitor --zenoh-config missing": lambda c: (
        cli("monitor", "--once", "--zenoh-config", c.missing),
        c.missing,
    ),
    "train --out a file": lambda c: (
        cli("train", "--out", text_file(c, "a-file.txt", "x")),
        "a-file.txt: that is a file",
    ),
    "train --out where nothing can be written": lambda c: (
        cli("train", "--out", "/proc/rvsdrl-x"),
        "/proc/rvsdrl-x: cannot write there",
    ),
    "train-common --out a file": lambda c: (
        cli("train-common", "--out", text_file(c, "b-file.txt", "x")),
        "b-file.txt: that is a file",
    ),
    "monitor --zenoh-config bad": lambda c: (
        cli("monitor", "--once", "--zenoh-config", c.bad),
        c.bad,
    ),
    "router --zenoh-config missing": lambda c: (router("--zenoh-config", c.missing), c.missing),
    "router --zenoh-config bad": lambda c: (router("--zenoh-config", c.bad), c.bad),
    "router --security bogus": lambda c: (router("--security", "bogus"), "'bogus'"),
    "router --security tls tcp": lambda c: (
        router(
            "--security", "tls", "--secrets", c.missing, "--listen", f"tcp/127.0.0.1:{c.free[0]}"
        ),
        "not tls",
    ),
    "router open on 0.0.0.0": lambda c: (
        router("--listen", f"tcp/0.0.0.0:{c.free[0]}"),
        "--allow-open-network",
    ),
    "node --security password no secrets": lambda c: (
        node("--security", "password"),
        "--secrets DIR",
    ),
    # 3. devices
    "train --device tpu": lambda c: (cli("train", "--device", "tpu"), "'tpu'"),
    "train --device cuda": lambda c: None if CUDA else (cli("train", "--device", "cuda"), "'cuda'"),
    "train --set agent.device=tpu": lambda c: (cli("train", "--set", "agent.device=tpu"), "'tpu'"),
    "server agent.device=cuda": lambda c: (
        None if CUDA else (server(c, "--set", "agent.device=cuda"), "'cuda'")
    ),
    # 4. unwritable outputs
    "export, no such folder": lambda c: (
        cli("scenario", "export", "default-2d", str(c.dir / "no" / "x.json")),
        str(c.dir / "no" / "x.json"),
    ),
    "export to a folder": lambda c: (
        cli("scenario", "export", "default-2d", str(c.dir)),
        str(c.dir),
    ),
    "show --out a folder": lambda c: (
        cli("scenario", "show", "default-2d", "--out", str(c.dir / "pic.png")),
        str(c.dir / "pic.png"),
    ),
    # 5. node overrides, checked before connecting (no router runs here: it would wait)
    "node --set episodes=x": lambda c: (node("--set", "decentralized.episodes=x"), "'x'"),
    "node --set agent.device=tpu": lambda c: (node("--set", "agent.device=tpu"), "'tpu'"),
    # 6. NaN in a scenario (rich markup once swallowed "[nan, 8]")
    "scenario NaN centre": lambda c: (
        cli(
            "scenario", "check", scenario_file(c, "c.json", goal={"center": [NAN, 8], "radius": 1})
        ),
        "goal.center = [nan, 8]",
    ),
    "scenario NaN radius": lambda c: (
        cli(
            "scenario", "check", scenario_file(c, "r.json", goal={"center": [9, 9], "radius": NAN})
        ),
        "goal.radius = nan",
    ),
    # 7. run and node ids: one key chunk
    "server --run-id a/b": lambda c: (server(c, "--run-id", "a/b"), "'a/b'"),
    "node --run-id a/b": lambda c: (node("--run-id", "a/b"), "'a/b'"),
    "node --node-id x/y": lambda c: (node("--node-id", "x/y"), "'x/y'"),
    "monitor --run-id too long": lambda c: (cli("monitor", "--once", "--run-id", "r" * 65), "rrrr"),
    # 8. experiment files: TOML syntax, a field of the wrong kind (a dotted key is a table)
    "experiment, bad TOML": lambda c: (
        cli("experiment", text_file(c, "x.toml", "name = ")),
        "x.toml",
    ),
    "experiment, dotted setting": lambda c: (
        cli("experiment", text_file(c, "y.toml", 'name = "y"\n[settings]\nown-0.25 = []\n')),
        "settings.own-0",
    ),
}


def text_file(ctx: Ctx, name: str, text: str) -> str:
    path = ctx.dir / name
    path.write_text(text)
    return str(path)


def _run(argv: list[str], cwd: Path) -> subprocess.CompletedProcess | Exception:
    env = {k: v for k, v in os.environ.items() if k not in ("RUST_LOG", "FORCE_COLOR")}
    try:
        return subprocess.run(argv, cwd=cwd, env=env, capture_output=True, text=True, timeout=90)
    except subprocess.TimeoutExpired as err:
        return err


@pytest.fixture(scope="module")
def results(tmp_path_factory: pytest.TempPathFactory):
    """Every case's command, run side by side: {case: (command, expected, result future)}."""
    base = tmp_path_factory.mktemp("cli-errors")
    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen(1)
    probes = [socket.socket() for _ in range(3)]
    for s in probes:
        s.bind(("127.0.0.1", 0))
    free = [s.getsockname()[1] for s in probes]
    for s in probes:
        s.close()
    (base / "bad.json5").write_text("{ mode: ")
    (base / "pic.png").mkdir()
    ctx = Ctx(base, busy.getsockname()[1], free, str(base / "bad.json5"), str(base / "nope.json5"))
    planned = {name: make(ctx) for name, make in CASES.items()}
    with ThreadPoolExecutor(max_workers=max(4, os.cpu_count() or 1)) as pool:
        futures: dict[str, tuple[list[str], str, Future] | None] = {
            name: None if plan is None else (*plan, pool.submit(_run, plan[0], base))
            for name, plan in planned.items()
        }
        yield futures
        pool.shutdown(cancel_futures=True)
    busy.close()


@pytest.mark.parametrize("case", list(CASES))
def test_bad_input_gives_one_error_line_and_exit_code_2(case: str, results) -> None:
    if results[case] is None:
        pytest.skip("this machine has CUDA")
    argv, expected, future = results[case]
    res = future.result()
    assert not isinstance(res, Exception), f"{argv} did not fail fast: {res}"
    assert "Traceback" not in res.stderr, res.stderr
    assert res.returncode == 2, (res.returncode, res.stderr)
    lines = [ln for ln in res.stderr.splitlines() if ln.strip() and not LOG_LINE.match(ln)]
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith("error: "), lines[0]
    assert expected in lines[0], lines[0]


def _scenario(**change) -> dict:
    return {
        "dim": 2,
        "bounds": [[0, 10], [0, 10]],
        "obstacles": [{"center": [5, 5], "radius": 1}] * 4,
        "goal": {"center": [9, 9], "radius": 0.5},
        "starts": [[1, 1]],
    } | change


NAN_FIELDS = [
    (
        _scenario(obstacles=[*_scenario()["obstacles"][:3], {"center": [5, 8], "radius": NAN}]),
        "obstacles[3].radius = nan: must be a finite number > 0",
    ),
    (
        _scenario(obstacles=[{"center": [5, NAN], "radius": 1}]),
        "obstacles[0].center = [5, nan]: must hold finite numbers",
    ),
    (
        _scenario(goal={"center": [9, 9], "radius": NAN}),
        "goal.radius = nan: must be a finite number > 0",
    ),
    (
        _scenario(goal={"center": [NAN, 9], "radius": 0.5}),
        "goal.center = [nan, 9]: must hold finite numbers",
    ),
    (_scenario(bounds=[[0, NAN], [0, 10]]), "bounds[0] = [0.0, nan] must be finite"),
    (_scenario(starts=[[1, 1], [math.inf, 1]]), "starts[1] = [inf, 1.0] must hold finite numbers"),
    (
        _scenario(obstacles=[{"center": [5, 5], "radius": -2}]),
        "obstacles[0].radius = -2: must be a finite number > 0",
    ),
]


@pytest.mark.parametrize(
    ("data", "message"), NAN_FIELDS, ids=[m.split(" =")[0] for _, m in NAN_FIELDS]
)
def test_non_finite_scenario_numbers_name_the_field_and_the_value(data: dict, message: str) -> None:
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(json.loads(json.dumps(data)), "s.json")  # through JSON's NaN
    assert str(info.value) == f"s.json: {message}"


def test_version_is_the_package_version() -> None:
    from importlib.metadata import version

    res = subprocess.run(cli("--version"), capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and res.stdout.strip() == f"rvsdrl {version('rvsdrl')}"


def test_config_show_lists_every_field_with_its_value_and_description() -> None:
    from common.config import RunConfig
    from common.config_files import variant_config
    from rvsdrl.config_commands import config_rows

    cfg = variant_config("ddpg-fs-0.6", overrides=["reading=as_written"])
    rows = config_rows(cfg)
    sections = [
        f for f, v in RunConfig.model_fields.items() if hasattr(v.annotation, "model_fields")
    ]
    n = sum(len(type(getattr(cfg, s)).model_fields) for s in sections)
    assert len(rows) == n + len(RunConfig.model_fields) - len(sections)
    assert all(desc for _, _, desc in rows), [f for f, _, d in rows if not d]
    values = {f: v for f, v, _ in rows}
    assert values["env.fixed_step"] == "0.6" and values["guidance.graph_targets"] == "false"
    res = subprocess.run(cli("config", "show", "--variant", "ddpg-fs-0.6", "--json"),
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    assert res.returncode == 0 and json.loads(res.stdout)["variant"] == "ddpg-fs-0.6"


def test_scenario_schema_is_the_scenario_models_json_schema() -> None:
    from common.sim.scenario import Scenario

    res = subprocess.run(cli("scenario", "schema"), capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and json.loads(res.stdout) == Scenario.model_json_schema()


def test_a_backwards_id_range_says_so() -> None:
    from uav_node.uav_ids import parse_ids

    with pytest.raises(ValueError, match="runs backwards: write 2-5"):
        parse_ids("5-2", 10)
    assert parse_ids("2-5,7", 10) == [2, 3, 4, 5, 7]
