"""deploy/: the standalone router and the user/password configs work as documented."""

from __future__ import annotations

import signal
from pathlib import Path

import pytest

from common.transport import ZenohOptions, open_session
from tests.swarm import Proc, free_port, wait_until

ROOT = Path(__file__).resolve().parents[1]


def test_router_admits_known_users_only(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(ROOT)  # the configs name deploy/users.txt relative to the checkout
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    router = Proc("router", [str(ROOT / "deploy" / "router.py"), "--listen", ep,
                             "--zenoh-config", "deploy/router-auth.json5"], tmp_path / "router.log")  # fmt: skip
    try:
        wait_until(lambda: "listening" in router.text(), 60, "the router up")
        good = ZenohOptions(mode="client", connect=[ep], connect_timeout_ms=5000,
                            config_file="deploy/client-auth.json5")  # fmt: skip
        with open_session(good) as s:
            got = []
            sub = s.declare_subscriber("rvsdrl/x/t", lambda smp: got.append(smp.payload.to_bytes()))
            with open_session(good) as s2:
                wait_until(
                    lambda: (s2.put("rvsdrl/x/t", b"hi"), got)[1], 10, "a message via the router"
                )
            sub.undeclare()
        anonymous = ZenohOptions(mode="client", connect=[ep], connect_timeout_ms=2000)
        with pytest.raises(Exception), open_session(anonymous):  # noqa: B017, PT011 (a ZError)
            pass
        router.signal(signal.SIGINT)
        assert router.wait(20) == 0
        assert "stopped (SIGINT)" in router.text()
    finally:
        router.stop()


def test_small_run_config_is_the_launch_preset() -> None:
    from common.config import RunConfig, build_config
    from rvsdrl.launch import PRESETS

    from_file = build_config(RunConfig, ROOT / "deploy" / "run-small.toml")
    assert from_file == build_config(RunConfig, overrides=PRESETS["small"])
