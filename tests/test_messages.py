"""The wire contract: keys, message round trips, and every kind of bad message refused."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest
import torch

from common.config import AgentConfig
from common.learning.agent import EnsembleDDPG
from common.learning.agent_state import torch_tree
from common.wire.keys import Keys
from common.wire.messages import (
    CHUNK_FIELDS,
    MAX_MESSAGE_BYTES,
    Array,
    BufferChunkMsg,
    ControlMsg,
    Drop,
    EvalMsg,
    FinalWeightsMsg,
    MetricsMsg,
    StageMsg,
    WeightsMsg,
    WireError,
    decode,
    encode,
    state_digest,
    tree_to_wire,
)

RUN = "rvsdrl/test"


def test_keys_live_under_the_prefix_and_name_their_node() -> None:
    k = Keys(RUN)
    assert k.metrics("n1") == "rvsdrl/test/node/n1/metrics"
    assert k.metrics() == "rvsdrl/test/node/*/metrics"
    assert k.node_of(k.status("n7")) == "n7"
    assert k.node_of(k.alive_node("n7")) == "n7"
    assert k.node_of(k.weights) is None
    with pytest.raises(ValueError, match="node id"):
        k.metrics("a/b")
    with pytest.raises(ValueError, match="prefix chunk"):
        Keys("rvsdrl/**")
    assert Keys.of_run("demo").prefix == "rvsdrl/demo"
    for bad in ("a/b", "..", "", "x" * 65, "a*"):
        with pytest.raises(ValueError, match="--run-id"):
            Keys.of_run(bad)
    zid = "9876a6387b92ed03ba14b266051e844e"
    assert k.server_of(k.alive_server(zid)) == zid and k.server_of(k.alive_node("n")) is None


@pytest.mark.parametrize("dtype", ["float32", "float64", "int64", "bool", "uint8"])
def test_arrays_round_trip_bit_exact(dtype: str) -> None:
    a = (np.random.default_rng(0).normal(size=(3, 4, 5)) * 10).astype(dtype)
    b = Array.of(a).numpy()
    assert b.dtype == a.dtype and b.shape == a.shape and np.array_equal(a, b)


def test_agent_state_round_trips_exactly_through_a_weights_message() -> None:
    agent = EnsembleDDPG(2, 2, 3, AgentConfig(hidden=[8, 8]), seed=3)
    state = tree_to_wire(agent.state_dict())
    raw = encode(WeightsMsg(run=RUN, version=4, epoch=state_digest(state), state=state))
    msg = decode(raw, WeightsMsg, RUN)
    other = EnsembleDDPG(2, 2, 3, AgentConfig(hidden=[8, 8]), seed=99)
    other.load_state_dict(torch_tree(msg.state_arrays()))
    for p, q in zip(agent.actor.parameters(), other.actor.parameters(), strict=True):
        assert torch.equal(p, q)
    assert other.updates == agent.updates
    assert state_digest(msg.state) == msg.epoch  # what the receiver checks


def test_the_epoch_digest_sees_every_weight() -> None:
    agent = EnsembleDDPG(1, 2, 3, AgentConfig(hidden=[8, 8]), seed=3)
    before = state_digest(tree_to_wire(agent.state_dict()))
    assert state_digest(tree_to_wire(agent.state_dict())) == before
    with torch.no_grad():
        next(agent.critics.parameters()).view(-1)[5] += 1e-6
    assert state_digest(tree_to_wire(agent.state_dict())) != before


def good_metrics(**kw) -> MetricsMsg:
    fields = {
        "run": RUN,
        "node": "n1",
        "uav_ids": [0, 1],
        "episode": 3,
        "returns": [1.0, 2.0],
        "completeness": [0.0, 1.0],
        "updates": 5,
        "env_steps": 9,
        "wall_s": 0.5,
    } | kw
    return MetricsMsg(**fields)


def test_messages_round_trip() -> None:
    for msg in (
        good_metrics(),
        StageMsg(run=RUN, stage="serving", evaluated=[1]),
        ControlMsg(run=RUN, command="stop", reason="x"),
    ):
        assert decode(encode(msg), type(msg), RUN) == msg


def raw(obj) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


@pytest.mark.parametrize(
    ("payload", "model", "reason"),
    [
        (b"\xc1\xc1", MetricsMsg, "not msgpack"),
        (raw([1, 2]), MetricsMsg, "not a message object"),
        (raw({"kind": "status", "v": 1, "run": RUN}), MetricsMsg, "kind = 'status'"),
        (raw({"kind": "stage", "v": 2, "run": RUN, "stage": "done"}), StageMsg, "schema version 2"),
        (raw({"kind": "stage", "v": 1, "run": RUN, "stage": "flying"}), StageMsg, "stage"),
        (encode(StageMsg(run="rvsdrl/other", stage="done")), StageMsg, "foreign run"),
        (raw({"kind": "control", "v": 1, "run": RUN, "command": "rm -rf"}), ControlMsg, "command"),
        (b"\x00" * (MAX_MESSAGE_BYTES + 1), MetricsMsg, "oversized"),
        (
            raw({**good_metrics().model_dump(), "kind": "metrics", "returns": [float("nan"), 1.0]}),
            MetricsMsg,
            "non-finite",
        ),
        (
            raw({**good_metrics().model_dump(), "kind": "metrics", "returns": [1.0]}),
            MetricsMsg,
            "one per UAV",
        ),
        (raw({**good_metrics().model_dump(), "kind": "metrics", "extra": 1}), MetricsMsg, "extra"),
    ],
)
def test_bad_messages_are_refused_with_a_reason(payload: bytes, model, reason: str) -> None:
    with pytest.raises(WireError, match=reason) as err:
        decode(payload, model, RUN)
    assert isinstance(err.value.reason, Drop)


@pytest.mark.parametrize("node", ["../../../../some/dir", "../common", "a/b", "", "*", "x" * 65])
def test_a_node_id_that_is_not_one_key_chunk_is_refused(node: str) -> None:
    for msg in (
        {"kind": "eval", "node": node, "evaluation": {}},
        {"kind": "final_weights", "node": node, "uav_ids": [0], "state": {}},
        {**good_metrics().model_dump(), "kind": "metrics", "node": node},
    ):
        model = {"eval": EvalMsg, "final_weights": FinalWeightsMsg, "metrics": MetricsMsg}
        with pytest.raises(WireError, match="node") as err:
            decode(raw({"v": 1, "run": RUN, **msg}), model[msg["kind"]], RUN)
        assert err.value.reason is Drop.INVALID


def test_a_foreign_text_is_cut_in_the_reason_and_never_a_counter_key() -> None:
    with pytest.raises(WireError) as err:
        decode(raw({"kind": "x" * 20_000, "v": 1, "run": RUN}), MetricsMsg, RUN)
    assert err.value.reason is Drop.WRONG_KIND and len(str(err.value)) < 200
    with pytest.raises(WireError, match="dropped"):  # a stage message counts fixed reasons only
        decode(
            raw({"kind": "stage", "v": 1, "run": RUN, "stage": "done", "dropped": {"y" * 100: 1}}),
            StageMsg,
            RUN,
        )


def test_nan_weights_and_lying_arrays_are_refused() -> None:
    nan = {"actor": {"w": {"__array__": Array.of(np.full(4, np.nan, np.float32)).model_dump()}}}
    with pytest.raises(WireError, match="NaN"):
        decode(
            raw({"kind": "weights", "v": 1, "run": RUN, "version": 1, "epoch": "", "state": nan}),
            WeightsMsg,
        )
    huge = {"dtype": "float32", "shape": [10**9, 10], "data": b"1234"}
    with pytest.raises(WireError, match="elements"):
        decode(
            raw(
                {
                    "kind": "weights",
                    "v": 1,
                    "run": RUN,
                    "version": 1,
                    "epoch": "",
                    "state": {"w": {"__array__": huge}},
                }
            ),
            WeightsMsg,
        )
    short = {"dtype": "float32", "shape": [4], "data": b"123"}
    with pytest.raises(WireError, match="bytes do not hold"):
        decode(
            raw(
                {
                    "kind": "weights",
                    "v": 1,
                    "run": RUN,
                    "version": 1,
                    "epoch": "",
                    "state": {"w": {"__array__": short}},
                }
            ),
            WeightsMsg,
        )
    with pytest.raises(WireError, match="dtype"):
        decode(
            raw(
                {
                    "kind": "weights",
                    "v": 1,
                    "run": RUN,
                    "version": 1,
                    "epoch": "",
                    "state": {"w": {"__array__": {"dtype": "object", "shape": [1], "data": b"x"}}},
                }
            ),
            WeightsMsg,
        )


def test_buffer_chunks_need_every_field_and_finite_transitions() -> None:
    n = 5
    fields = {f: Array.of(np.zeros((n, 2), np.float32)) for f in CHUNK_FIELDS}
    fields["guide_target"] = Array.of(np.full(n, np.nan, np.float32))  # NaN guidance is allowed
    msg = BufferChunkMsg(run=RUN, version=1, epoch="ab", index=0, start=0, fields=fields)
    assert decode(encode(msg), BufferChunkMsg, RUN).rows() == n
    bad = dict(fields, reward=Array.of(np.full(n, np.inf, np.float32)))
    with pytest.raises(WireError, match="NaN or inf"):
        decode(
            encode(
                BufferChunkMsg.model_construct(
                    run=RUN, version=1, epoch="ab", index=0, start=0, fields=bad
                )
            ),
            BufferChunkMsg,
            RUN,
        )
    missing = {k: v for k, v in fields.items() if k != "terminal"}
    with pytest.raises(ValueError, match="need"):
        BufferChunkMsg(run=RUN, version=1, epoch="ab", index=0, start=0, fields=missing)


def test_an_eval_message_holds_any_dict_but_the_server_validates_it() -> None:
    msg = decode(encode(EvalMsg(run=RUN, node="n", evaluation={"uavs": []})), EvalMsg, RUN)
    assert msg.evaluation == {"uavs": []}


def test_every_message_and_config_field_says_what_it_is() -> None:
    import inspect

    from common import config
    from common.wire import messages

    models = [
        c
        for _, c in inspect.getmembers(messages, inspect.isclass)
        if issubclass(c, messages.Message) and c is not messages.Message
    ]
    models += [
        c
        for _, c in inspect.getmembers(config, inspect.isclass)
        if issubclass(c, config.StrictModel) and c is not config.StrictModel
    ]
    missing = [
        f"{m.__name__}.{f}" for m in models for f, i in m.model_fields.items() if not i.description
    ]
    assert missing == []
