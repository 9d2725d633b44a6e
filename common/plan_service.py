"""Plans over Zenoh: ``PlanService`` answers plan queries (``PlanRequestMsg`` →
``PlanReplyMsg``, ``common.wire.plan_messages``) from a trained swarm, ``ask_plan`` asks one.

The queryable's callback only queues the query (a slow callback stalls the whole Zenoh
session); one worker thread plans, at most ``MAX_PLAN_STARTS`` starts and ``MAX_FLIGHTS``
flights a query, and a full queue is answered "busy" at once. A malformed query is answered
with its reason, logged and counted like every dropped message.
"""

from __future__ import annotations

import logging
import queue
import threading
from collections import Counter

import numpy as np
import zenoh

from common.types import PlannedPath
from common.wire.messages import Array, Drop, WireError, decode, encode
from common.wire.plan_messages import PlanReplyMsg, PlanRequestMsg
from common.wire.transport import query

log = logging.getLogger(__name__)
MAX_FLIGHTS = 200_000  # flights of one query: best:4 of 10,000 starts, and later rounds
PENDING = 8  # queries waiting for the worker; more are answered "busy"


class PlanError(RuntimeError):
    """A plan query that got no plans: refused (the reason) or unanswered."""


class PlanService:
    """A plan queryable on ``key``; plans come from the swarm given to ``use`` (none yet: the
    query is answered "no trained swarm yet")."""

    def __init__(self, session: zenoh.Session, key: str, run: str, source: str) -> None:
        self.key, self.run, self.source = key, run, source
        self.dropped: Counter[Drop] = Counter()
        self.answered = 0
        self._swarm = None
        self._queue: queue.Queue[zenoh.Query | None] = queue.Queue(PENDING)
        self._worker = threading.Thread(target=self._work, name="plans", daemon=True)
        self._worker.start()
        self._queryable = session.declare_queryable(key, self._on_query)

    def use(self, swarm) -> None:
        """Serve the plans of ``swarm`` (a ``common.swarm.Swarm``) from now on."""
        self._swarm = swarm

    def close(self) -> None:
        self._queryable.undeclare()
        self._queue.put(None)
        self._worker.join(timeout=60)

    def _on_query(self, q: zenoh.Query) -> None:
        try:
            self._queue.put_nowait(q)
        except queue.Full:
            self._reply(q, error=f"busy: {PENDING} plan queries are waiting; ask again")

    def _work(self) -> None:
        while (q := self._queue.get()) is not None:
            try:
                self._answer(q)
            except Exception:  # a bug answers this query with nothing; the service goes on
                log.exception("plan query %s failed", q.selector)
            finally:
                q.drop()

    def _answer(self, q: zenoh.Query) -> None:
        raw = q.payload.to_bytes() if q.payload is not None else b""
        try:
            req = decode(raw, PlanRequestMsg, self.run)
        except WireError as err:
            self.dropped[err.reason] += 1
            log.warning("dropped a plan query on %s (%s): %s", self.key, err.reason.value, err)
            self._reply(q, error=f"refused ({err.reason.value}): {err}")
            return
        swarm = self._swarm
        if swarm is None:
            self._reply(q, error="no trained swarm yet: ask again when training has ended")
            return
        try:
            paths = swarm.plan(req.starts.numpy(), req.policy, max_flights=MAX_FLIGHTS,
                               straighten=req.straighten)  # fmt: skip
        except ValueError as err:  # a start in an obstacle, a bad policy: the user's to fix
            self._reply(q, error=str(err))
            return
        self.answered += 1
        self._reply(q, paths=paths)

    def _reply(self, q: zenoh.Query, error: str = "", paths: list[PlannedPath] = ()) -> None:
        fields = dict(
            run=self.run, sender=self.source[:64], source=self.source[:64], error=error[:500]
        )
        if paths:
            fields |= dict(
                points=Array.of(np.concatenate([np.asarray(p.path) for p in paths])),
                sizes=[len(p.path) for p in paths], outcome=[p.outcome for p in paths],
                length=[p.length for p in paths], ret=[p.ret for p in paths],
                flown_return=[p.flown_return for p in paths], policy=[p.policy for p in paths],
            )  # fmt: skip
        q.reply(self.key, encode(PlanReplyMsg(**fields)))


def ask_plan(
    session: zenoh.Session,
    key: str,
    run: str,
    starts,
    policy: str = "best",
    timeout: float = 60.0,
    straighten: bool = False,
) -> list[PlannedPath]:
    """The plans of a served swarm for ``starts`` (one point or many; ``straighten``: corners
    cut where free, as ``Swarm.plan``); ``PlanError`` says why there are none."""
    pts = np.asarray(starts, dtype=np.float64)
    pts = pts[None] if pts.ndim == 1 else pts
    try:
        req = PlanRequestMsg(run=run, starts=Array.of(pts), policy=policy, straighten=straighten)
    except ValueError as err:
        raise PlanError(f"not a plan query: {err}") from None
    replies = query(session, key, PlanReplyMsg, run, timeout=timeout, payload=encode(req))
    if not replies:
        raise PlanError(f"no plan service answered on {key} within {timeout:g} s")
    msg = replies[0].msg
    if msg.error:
        raise PlanError(f"{msg.source or key}: {msg.error}")
    if len(msg.sizes) != len(pts):
        raise PlanError(f"{msg.source or key}: {len(msg.sizes)} paths for {len(pts)} starts")
    points = msg.points.numpy()
    cuts = np.cumsum(msg.sizes)[:-1]
    return [
        PlannedPath(start.tolist(), path.tolist(), outcome, length, ret, flown, who)
        for start, path, outcome, length, ret, flown, who in zip(
            pts, np.split(points, cuts), msg.outcome, msg.length, msg.ret, msg.flown_return,
            msg.policy, strict=True,
        )
    ]  # fmt: skip
