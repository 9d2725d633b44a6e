"""``rvsdrl launch``: a ground server and UAV node processes on this machine, with the monitor.

Processes are spawned (``subprocess``, never ``fork``: a forked Zenoh session hangs), each with
its own log under ``OUT/logs``. The launcher watches the swarm through a client session of its
own, stops every child by PID on Ctrl-C or on error, and at the end copies the server's
``eval.json`` to ``OUT/eval.json`` and draws the report pictures.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from common.config import ConfigError
from common.config_files import read_config_file
from common.memory import MEMORY_FILE, peak_rss_of, read_memory
from common.sim.eval_file import EvalFile, read_eval_file
from common.sim.scenario import Scenario, save_scenario
from common.wire.credentials import init_secrets
from common.wire.keys import Keys
from common.wire.security import Security, SecurityMode, zenoh_settings
from common.wire.swarm_view import SwarmObserver
from common.wire.transport import ConnectStopped, StopFlag, ZenohOpenError, ZenohOptions, zenoh_open

# Budgets of the presets (``--preset``): ``key=value`` fields under the config file and ``--set``.
# "default" is the config defaults (common.config.RunConfig), which are not the paper's budget
# (5,000 common + 35,000 decentralized episodes).
PRESETS: dict[str, list[str]] = {
    # ./dev.sh demo: 100 UAVs trained to a greedy completeness of ~1.0 in under 5 minutes on 2
    # cores (at most 150 episodes: each node ends once all its UAVs have stopped, stop_patience)
    "demo": ["common.iterations=14000", "decentralized.episodes=150"],
    "small": [
        "common.iterations=8000",
        "common.checkpoint_every=2000",
        "decentralized.episodes=30",
        "decentralized.updates_per_episode=20",
        "decentralized.checkpoint_every=10",
    ],
    "default": [],
    # the paper's episode counts: 5,000 common (read here as RRG iterations) + 35,000 decentralized
    # episodes; at 100 UAVs about 21 hours on 2 cores (2.2 s an episode of 50 updates)
    "paper-episodes": ["common.iterations=5000", "decentralized.episodes=35000"],
}

# Names no longer accepted, with the reason given to whoever still uses them.
RETIRED_PRESETS: dict[str, str] = {
    "paper": "'paper' was the config defaults, not the paper's budget (5,000 common +"
    " 35,000 decentralized episodes); use --preset default for the config defaults or"
    " --preset paper-episodes for the paper's episode counts",
}


def _file_sets(data: dict[str, Any], key: str) -> bool:
    """Whether the config file's ``data`` sets the dotted ``key`` (or a value above it)."""
    node: Any = data
    for part in key.split("."):
        if not isinstance(node, dict):
            return True  # the file sets a parent of the key to a plain value: its value stands
        if part not in node:
            return False
        node = node[part]
    return True


def launch_overrides(
    preset: str, config_file: str | Path | None, sets: list[str] | None, seed: int | None
) -> list[str]:
    """The ``--set`` fields of a launch, to be applied over ``config_file``.

    Precedence: preset < config file < ``sets`` (``--set``) < ``seed`` (``--seed``). The preset's
    fields that the file sets are dropped, so the file's values stand; ``sets`` come after the
    file and win over it. Raises ``ConfigError`` for an unknown preset or an unreadable file.
    """
    if preset in RETIRED_PRESETS:
        raise ConfigError(f"--preset = {preset!r}: {RETIRED_PRESETS[preset]}")
    if preset not in PRESETS:
        raise ConfigError(f"--preset = {preset!r}: use one of {', '.join(PRESETS)}")
    data = read_config_file(config_file) if config_file is not None else {}
    kept = [o for o in PRESETS[preset] if not _file_sets(data, o.partition("=")[0].strip())]
    return [*kept, *(sets or []), *([f"seed={seed}"] if seed is not None else [])]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def split_ids(n: int, procs: int) -> list[list[int]]:
    """UAV ids 0..n-1 in ``procs`` contiguous, nearly equal groups."""
    procs = max(1, min(procs, n))
    base, extra = divmod(n, procs)
    groups, lo = [], 0
    for i in range(procs):
        hi = lo + base + (i < extra)
        groups.append(list(range(lo, hi)))
        lo = hi
    return groups


