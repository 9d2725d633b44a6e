"""The wire contract: versioned pydantic messages, msgpack-encoded, arrays as raw bytes.

Every message carries ``v`` (``SCHEMA_VERSION``), its ``kind`` and the ``run`` it belongs to.
``decode(raw, Kind, run)`` returns a validated message or raises ``WireError`` with the reason;
receivers drop such a message with a log line and count it (``common.wire.transport.Inbox``). Arrays
travel as ``{dtype, shape, data}`` (C order, little-endian); nothing is ever unpickled.
"""

from __future__ import annotations

import hashlib
import math
from enum import StrEnum
from typing import Annotated, Any, ClassVar, Literal, TypeVar

import msgpack
import numpy as np
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    ValidationError,
    field_validator,
    model_validator,
)

from common.types import Guidance, Transitions
from common.wire.keys import MAX_CHUNK, check_chunk, check_prefix

SCHEMA_VERSION = 1
MAX_MESSAGE_BYTES = 64 * 2**20  # a buffer chunk or a swarm's weights stays far below this
MAX_ARRAY_ELEMENTS = 16 * 2**20
DTYPES = ("float32", "float64", "int64", "int32", "uint8", "bool")
STAGES = ("starting", "common", "serving", "done", "stopped")
NODE_STATES = ("waiting", "fetching", "training", "evaluating", "done", "stopped")


class Drop(StrEnum):
    """Why a received message was dropped: the only keys of every drop counter."""

    OVERSIZED = "oversized"
    NOT_MSGPACK = "not_msgpack"
    NOT_A_MESSAGE = "not_a_message"
    WRONG_KIND = "wrong_kind"
    INVALID = "invalid"
    FOREIGN_RUN = "foreign_run"
    INBOX_FULL = "inbox_full"
    BAD_SELECTOR = "bad_selector"
    WRONG_NODE = "wrong_node"  # a node message whose ``node`` is not the node of its key
    NOT_JOINED = "not_joined"  # from a node without a liveliness token
    NOT_ASSIGNED = "not_assigned"  # UAV ids that another node holds, or that do not exist
    NOT_THE_SERVER = "not_the_server"  # a reply not from the server this node joined
    FOREIGN_EPOCH = "foreign_epoch"  # another common agent than the one served / trained from
    REJECTED_EVAL = "rejected_eval"  # a path that the server's own re-scoring contradicts


class WireError(ValueError):
    """A message that must be dropped: ``reason`` (a ``Drop``) and a text that says why."""

    def __init__(self, reason: Drop, detail: str) -> None:
        super().__init__(detail)
        self.reason = reason


def _chunk(what: str):
    def check(value: str) -> str:
        return check_chunk(value, what)

    return AfterValidator(check)


NodeId = Annotated[str, Field(max_length=MAX_CHUNK), _chunk("node")]
RunId = Annotated[str, Field(max_length=4 * MAX_CHUNK), AfterValidator(check_prefix)]
UavIds = Annotated[list[Annotated[int, Field(ge=0)]], Field(max_length=1_000_000)]
Epoch = Annotated[str, Field(max_length=64, pattern=r"^[0-9a-f]*$")]
Seq = Annotated[int, Field(ge=0, le=2**62)]
SEQ_DOC = (
    "The node's report number (1, 2, … per node, kept across restarts): the server "
    "acknowledges and deduplicates by it; 0: unnumbered."
)


