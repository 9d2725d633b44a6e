"""A node's numbered reports, kept on disk until the server acknowledges them.

Every report (an episode's metrics, the evaluation, the final weights) gets the next sequence
number of the node and is appended to ``OUT/outbox/reports.log`` before it is sent; the server
acknowledges the number up to which it holds every report (``StageMsg.acked``), and what is not
acknowledged is sent again. A report is named by what it is (``metrics/17``, ``eval``): a node
restarted from an older checkpoint redoes episodes it had reported already, and those are not
reported twice. The log belongs to one run and one common agent (its first frame says which);
another one starts a new log.

Frames are a 4-byte little-endian length and a msgpack map; a frame cut short by a kill is
dropped on opening. Writes reach the operating system at once (a killed process loses nothing);
``fsync`` runs at most every ``SYNC_EVERY_S`` and on closing, so a power cut can cost the last
fraction of a second.
"""

from __future__ import annotations

import logging
import os
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import msgpack

log = logging.getLogger("rvsdrl.node")
LOG_NAME = "reports.log"
SYNC_EVERY_S = 0.25
_LEN = struct.Struct("<I")


@dataclass
class Report:
    seq: int
    key: str
    data: bytes
    sent_at: float = 0.0  # monotonic time of the last send; 0: never


class Outbox:
    """Reports by sequence number; those above ``acked`` are kept (in memory and on disk)."""

    def __init__(self, folder: Path, run: str, epoch: str) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        self.path = folder / LOG_NAME
        self.names: dict[str, int] = {}  # report name → its number
        self.unacked: dict[int, Report] = {}
        self.high = 0  # the last number given
        self.acked = 0
        self._synced = 0.0
        self._warned = False
        if not self._load(run, epoch):
            self.path.unlink(missing_ok=True)
        self._file = self.path.open("ab")
        if self._file.tell() == 0:
            self._write({"run": run, "epoch": epoch})
            self.sync()

    def _load(self, run: str, epoch: str) -> bool:
        """Read the log of this run and epoch; False if there is none (or of another run)."""
        if not self.path.exists():
            return False
        frames, good = _frames(self.path.read_bytes())
        if not frames or frames[0] != {"run": run, "epoch": epoch}:
            if frames:
                log.warning("%s holds the reports of run %r epoch %r: starting a new one",
                            self.path, frames[0].get("run"), frames[0].get("epoch"))  # fmt: skip
            return False
        with self.path.open("r+b") as f:
            f.truncate(good)  # a frame cut short by a kill
        for fr in frames[1:]:
            if "skip" in fr:
                self.high = max(self.high, fr["skip"])
                self._ack(fr["skip"])
            elif "acked" in fr:
                self._ack(fr["acked"])
            else:
                self.high = max(self.high, fr["seq"])
                self.names[fr["name"]] = fr["seq"]
                if fr["seq"] > self.acked:
                    self.unacked[fr["seq"]] = Report(fr["seq"], fr["key"], fr["data"])
        log.info("outbox %s: reports 1-%d, %d not yet acknowledged", self.path, self.high,
                 len(self.unacked))  # fmt: skip
        return True

    def _write(self, frame: dict) -> None:
        body = msgpack.packb(frame, use_bin_type=True)
        self._file.write(_LEN.pack(len(body)) + body)
        self._file.flush()
        if time.monotonic() - self._synced > SYNC_EVERY_S:
            self.sync()

    def sync(self) -> None:
        os.fsync(self._file.fileno())
        self._synced = time.monotonic()

    def add(self, name: str, key: str, build: Callable[[int], bytes]) -> tuple[bytes | None, bool]:
        """Number and keep the report ``name`` (``build(seq)`` encodes it); returns its bytes
        (None once acknowledged) and whether it is new. A name reported before is not
        numbered again: its first report stands."""
        if name in self.names:
            old = self.unacked.get(self.names[name])
            return (old.data if old else None), False
        self.high += 1
        data = build(self.high)
        self._write({"seq": self.high, "name": name, "key": key, "data": data})
        self.names[name] = self.high
        self.unacked[self.high] = Report(self.high, key, data, time.monotonic())
        return data, True

    def skip_to(self, seq: int) -> None:
        """Number on from ``seq`` + 1: a new outbox of a node the server knows (its old outbox
        lost) must not reuse numbers the server has acknowledged."""
        if self.high == 0 and seq > 0:
            self.high = seq
            self._ack(seq)
            self._write({"skip": seq})

    def _ack(self, upto: int) -> None:
        self.acked = max(self.acked, upto)
        for seq in [s for s in self.unacked if s <= self.acked]:
            del self.unacked[seq]

    def ack(self, upto: int) -> int:
        """The server holds every report up to ``upto``; returns how many that released. An
        acknowledgment beyond the last number given is of another outbox's numbers (this one
        lost, or behind after a power cut): it releases nothing, the reports stay to be sent."""
        before = len(self.unacked)
        if upto > self.high:
            if not self._warned:
                self._warned = True
                log.warning("the server acknowledges reports up to %d, this outbox gave 1-%d:"
                            " keeping its reports until they are acknowledged", upto, self.high)  # fmt: skip
            return 0
        if upto > self.acked:
            self._ack(min(upto, self.high))
            self._write({"acked": self.acked})
        return before - len(self.unacked)

    def due(self, older_than_s: float) -> list[Report]:
        """Unacknowledged reports last sent more than ``older_than_s`` ago (marked sent now)."""
        now = time.monotonic()
        out = [r for r in self.unacked.values() if now - r.sent_at > older_than_s]
        for r in out:
            r.sent_at = now
        return sorted(out, key=lambda r: r.seq)

    def resend_all(self) -> None:
        """Make every unacknowledged report due (the server came back)."""
        for r in self.unacked.values():
            r.sent_at = 0.0

    def close(self) -> None:
        if not self._file.closed:
            self.sync()
            self._file.close()


def _well_formed(fr: object) -> bool:
    if not isinstance(fr, dict):
        return False
    if "skip" in fr or "acked" in fr:
        return isinstance(fr.get("skip", fr.get("acked")), int)
    return isinstance(fr.get("seq"), int) and isinstance(fr.get("name"), str) and isinstance(
        fr.get("key"), str) and isinstance(fr.get("data"), bytes)  # fmt: skip


def _frames(raw: bytes) -> tuple[list[dict], int]:
    """The whole, well-formed frames of a log (the first: its header) and the bytes they fill."""
    frames, at = [], 0
    while at + _LEN.size <= len(raw):
        (n,) = _LEN.unpack_from(raw, at)
        end = at + _LEN.size + n
        if end > len(raw):
            break
        try:
            frame = msgpack.unpackb(raw[at + _LEN.size : end], raw=False)
        except (ValueError, TypeError):  # msgpack's errors on a damaged frame
            break
        if not (isinstance(frame, dict) if not frames else _well_formed(frame)):
            break  # damaged from here on: cut off, the rest is sent again or redone
        frames.append(frame)
        at = end
    return frames, at
