"""Numbered reports: the node's outbox on disk and the server's record of what it holds."""

from __future__ import annotations

import json
from pathlib import Path

from ground_server.reports import REPORTS_FILE, ReportLog
from uav_node.outbox import LOG_NAME, Outbox

RUN, EPOCH = "rvsdrl/t", "ab12"


def build(name: str):
    return lambda seq: f"{name}#{seq}".encode()


def test_reports_are_numbered_kept_until_acknowledged_and_survive_a_restart(tmp_path: Path) -> None:
    box = Outbox(tmp_path, RUN, EPOCH)
    for ep in range(1, 6):
        data, new = box.add(f"metrics/{ep}", "k/metrics", build(f"m{ep}"))
        assert new and data == f"m{ep}#{ep}".encode()
    assert box.ack(3) == 3 and sorted(box.unacked) == [4, 5]
    box.close()  # a kill loses nothing either: every frame reached the OS before the put

    again = Outbox(tmp_path, RUN, EPOCH)
    assert again.high == 5 and again.acked == 3 and sorted(again.unacked) == [4, 5]
    assert [r.data for r in again.due(0.0)] == [b"m4#4", b"m5#5"]
    assert again.due(60.0) == []  # just sent: not due again yet
    again.resend_all()
    assert len(again.due(60.0)) == 2
    # a node resumed from an older checkpoint redoes episode 4 and 2: reported before, not again
    assert again.add("metrics/4", "k/metrics", build("other")) == (b"m4#4", False)
    assert again.add("metrics/2", "k/metrics", build("other")) == (None, False)
    data, new = again.add("eval", "k/eval", build("eval"))
    assert new and data == b"eval#6"
    # beyond the last number given: another outbox's numbers; nothing released, nothing lost
    assert again.ack(99) == 0 and len(again.unacked) == 3
    assert again.ack(6) == 3 and not again.unacked and again.acked == 6


def test_a_frame_cut_short_by_a_kill_is_dropped_and_the_log_goes_on(tmp_path: Path) -> None:
    box = Outbox(tmp_path, RUN, EPOCH)
    box.add("metrics/1", "k", build("a"))
    box.add("metrics/2", "k", build("b"))
    box.close()
    path = tmp_path / LOG_NAME
    path.write_bytes(path.read_bytes()[:-3])  # the last frame half written
    box = Outbox(tmp_path, RUN, EPOCH)
    assert box.high == 1 and list(box.unacked) == [1]
    data, new = box.add("metrics/2", "k", build("b"))
    assert new and data == b"b#2"
    box.close()
    assert Outbox(tmp_path, RUN, EPOCH).high == 2


def test_a_frame_that_decodes_but_is_no_report_ends_the_log_there(tmp_path: Path) -> None:
    import msgpack

    from uav_node.outbox import _LEN

    box = Outbox(tmp_path, RUN, EPOCH)
    box.add("metrics/1", "k", build("a"))
    box.close()
    body = msgpack.packb(["not", "a", "report"])
    with (tmp_path / LOG_NAME).open("ab") as f:
        f.write(_LEN.pack(len(body)) + body)
    box = Outbox(tmp_path, RUN, EPOCH)  # no crash at restart; the bad frame is cut off
    assert box.high == 1 and list(box.unacked) == [1]
    box.add("metrics/2", "k", build("b"))
    box.close()
    assert sorted(Outbox(tmp_path, RUN, EPOCH).unacked) == [1, 2]  # what follows is read


def test_the_log_of_another_run_or_common_agent_is_not_sent(tmp_path: Path) -> None:
    box = Outbox(tmp_path, RUN, EPOCH)
    box.add("metrics/1", "k", build("a"))
    box.close()
    other = Outbox(tmp_path, RUN, "ffff")
    assert other.high == 0 and not other.unacked and not other.names