class Array(BaseModel):
    """A numpy array as raw little-endian bytes."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    dtype: Literal[DTYPES]  # type: ignore[valid-type]
    shape: list[int] = Field(max_length=8)
    data: bytes

    @model_validator(mode="after")
    def _size(self) -> Array:
        if any(n < 0 for n in self.shape):
            raise ValueError(f"shape = {self.shape}: negative dimension")
        count = math.prod(self.shape)
        if count > MAX_ARRAY_ELEMENTS:
            raise ValueError(f"shape = {self.shape}: {count} elements > {MAX_ARRAY_ELEMENTS}")
        if len(self.data) != count * np.dtype(self.dtype).itemsize:
            raise ValueError(
                f"data: {len(self.data)} bytes do not hold {self.shape} of {self.dtype}"
            )
        return self

    @classmethod
    def of(cls, a: Any) -> Array:
        """An array, or anything numpy reads as one (a CPU tensor of a state dict)."""
        a = np.ascontiguousarray(a.detach().cpu() if hasattr(a, "detach") else a)
        return cls(
            dtype=str(a.dtype),
            shape=list(a.shape),
            data=a.astype(a.dtype.newbyteorder("<")).tobytes(),
        )

    def numpy(self) -> np.ndarray:
        return (
            np.frombuffer(self.data, np.dtype(self.dtype).newbyteorder("<"))
            .reshape(self.shape)
            .astype(self.dtype)
        )

    def finite(self) -> bool:
        return self.dtype not in ("float32", "float64") or bool(np.isfinite(self.numpy()).all())


# ------------------------------------------------------------------ state trees
def tree_to_wire(tree: Any) -> Any:
    """A nested state dict (arrays or tensors, numbers, lists) → msgpack-able with Array
    leaves."""
    if isinstance(tree, np.ndarray) or hasattr(tree, "__array__"):
        return {"__array__": Array.of(tree).model_dump()}
    if isinstance(tree, dict):
        return {k: tree_to_wire(v) for k, v in tree.items()}
    if isinstance(tree, list | tuple):
        return [tree_to_wire(v) for v in tree]
    return tree


def tree_from_wire(tree: Any, depth: int = 0) -> Any:
    """Inverse of ``tree_to_wire``; leaves come back as numpy arrays. Rejects non-finite
    floats."""
    if depth > 16:
        raise ValueError("state tree nested deeper than 16")
    if isinstance(tree, dict):
        if set(tree) == {"__array__"}:
            arr = Array.model_validate(tree["__array__"])
            if not arr.finite():
                raise ValueError(f"array {arr.shape} holds NaN or inf")
            return arr.numpy().copy()
        return {k: tree_from_wire(v, depth + 1) for k, v in tree.items()}
    if isinstance(tree, list):
        return [tree_from_wire(v, depth + 1) for v in tree]
    if isinstance(tree, float) and not math.isfinite(tree):
        raise ValueError("state tree holds a non-finite number")
    return tree


def state_digest(tree: Any) -> str:
    """A SHA-256 (hex, 32 digits) of a wire state tree: names, dtypes, shapes and bytes."""
    h = hashlib.sha256()

    def walk(node: Any, path: str) -> None:
        if isinstance(node, dict) and set(node) == {"__array__"}:
            a = node["__array__"]
            h.update(f"{path}|{a['dtype']}|{a['shape']}|".encode())
            h.update(a["data"])
        elif isinstance(node, dict):
            for k in sorted(node):
                walk(node[k], f"{path}/{k}")
        elif isinstance(node, list):
            for i, v in enumerate(node):
                walk(v, f"{path}/{i}")
        else:
            h.update(f"{path}={node!r}|".encode())

    walk(tree, "")
    return h.hexdigest()[:32]


class _WeightsMessage(BaseModel):
    """A message with a ``state`` tree, decoded into arrays once, while it is validated."""

    _arrays: dict[str, Any] | None = PrivateAttr(None)

    @model_validator(mode="after")
    def _decode_state(self) -> _WeightsMessage:
        self._arrays = tree_from_wire(self.state)  # validates every array, rejects NaN weights
        return self

    def state_arrays(self) -> dict[str, Any]:
        """The state as numpy arrays (decoded by the validation)."""
        return self._arrays


WireState = dict[str, Any]


# --------------------------------------------------------------------- messages
class Message(BaseModel):
    """Base of every message: schema version, kind, run id."""

    model_config = ConfigDict(extra="forbid")
    kind: ClassVar[str]
    v: int = Field(SCHEMA_VERSION, description="Schema version; another one is dropped.")
    run: RunId = Field(description="Key prefix of the run, e.g. rvsdrl/demo.")
    sender: str = Field("", max_length=MAX_CHUNK, description="Sending process (for logs).")

    @field_validator("v")
    @classmethod
    def _version(cls, v: int) -> int:
        if v != SCHEMA_VERSION:
            raise ValueError(f"schema version {v}, this build speaks {SCHEMA_VERSION}")
        return v


class MapMsg(Message):
    """The scenario (FORMATS.md) and the run config, as the server runs them."""

    kind: ClassVar[str] = "map"
    scenario: dict[str, Any] = Field(description="The scenario, as docs/FORMATS.md defines it.")
    config: dict[str, Any] = Field(description="The server's RunConfig as JSON data.")


class StageMsg(Message):
    """Where the server is. ``evaluated``: UAV ids whose evaluation the server holds."""

    kind: ClassVar[str] = "stage"
    stage: Literal[STAGES] = Field(description="starting, common, serving, done or stopped.")  # type: ignore[valid-type]
    progress: float = Field(0.0, ge=0, le=1, description="Share of the common stage done.")
    weights_version: int = Field(0, ge=0, description="Version of the served weights; 0: none.")
    epoch: Epoch = Field("", description="Digest of the served common agent; empty: none yet.")
    server: str = Field("", max_length=64, description="Zenoh id of the server's session.")
    n_uavs: int = Field(0, ge=0, description="UAVs of the scenario.")
    evaluated: UavIds = Field([], description="UAV ids whose evaluation the server holds.")
    dropped: dict[Drop, int] = Field({}, description="The server's dropped messages by reason.")
    acked: dict[NodeId, Seq] = Field(
        {}, max_length=100_000,
        description="Per node, the report number up to which the server holds every report.",
    )  # fmt: skip


class WeightsMsg(_WeightsMessage, Message):
    """The common agent's full state (weights, targets, optimisers), with a version."""

    kind: ClassVar[str] = "weights"
    version: int = Field(ge=1, description="Counts the server's publications of weights.")
    epoch: Epoch = Field(description="``state_digest(state)``: checked by the receiver.")
    state: WireState = Field(description="``EnsembleDDPG.state_dict()`` as a wire tree.")


