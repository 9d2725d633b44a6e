"""The nodes of the swarm as the ground server trusts them (docs/DESIGN.md, "Trust on the wire").

A node message counts only if its node holds a liveliness token and names itself in its key;
UAV ids belong to the first live node that claims them (by status or metrics); an evaluation or
final weights must be of the served common agent. A node's first status may arrive before its
token, and its last one after the token is gone: a message of a node not yet joined is held for
``HOLD_S`` (taken when the token arrives, dropped as ``not_joined`` after), and one of a node
that left less than ``LEFT_GRACE_S`` ago is taken.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from common.wire.keys import Keys
from common.wire.messages import Drop, EvalMsg, FinalWeightsMsg, MetricsMsg, StatusMsg
from common.wire.transport import Inbox, Received

HOLD_S = 5.0
LEFT_GRACE_S = 5.0
MAX_HELD = 1024  # in all: a stranger cannot grow the server's memory with unjoined messages


class NodeRegistry:
    """Joined nodes, left nodes, claims of UAV ids, and messages held for a token."""

    def __init__(self, keys: Keys, n_uavs: int, inbox: Inbox, epoch: Callable[[], str]) -> None:
        self.keys, self.n_uavs, self.inbox, self.epoch = keys, n_uavs, inbox, epoch
        self.joined: set[str] = set()
        self.left_at: dict[str, float] = {}
        self.claims: dict[int, str] = {}  # UAV id → the node that trains it
        self.held: dict[str, list[tuple[float, Received]]] = {}

    def presence(self, node: str, alive: bool) -> list[Received]:
        """Apply a liveliness change; returns the messages held for this node's token."""
        if alive:
            self.joined.add(node)
            self.left_at.pop(node, None)
            return [item for _, item in self.held.pop(node, [])]
        self.joined.discard(node)
        self.left_at[node] = time.monotonic()
        return []

    def expire(self) -> None:
        """Drop (as ``not_joined``) the held messages whose node never showed a token."""
        now = time.monotonic()
        for node in list(self.held):
            keep = [(t, it) for t, it in self.held[node] if now - t < HOLD_S]
            for _, it in self.held[node][: len(self.held[node]) - len(keep)]:
                self.inbox.drop(it.key, Drop.NOT_JOINED, f"node {node!r} holds no liveliness token")
            self.held[node] = keep
            if not keep:
                del self.held[node]

    def _member(self, node: str) -> bool:
        left = self.left_at.get(node)
        return node in self.joined or (left is not None and time.monotonic() - left < LEFT_GRACE_S)

    def check(self, item: Received) -> bool:
        """Whether to take ``item`` now; a message of a node without a token yet is held."""
        key, msg = item.key, item.msg
        node = getattr(msg, "node", None)
        if node is None:
            return True
        if self.keys.node_of(key) != node:
            self.inbox.drop(key, Drop.WRONG_NODE, f"node = {node!r} on another node's key")
            return False
        if not self._member(node):
            if sum(map(len, self.held.values())) < MAX_HELD:
                self.held.setdefault(node, []).append((time.monotonic(), item))
            else:
                self.inbox.drop(key, Drop.NOT_JOINED, f"node {node!r} holds no liveliness token")
            return False
        return self._owns(key, msg, node)

    def _owns(self, key: str, msg: Any, node: str) -> bool:
        ids = getattr(msg, "uav_ids", None)
        if isinstance(msg, EvalMsg):
            ids = [u.get("id") for u in msg.evaluation.get("uavs", []) if isinstance(u, dict)]
        may_claim = isinstance(msg, StatusMsg | MetricsMsg)
        taken = [i for i in ids or [] if not self._claim(i, node, may_claim)]
        if taken:
            self.inbox.drop(
                key, Drop.NOT_ASSIGNED, f"node {node!r}: UAVs {taken[:10]} are not its own"
            )
            return False
        epoch = self.epoch()
        if isinstance(msg, EvalMsg | FinalWeightsMsg) and (not epoch or msg.epoch != epoch):
            self.inbox.drop(
                key, Drop.FOREIGN_EPOCH, f"node {node!r} trained from epoch {msg.epoch!r}"
            )
            return False
        return True

    def _claim(self, uid: Any, node: str, may_claim: bool) -> bool:
        """Whether ``uid`` is ``node``'s: held by it, or (``may_claim``) free or held by a
        node that left."""
        if not isinstance(uid, int) or not 0 <= uid < self.n_uavs:
            return False
        holder = self.claims.get(uid)
        if holder == node:
            return True
        if may_claim and (holder is None or holder not in self.joined):
            self.claims[uid] = node
            return True
        return False
