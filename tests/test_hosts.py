"""Several hosts for real: network namespaces, links that delay, lose and break (root needed:
this test fails, not skips, where the namespaces cannot be made)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from rvsdrl.drill import DrillOptions, run_drill
from rvsdrl.hosts import Hosts, HostsError, has_netem
from tests.swarm import wait_until

pytestmark = pytest.mark.timeout(400)

ECHO = """
import socket
s = socket.socket(); s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
s.bind(("0.0.0.0", 9000)); s.listen(8)
while True:
    c, _ = s.accept(); c.sendall(c.recv(100)); c.close()
"""
RTT = """
import socket, sys, time
t = time.perf_counter(); c = socket.create_connection((sys.argv[1], 9000), timeout=5)
c.sendall(b"x"); c.recv(10); print(time.perf_counter() - t)
"""


def rtt(h: Hosts) -> float:
    return float(subprocess.check_output(h["b"].argv([sys.executable, "-c", RTT, h["a"].addr])))


@pytest.mark.parametrize("kind", ["veth", "user"])
def test_hosts_reach_each_other_and_their_links_delay_and_break(kind: str) -> None:
    with Hosts(["a", "b"], kind=kind) as h:
        echo = subprocess.Popen(h["a"].argv([sys.executable, "-c", ECHO]))
        try:
            wait_until(lambda: h.reaches("b", "a", 9000), 30, "the echo server in host a")
            h.cut("b")
            assert not h.reaches("b", "a", 9000, timeout=1.0)
            h.heal("b")
            wait_until(lambda: h.reaches("b", "a", 9000), 30, "host a again after the heal")
            plain = rtt(h)
            if kind == "veth" and not has_netem(h.bridge):
                with pytest.raises(HostsError, match="netem"):  # this kernel: no tc netem
                    h.impair("b", delay_ms=50, loss_pct=0)
                return
            h.impair("b", delay_ms=50, loss_pct=0)  # returns once the link has it in force
            slow = rtt(h)
            # connect and echo: two round trips, each 2 × 50 ms through the delayed link
            assert slow > plain + 0.18, (plain, slow)
        finally:
            echo.kill()
            echo.wait(10)
    gone = subprocess.run(["ip", "netns", "exec", h["a"].ns, "true"], capture_output=True)
    assert gone.returncode != 0  # removed


def test_a_secured_swarm_on_three_hosts_loses_and_doubles_nothing_across_outages(
    tmp_path: Path,
) -> None:
    result = run_drill(DrillOptions(out=tmp_path / "drill", timeout_s=90, phase_s=1.5, cut_s=3.0))
    failed = [c for c in result.checks if not c[1]]
    assert result.ok and not failed, (failed, result.phases)
    assert len(result.checks) == 6
    lost = next(p for p, _ in result.phases if p.startswith("node-0's link lost"))
    assert " 0 of" not in lost  # the lossy link did lose frames
