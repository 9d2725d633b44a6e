"""A network link in user space: two TAP devices and a process that carries Ethernet frames
between them with a delay and a loss rate (what ``tc netem`` does, for kernels without it).

``python -m rvsdrl.userspace_link INSIDE OUTSIDE CONTROL`` makes the TAP devices ``INSIDE``
(moved by the caller into a host's namespace) and ``OUTSIDE`` (put on the bridge), prints
``ready`` and carries frames until SIGTERM. ``CONTROL`` is a JSON file ``{"gen": 3, "delay_ms": 50,
"loss_pct": 5}`` read again whenever its ``gen`` changes (confirmed in ``CONTROL.applied``): ``loss_pct`` 100 cuts the link (every frame is
lost, as behind a broken cable), 0 and 0 is a plain wire. Delay is constant, so frames keep their
order; loss is drawn per frame from a seeded generator. On exit it prints what it carried and
lost.
"""

from __future__ import annotations

import collections
import fcntl
import json
import os
import random
import select
import signal
import struct
import sys
import time
from pathlib import Path

TUNSETIFF = 0x400454CA
IFF_TAP, IFF_NO_PI = 0x0002, 0x1000
MAX_FRAME = 65_536


def open_tap(name: str) -> int:
    """A TAP device ``name`` (Ethernet frames, no packet header); its file descriptor."""
    fd = os.open("/dev/net/tun", os.O_RDWR | os.O_NONBLOCK)
    fcntl.ioctl(fd, TUNSETIFF, struct.pack("16sH22x", name.encode(), IFF_TAP | IFF_NO_PI))
    return fd


class Settings:
    """The control file's delay and loss, read every 0.1 s; each new generation (``gen``) is
    confirmed in ``CONTROL.applied`` once in force, so that a caller can wait for it."""

    def __init__(self, path: Path) -> None:
        self.path, self.gen = path, None
        self.delay_s, self.loss = 0.0, 0.0

    def refresh(self) -> None:
        try:
            data = json.loads(self.path.read_text())
        except (OSError, ValueError):
            return  # replaced atomically by the caller; a failed read is tried again
        if data.get("gen") != self.gen:
            self.delay_s = float(data.get("delay_ms", 0)) / 1000
            self.loss = float(data.get("loss_pct", 0)) / 100
            self.gen = data.get("gen")
            applied = self.path.with_name(self.path.name + ".applied")
            applied.with_suffix(".tmp").write_text(str(self.gen))
            os.replace(applied.with_suffix(".tmp"), applied)


def carry(inside: int, outside: int, settings: Settings, rng: random.Random) -> dict[str, int]:
    """Carry frames both ways until SIGTERM; counts of frames carried and lost."""
    counts = {"carried": 0, "lost": 0}
    queue: collections.deque[tuple[float, int, bytes]] = collections.deque()
    other = {inside: outside, outside: inside}
    running = [True]
    signal.signal(signal.SIGTERM, lambda *_: running.__setitem__(0, False))
    last_refresh = 0.0
    while running[0]:
        now = time.monotonic()
        if now - last_refresh > 0.1:
            settings.refresh()
            last_refresh = now
        wait = max(0.0, queue[0][0] - now) if queue else 0.1
        try:
            ready, _, _ = select.select([inside, outside], [], [], min(wait, 0.1))
        except InterruptedError:
            continue
        for fd in ready:
            try:
                frame = os.read(fd, MAX_FRAME)
            except BlockingIOError:
                continue
            if rng.random() < settings.loss:
                counts["lost"] += 1
            else:
                queue.append((time.monotonic() + settings.delay_s, other[fd], frame))
        now = time.monotonic()
        while queue and queue[0][0] <= now:
            _, fd, frame = queue.popleft()
            try:
                os.write(fd, frame)
                counts["carried"] += 1
            except OSError:  # the device is down: the frame is lost
                counts["lost"] += 1
    return counts


def main(argv: list[str]) -> int:
    inside_name, outside_name, control = argv[:3]
    seed = int(argv[3]) if len(argv) > 3 else 0
    inside, outside = open_tap(inside_name), open_tap(outside_name)
    print("ready", flush=True)
    counts = carry(inside, outside, Settings(Path(control)), random.Random(seed))
    print(json.dumps(counts), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
