"""Zenoh sessions and receiving: config building, an inbox that never blocks the session.

Zenoh traps this module exists for (``docs/DESIGN.md`` §11): a slow callback stalls the whole
session, so callbacks only decode and enqueue (bounded; when full, the incoming message is
dropped and counted); a process
that exits with an open session holding callbacks hangs, so sessions are closed on every path
(``open_session`` is a context manager and ``stop_on_signals`` turns SIGINT/SIGTERM into a flag).
"""

from __future__ import annotations

import json
import logging
import queue
import re
import signal
import socket
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, TypeVar

import zenoh

from common.wire.messages import Drop, Message, WireError, decode

log = logging.getLogger("rvsdrl.transport")

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"


class ZenohOpenError(RuntimeError):
    """A session could not be opened: no router in time, a refused handshake, a bad endpoint."""


class ConnectStopped(Exception):
    """SIGINT / SIGTERM (the ``StopFlag``) arrived while waiting for the router."""


@dataclass
class ZenohOptions:
    """Where a process meets the swarm. Router: ``listen``; client: ``connect``."""

    mode: str = "client"  # router | peer | client
    listen: list[str] = field(default_factory=list)
    connect: list[str] = field(default_factory=list)
    connect_timeout_s: float | None = None  # client: how long to wait for the router; None: ever
    lease_ms: int | None = None  # how soon a frozen process is declared gone
    extra: dict[str, Any] = field(default_factory=dict)  # any other Zenoh config key → value
    config_file: str | None = None  # a Zenoh JSON5 config (TLS, auth, ...); the fields above win
    note: str = ""  # logged once the session is open (the security mode: security.describe)

    def config(self, attempt_ms: int | None = None) -> zenoh.Config:
        """The Zenoh config; ``attempt_ms`` bounds one connection attempt of a client."""
        try:
            conf = zenoh.Config.from_file(self.config_file) if self.config_file else zenoh.Config()
            conf.insert_json5("mode", json.dumps(self.mode))
            conf.insert_json5("scouting/multicast/enabled", "false")
            conf.insert_json5("scouting/delay", "0")
            if self.listen:
                conf.insert_json5("listen/endpoints", json.dumps(self.listen))
            if self.connect:
                conf.insert_json5("connect/endpoints", json.dumps(self.connect))
                if attempt_ms is not None:
                    conf.insert_json5("connect/timeout_ms", str(attempt_ms))
            if self.lease_ms is not None:
                conf.insert_json5("transport/link/tx/lease", str(self.lease_ms))
            for key, value in self.extra.items():
                conf.insert_json5(key, json.dumps(value))
        except zenoh.ZError as err:
            raise ZenohOpenError(f"invalid Zenoh config: {zenoh_reason(err)}") from None
        return conf


def zenoh_reason(err: BaseException) -> str:
    """Zenoh's error text on one short line: no Rust source locations, no JSON5 error wrapper."""
    text = re.sub(r"\s+at /\S+\.rs:\d+\.?", "", str(err)).strip()
    m = re.search(r'msg: "(.*?)", location: Some\(Location \{ line: (\d+), column: (\d+)', text)
    if m:  # serde error of a config (file): the message and where it is
        return f"{m[1]} (line {m[2]}, column {m[3]})"
    m = re.search(r"-->\s*(\d+):(\d+).*=\s*(.+)$", text, re.S)
    if m:  # JSON5 syntax error of a file
        return f"line {m[1]}, column {m[2]}: {' '.join(m[3].split())}"
    return " ".join(text.split())


# Zenoh's link protocols; those with an address of the form <host>:<port>.
HOST_PORT_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")
ZENOH_PROTOCOLS = (*HOST_PORT_PROTOCOLS, "unixsock-stream", "unixpipe", "serial", "vsock")
_HOST_PORT = re.compile(r"^(\[[0-9A-Fa-f:.]+(%\w+)?\]|[^\s:/\[\]]+):(\d{1,5})$")


def split_endpoint(endpoint: str) -> tuple[str, str | None, int | None]:
    """``tcp/10.0.0.5:7447?x#y`` → ``("tcp", "10.0.0.5", 7447)``; host and port are None where
    the address is not ``<host>:<port>`` (other protocols, or a malformed one)."""
    proto, _, address = endpoint.partition("/")
    m = _HOST_PORT.match(re.split(r"[?#]", address, maxsplit=1)[0])
    if not m or int(m[3]) > 65535:
        return proto, None, None
    return proto, m[1].strip("[]"), int(m[3])


ATTEMPT_MS = 1000  # one connection attempt: how often a waiting client looks at its StopFlag


def _tcp_reachable(endpoints: list[str]) -> list[str]:
    """The ``tcp/`` and ``tls/`` endpoints that accept a TCP connection right now."""
    up = []
    for ep in endpoints:
        proto, host, port = split_endpoint(ep)
        if proto not in ("tcp", "tls") or host is None:
            continue
        try:
            with socket.create_connection((host, port), timeout=0.5):
                up.append(ep)
        except OSError:
            pass
    return up


