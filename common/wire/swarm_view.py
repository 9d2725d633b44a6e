"""What is known of a running swarm: nodes alive, each UAV's last metrics, the server's stage.

Fed with decoded messages and liveliness changes by the ground server and by ``rvsdrl monitor``;
``snapshot()`` is the JSON the monitor prints (``--once --json``) and the table it draws.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import zenoh

from common.wire.keys import Keys
from common.wire.messages import EvalMsg, Message, MetricsMsg, StageMsg, StatusMsg
from common.wire.transport import Inbox, Presence, Received


@dataclass
class UavView:
    node: str
    episode: int = 0
    ret: float | None = None
    completeness: float | None = None
    last_seen: float = 0.0


@dataclass
class NodeView:
    alive: bool = False
    state: str = "unknown"
    uav_ids: list[int] = field(default_factory=list)
    episodes: int = 0
    dropped: dict[str, int] = field(default_factory=dict)
    reports: int = 0  # the node's last report number (StatusMsg.reports)
    unacknowledged: int = 0  # as the node knows it
    last_seen: float = 0.0


class SwarmView:
    """Folds messages into the current picture of the swarm."""

    def __init__(self) -> None:
        self.nodes: dict[str, NodeView] = {}
        self.uavs: dict[int, UavView] = {}
        self.stage: StageMsg | None = None
        self.evaluated: set[int] = set()
        self.servers: set[str] = set()  # Zenoh ids of the live server tokens
        self.server_alive = False

    def node(self, name: str) -> NodeView:
        return self.nodes.setdefault(name, NodeView())

    def set_alive(self, name: str, alive: bool) -> None:
        nv = self.node(name)
        nv.alive = alive
        nv.last_seen = time.time()

    def apply(self, msg: Message) -> None:
        now = time.time()
        if isinstance(msg, StageMsg):
            self.stage = msg
            self.evaluated |= set(msg.evaluated)
        elif isinstance(msg, MetricsMsg):
            nv = self.node(msg.node)
            nv.uav_ids, nv.last_seen = msg.uav_ids, now
            for i, uid in enumerate(msg.uav_ids):
                u = self.uavs.setdefault(uid, UavView(msg.node))
                u.node, u.episode, u.last_seen = msg.node, msg.episode, now
                u.ret, u.completeness = msg.returns[i], msg.completeness[i]
        elif isinstance(msg, StatusMsg):
            nv = self.node(msg.node)
            nv.state, nv.uav_ids, nv.episodes = msg.state, msg.uav_ids, msg.episodes
            nv.dropped, nv.reports, nv.last_seen = msg.dropped, msg.reports, now
            nv.unacknowledged = msg.unacknowledged
            for uid in msg.uav_ids:
                self.uavs.setdefault(uid, UavView(msg.node)).node = msg.node
        elif isinstance(msg, EvalMsg):
            self.evaluated |= {u["id"] for u in msg.evaluation.get("uavs", [])}

    def alive_nodes(self) -> list[str]:
        return sorted(n for n, v in self.nodes.items() if v.alive)

    def alive_uavs(self) -> list[int]:
        return sorted(uid for n in self.alive_nodes() for uid in self.nodes[n].uav_ids)

    def snapshot(self) -> dict[str, Any]:
        now = time.time()
        rets = [u.ret for u in self.uavs.values() if u.ret is not None]
        comps = [u.completeness for u in self.uavs.values() if u.completeness is not None]
        st = self.stage
        return {
            "stage": st.stage if st else "unknown",
            "server_alive": self.server_alive,
            "server_dropped": st.dropped if st else {},
            "progress": st.progress if st else 0.0,
            "n_uavs": st.n_uavs if st else len(self.uavs),
            "uavs_alive": len(self.alive_uavs()),
            "nodes_alive": self.alive_nodes(),
            "evaluated": len(self.evaluated),
            "swarm_return": sum(rets) / len(rets) if rets else None,
            "swarm_completeness": sum(comps) / len(comps) if comps else None,
            "nodes": {
                n: {
                    "alive": v.alive,
                    "state": v.state,
                    "uav_ids": v.uav_ids,
                    "episodes": v.episodes,
                    "dropped": v.dropped,
                    "reports": v.reports,
                    "unacknowledged": v.unacknowledged,
                }
                for n, v in sorted(self.nodes.items())
            },
            "uavs": [
                {
                    "uav_id": uid,
                    "node": u.node,
                    "alive": self.nodes.get(u.node, NodeView()).alive,
                    "episode": u.episode,
                    "return": u.ret,
                    "completeness": u.completeness,
                    "last_seen_s": round(now - u.last_seen, 1) if u.last_seen else None,
                }
                for uid, u in sorted(self.uavs.items())
            ],
        }


class SwarmObserver:
    """Subscriptions of one session that keep a ``SwarmView`` current (monitor, launch, tests)."""

    def __init__(self, session: zenoh.Session, keys: Keys) -> None:
        self.keys, self.view = keys, SwarmView()
        self.inbox = Inbox(keys.prefix)
        ib = self.inbox
        self._handles = [
            ib.subscribe(session, keys.stage, StageMsg),
            ib.subscribe(session, keys.metrics(), MetricsMsg),
            ib.subscribe(session, keys.status(), StatusMsg),
            ib.subscribe(session, keys.evaluation(), EvalMsg),
            ib.watch_liveliness(session, keys.alive_node()),
            ib.watch_liveliness(session, keys.alive_server()),
        ]

    def update(self, timeout: float = 0.0) -> SwarmView:
        """Apply what arrived (waiting up to ``timeout`` for the first message)."""
        first = self.inbox.get(timeout) if timeout > 0 else None
        if first is not None:
            self._apply(first)
        for item in self.inbox.drain():
            self._apply(item)
        return self.view

    def _apply(self, item: Received | Presence) -> None:
        if isinstance(item, Received):
            self.view.apply(item.msg)
        elif (zid := self.keys.server_of(item.key)) is not None:
            servers = self.view.servers
            (servers.add if item.alive else servers.discard)(zid)
            self.view.server_alive = bool(servers)
        elif (node := self.keys.node_of(item.key)) is not None:
            self.view.set_alive(node, item.alive)

    def close(self) -> None:
        for h in self._handles:
            h.undeclare()
