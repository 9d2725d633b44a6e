"""Clean exits: waiting for a router honours SIGINT / SIGTERM and a timeout; a refused client
fails at once; a stopped training checkpoints, says so and resumes (real processes)."""

from __future__ import annotations

import json
import signal
import time
from pathlib import Path

import pytest

from common.checkpoint import load_checkpoint
from tests.swarm import TINY, TINY_SCENARIO, Proc, free_port, sets, wait_until

pytestmark = pytest.mark.timeout(240)
ROOT = Path(__file__).resolve().parents[1]


def node(tmp: Path, *extra: str) -> Proc:
    args = ["-m", "uav_node.main", "--uav-ids", "0", "-o", str(tmp / "node"), *extra]
    return Proc("node", args, tmp / "node.log")


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_node_waiting_for_its_router_stops_within_two_seconds(tmp_path: Path, sig) -> None:
    p = node(tmp_path, "--connect", f"tcp/127.0.0.1:{free_port()}")
    try:
        wait_until(lambda: "connecting" in p.text(), 60, "the node waiting for its router")
        t0 = time.monotonic()
        p.signal(sig)
        # the wait ends within one connect attempt (ATTEMPT_MS); the interpreter's exit after
        # it is not the node's to bound, and takes longer on a loaded machine
        wait_until(
            lambda: f"stopped: {sig.name}" in p.text(), 10, "the node saying it stopped", every=0.02
        )
        assert time.monotonic() - t0 < 2.0
        assert p.wait(10) == 128 + sig
        assert "Traceback" not in p.text()
    finally:
        p.stop()


def test_a_connect_timeout_ends_the_wait_with_one_line(tmp_path: Path) -> None:
    p = node(tmp_path, "--connect", f"tcp/127.0.0.1:{free_port()}", "--connect-timeout", "1.5")
    try:
        t0 = time.monotonic()
        assert p.wait(60) == 2
        assert "error: no router answered" in p.text() and "within 1.5 s" in p.text()
        assert "Traceback" not in p.text()
    finally:
        p.stop()
    assert time.monotonic() - t0 < 30  # start-up (imports) included


def test_a_node_without_credentials_fails_at_once(tmp_path: Path) -> None:
    from common.wire.credentials import init_secrets

    init_secrets(tmp_path / "secrets", nodes=1)
    ep = f"tcp/127.0.0.1:{free_port()}"
    router = Proc(
        "router",
        ["-m", "rvsdrl.cli", "router", "--listen", ep, "--security", "password",
         "--secrets", str(tmp_path / "secrets")],
        tmp_path / "router.log",
    )  # fmt: skip
    try:
        wait_until(lambda: "listening" in router.text(), 60, "the router up")
        p = node(tmp_path, "--connect", ep)  # waits for ever by default: the refusal ends it
        assert p.wait(60) == 2, p.text()
        assert "refused this session" in p.text() and "Traceback" not in p.text()
    finally:
        router.stop()


def sigterm_in_common_stage(tmp_path: Path, name: str, args: list[str], log: Path) -> Proc:
    """Start ``args``, SIGTERM it once its common stage has logged 20 iterations; the process
    (exited)."""
    p = Proc(name, args, tmp_path / f"{name}.log")
    try:
        wait_until(
            lambda: log.exists() and len(log.read_text().splitlines()) >= 20,
            120,
            "the common stage under way",
        )
        p.signal(signal.SIGTERM)
        p.wait(60)
    finally:
        p.stop()
    return p


def test_a_training_stopped_by_sigterm_checkpoints_says_so_and_resumes(tmp_path: Path) -> None:
    scenario = tmp_path / "tiny.json"
    scenario.write_text(TINY_SCENARIO)
    out = tmp_path / "run"
    cfg = [*TINY, "common.iterations=600", "common.checkpoint_every=500"]
    args = ["-m", "rvsdrl.cli", "train", "-s", str(scenario), "-o", str(out), *sets(cfg)]
    log = out / "common" / "common.jsonl"
    p = sigterm_in_common_stage(tmp_path, "train", args, log)
    assert p.p.returncode == 128 + signal.SIGTERM
    text = p.text()
    assert "stopped by SIGTERM: checkpoint of the common stage" in text and "Traceback" not in text
    _, meta = load_checkpoint(out / "common")
    done = len(log.read_text().splitlines())
    assert 20 <= meta["iteration"] == done < 600  # saved where it stopped, not at 500
    again = Proc("train2", args, tmp_path / "train2.log")
    try:
        assert again.wait(180) == 0, again.text()[-2000:]
    finally:
        again.stop()
    lines = [json.loads(x) for x in log.read_text().splitlines()]
    assert [m["iteration"] for m in lines] == list(range(1, 601))  # resumed, nothing redone twice
    assert (out / "eval.json").is_file()


def test_a_ground_server_stopped_in_its_common_stage_checkpoints_and_says_so(
    tmp_path: Path,
) -> None:
    scenario = tmp_path / "tiny.json"
    scenario.write_text(TINY_SCENARIO)
    out = tmp_path / "server"
    cfg = [*TINY, "common.iterations=5000", "common.checkpoint_every=5000"]
    args = [
        "-m",
        "ground_server.main",
        "-s",
        str(scenario),
        "-o",
        str(out),
        "--listen",
        f"tcp/127.0.0.1:{free_port()}",
        "--run-id",
        "sig",
        *sets(cfg),
    ]
    log = out / "common" / "common.jsonl"
    p = sigterm_in_common_stage(tmp_path, "server", args, log)
    assert p.p.returncode == 128 + signal.SIGTERM
    assert "stopped (SIGTERM): the common stage's checkpoint is in" in p.text()
    _, meta = load_checkpoint(out / "common")
    assert 20 <= meta["iteration"] == len(log.read_text().splitlines()) < 5000