def zenoh_open(options: ZenohOptions, stop: StopFlag | None = None) -> zenoh.Session:
    """Open a session (use it as a context manager: ``with zenoh_open(o) as s``, closes it).

    A client waits for its router in attempts of ``ATTEMPT_MS``, so SIGINT / SIGTERM (``stop``)
    end the wait within about a second (``ConnectStopped``), and ``connect_timeout_s`` bounds it.
    A router that accepts the TCP connection but refuses the session twice (wrong user/password,
    TLS) fails at once. Every failure is a ``ZenohOpenError`` with a one-line reason.
    """
    zenoh.init_log_from_env_or("error")
    if options.mode != "client" or not options.connect:
        try:
            return zenoh.open(options.config())
        except zenoh.ZError as err:
            where = ", ".join(options.listen or options.connect) or options.mode
            raise ZenohOpenError(
                f"cannot open a {options.mode} on {where}: {zenoh_reason(err)}"
            ) from None
    deadline = (
        None if options.connect_timeout_s is None else time.monotonic() + options.connect_timeout_s
    )
    where = ", ".join(options.connect)
    refused = 0
    while True:
        left_ms = ATTEMPT_MS if deadline is None else int(1000 * (deadline - time.monotonic()))
        try:
            return zenoh.open(options.config(max(1, min(ATTEMPT_MS, left_ms))))
        except zenoh.ZError as err:
            reason = zenoh_reason(err)
        if stop:
            raise ConnectStopped(stop.reason)
        refused = refused + 1 if _tcp_reachable(options.connect) else 0
        if refused >= 2:
            raise ZenohOpenError(
                f"the router at {where} accepts connections but refused this session: check "
                "the user/password or TLS settings of --zenoh-config"
            )
        if deadline is not None and time.monotonic() >= deadline:
            raise ZenohOpenError(
                f"no router answered at {where} within {options.connect_timeout_s:g} s ({reason})"
            )


@contextmanager
def open_session(options: ZenohOptions, stop: StopFlag | None = None) -> Iterator[zenoh.Session]:
    """A Zenoh session closed on every exit path (see ``zenoh_open`` for the waiting)."""
    session = zenoh_open(options, stop)
    if options.note:
        log.warning(options.note) if options.note.startswith("open") else log.info(options.note)
    try:
        yield session
    finally:
        session.close()


class StopFlag:
    """Set by SIGINT / SIGTERM (or by hand); main loops poll it."""

    def __init__(self) -> None:
        self.event = threading.Event()
        self.reason = ""

    def set(self, reason: str) -> None:
        self.reason = self.reason or reason
        self.event.set()

    def __bool__(self) -> bool:
        return self.event.is_set()

    def wait(self, seconds: float) -> bool:
        return self.event.wait(seconds)

    def exit_code(self) -> int:
        """128 + the signal's number where a signal set the flag (the shell's convention), else 0."""
        members = signal.Signals.__members__
        return 128 + members[self.reason].value if self.reason in members else 0


def stop_on_signals(flag: StopFlag) -> None:
    """Route SIGINT and SIGTERM to ``flag`` (main thread only)."""

    def handler(signum: int, _frame: Any) -> None:
        flag.set(signal.Signals(signum).name)

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


@dataclass
class Received:
    """A decoded, validated message."""

    key: str
    msg: Message


@dataclass
class Presence:
    """A liveliness token appeared (alive) or went away."""

    key: str
    alive: bool


