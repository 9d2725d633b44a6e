"""What a decentralized-stage checkpoint costs, before and now, at the default budget's size.

A swarm replay of K agents over a common buffer of N transitions holds each agent's priority,
rank order and stale flag of every common row (9 bytes per row and agent): at K = 100 and
N = 1.55 M (``default-2d`` after 20,000 RRG iterations) that is 1.4 GB a checkpoint.

Before: the replay's ``state_dict`` made contiguous copies of the filled columns and the file
went through the page cache with torch's CRC-32 of every record, then fsync and a second read
for the SHA-256. Now: the state holds views (written row by row), the file goes out in aligned
chunks with O_DIRECT and is hashed as it is written (``common/checkpoint.py``). On these VMs
memory the process has not touched lately, the page cache's fresh pages included, fills at
about 60–120 MB/s, so a run's checkpoint paid for 1.4 GB of copies and 1.7 GB of page cache
(40–55 s at episodes 25/50/75). Both ways run in the same process, alternating which goes
first; every round is printed (the first is the kind a run sees, later ones may reuse pages
the round before freed), then the first and the best.

    cd bench && ../.venv/bin/python checkpoint.py [--agents 100] [--rows 1550000] [--rounds 4]
"""

from __future__ import annotations

import argparse
import hashlib
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from common import checkpoint
from common.learning.replay import SwarmReplay
from common.learning.transition_store import TransitionStore
from common.types import Transitions


def filled(n: int, k: int, rng: np.random.Generator) -> SwarmReplay:
    """K agents' replay over n common rows, every priority set (no re-rank: not timed here)."""
    store = TransitionStore(2, 3, n)
    z = np.zeros
    store.append(
        Transitions(
            z((n, 2), np.float32),
            z((n, 3), np.float32),
            z(n, np.float32),
            z((n, 2), np.float32),
            z(n, np.float32),
            z(n, bool),
        )
    )
    rep = SwarmReplay(2, 3, n_agents=k, common=store)
    rep.prio[:, :n] = rng.exponential(size=(k, n)).astype(np.float32)
    rep.order[:, :n] = np.arange(n, dtype=rep.order.dtype)
    return rep


def old_save(rep: SwarmReplay, folder: Path) -> None:
    """The checkpoint as it was written before: copies, CRC-32, page cache, a second read."""
    state = {k: v.copy() for k, v in rep.state_dict(include_common=False).items()}
    prev = torch.serialization.get_crc32_options()
    torch.serialization.set_crc32_options(True)
    try:
        path = folder / "old.pt"
        torch.save(checkpoint._to_torch(state), path)
        with path.open("rb+") as f:
            os.fsync(f.fileno())
        with path.open("rb") as f:
            hashlib.file_digest(f, "sha256").hexdigest()
        path.unlink()
    finally:
        torch.serialization.set_crc32_options(prev)


def new_save(rep: SwarmReplay, folder: Path) -> None:
    """``save_checkpoint`` of the replay's state as a stage writes it now."""
    checkpoint.save_checkpoint(folder, rep.state_dict(include_common=False), {})


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", type=int, default=100)
    ap.add_argument("--rows", type=int, default=1_550_000)
    ap.add_argument("--rounds", type=int, default=4)
    args = ap.parse_args()
    rep = filled(args.rows, args.agents, np.random.default_rng(0))
    with tempfile.TemporaryDirectory(dir=Path.cwd()) as tmp:
        folder = Path(tmp)
        gb = sum(v.nbytes for v in rep.state_dict(include_common=False).values()) / 1e9
        print(f"K = {args.agents}, N = {args.rows:,}: a checkpoint of {gb:.2f} GB")
        saves = {
            "before": lambda: old_save(rep, folder),
            "now": lambda: new_save(rep, folder / "new"),
        }
        times: dict[str, list[float]] = {k: [] for k in saves}
        for i in range(args.rounds):  # alternating which goes first
            for k in ("before", "now") if i % 2 == 0 else ("now", "before"):
                t0 = time.perf_counter()
                saves[k]()
                times[k].append(time.perf_counter() - t0)
            print(
                f"  round {i + 1}: before {times['before'][-1]:6.2f} s   now {times['now'][-1]:6.2f} s"
            )
        for label, pick in (("first round", lambda x: x[0]), ("best round", min)):
            b, n = pick(times["before"]), pick(times["now"])
            print(
                f"  {label:11s}: before {b:6.2f} s ({gb / b:4.2f} GB/s)   now {n:6.2f} s"
                f" ({gb / n:4.2f} GB/s)   now / before {n / b:5.2f}x the time"
            )


if __name__ == "__main__":
    main()