TRANSITION_FIELDS = Transitions._fields
GUIDANCE_FIELDS = tuple(f"guide_{f}" for f in Guidance._fields)  # NaN where the graph has none
CHUNK_FIELDS = TRANSITION_FIELDS + GUIDANCE_FIELDS


class BufferInfoMsg(Message):
    """How the common buffer is cut into chunks for fetching."""

    kind: ClassVar[str] = "buffer_info"
    version: int = Field(ge=1, description="The weights version this buffer belongs to.")
    epoch: Epoch = Field(description="The epoch of the served common agent.")
    size: int = Field(ge=0, description="Transitions in the common buffer.")
    chunk_rows: int = Field(ge=1, description="Transitions per chunk (the last may be short).")

    @property
    def n_chunks(self) -> int:
        return -(-self.size // self.chunk_rows)


class BufferChunkMsg(Message):
    """Rows ``[start, start + n)`` of the common buffer, one array per transition field."""

    kind: ClassVar[str] = "buffer_chunk"
    version: int = Field(ge=1, description="The weights version this buffer belongs to.")
    epoch: Epoch = Field(description="The epoch of the served common agent.")
    index: int = Field(ge=0, description="Chunk number N of the query ``?i=N``.")
    start: int = Field(ge=0, description="Buffer row of the chunk's first transition.")
    fields: dict[str, Array] = Field(description="One array per field of CHUNK_FIELDS.")

    @model_validator(mode="after")
    def _fields(self) -> BufferChunkMsg:
        if set(self.fields) != set(CHUNK_FIELDS):
            raise ValueError(f"fields = {sorted(self.fields)}: need {list(CHUNK_FIELDS)}")
        rows = {a.shape[0] if a.shape else -1 for a in self.fields.values()}
        if len(rows) != 1:
            raise ValueError("fields of different lengths")
        if not all(self.fields[f].finite() for f in TRANSITION_FIELDS):
            raise ValueError("a transition field holds NaN or inf")
        return self

    def transitions(self) -> Transitions:
        return Transitions(*(self.fields[f].numpy() for f in TRANSITION_FIELDS))

    def guidance(self) -> Guidance:
        return Guidance(*(self.fields[f].numpy() for f in GUIDANCE_FIELDS))

    def rows(self) -> int:
        return self.fields["reward"].shape[0]


class ControlMsg(Message):
    """A command of the server to every node (a hint: nodes confirm it by query)."""

    kind: ClassVar[str] = "control"
    command: Literal["stop"] = Field(description="stop: save and end the run.")
    reason: str = Field("", max_length=200, description="Why, for the nodes' logs.")


class MetricsMsg(Message):
    """One decentralized episode of a node's UAVs (lists aligned with ``uav_ids``)."""

    kind: ClassVar[str] = "metrics"
    node: NodeId = Field(description="The sending node (the node chunk of its key).")
    seq: Seq = Field(0, description=SEQ_DOC)
    uav_ids: UavIds = Field(description="Its UAVs, in the order of the lists below.")
    episode: int = Field(ge=0, description="Episodes done, this one included.")
    returns: list[float] = Field(description="Each UAV's return of this episode (eq. 16).")
    completeness: list[float] = Field(description="1.0 where the UAV reached the goal, else 0.")
    updates: int = Field(ge=0, description="Ensemble updates of the node so far.")
    env_steps: int = Field(ge=0, description="UAV steps of the node so far.")
    wall_s: float = Field(ge=0, description="Seconds since the node's stage (re)started.")
    greedy_returns: list[float] | None = Field(
        None, description="Each UAV's greedy return, on episodes with a greedy evaluation."
    )
    greedy_completeness: list[float] | None = Field(
        None, description="1.0 where the UAV's greedy episode reached the goal, else 0."
    )

    @model_validator(mode="after")
    def _aligned(self) -> MetricsMsg:
        n = len(self.uav_ids)
        greedy = [x for x in (self.greedy_returns, self.greedy_completeness) if x is not None]
        if any(len(x) != n for x in greedy):
            raise ValueError(f"greedy lists of another length than uav_ids ({n})")
        if len(self.returns) != n or len(self.completeness) != n:
            raise ValueError(f"returns/completeness must have {n} entries (one per UAV)")
        if not all(math.isfinite(x) for x in [*self.returns, *self.completeness]):
            raise ValueError("non-finite metric")
        return self


class StatusMsg(Message):
    """A node's state and the messages it dropped, by reason."""

    kind: ClassVar[str] = "status"
    node: NodeId = Field(description="The sending node (the node chunk of its key).")
    uav_ids: UavIds = Field(description="The UAV ids it trains (its claim, see the server).")
    state: Literal[NODE_STATES] = Field(description="Where the node is in its life.")  # type: ignore[valid-type]
    episode: int = Field(0, ge=0, description="Episodes done.")
    episodes: int = Field(0, ge=0, description="Episodes to do in all.")
    epoch: Epoch = Field("", description="The common agent this node trains from.")
    dropped: dict[Drop, int] = Field({}, description="The node's dropped messages by reason.")
    reports: Seq = Field(0, description="The node's last report number so far (see ``seq``).")
    unacknowledged: Seq = Field(
        0, description="Of those, how many the server has not acknowledged."
    )


class EvalMsg(Message):
    """A node's evaluation: the FORMATS.md evaluation file of its UAVs."""

    kind: ClassVar[str] = "eval"
    node: NodeId = Field(description="The sending node (the node chunk of its key).")
    seq: Seq = Field(0, description=SEQ_DOC)
    epoch: Epoch = Field("", description="The common agent the evaluated UAVs trained from.")
    evaluation: dict[str, Any] = Field(description="docs/FORMATS.md evaluation of its UAVs.")
    stop_reason: str = Field(
        "", max_length=400, description="Why its decentralized stage ended, in words."
    )


class FinalWeightsMsg(_WeightsMessage, Message):
    """A node's trained actors and critics (one ensemble member per UAV id)."""

    kind: ClassVar[str] = "final_weights"
    node: NodeId = Field(description="The sending node (the node chunk of its key).")
    seq: Seq = Field(0, description=SEQ_DOC)
    uav_ids: UavIds = Field(description="The UAV of each ensemble member, in order.")
    epoch: Epoch = Field("", description="The common agent these UAVs trained from.")
    state: WireState = Field(description="``EnsembleDDPG.networks()`` as a wire tree.")


# ------------------------------------------------------------------ encoding
def encode(msg: Message) -> bytes:
    """msgpack of ``{kind, **fields}``."""
    return msgpack.packb({"kind": msg.kind, **msg.model_dump()}, use_bin_type=True)


M = TypeVar("M", bound=Message)


def decode(raw: bytes, model: type[M], run: str | None = None) -> M:
    """Validate ``raw`` as a ``model`` message of ``run``; ``WireError`` says why not."""
    if len(raw) > MAX_MESSAGE_BYTES:
        raise WireError(Drop.OVERSIZED, f"oversized: {len(raw)} bytes > {MAX_MESSAGE_BYTES}")
    try:
        obj = msgpack.unpackb(raw, raw=False, strict_map_key=False)
    except Exception as err:  # msgpack raises several unrelated types on garbage
        raise WireError(Drop.NOT_MSGPACK, f"not msgpack: {type(err).__name__}") from None
    if not isinstance(obj, dict):
        raise WireError(Drop.NOT_A_MESSAGE, f"not a message object: {type(obj).__name__}")
    kind = obj.pop("kind", None)
    if kind != model.kind:
        raise WireError(Drop.WRONG_KIND, f"kind = {_short(kind)}, expected {model.kind!r}")
    try:
        msg = model.model_validate(obj)
    except (ValidationError, ValueError) as err:
        first = (
            err.errors()[0] if isinstance(err, ValidationError) else {"loc": (), "msg": str(err)}
        )
        loc = _short(".".join(str(p) for p in first["loc"]), 60).strip("'")
        raise WireError(Drop.INVALID, f"invalid {kind}: {loc}: {_short(first['msg'])}") from None
    if run is not None and msg.run != run:
        raise WireError(Drop.FOREIGN_RUN, f"foreign run {msg.run!r} (this is {run!r})")
    return msg


def _short(value: Any, limit: int = 80) -> str:
    """``repr(value)`` cut to ``limit`` characters: what a log line shows of foreign text."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 1] + "…"