class Inbox:
    """Decoded messages of many subscriptions in one bounded queue; drops are counted by reason.

    Zenoh's own handlers do part of this: ``FifoChannel`` blocks the session's callback thread
    when full (the stall this class exists to avoid) and ``RingChannel`` drops the oldest
    without a count; neither merges several subscriptions and liveliness in arrival order, nor
    validates a message before it takes a place. So the callback validates, and a full inbox
    drops the incoming message and counts it (``Drop.INBOX_FULL``).
    """

    def __init__(self, run: str, maxsize: int = 100_000) -> None:
        self.run = run
        self.queue: queue.Queue[Received | Presence] = queue.Queue(maxsize)
        self.dropped: Counter[Drop] = Counter()
        self.received: Counter[str] = Counter()
        self._lock = threading.Lock()
        self._last_log: dict[Drop, float] = {}

    def drop(self, key: str, reason: Drop, detail: str = "") -> None:
        """Count a dropped message under ``reason``; log it (at most once a second a reason)."""
        with self._lock:
            self.dropped[reason] += 1
            count = self.dropped[reason]
            now = time.monotonic()
            quiet = now - self._last_log.get(reason, -1.0) < 1.0
            if not quiet:
                self._last_log[reason] = now
        if not quiet:
            log.warning(
                "dropped a message on %s (%s, %d so far): %s",
                key[:200],
                reason.value,
                count,
                detail or reason.value,
            )

    def handler(
        self, model: type[Message], deliver: Callable[[Received], None] | None = None
    ) -> Callable[[zenoh.Sample], None]:
        """A subscriber callback: decode, validate, enqueue — or hand to ``deliver``, which must
        return at once (never raises, never blocks)."""

        def on_sample(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            try:
                msg = decode(sample.payload.to_bytes(), model, self.run)
            except WireError as err:
                self.drop(key, err.reason, str(err))
                return
            try:
                if deliver is not None:
                    deliver(Received(key, msg))
                else:
                    self.queue.put_nowait(Received(key, msg))
            except queue.Full:
                self.drop(key, Drop.INBOX_FULL)
                return
            with self._lock:
                self.received[model.kind] += 1

        return on_sample

    def subscribe(
        self,
        session: zenoh.Session,
        key: str,
        model: type[Message],
        deliver: Callable[[Received], None] | None = None,
    ):
        return session.declare_subscriber(key, self.handler(model, deliver))

    def watch_liveliness(self, session: zenoh.Session, key: str):
        """Enqueue a ``Presence`` per token change under ``key`` (current tokens first)."""

        def on_token(sample: zenoh.Sample) -> None:
            alive = sample.kind == zenoh.SampleKind.PUT
            self.queue.put(Presence(str(sample.key_expr), alive))  # never dropped: rare, vital

        return session.liveliness().declare_subscriber(key, on_token, history=True)

    def get(self, timeout: float) -> Received | Presence | None:
        try:
            return self.queue.get(timeout=timeout)
        except queue.Empty:
            return None

    def drain(self) -> Iterator[Received | Presence]:
        while True:
            try:
                yield self.queue.get_nowait()
            except queue.Empty:
                return

    def counters(self) -> dict[Drop, int]:
        with self._lock:
            return dict(self.dropped)


@dataclass
class Reply:
    """A decoded reply and the Zenoh id of the session that sent it."""

    key: str
    msg: Message
    replier: str


def serve(
    session: zenoh.Session, key: str, payload: Callable[[zenoh.Query], bytes | None]
) -> zenoh.Queryable:
    """A queryable on ``key`` that replies ``payload(query)`` (nothing if None) on ``key``
    itself: a query on a wildcard (``node/*/eval``) learns from each reply's key who answered.
    A handler that raises is logged; the queryable lives on."""

    def on_query(q: zenoh.Query) -> None:
        try:
            data = payload(q)
        except Exception:  # a bad selector must not kill the queryable
            log.exception("query %s failed", q.selector)
            return
        if data is not None:
            q.reply(key, data)

    return session.declare_queryable(key, on_query)


def query(
    session: zenoh.Session,
    selector: str,
    model: type[Message],
    run: str,
    timeout: float = 5.0,
    inbox: Inbox | None = None,
    repliers: Callable[[str], bool] | None = None,
    payload: bytes | None = None,
) -> list[Reply]:
    """``get`` from every queryable (with ``payload``, if given) and decode each reply; bad
    replies are dropped (and counted in ``inbox``), and so are those whose replier's session id
    fails ``repliers``."""
    out = []
    replies = session.get(
        selector,
        payload=payload,
        timeout=timeout,
        target=zenoh.QueryTarget.ALL,
        consolidation=zenoh.ConsolidationMode.NONE,
    )
    for reply in replies:
        if reply.ok is None:
            continue
        key = str(reply.ok.key_expr)
        replier = str(reply.replier_id.zid) if reply.replier_id is not None else ""
        if repliers is not None and not repliers(replier):
            _drop(inbox, key, Drop.NOT_THE_SERVER, f"a reply from session {replier[:40]!r}")
            continue
        try:
            out.append(Reply(key, decode(reply.ok.payload.to_bytes(), model, run), replier))
        except WireError as err:
            _drop(inbox, key, err.reason, str(err))
    return out


def _drop(inbox: Inbox | None, key: str, reason: Drop, detail: str) -> None:
    if inbox is not None:
        inbox.drop(key, reason, detail)
    else:
        log.warning("dropped a reply on %s (%s): %s", key[:200], reason.value, detail)


def query_until(
    session: zenoh.Session,
    selector: str,
    model: type[Message],
    run: str,
    stop: StopFlag,
    deadline: float | None = None,
    inbox: Inbox | None = None,
    accept: Callable[[Reply], bool] = lambda r: True,
    repliers: Callable[[str], bool] | None = None,
) -> Reply | None:
    """Repeat a query until an accepted reply arrives (None on stop or past ``deadline``)."""

    def attempt() -> Reply | None:
        replies = query(session, selector, model, run, timeout=2.0, inbox=inbox, repliers=repliers)
        return next((r for r in replies if accept(r)), None)

    return with_backoff(stop, attempt, deadline)


T = TypeVar("T")


def with_backoff(
    stop: StopFlag,
    attempt: Callable[[], T | None],
    deadline: float | None = None,
    first_s: float = 0.05,
    most_s: float = 1.0,
) -> T | None:
    """``attempt()`` until it returns something, waiting between tries (from ``first_s``,
    doubling up to ``most_s``); None on a stop or past ``deadline`` (monotonic seconds)."""
    delay = first_s
    while not stop and (deadline is None or time.monotonic() < deadline):
        got = attempt()
        if got is not None:
            return got
        stop.wait(delay)
        delay = min(delay * 2, most_s)
    return None
