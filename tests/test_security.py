"""Security modes (README: Security) with a real router process: who may connect, and what
the access policy lets each credential write."""

from __future__ import annotations

import signal
import stat
from pathlib import Path

import pytest

from common.wire.credentials import init_secrets
from common.wire.security import Security, SecurityError, zenoh_settings
from common.wire.transport import ZenohOpenError, ZenohOptions, open_session
from tests.swarm import Proc, free_port, wait_until

ROOT = Path(__file__).resolve().parents[1]


def test_deploy_init_writes_private_secrets_and_adds_without_replacing(tmp_path: Path) -> None:
    folder = tmp_path / "secrets"
    assert init_secrets(folder, nodes=2) == ["ground", "router", "monitor", "node-0", "node-1"]
    before = {p: p.read_bytes() for p in folder.rglob("*") if p.is_file()}
    for p in [*folder.rglob("key.pem"), *folder.rglob("password"), folder / "ca.key",
              folder / "users.txt"]:  # fmt: skip
        assert stat.S_IMODE(p.stat().st_mode) == 0o600, p
    assert stat.S_IMODE(folder.stat().st_mode) == 0o700
    assert init_secrets(folder, nodes=3, names=["scout"]) == ["node-2", "scout"]
    for p, data in before.items():
        if p.name not in ("users.txt", "access.json5", "identities.json"):
            assert p.read_bytes() == data, p  # nothing replaced
    users = (folder / "users.txt").read_text().splitlines()
    assert sorted(u.split(":")[0] for u in users) == sorted(
        ["ground", "monitor", "node-0", "node-1", "node-2", "scout"]
    )  # the router logs in nobody
    with pytest.raises(ValueError, match="node name = 'ground'"):
        init_secrets(folder, names=["ground"])


def client(ep: str, sec: Security, name: str) -> ZenohOptions:
    extra = zenoh_settings(sec, name, router=False, connect=[ep])
    return ZenohOptions(mode="client", connect=[ep], connect_timeout_s=5.0, extra=extra)


def router(tmp: Path, ep: str, mode: str, secrets: Path) -> Proc:
    args = ["-m", "rvsdrl.cli", "router", "--listen", ep, "--security", mode,
            "--secrets", str(secrets)]  # fmt: skip
    proc = Proc("router", args, tmp / f"router-{mode}.log")
    wait_until(lambda: "listening" in proc.text() or not proc.running, 60, "the router up")
    assert proc.running, proc.text()
    return proc


@pytest.mark.parametrize("mode", ["password", "tls", "tls-password"])
def test_only_the_projects_credentials_connect(tmp_path: Path, mode: str) -> None:
    secrets, other = tmp_path / "secrets", tmp_path / "other"
    init_secrets(secrets, nodes=1)
    init_secrets(other, nodes=1)  # another project: its own CA and passwords
    proto = "tcp" if mode == "password" else "tls"
    ep = f"{proto}/127.0.0.1:{free_port()}"
    proc = router(tmp_path, ep, mode, secrets)
    try:
        with open_session(client(ep, Security(mode=mode, secrets=secrets), "node-0")):
            pass
        strangers = [Security(mode=mode, secrets=other)]  # another CA, or a wrong password
        if mode == "password":
            strangers.append(Security())  # no credentials at all
        for sec in strangers:
            with pytest.raises(ZenohOpenError), open_session(client(ep, sec, "node-0")):
                pass
        proc.signal(signal.SIGTERM)
        assert proc.wait(20) == 128 + signal.SIGTERM
    finally:
        proc.stop()


