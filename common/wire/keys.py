"""Every Zenoh key expression of a swarm, under one run prefix (README: "Topics").

``Keys.of_run("demo")`` names the topics of the run ``demo`` (prefix ``rvsdrl/demo``); nothing
else in the project spells a key. Run and node ids are single key chunks: ``[A-Za-z0-9_-]``, at
most ``MAX_CHUNK`` characters, so that no id from a command line or a message can name another
key, a wildcard or a path outside its folder.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

ROOT = "rvsdrl"
DEFAULT_PREFIX = f"{ROOT}/default"
MAX_CHUNK = 64
CHUNK_PARAMETER = "i"  # buffer-chunk queries: <prefix>/server/buffer/chunk?i=N
_CHUNK = re.compile(r"^[A-Za-z0-9_\-]+$")


def check_chunk(name: str, what: str) -> str:
    """A key chunk: letters, digits, ``_`` and ``-`` only (no ``/``, ``*``, ``$``, ``?``, ``#``,
    ``..``), 1 to ``MAX_CHUNK`` characters. Safe as a file or folder name too."""
    if not isinstance(name, str) or not _CHUNK.match(name) or len(name) > MAX_CHUNK:
        shown = repr(name) if len(repr(name)) <= 80 else repr(name)[:79] + "…"
        raise ValueError(
            f"{what} = {shown}: use 1 to {MAX_CHUNK} letters, digits, '_' and '-' only"
        )
    return name


def check_prefix(prefix: str) -> str:
    """A run prefix: one to four key chunks joined by ``/``."""
    parts = prefix.split("/") if isinstance(prefix, str) else [prefix]
    if len(parts) > 4:
        raise ValueError(f"run prefix = {prefix[:80]!r}: more than 4 chunks")
    for part in parts:
        check_chunk(part, "run prefix chunk")
    return prefix


@dataclass(frozen=True)
class Keys:
    """Key expressions of one run."""

    prefix: str = DEFAULT_PREFIX

    def __post_init__(self) -> None:
        check_prefix(self.prefix)

    @classmethod
    def of_run(cls, run_id: str) -> Keys:
        """The keys of run ``run_id`` (one key chunk) under ``rvsdrl/``."""
        return cls(f"{ROOT}/{check_chunk(run_id, '--run-id')}")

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
        """Queryable with ``?i=N`` (``chunk_selector``): rows of chunk N of the common buffer
        (BufferChunkMsg)."""
        return f"{self.prefix}/server/buffer/chunk"

    def chunk_selector(self, index: int) -> str:
        """The query for chunk ``index`` of the common buffer."""
        return f"{self.buffer_chunk}?{CHUNK_PARAMETER}={index}"

    @staticmethod
    def chunk_index(parameters: object) -> int:
        """The chunk index a buffer-chunk query asks for (``ValueError`` if none or not a number)."""
        return int(parameters.get(CHUNK_PARAMETER) or "")  # type: ignore[attr-defined]

    @property
    def plan(self) -> str:
        """Queryable with a PlanRequestMsg payload: plans of the served swarm (PlanReplyMsg), by
        ``rvsdrl serve`` or the ground server."""
        return f"{self.prefix}/server/plan"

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

    def node_plan(self, node: str) -> str:
        """Queryable: plans of the node's own UAVs once they are trained (as ``plan``)."""
        return self._node(node, "plan")

    def _node(self, node: str, topic: str) -> str:
        chunk = node if node == "*" else check_chunk(node, "node id")
        return f"{self.prefix}/node/{chunk}/{topic}"

    # --------------------------------------------------------------- liveliness
    def alive_server(self, zid: str = "*") -> str:
        """The server's liveliness token, named by its Zenoh session id (``*``: any server)."""
        chunk = zid if zid == "*" else check_chunk(zid, "server id")
        return f"{self.prefix}/alive/server/{chunk}"

    def server_of(self, key: str) -> str | None:
        """The server's session id in its liveliness key, or None for other keys."""
        parts = key.removeprefix(self.prefix + "/").split("/")
        return parts[2] if len(parts) == 3 and parts[:2] == ["alive", "server"] else None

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
