"""The outage drill: a secured swarm on three hosts, its links cut, delayed and lossy, its
server killed and restarted, then stopped; checks that nothing was lost or doubled.

Three network namespaces (``rvsdrl.hosts``): the ground server listens with TLS on its host's
address, ``node-0`` (UAV 0) and ``node-1`` (UAVs 1-2) train on theirs. In order: node-0's link
gets ``delay_ms`` and ``loss_pct`` (for the rest of the run); node-1's link is cut for
``cut_s`` (longer than the lease: the server sees node-1 leave) and healed; the server is killed
(SIGKILL) and restarted; the server is stopped (SIGTERM), which waits for the nodes' last
reports. Then every episode each node trained must be in the server's metrics log exactly once.
``rvsdrl deploy drill OUT`` runs it; ``tests/test_hosts.py`` too.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from common.wire.credentials import init_secrets
from rvsdrl.hosts import Hosts

SCENARIO = {
    "name": "drill", "dim": 2, "bounds": [[0, 4], [0, 4]],
    "obstacles": [{"center": [2, 2], "radius": 0.5}],
    "goal": {"center": [3.5, 3.5], "radius": 0.4},
    "starts": [[0.5, 0.5], [0.5, 1.0], [1.0, 0.5]],
}  # fmt: skip
# a small swarm that trains fast: the drill is about the network, not about learning
SMALL = [
    "common.iterations=150", "common.warmup_transitions=100", "common.checkpoint_every=50",
    "guidance.backup_every=50", "decentralized.episodes=100000",
    "decentralized.updates_per_episode=4", "decentralized.warmup_transitions=10",
    "decentralized.stop_patience=0", "decentralized.stop_margin=null", "agent.hidden=[16, 16]",
    "agent.batch_size=32", "env.max_steps=20", "env.route_step=null",
]  # fmt: skip
NODES = {"node-0": "0", "node-1": "1-2"}
PORT = 7447


@dataclass
class DrillOptions:
    out: Path
    lease_ms: int = 2000
    cut_s: float = 6.0
    delay_ms: float = 50.0
    loss_pct: float = 5.0
    phase_s: float = 4.0  # training between the faults
    timeout_s: float = 120.0  # for each wait
    security: str = "tls"  # or "open" (then on the hosts' addresses with --allow-open-network)
    overrides: list[str] = field(default_factory=lambda: list(SMALL))


@dataclass
class DrillResult:
    phases: list[tuple[str, float]] = field(default_factory=list)  # (what, seconds)
    checks: list[tuple[str, bool, str]] = field(default_factory=list)  # (what, ok, detail)

    @property
    def ok(self) -> bool:
        return bool(self.checks) and all(ok for _, ok, _ in self.checks)


class Drill:
    def __init__(self, opt: DrillOptions, hosts: Hosts) -> None:
        self.opt, self.hosts = opt, hosts
        self.out = opt.out
        self.secrets = opt.out / "secrets"
        proto = "tcp" if opt.security in ("open", "password") else "tls"
        self.endpoint = f"{proto}/{hosts['ground'].addr}:{PORT}"
        self.procs: list[subprocess.Popen] = []
        self.result = DrillResult()
        self._t = time.monotonic()

    # ----------------------------------------------------------------- processes
    def _start(self, host: str, module: str, args: list[str], log: Path) -> subprocess.Popen:
        sec = (["--security", "open", "--allow-open-network"] if self.opt.security == "open"
               else ["--security", self.opt.security, "--secrets", str(self.secrets)])  # fmt: skip
        argv = [sys.executable, "-m", module, *args, "--run-id", "drill", *sec]
        with log.open("a") as f:
            p = subprocess.Popen(self.hosts[host].argv(argv), stdout=f, stderr=subprocess.STDOUT,
                                 start_new_session=True)  # fmt: skip
        self.procs.append(p)
        return p

    def server(self, life: int) -> subprocess.Popen:
        sets = [x for o in self.opt.overrides for x in ("--set", o)]
        args = ["-s", str(self.out / "scenario.json"), "-o", str(self.out / "server"),
                "--listen", self.endpoint, "--linger", "0.5", *sets]  # fmt: skip
        return self._start("ground", "ground_server.main", args, self.out / f"server.{life}.log")

    def node(self, name: str) -> subprocess.Popen:
        args = ["--uav-ids", NODES[name], "--node-id", name, "-o", str(self.out / name),
                "--connect", self.endpoint, "--lease-ms", str(self.opt.lease_ms),
                "--checkpoint-every", "5"]  # fmt: skip
        return self._start(name, "uav_node.main", args, self.out / f"{name}.log")

    def stop_all(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.kill()
                p.wait(10)

    # ---------------------------------------------------------------------- waits
    def wait(self, cond: Callable[[], object], what: str) -> None:
        end = time.monotonic() + self.opt.timeout_s
        while not cond():
            if time.monotonic() > end:
                raise TimeoutError(f"{what}: not within {self.opt.timeout_s:.0f} s")
            time.sleep(0.1)

    def phase(self, what: str) -> None:
        now = time.monotonic()
        self.result.phases.append((what, round(now - self._t, 1)))
        self._t = now

    def episodes(self, node: str) -> int:
        path = self.out / "server" / "metrics.jsonl"
        if not path.exists():
            return 0
        return sum(f'"node":"{node}"' in line for line in path.read_text().splitlines())

    def log(self, name: str) -> str:
        path = self.out / f"{name}.log"
        return path.read_text(errors="replace") if path.exists() else ""

    def train_on(self) -> None:
        """Wait until both nodes report ``phase_s`` seconds' worth of new episodes."""
        before = {n: self.episodes(n) for n in NODES}
        end = time.monotonic() + self.opt.phase_s
        self.wait(lambda: time.monotonic() > end and all(self.episodes(n) > before[n] for n in NODES),
                  "both nodes reporting")  # fmt: skip

    # ---------------------------------------------------------------------- drill
    def run(self) -> DrillResult:
        h, opt = self.hosts, self.opt
        server = self.server(0)
        self.wait(lambda: h.reaches("node-0", "ground", PORT), "the server's router listening")
        nodes = {n: self.node(n) for n in NODES}
        self.wait(lambda: all(self.episodes(n) >= 5 for n in NODES), "both nodes training")
        self.phase("common stage, nodes joined over TLS and training")
        h.impair("node-0", opt.delay_ms, opt.loss_pct)
        self.train_on()
        self.phase(f"node-0's link: {opt.delay_ms:.0f} ms delay, {opt.loss_pct:.0f} % loss")
        h.cut("node-1")
        cut_at = time.monotonic()
        self.wait(
            lambda: "node node-1 left" in self.log("server.0"), "the server seeing node-1 leave"
        )
        self.wait(lambda: time.monotonic() - cut_at > opt.cut_s, "the cut")
        h.heal("node-1")
        self.wait(lambda: self.log("server.0").count("node node-1 joined") >= 2, "node-1 back")
        self.train_on()
        self.phase(f"node-1's link cut for {opt.cut_s:.0f} s (lease {opt.lease_ms} ms), healed")
        server.send_signal(signal.SIGKILL)
        server.wait(30)
        server = self.server(1)
        self.wait(lambda: self.log("server.1").count("joined") >= 2, "both nodes at the new server")
        self.train_on()
        self.phase("server killed (SIGKILL) and restarted")
        server.send_signal(signal.SIGTERM)
        codes = {"server": server.wait(opt.timeout_s)}
        codes |= {n: p.wait(opt.timeout_s) for n, p in nodes.items()}
        self.phase("server stopped (SIGTERM): waited for the nodes' last reports")
        self.check(codes)
        return self.result

    def check(self, codes: dict[str, int]) -> None:
        add = self.result.checks.append
        add(("exit codes: server 143, nodes 0", codes == {"server": 143, **dict.fromkeys(NODES, 0)},
             json.dumps(codes)))  # fmt: skip
        metrics = [json.loads(x) for x in (self.out / "server" / "metrics.jsonl").open()]
        for node, ids in NODES.items():
            own = [json.loads(x)["episode"] for x in (self.out / node / "train.jsonl").open()]
            got = sorted(m["episode"] for m in metrics if m["node"] == node)
            want = list(range(1, own[-1] + 1))
            extra = len(got) - len(set(got))
            add((f"{node} (UAVs {ids}): every episode 1-{own[-1]} exactly once", got == want,
                 f"{len(got)} lines, {extra} doubled, {len(set(want) - set(got))} missing"))  # fmt: skip
            text = self.log(node)
            add((f"{node} logged the server leaving and coming back",
                 "went away" in text and "is there again" in text, ""))  # fmt: skip
        add(("the server waited for every node's last report",
             "every node sent its last report" in self.log("server.1"), ""))  # fmt: skip


def run_drill(opt: DrillOptions) -> DrillResult:
    """Build the hosts, run the drill, remove the hosts; the phases and checks."""
    opt.out.mkdir(parents=True, exist_ok=True)
    (opt.out / "scenario.json").write_text(json.dumps(SCENARIO))
    with Hosts(["ground", *NODES]) as hosts:
        init_secrets(opt.out / "secrets", names=list(NODES), hosts=[hosts["ground"].addr])
        drill = Drill(opt, hosts)
        try:
            result = drill.run()
        finally:
            drill.stop_all()
    result.phases.insert(0, (f"three hosts, {hosts.kind} links", 0.0))
    counts = hosts.link_counts("node-0")
    if counts:
        lost = counts["lost"] / max(1, counts["lost"] + counts["carried"])
        result.phases.append((f"node-0's link lost {counts['lost']} of "
                              f"{counts['lost'] + counts['carried']} frames ({lost:.1%})", 0.0))  # fmt: skip
    return result
