"""Helpers for tests with real ground-server / uav-node processes on loopback."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from common.wire.keys import Keys
from common.wire.swarm_view import SwarmObserver
from common.wire.transport import ZenohOptions, open_session
from rvsdrl.launch import free_port

TINY_SCENARIO = """{"name": "tiny", "dim": 2, "bounds": [[0, 4], [0, 4]],
 "obstacles": [{"center": [2, 2], "radius": 0.5}], "goal": {"center": [3.5, 3.5], "radius": 0.4},
 "starts": [[0.5, 0.5], [0.5, 1.0], [1.0, 0.5]]}"""

TINY = [
    "common.iterations=150",
    "common.warmup_transitions=100",
    "common.checkpoint_every=50",
    "guidance.backup_every=50",
    "decentralized.episodes=6",
    "decentralized.updates_per_episode=2",
    "decentralized.warmup_transitions=10",
    "agent.hidden=[16, 16]",
    "agent.batch_size=32",
    "env.max_steps=20",
    "env.route_step=null",
]

# Nodes that train long enough for a test to act while they do (kill one, kill the server, send
# forgeries): an episode of TINY takes milliseconds, so 400 could all be done before a check.
# Every episode flown (no UAV stops early): the tests count them.
LONG_EPISODES = 1000
LONG = [
    *TINY,
    f"decentralized.episodes={LONG_EPISODES}",
    "decentralized.updates_per_episode=4",
    "decentralized.stop_patience=0",
    "decentralized.stop_margin=null",
]


def sets(overrides: list[str]) -> list[str]:
    return [x for o in overrides for x in ("--set", o)]


def wait_until(cond: Callable[[], object], timeout: float, what: str, every: float = 0.05):
    """Poll ``cond`` until it is truthy (returned) or fail after ``timeout`` seconds."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = cond()
        if value:
            return value
        time.sleep(every)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


class Proc:
    """A child process with its output in a log file; stopped by PID."""

    def __init__(self, name: str, args: list[str], log: Path) -> None:
        self.name, self.log = name, log
        self.file = log.open("w")
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        self.p = subprocess.Popen(
            [sys.executable, *args],
            stdout=self.file,
            stderr=subprocess.STDOUT,
            env=env,
            start_new_session=True,
        )

    @property
    def running(self) -> bool:
        return self.p.poll() is None

    def text(self) -> str:
        return self.log.read_text(errors="replace")

    def signal(self, sig: int) -> None:
        if self.running:
            os.kill(self.p.pid, sig)

    def wait(self, timeout: float) -> int:
        try:
            return self.p.wait(timeout)
        except subprocess.TimeoutExpired:
            raise AssertionError(
                f"{self.name} did not exit in {timeout:.0f} s; log:\n{self.text()[-3000:]}"
            ) from None

    def stop(self) -> None:
        if self.running:
            self.signal(signal.SIGKILL)
            self.p.wait(10)
        self.file.close()


class Swarm:
    """Processes of one test run: a server port, a run id, and every process started."""

    def __init__(self, tmp: Path, scenario: str = TINY_SCENARIO) -> None:
        self.tmp, self.port = tmp, free_port()
        self.run_id = f"t{self.port}"
        self.keys = Keys.of_run(self.run_id)
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.scenario = tmp / "scenario.json"
        self.scenario.write_text(scenario)
        self.procs: list[Proc] = []

    def server(self, overrides: list[str], *extra: str, name: str = "server") -> Proc:
        args = [
            "-m",
            "ground_server.main",
            "-s",
            str(self.scenario),
            "-o",
            str(self.tmp / "server"),
            "--listen",
            self.endpoint,
            "--run-id",
            self.run_id,
            "--linger",
            "0.5",
            *sets(overrides),
            *extra,
        ]
        return self._start(name, args)

    def node(self, ids: str, name: str, *extra: str, overrides: list[str] = ()) -> Proc:
        args = [
            "-m",
            "uav_node.main",
            "--uav-ids",
            ids,
            "--node-id",
            name,
            "-o",
            str(self.tmp / name),
            "--connect",
            self.endpoint,
            "--run-id",
            self.run_id,
            "--checkpoint-every",
            "2",
            "--lease-ms",
            "1000",
            *sets(list(overrides)),
            *extra,
        ]
        return self._start(name, args)

    def _start(self, name: str, args: list[str]) -> Proc:
        n = sum(p.name == name for p in self.procs)
        proc = Proc(name, args, self.tmp / f"{name}.{n}.log")
        self.procs.append(proc)
        return proc

    @contextmanager
    def observer(self) -> Iterator[SwarmObserver]:
        """A client session in the test process watching the swarm (waits for the router)."""
        with open_session(ZenohOptions(mode="client", connect=[self.endpoint])) as session:
            obs = SwarmObserver(session, self.keys)
            try:
                yield obs
            finally:
                obs.close()

    def stop_all(self) -> None:
        for p in self.procs:
            p.stop()