@dataclass
class LaunchPlan:
    scenario: Scenario
    out: Path
    procs: int
    variant: str = "rvsddpg"
    overrides: list[str] = field(default_factory=list)
    config: Path | None = None
    port: int | None = None
    run_id: str | None = None
    monitor: bool = True
    timeout_s: float | None = None
    security: SecurityMode = SecurityMode.OPEN
    secrets: Path | None = None  # default OUT/secrets (made or completed by deploy init)


class Children:
    """Started processes, stopped by PID (SIGINT first, SIGKILL after a grace period)."""

    def __init__(self) -> None:
        self.procs: dict[str, subprocess.Popen] = {}
        self.peak_rss: dict[str, int] = {}  # largest resident size seen of each (Linux)
        self._files = []

    def watch_memory(self) -> None:
        """Read each running child's peak resident size (its VmHWM) into ``peak_rss``."""
        for name, p in self.procs.items():
            peak = peak_rss_of(p.pid) if p.poll() is None else None
            if peak is not None:
                self.peak_rss[name] = max(peak, self.peak_rss.get(name, 0))

    def start(self, name: str, args: list[str], log: Path) -> subprocess.Popen:
        log.parent.mkdir(parents=True, exist_ok=True)
        f = log.open("w")
        self._files.append(f)
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        p = subprocess.Popen(
            [sys.executable, *args],
            stdout=f,
            stderr=subprocess.STDOUT,
            env=env,
            start_new_session=True,
        )
        self.procs[name] = p
        return p

    def stop(self, grace_s: float = 10.0) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                os.kill(p.pid, signal.SIGINT)
        end = time.monotonic() + grace_s
        for p in self.procs.values():
            try:
                p.wait(max(0.1, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                os.kill(p.pid, signal.SIGKILL)
                p.wait(5)
        for f in self._files:
            f.close()


def launch(plan: LaunchPlan, stop: StopFlag) -> EvalFile | None:
    """Run the swarm to its end (or ``stop``); the evaluation the server collected."""
    out = plan.out
    out.mkdir(parents=True, exist_ok=True)
    port = plan.port or free_port()
    run_id = plan.run_id or f"launch-{port}"
    sec = _security(plan)
    endpoint = f"{'tls' if sec.tls else 'tcp'}/127.0.0.1:{port}"
    kids = Children()
    for stale in (out / "nodes").glob(f"node-*/{MEMORY_FILE}"):  # of an earlier launch here
        stale.unlink()
    try:
        server = _start_swarm(plan, kids, run_id, endpoint, sec)
        watch = {"extra": zenoh_settings(sec, "monitor", router=False, connect=[endpoint])}
        session = _watch_session(server, endpoint, stop, out / "logs" / "server.log", watch)
        if session is None:
            return None
        with session:
            _watch(plan, kids, server, session, run_id, stop)
    finally:
        kids.stop()
        _write_launch_memory(out, kids.peak_rss)
    if not (out / "server" / "eval.json").is_file():
        return None
    shutil.copy(out / "server" / "eval.json", out / "eval.json")
    return read_eval_file(out / "eval.json")


def _write_launch_memory(out: Path, peak_rss: dict[str, int]) -> dict[str, Any] | None:
    """``out/memory.json``: every process's peak resident size, their sum, and what a UAV costs
    on top of what its node's UAVs share (from the nodes' own ``memory.json``)."""
    nodes = {p.name: m for p in sorted((out / "nodes").glob("node-*")) if (m := read_memory(p))}
    if not peak_rss and not nodes:
        return None
    uavs = sum(m["uavs"] for m in nodes.values())

    def per_uav(key: str) -> float | None:
        return sum(m[key] * m["uavs"] for m in nodes.values()) / uavs if uavs else None

    info = {
        "processes": len(peak_rss),
        "uavs": uavs,
        "peak_rss_bytes": peak_rss,
        "peak_rss_bytes_sum": sum(peak_rss.values()),
        **{
            k: per_uav(k)
            for k in (
                "rss_bytes_per_uav",
                "checkpoint_bytes_per_uav",
                "replay_bytes_per_uav",
                "agent_bytes_per_uav",
            )
        },
    }
    (out / MEMORY_FILE).write_text(json.dumps(info, indent=1))
    return info


def _security(plan: LaunchPlan) -> Security:
    """The launch's security: outside open mode, the secrets folder (OUT/secrets by default)
    made or completed with a credential for every node of this launch."""
    if plan.security is SecurityMode.OPEN:
        return Security()
    secrets = plan.secrets or plan.out / "secrets"
    init_secrets(secrets, nodes=plan.procs)
    return Security(mode=plan.security, secrets=secrets)


def _start_swarm(plan: LaunchPlan, kids: Children, run_id: str, endpoint: str, sec: Security):
    """The ground server (embedded router on ``endpoint``) and the node processes."""
    out = plan.out
    scenario_file = out / "scenario.json"
    save_scenario(plan.scenario, scenario_file)
    sets = [x for o in plan.overrides for x in ("--set", o)]
    if plan.config is not None:
        sets = ["--config", str(plan.config), *sets]
    common = ["--run-id", run_id, "--threads", "1", "--security", sec.mode.value]
    if sec.secrets is not None:
        common += ["--secrets", str(sec.secrets)]
    server = kids.start(
        "server",
        [
            "-m",
            "ground_server.main",
            "-s",
            str(scenario_file),
            "-o",
            str(out / "server"),
            "--variant",
            plan.variant,
            "--listen",
            endpoint,
            *common,
            *sets,
        ],
        out / "logs" / "server.log",
    )
    for i, ids in enumerate(split_ids(len(plan.scenario.starts), plan.procs)):
        name = f"node-{i}"
        kids.start(
            name,
            [
                "-m",
                "uav_node.main",
                "--uav-ids",
                f"{ids[0]}-{ids[-1]}",
                "--node-id",
                name,
                "-o",
                str(out / "nodes" / name),
                "--connect",
                endpoint,
                *common,
            ],
            out / "logs" / f"{name}.log",
        )
    return server


def _watch_session(server, endpoint: str, stop: StopFlag, log: Path, secured: dict[str, Any]):
    """A client session of the launcher (as the monitor), once the server's router is up
    (None on stop)."""
    while True:  # the server's router comes up within seconds, unless the server failed
        if server.poll() is not None:
            raise RuntimeError(f"the ground server exited at start; see {log}")
        try:
            opts = ZenohOptions(mode="client", connect=[endpoint], connect_timeout_s=1.0, **secured)
            return zenoh_open(opts, stop)
        except ConnectStopped:
            return None
        except ZenohOpenError:  # no router yet
            if stop:
                return None


def _watch(plan: LaunchPlan, kids: Children, server, session, run_id: str, stop: StopFlag):
    """The live monitor until the server ends (or a timeout, a stop, a failed child)."""
    from rich.console import Console
    from rich.live import Live

    from rvsdrl.monitor import render

    deadline = None if plan.timeout_s is None else time.monotonic() + plan.timeout_s
    obs = SwarmObserver(session, Keys.of_run(run_id))
    try:
        with Live(
            render(obs.view.snapshot()),
            console=Console(),
            refresh_per_second=4,
            transient=False,
            auto_refresh=plan.monitor,
        ) as live:
            while server.poll() is None and not stop:
                if deadline is not None and time.monotonic() > deadline:
                    stop.set("launch timeout")
                    break
                obs.update(0.25)
                kids.watch_memory()
                if plan.monitor:
                    live.update(render(obs.view.snapshot()))
                dead = [n for n, p in kids.procs.items() if p.poll() not in (None, 0)]
                if dead:
                    raise RuntimeError(f"{', '.join(dead)} failed; see {plan.out / 'logs'}")
            live.update(render(obs.update(0.1).snapshot()))
    finally:
        obs.close()


def report_launch(out: Path, rrt_budget: float = 0.2) -> list[Path]:
    """The report pictures of a finished launch (the server folder is a run folder)."""
    from rvsdrl.report import make_report

    return make_report([out / "server"], out / "report", rrt_budget)
