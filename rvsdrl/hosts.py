"""Several hosts on one machine: network namespaces, each linked to one bridge.

``Hosts(["ground", "node-0", "node-1"])`` makes a namespace per host with an interface ``eth0``
at ``10.213.T.i/24``, linked to a bridge in the root namespace; processes run in a host with
``host.argv([...])`` (``ip netns exec``). A host's link can be impaired (``impair``: delay and
loss, both directions), cut and healed. Leaving the ``with`` block removes everything it made.

Two kinds of link (``kind=``; by default ``veth`` where the kernel has ``tc netem``, else
``user``):
- ``veth``: a veth pair; ``cut`` sets the bridge end down (the host sees its carrier go, as with
  a pulled cable); ``impair`` is ``tc netem`` on both ends.
- ``user``: two TAP devices and a ``userspace_link`` process carrying the frames between them
  with the delay and loss it is told; ``cut`` loses every frame (a silent black hole, as a broken
  line beyond the first switch). For kernels built without netem (``CONFIG_NET_SCH_NETEM``).

Needs root and iproute2 (``ip``, ``tc``); ``HostsError`` says which command failed and why.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path


class HostsError(RuntimeError):
    """A namespace, link or qdisc could not be made (not root, no iproute2, ...)."""


def sh(*argv: str, ns: str | None = None) -> None:
    """Run one iproute2 command (in namespace ``ns``); ``HostsError`` with its stderr."""
    cmd = (["ip", "netns", "exec", ns] if ns else []) + list(argv)
    try:
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=30)
    except FileNotFoundError as err:
        raise HostsError(f"{cmd[0]}: not found (install iproute2)") from err
    if done.returncode != 0:
        raise HostsError(f"{' '.join(cmd)}: {done.stderr.strip() or done.returncode}")


@dataclass
class Host:
    name: str
    ns: str  # the namespace
    addr: str  # its address on the swarm's subnet
    link: str  # its TAP device on the bridge (root namespace); ``link + "i"`` is its eth0
    control: Path = field(default=Path())  # the link's delay and loss (userspace_link)
    impairment: dict[str, float] = field(default_factory=lambda: {"delay_ms": 0, "loss_pct": 0})
    process: subprocess.Popen | None = None

    def argv(self, argv: list[str]) -> list[str]:
        """``argv`` run inside this host."""
        return ["ip", "netns", "exec", self.ns, *argv]


class Hosts:
    """Hosts by name, built on entry and removed on exit."""

    def __init__(self, names: list[str], tag: int | None = None, kind: str | None = None) -> None:
        if kind not in (None, "veth", "user"):
            raise ValueError(f"kind = {kind!r}: use 'veth' or 'user'")
        self.kind = kind
        self._gen = 0
        self.tag = _free_tag() if tag is None else tag
        self.bridge = f"rvb{self.tag}"
        self.folder = Path(tempfile.mkdtemp(prefix=f"rvsdrl-hosts{self.tag}-"))
        self.hosts = {
            name: Host(name, f"rv{self.tag}-{name}", f"10.213.{self.tag}.{i + 1}", f"rv{self.tag}h{i}")
            for i, name in enumerate(names)
        }  # fmt: skip

    def __getitem__(self, name: str) -> Host:
        return self.hosts[name]

    def __enter__(self) -> Hosts:
        try:
            self._build()
        except BaseException:
            self.remove()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.remove()

    def _build(self) -> None:
        taken = _namespaces() & {h.ns for h in self.hosts.values()}
        if taken:  # another run's hosts: refuse, and remove nothing of theirs
            self.hosts = {}
            raise HostsError(f"namespaces {sorted(taken)} exist already (another run?)")
        sh("ip", "link", "add", self.bridge, "type", "bridge")
        sh("ip", "link", "set", self.bridge, "up")
        if self.kind is None:
            self.kind = "veth" if has_netem(self.bridge) else "user"
        for i, h in enumerate(self.hosts.values()):
            sh("ip", "netns", "add", h.ns)
            if self.kind == "veth":
                sh(
                    "ip",
                    "link",
                    "add",
                    h.link,
                    "type",
                    "veth",
                    "peer",
                    "name",
                    "eth0",
                    "netns",
                    h.ns,
                )
            else:
                self._user_link(h, seed=self.tag * 100 + i)
            sh("ip", "addr", "add", f"{h.addr}/24", "dev", "eth0", ns=h.ns)
            sh("ip", "link", "set", "eth0", "up", ns=h.ns)
            sh("ip", "link", "set", "lo", "up", ns=h.ns)
            sh("ip", "link", "set", h.link, "master", self.bridge, "up")

    def _user_link(self, h: Host, seed: int) -> None:
        h.control = self.folder / f"{h.name}.json"
        self._control(h)
        h.process = subprocess.Popen(
            [sys.executable, "-m", "rvsdrl.userspace_link", h.link + "i", h.link,
             str(h.control), str(seed)],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        )  # fmt: skip
        if h.process.stdout.readline().strip() != "ready":
            raise HostsError(f"the link of {h.name}: {h.process.stdout.read()[-500:]}")
        sh("ip", "link", "set", h.link + "i", "netns", h.ns)
        sh("ip", "link", "set", h.link + "i", "name", "eth0", ns=h.ns)

    def remove(self) -> None:
        """Stop the links, delete the namespaces and the bridge (each whatever the others do)."""
        for h in self.hosts.values():
            if h.process is not None and h.process.poll() is None:
                h.process.terminate()
                try:
                    h.process.wait(10)
                except subprocess.TimeoutExpired:
                    h.process.kill()
                    h.process.wait(10)
            subprocess.run(["ip", "netns", "del", h.ns], capture_output=True)
        if self.hosts:
            subprocess.run(["ip", "link", "del", self.bridge], capture_output=True)
        shutil.rmtree(self.folder, ignore_errors=True)

    def _control(self, h: Host, loss_pct: float | None = None) -> None:
        """Tell the host's user link its delay and loss; return once it has them in force."""
        self._gen += 1
        data = dict(h.impairment) if loss_pct is None else {**h.impairment, "loss_pct": loss_pct}
        tmp = h.control.with_suffix(".tmp")
        tmp.write_text(json.dumps({**data, "gen": self._gen}))
        os.replace(tmp, h.control)
        if h.process is None:
            return  # not started yet: it reads the file when it starts
        applied = h.control.with_name(h.control.name + ".applied")
        end = time.monotonic() + 10
        while not (applied.exists() and applied.read_text() == str(self._gen)):
            if time.monotonic() > end or h.process.poll() is not None:
                raise HostsError(f"the link of {h.name} did not take its new settings")
            time.sleep(0.02)

    def cut(self, name: str) -> None:
        """Cut the host's link until ``heal``."""
        if self.kind == "veth":
            sh("ip", "link", "set", self[name].link, "down")
        else:
            self._control(self[name], loss_pct=100)

    def heal(self, name: str) -> None:
        if self.kind == "veth":
            sh("ip", "link", "set", self[name].link, "up")
        else:
            self._control(self[name])

    def impair(self, name: str, delay_ms: float, loss_pct: float) -> None:
        """Delay and loss on the host's link, in both directions (each frame, each way)."""
        h = self[name]
        h.impairment = {"delay_ms": delay_ms, "loss_pct": loss_pct}
        if self.kind == "user":
            self._control(h)
            return
        spec = ["netem", "delay", f"{delay_ms}ms", "loss", f"{loss_pct}%"]
        sh("tc", "qdisc", "replace", "dev", h.link, "root", *spec)
        sh("tc", "qdisc", "replace", "dev", "eth0", "root", *spec, ns=h.ns)

    def link_counts(self, name: str) -> dict[str, int]:
        """Frames the host's ``user`` link carried and lost (once the hosts are removed)."""
        p = self[name].process
        last = (
            p.stdout.read().strip().splitlines() if p is not None and p.poll() is not None else []
        )
        return json.loads(last[-1]) if last else {}

    def reaches(self, src: str, dst: str, port: int, timeout: float = 2.0) -> bool:
        """Whether a TCP connection from host ``src`` to ``dst``:``port`` is answered (refused
        counts: the host answered)."""
        probe = (
            "import socket,sys\n"
            "try: socket.create_connection((sys.argv[1], int(sys.argv[2])), timeout=float(sys.argv[3]))\n"
            "except ConnectionRefusedError: pass\n"
            "except OSError: sys.exit(1)"
        )
        argv = [sys.executable, "-c", probe, self[dst].addr, str(port), str(timeout)]
        return subprocess.run(self[src].argv(argv), capture_output=True).returncode == 0


def has_netem(dev: str) -> bool:
    """Whether the kernel has ``tc netem`` (tried on ``dev`` and taken off again)."""
    try:
        sh("tc", "qdisc", "add", "dev", dev, "root", "netem", "delay", "0ms")
    except HostsError:
        return False
    sh("tc", "qdisc", "del", "dev", dev, "root")
    return True


def _namespaces() -> set[str]:
    done = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True)
    return {line.split()[0] for line in done.stdout.splitlines() if line.strip()}


def _free_tag() -> int:
    """A tag (0-249) whose namespace names no other run uses, starting from this process's."""
    used = {n.split("-")[0].removeprefix("rv") for n in _namespaces() if n.startswith("rv")}
    start = os.getpid() % 250
    return next(
        ((start + i) % 250 for i in range(250) if str((start + i) % 250) not in used), start
    )
