"""One 100-agent ensemble update with and without ``common.allocator.keep_freed_memory``.

The allocator's settings are process-wide, so each side runs in its own child process (the
same command, ``RVSDRL_SYSTEM_MALLOC`` set for the baseline), the two alternating ``--rounds``
times; each child prints its fastest update and its minor page faults per update
(``getrusage``). Printed: both figures per side and network, and the ratio of the medians.

    python bench/allocator.py [--agents 100] [--batch 256] [--rounds 3]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import time

WIDTHS = ((64, 5), (256, 0))  # (hidden width, fourier_octaves): the defaults, and a wide one


def child(agents: int, batch_size: int) -> None:
    import numpy as np
    from ensemble import batch  # bench/ensemble.py

    from common.allocator import keep_freed_memory
    from common.config import AgentConfig
    from common.learning.agent import EnsembleDDPG

    applied = keep_freed_memory()
    out = {"applied": applied}
    for h, ff in WIDTHS:
        cfg = AgentConfig(hidden=[h, h], fourier_octaves=ff, precision="fp32")
        agent = EnsembleDDPG(agents, 2, 3, cfg)
        b = batch(np.random.default_rng(0), agents, batch_size)
        for _ in range(3):
            agent.update(b)
        faults0, best = resource.getrusage(resource.RUSAGE_SELF).ru_minflt, float("inf")
        n = 8 if h <= 64 else 4
        for _ in range(n):
            t0 = time.perf_counter()
            agent.update(b)
            best = min(best, time.perf_counter() - t0)
        faults = (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - faults0) / n
        out[str(h)] = {"ms": best * 1e3, "faults": faults}
        del agent
    print(json.dumps(out))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", type=int, default=100)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(args.agents, args.batch)
        return
    cmd = [
        sys.executable,
        __file__,
        "--child",
        "--agents",
        str(args.agents),
        "--batch",
        str(args.batch),
    ]
    runs: dict[str, list[dict]] = {"system": [], "kept": []}
    for _ in range(args.rounds):
        for side in runs:
            env = os.environ | ({"RVSDRL_SYSTEM_MALLOC": "1"} if side == "system" else {})
            res = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
            runs[side].append(json.loads(res.stdout.strip().splitlines()[-1]))
    print(f"K = {args.agents}, batch {args.batch}, {args.rounds} rounds of one child process each")
    if not all(r["applied"] for r in runs["kept"]):
        print("   the allocator settings could not be applied here (not glibc): nothing to compare")
        return
    for h, _ in WIDTHS:
        med = {s: statistics.median(r[str(h)]["ms"] for r in rs) for s, rs in runs.items()}
        flt = {s: statistics.median(r[str(h)]["faults"] for r in rs) for s, rs in runs.items()}
        print(f"hidden 2×{h}: system allocator {med['system']:7.1f} ms ({flt['system']:6.0f} page"
              f" faults/update), freed memory kept {med['kept']:7.1f} ms ({flt['kept']:6.0f}):"
              f" {med['system'] / med['kept']:4.2f} × faster")  # fmt: skip


if __name__ == "__main__":
    main()