def test_the_server_takes_each_report_once_and_acknowledges_the_contiguous_part(
    tmp_path: Path,
) -> None:
    rl = ReportLog()
    assert [rl.take("n", s) for s in (1, 2, 4, 2, 5)] == [True, True, True, False, True]
    assert rl.holds_up_to("n") == 2
    # the metrics log holds each episode of a node once, whatever the report's number
    assert [rl.new_episode("n", e) for e in (1, 2, 1, 3)] == [True, True, False, True]
    assert rl.new_episode("m", 1) and rl.duplicates == 1
    assert rl.published == {}  # nothing acknowledged before it is on disk
    rl.persist(tmp_path)
    assert rl.published == {"n": 2}
    assert rl.take("n", 3) and rl.holds_up_to("n") == 5
    assert rl.published == {"n": 2}
    held = json.loads((tmp_path / REPORTS_FILE).read_text())
    assert held == {"n": {"upto": 2, "extra": [4, 5]}}


def test_a_restarted_server_knows_what_it_held_from_its_files(tmp_path: Path) -> None:
    rl = ReportLog()
    for s in (1, 2, 5):
        rl.take("a", s)
    rl.persist(tmp_path)
    # metrics 3 and 4 reached the metrics log after the last persist, then the server was killed
    metrics = [{"node": "a", "seq": 3}, {"node": "a", "seq": 4}, {"node": "b", "episode": 1}]
    metrics = [{**m, "episode": m.get("episode", i + 10)} for i, m in enumerate(metrics)]
    back = ReportLog.load(tmp_path, metrics)
    assert back.holds_up_to("a") == 5 and back.published == {"a": 5}
    assert not back.take("a", 4) and back.take("a", 6)
    assert back.holds_up_to("b") == 0  # unnumbered lines (older runs) are not reports
    assert not back.new_episode("a", 10) and not back.new_episode("b", 1) and back.duplicates == 2


def test_a_new_outbox_of_a_known_node_numbers_on_from_what_the_server_holds(
    tmp_path: Path,
) -> None:
    box = Outbox(tmp_path, RUN, EPOCH)
    box.skip_to(40)  # its old outbox was lost; the server acknowledged 1-40 of this node
    data, _ = box.add("metrics/1", "k", build("m"))
    assert data == b"m#41" and sorted(box.unacked) == [41]
    box.skip_to(99)  # only a new outbox skips
    box.close()
    again = Outbox(tmp_path, RUN, EPOCH)
    assert again.high == 41 and again.acked == 40 and sorted(again.unacked) == [41]


def test_a_nodes_first_message_waits_for_its_token_and_its_last_one_is_taken() -> None:
    from common.wire.keys import Keys
    from common.wire.messages import Drop, StatusMsg
    from common.wire.transport import Inbox, Received
    from ground_server.registry import HOLD_S, MAX_HELD, NodeRegistry

    keys = Keys.of_run("t")
    inbox = Inbox(keys.prefix)
    reg = NodeRegistry(keys, 4, inbox, lambda: "")

    def status(node: str) -> Received:
        return Received(keys.status(node), StatusMsg(run=keys.prefix, node=node, uav_ids=[0],
                                                     state="waiting"))  # fmt: skip

    early = status("a")
    assert reg.check(early) is False and not inbox.counters()  # held, not dropped
    assert reg.presence("a", True) == [early]  # the token came: taken now
    assert reg.check(status("a"))
    reg.presence("a", False)
    assert reg.check(status("a"))  # just after its token went: still its own last status
    reg.check(status("ghost"))
    reg.held["ghost"] = [(t - HOLD_S - 1, it) for t, it in reg.held["ghost"]]  # long ago
    reg.expire()
    assert inbox.counters() == {Drop.NOT_JOINED: 1} and "ghost" not in reg.held
    for i in range(MAX_HELD + 5):  # a flood of strangers is bounded, the excess dropped at once
        reg.check(status(f"s{i % 50}"))
    assert sum(map(len, reg.held.values())) == MAX_HELD
    assert inbox.counters()[Drop.NOT_JOINED] == 1 + 5
