"""deploy/: the standalone router and the user/password configs work as documented."""

from __future__ import annotations

import signal
import time
from pathlib import Path

import pytest

from common.wire.transport import ZenohOpenError, ZenohOptions, open_session
from tests.swarm import Proc, free_port, wait_until

ROOT = Path(__file__).resolve().parents[1]


def test_router_admits_known_users_only(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(ROOT)  # the configs name deploy/users.txt relative to the checkout
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    router = Proc(
        "router",
        [
            str(ROOT / "deploy" / "router.py"),
            "--listen",
            ep,
            "--zenoh-config",
            "deploy/router-auth.json5",
        ],
        tmp_path / "router.log",
    )
    try:
        wait_until(lambda: "listening" in router.text(), 60, "the router up")
        good = ZenohOptions(
            mode="client",
            connect=[ep],
            connect_timeout_s=5.0,
            config_file="deploy/client-auth.json5",
        )
        with open_session(good) as s:
            got = []
            sub = s.declare_subscriber("rvsdrl/x/t", lambda smp: got.append(smp.payload.to_bytes()))
            with open_session(good) as s2:
                wait_until(
                    lambda: (s2.put("rvsdrl/x/t", b"hi"), got)[1], 10, "a message via the router"
                )
            sub.undeclare()
        # no credentials, waiting for ever: the refused handshake ends the wait at once
        anonymous = ZenohOptions(mode="client", connect=[ep], connect_timeout_s=None)
        t0 = time.monotonic()
        with pytest.raises(ZenohOpenError, match="refused this session"), open_session(anonymous):
            pass
        assert time.monotonic() - t0 < 10
        router.signal(signal.SIGINT)
        assert router.wait(20) == 128 + signal.SIGINT
        assert "stopped (SIGINT)" in router.text()
    finally:
        router.stop()


def test_small_run_config_is_the_launch_preset() -> None:
    from common.config import RunConfig
    from common.config_files import build_config
    from rvsdrl.launch import PRESETS

    from_file = build_config(RunConfig, ROOT / "deploy" / "run-small.toml")
    assert from_file == build_config(RunConfig, overrides=PRESETS["small"])