def test_the_router_refuses_what_a_credential_may_not_write(tmp_path: Path) -> None:
    """A node writes only its own keys, the monitor nothing, the server everything. A refused
    put, queryable or token reaches no one: what one session sends passes the router in order,
    so once an allowed message sent after it has arrived, the refused one would have too."""
    secrets = tmp_path / "secrets"
    init_secrets(secrets, nodes=2)
    ep = f"tls/127.0.0.1:{free_port()}"
    proc = router(tmp_path, ep, "tls-password", secrets)
    sec = Security(mode="tls-password", secrets=secrets)
    run = "rvsdrl/r"
    forged = [f"{run}/server/weights", f"{run}/server/control", f"{run}/server/stage",
              f"{run}/node/node-1/metrics", f"{run}/alive/server/x"]  # fmt: skip
    try:
        with (
            open_session(client(ep, sec, "ground")) as ground,
            open_session(client(ep, sec, "node-0")) as node,
            open_session(client(ep, sec, "monitor")) as monitor,
        ):
            got: list[tuple[str, bytes]] = []
            sub = ground.declare_subscriber(
                f"{run}/**", lambda s: got.append((str(s.key_expr), s.payload.to_bytes()))
            )
            seen: list[bytes] = []
            node_sub = node.declare_subscriber(
                f"{run}/server/weights", lambda s: seen.append(s.payload.to_bytes())
            )
            server_map = ground.declare_queryable(
                f"{run}/server/map", lambda q: q.reply(f"{run}/server/map", b"map")
            )

            def put_all(session, key: str, value: bytes) -> bool:
                for bad in forged:
                    session.put(bad, value)
                session.put(key, b"ok")
                return (key, b"ok") in got

            own = f"{run}/node/node-0/metrics"
            wait_until(lambda: put_all(node, own, b"forged"), 20, "node-0's own metrics")
            wait_until(
                lambda: (ground.put(forged[0], b"w"), b"w" in seen)[1], 20, "the node reading"
            )
            for bad in [*forged, f"{run}/node/node-0/status"]:
                monitor.put(bad, b"monitor")
            answers = [r.ok.payload.to_bytes() for r in monitor.get(f"{run}/server/map") if r.ok]
            assert answers == [b"map"]  # the monitor's query came after its puts
            assert not [k for k, v in got if v in (b"forged", b"monitor")]
            assert b"w" in seen  # (its own forged puts reach its own subscriber: no one else's)

            fake_map = node.declare_queryable(
                f"{run}/server/map", lambda q: q.reply(f"{run}/server/map", b"forged")
            )
            own_eval = node.declare_queryable(
                f"{run}/node/node-0/eval", lambda q: q.reply(f"{run}/node/node-0/eval", b"e")
            )
            wait_until(lambda: [r for r in ground.get(f"{run}/node/node-0/eval") if r.ok], 20,
                       "node-0's queryable")  # fmt: skip
            maps = [r.ok.payload.to_bytes() for r in ground.get(f"{run}/server/map") if r.ok]
            assert maps == [b"map"]
            tokens = [node.liveliness().declare_token(k) for k in (
                f"{run}/alive/server/fake", f"{run}/alive/node/node-1", f"{run}/alive/node/node-0")]  # fmt: skip

            def alive() -> set[str]:
                return {str(r.ok.key_expr) for r in ground.liveliness().get(f"{run}/alive/**")
                        if r.ok}  # fmt: skip

            wait_until(lambda: f"{run}/alive/node/node-0" in alive(), 20, "node-0's token")
            assert alive() == {f"{run}/alive/node/node-0"}
            for x in (*tokens, fake_map, own_eval, server_map, sub, node_sub):
                x.undeclare()
    finally:
        proc.stop()


def test_open_mode_listens_on_loopback_unless_told(tmp_path: Path) -> None:
    with pytest.raises(SecurityError, match="loopback only"):
        zenoh_settings(Security(), "ground", router=True, listen=["tcp/0.0.0.0:7447"])
    assert zenoh_settings(Security(), "ground", router=True, listen=["tcp/127.0.0.1:7447"]) == {}
    allowed = Security(allow_open_network=True)
    assert zenoh_settings(allowed, "ground", router=True, listen=["tcp/0.0.0.0:7447"]) == {}
    ep = f"tcp/0.0.0.0:{free_port()}"
    with pytest.raises(SecurityError, match="not tls"):
        zenoh_settings(Security(mode="tls", secrets=tmp_path), "node-0", False, None, [ep])
    with pytest.raises(SecurityError, match="not found"):
        zenoh_settings(Security(mode="password", secrets=tmp_path), "node-0", False, None, [ep])
