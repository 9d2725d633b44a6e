"""Sending a node's reports until the server holds them (``outbox`` keeps them on disk).

A report is put once when it is made; the server's acknowledgments come with its stage
(``StageMsg.acked``, asked by query), and whatever stays unacknowledged for ``resend_after_s``,
or was waiting while the server was away, is put again. The server drops the copies it holds.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

import zenoh

from uav_node.outbox import Outbox

log = logging.getLogger("rvsdrl.node")
BLOCK = zenoh.CongestionControl.BLOCK


class Reporter:
    """One node's numbered reports over one session."""

    def __init__(self, session: zenoh.Session, outbox: Outbox, resend_after_s: float = 3.0) -> None:
        self.session, self.outbox, self.resend_after_s = session, outbox, resend_after_s
        self.replayed = 0  # reports made again by a node resumed from an older checkpoint

    def _put(self, key: str, data: bytes) -> None:
        # session.put, not a declared publisher: across hosts, with the router's access control,
        # a publisher's puts after its first were not delivered (zenoh 1.10, docs/DESIGN.md §12)
        self.session.put(key, data, congestion_control=BLOCK)

    def send(self, name: str, key: str, build: Callable[[int], bytes]) -> bytes:
        """Number, keep and put the report ``name``; returns its bytes (a report made before
        is not put again: the outbox sends it while the server lacks it)."""
        data, new = self.outbox.add(name, key, build)
        if new:
            self._put(key, data)
        else:
            self.replayed += 1
        return data if data is not None else build(self.outbox.names[name])

    def acknowledged(self, upto: int) -> None:
        """The server holds every report up to ``upto``: forget those, send the overdue."""
        self.outbox.ack(upto)
        due = self.outbox.due(self.resend_after_s)
        for r in due:
            self._put(r.key, r.data)
        if due:
            log.info("sent again %d reports the server lacks (%d-%d)", len(due), due[0].seq,
                     due[-1].seq)  # fmt: skip

    def server_back(self) -> None:
        """A server (again) holds the token: what it lacks is sent at its next acknowledgment."""
        self.outbox.resend_all()

    @property
    def pending(self) -> int:
        return len(self.outbox.unacked)

    def flush(
        self, ask: Callable[[], int | None], deadline_s: float, alive: Callable[[], bool]
    ) -> bool:
        """Until every report is acknowledged (``ask()``: the server's acknowledgment, None if
        no answer), the server is gone, or ``deadline_s``; True if nothing is left."""
        end = time.monotonic() + deadline_s
        while self.pending and alive() and time.monotonic() < end:
            upto = ask()
            if upto is not None:
                self.acknowledged(upto)
            if self.pending:
                time.sleep(0.1)
        return not self.pending

    def continue_numbering(self, held: int | None) -> None:
        """A new outbox numbers on from what the server already holds of this node."""
        if self.outbox.high == 0 and held:
            self.outbox.skip_to(held)
            log.info("the server holds reports 1-%d of this node: numbering from %d", held,
                     held + 1)  # fmt: skip

    def finish(
        self, ask: Callable[[], int | None], deadline_s: float, alive: Callable[[], bool]
    ) -> None:
        """Before leaving: wait (``deadline_s``) until the server holds every report."""
        if self.pending and not self.flush(ask, deadline_s, alive):
            log.warning("leaving with %d reports the server has not acknowledged: kept in %s",
                        self.pending, self.outbox.path)  # fmt: skip

    def close(self) -> None:
        self.outbox.close()
