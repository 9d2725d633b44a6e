"""Every Zenoh key expression of a swarm, under one run prefix (README: "Topics").

``Keys("rvsdrl/demo")`` names the topics of the run ``demo``; nothing else in the project
spells a key. Node ids are ``[A-Za-z0-9_-]`` so that they are single key chunks.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

DEFAULT_PREFIX = "rvsdrl/default"
_CHUNK = re.compile(r"^[A-Za-z0-9_\-]+$")


def check_chunk(name: str, what: str) -> str:
    """A key chunk: letters, digits, ``_`` and ``-`` only (no ``/``, ``*``, ``$``, ``?``, ``#``)."""
    if not _CHUNK.match(name):
        raise ValueError(f"{what} = {name!r}: use letters, digits, '_' and '-' only")
    return name


@dataclass(frozen=True)
class Keys:
    """Key expressions of one run."""

    prefix: str = DEFAULT_PREFIX

    def __post_init__(self) -> None:
        for part in self.prefix.split("/"):
            check_chunk(part, "prefix chunk")

    # ------------------------------------------------------------- ground server
    @property
    def map(self) -> str:
        """Queryable: the scenario and the run config (MapMsg)."""
        return f"{self.prefix}/server/map"

    @property
    def stage(self) -> str:
        """Published on change and queryable: the server's stage (StageMsg)."""
        return f"{self.prefix}/server/stage"

    @property
    def weights(self) -> str:
        """Published once per version and queryable: the common agent (WeightsMsg)."""
        return f"{self.prefix}/server/weights"

    @property
    def buffer_info(self) -> str:
        """Queryable: size and chunking of the common buffer (BufferInfoMsg)."""
        return f"{self.prefix}/server/buffer/info"

    @property
    def buffer_chunk(self) -> str:
        """Queryable with ``?i=N``: rows of chunk N of the common buffer (BufferChunkMsg)."""
        return f"{self.prefix}/server/buffer/chunk"

    @property
    def control(self) -> str:
        """Published: a command to every node (ControlMsg, e.g. stop)."""
        return f"{self.prefix}/server/control"

    # ---------------------------------------------------------------- UAV nodes
    def metrics(self, node: str = "*") -> str:
        """Published per episode: the node's UAVs' metrics (MetricsMsg)."""
        return self._node(node, "metrics")

    def status(self, node: str = "*") -> str:
        """Published every few seconds: the node's state and drop counters (StatusMsg)."""
        return self._node(node, "status")

    def evaluation(self, node: str = "*") -> str:
        """Published at the end and queryable: the node's evaluation (EvalMsg)."""
        return self._node(node, "eval")

    def final_weights(self, node: str = "*") -> str:
        """Published at the end and queryable: the node's trained actors (FinalWeightsMsg)."""
        return self._node(node, "weights")

    def _node(self, node: str, topic: str) -> str:
        chunk = node if node == "*" else check_chunk(node, "node id")
        return f"{self.prefix}/node/{chunk}/{topic}"

    # --------------------------------------------------------------- liveliness
    @property
    def alive_server(self) -> str:
        return f"{self.prefix}/alive/server"

    def alive_node(self, node: str = "*") -> str:
        return f"{self.prefix}/alive/node/" + ("*" if node == "*" else check_chunk(node, "node id"))

    @property
    def everything(self) -> str:
        return f"{self.prefix}/**"

    def node_of(self, key: str) -> str | None:
        """The node id in a node topic or liveliness key, or None for other keys."""
        rest = key.removeprefix(self.prefix + "/")
        parts = rest.split("/")
        if len(parts) >= 2 and parts[0] == "node":
            return parts[1]
        if len(parts) == 3 and parts[:2] == ["alive", "node"]:
            return parts[2]
        return None
