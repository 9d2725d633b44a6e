"""Queryables over real Zenoh sessions on loopback: who answered a wildcard query."""

from __future__ import annotations

import zenoh

from common.wire.keys import Keys
from common.wire.transport import ZenohOptions, open_session, serve
from rvsdrl.launch import free_port
from tests.swarm import wait_until


def replies(session: zenoh.Session, selector: str) -> dict[str, bytes]:
    got = session.get(
        selector,
        timeout=2.0,
        target=zenoh.QueryTarget.ALL,
        consolidation=zenoh.ConsolidationMode.NONE,
    )
    return {str(r.ok.key_expr): r.ok.payload.to_bytes() for r in got if r.ok is not None}


def test_each_node_answers_a_wildcard_query_on_its_own_key() -> None:
    """The server pulls missing evaluations with one query on ``node/*/eval``; each node's
    reply must come on its own key, which names the node (the server drops a message whose
    key names no node or another node: ``Drop.WRONG_NODE``). A handler that raises answers
    nothing and its queryable lives on."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    keys = Keys.of_run("queryables")
    calls = {"n1": 0}

    def flaky() -> bytes:
        calls["n1"] += 1
        if calls["n1"] == 1:
            raise ValueError("first call fails")
        return b"from n1"

    client = ZenohOptions(mode="client", connect=[endpoint])
    with (
        open_session(ZenohOptions(mode="router", listen=[endpoint])) as server,
        open_session(client) as n1,
        open_session(client) as n2,
    ):
        handles = [
            serve(n1, keys.evaluation("n1"), lambda q: flaky()),
            serve(n2, keys.evaluation("n2"), lambda q: b"from n2"),
            serve(n2, keys.final_weights("n2"), lambda q: None),
        ]
        got = wait_until(
            lambda: (r := replies(server, keys.evaluation())) and len(r) == 2 and r,
            30,
            "both nodes' replies",
        )
        assert got == {keys.evaluation("n1"): b"from n1", keys.evaluation("n2"): b"from n2"}
        assert {keys.node_of(k) for k in got} == {"n1", "n2"}
        assert calls["n1"] >= 2  # the first call raised; the queryable answered later ones
        assert replies(server, keys.final_weights()) == {}  # nothing yet: no reply
        for h in handles:
            h.undeclare()
