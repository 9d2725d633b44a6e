"""What a decentralized-stage checkpoint costs, part by part, at the default budget's size.

A swarm replay of K agents over a common buffer of N transitions holds each agent's priority,
rank order and stale flag of every common row (9 bytes per row and agent): at K = 100 and
N = 1.55 M (``default-2d`` after 20,000 RRG iterations) that is 1.4 GB a checkpoint. The parts:
the replay's ``state_dict`` (contiguous copies of the filled columns), then ``save_checkpoint``
against the way it was written before (CRC-32 of every record, the SHA-256 from a second read
of the file), in the same process, interleaved in alternating order (each after one
warm-up call), best of the rounds.

On these VMs the first touch of memory the process has not used before is slow (about
70 MB/s; fresh processes see the same with NumPy's huge pages on or off), so the first round
pays it and the best of several rounds is the cost on warm memory: a long run's checkpoint
sees the slow kind (20 s of copies, 25 s of writing at 1.7 GB).

    cd bench && ../.venv/bin/python checkpoint.py [--agents 100] [--rows 1550000] [--rounds 4]
"""

from __future__ import annotations

import argparse
import hashlib
import os
import tempfile
from pathlib import Path

import numpy as np
import torch
from timing import timed  # bench/timing.py (scripts run from bench/)

from common import checkpoint
from common.learning.replay import SwarmReplay
from common.learning.transition_store import TransitionStore
from common.types import Transitions


def filled(n: int, k: int, rng: np.random.Generator) -> SwarmReplay:
    """K agents' replay over n common rows, every priority set (no re-rank: not timed here)."""
    store = TransitionStore(2, 3, n)
    z = np.zeros
    store.append(Transitions(z((n, 2), np.float32), z((n, 3), np.float32), z(n, np.float32),
                             z((n, 2), np.float32), z(n, np.float32), z(n, bool)))  # fmt: skip
    rep = SwarmReplay(2, 3, n_agents=k, common=store)
    rep.prio[:, :n] = rng.exponential(size=(k, n)).astype(np.float32)
    rep.order[:, :n] = np.arange(n, dtype=rep.order.dtype)
    return rep


def old_save(folder: Path, state: dict, meta: dict) -> None:
    """``save_checkpoint`` as it was: torch's CRC-32 on, the SHA-256 from reading the file back."""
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", type=int, default=100)
    ap.add_argument("--rows", type=int, default=1_550_000)
    ap.add_argument("--rounds", type=int, default=4)
    args = ap.parse_args()
    rep = filled(args.rows, args.agents, np.random.default_rng(0))
    with tempfile.TemporaryDirectory(dir=Path.cwd()) as tmp:
        folder = Path(tmp)
        state = rep.state_dict(include_common=False)
        gb = sum(v.nbytes for v in state.values()) / 1e9
        print(f"K = {args.agents}, N = {args.rows:,}: a checkpoint of {gb:.2f} GB")
        t_copy = timed(lambda: rep.state_dict(include_common=False), args.rounds)
        print(f"  replay.state_dict (copies)          {t_copy:6.2f} s")
        saves = {"old": lambda: old_save(folder, state, {}),
                 "new": lambda: checkpoint.save_checkpoint(folder / "new", state, {})}  # fmt: skip
        times: dict[str, list[float]] = {k: [] for k in saves}
        for i in range(args.rounds):  # interleaved, alternating which goes first
            for k in ("old", "new") if i % 2 == 0 else ("new", "old"):
                times[k].append(timed(saves[k], 1))
        o, n = min(times["old"]), min(times["new"])
        print(f"  save as before (CRC-32, re-read)    {o:6.2f} s   {gb / o:5.2f} GB/s")
        print(f"  save_checkpoint now                 {n:6.2f} s   {gb / n:5.2f} GB/s")
        print(f"  now / before                        {n / o:6.2f}x the time")


if __name__ == "__main__":
    main()
