"""Ensemble updates with glibc's default heap thresholds against thresholds that keep freed memory.

An update allocates and frees its activations and gradients every call; glibc hands big freed
blocks back to the kernel (fresh ``mmap``s above its mmap threshold, a trimmed heap top), so
they come back as new pages, a page fault and a zeroed page each. ``keep_freed_memory`` fixes
the mmap threshold at 32 MiB (glibc's largest) and the trim threshold at 256 MiB. DESIGN.md §8
has the figures and why the project's processes do not do this. Each setting runs in its own
process (the thresholds are per process, and the default ones adapt to what a process has
freed), the two alternating, several rounds; each process times updates after a warm-up and
counts the page faults and the kernel time they cost.

``--episodes N`` also times N decentralized episodes of the default 100-UAV ``rvsddpg`` run
(``bench/train.py``'s set-up: a short common stage first), the rollout and the updates apart.

    python bench/heap.py [--agents 100] [--hidden 64 256] [--rounds 3] [--episodes 0]
"""

from __future__ import annotations

import argparse
import ctypes
import ctypes.util
import json
import resource
import statistics
import subprocess
import sys
import time


def keep_freed_memory() -> None:
    """glibc's ``mallopt``: blocks up to 32 MiB from the heap, up to 256 MiB of it kept mapped."""
    mallopt = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").mallopt
    m_trim_threshold, m_mmap_threshold = -1, -3  # malloc.h
    if not (mallopt(m_mmap_threshold, 32 << 20) == 1 and mallopt(m_trim_threshold, 256 << 20) == 1):
        raise SystemExit("mallopt refused the thresholds")


def worker(k: int, h: int, precision: str, keep: bool, repeats: int) -> dict:
    """One process's figures: ms per update, page faults and kernel ms per update."""
    if keep:
        keep_freed_memory()
    import numpy as np
    import torch

    from common.config import AgentConfig
    from common.learning.agent import EnsembleDDPG
    from common.learning.precision import synthetic_batch

    cfg = AgentConfig(hidden=[h, h], precision=precision)
    agent = EnsembleDDPG(k, 2, 3, cfg)
    b = synthetic_batch(np.random.default_rng(0), k, cfg.batch_size, 2, 3)
    for _ in range(3):
        agent.update(b)
    r0, t0 = resource.getrusage(resource.RUSAGE_SELF), time.perf_counter()
    for _ in range(repeats):
        agent.update(b)
    t = (time.perf_counter() - t0) / repeats
    r1 = resource.getrusage(resource.RUSAGE_SELF)
    return {
        "ms": t * 1e3,
        "faults": (r1.ru_minflt - r0.ru_minflt) / repeats,
        "sys_ms": (r1.ru_stime - r0.ru_stime) * 1e3 / repeats,
        "threads": torch.get_num_threads(),
    }


def episodes(keep: bool, n: int) -> dict:
    """One process's figures for ``n`` decentralized episodes (after one untimed episode)."""
    if keep:
        keep_freed_memory()
    import tempfile
    from pathlib import Path

    from common.algorithm.algorithm1 import build_swarm, decentralized_episode
    from common.config_files import variant_config
    from common.sim.default_scenarios import default_2d

    cfg = variant_config("rvsddpg", overrides=["common.iterations=2000"])
    with tempfile.TemporaryDirectory(prefix="rvsdrl-bench-heap-") as tmp:
        stage = build_swarm(default_2d(), cfg, Path(tmp), fresh=True)
        decentralized_episode(stage)
        r0, t0 = resource.getrusage(resource.RUSAGE_SELF), time.perf_counter()
        parts = [decentralized_episode(stage) for _ in range(n)]
        t = (time.perf_counter() - t0) / n
        r1 = resource.getrusage(resource.RUSAGE_SELF)
    return {
        "ms": t * 1e3,
        "update_ms": sum(m["update_s"] for m in parts) * 1e3 / n,
        "rollout_ms": sum(m["rollout_s"] for m in parts) * 1e3 / n,
        "faults": (r1.ru_minflt - r0.ru_minflt) / n,
        "sys_ms": (r1.ru_stime - r0.ru_stime) * 1e3 / n,
    }


def run(*spec: object) -> dict:
    args = [sys.executable, __file__, "--worker", ",".join(str(x) for x in spec)]
    return json.loads(subprocess.run(args, check=True, capture_output=True, text=True).stdout)


def report(what: str, figs: dict[bool, list[dict]], unit: str) -> None:
    """Medians over the rounds of each setting, and the ratio."""
    med = {keep: statistics.median(f["ms"] for f in fs) for keep, fs in figs.items()}
    for keep, fs in figs.items():
        name = "keep_freed_memory" if keep else "glibc defaults   "
        rounds = ", ".join(f"{f['ms']:.1f}" for f in fs)
        parts = "".join(
            f", {p[:-3]} {statistics.median(f[p] for f in fs):.1f} ms"
            for p in ("update_ms", "rollout_ms")
            if p in fs[0]
        )
        print(
            f"{what} {name}: {med[keep]:7.1f} ms per {unit} (median; rounds {rounds}{parts}), "
            f"{statistics.median(f['faults'] for f in fs):6.0f} page faults and "
            f"{statistics.median(f['sys_ms'] for f in fs):5.1f} ms in the kernel per {unit}"
        )
    print(f"{what}: keep_freed_memory takes {med[True] / med[False]:.2f} × the time")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", type=int, default=100)
    ap.add_argument("--hidden", type=int, nargs="*", default=[64, 256])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--episodes", type=int, default=0)
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        w = args.worker.split(",")
        if w[0] == "episodes":
            print(json.dumps(episodes(w[1] == "True", int(w[2]))))
        else:
            print(json.dumps(worker(int(w[0]), int(w[1]), w[2], w[3] == "True", int(w[4]))))
        return
    import torch

    from common.learning.precision import bf16_native

    precisions = ["fp32", "bf16"] if bf16_native(torch.device("cpu")) else ["fp32"]
    print(f"K = {args.agents}, {args.rounds} rounds, each setting in its own process, alternating")
    for h in args.hidden:
        for p in precisions:
            figs: dict[bool, list[dict]] = {False: [], True: []}
            for _ in range(args.rounds):
                for keep in (False, True):
                    figs[keep].append(run(args.agents, h, p, keep, 10 if h < 128 else 4))
            report(f"update 2×{h} {p}", figs, "update")
    if args.episodes:
        figs = {False: [], True: []}
        for _ in range(args.rounds):
            for keep in (False, True):
                figs[keep].append(run("episodes", keep, args.episodes))
        report("rvsddpg default-2d, 100 UAVs", figs, "episode")


if __name__ == "__main__":
    main()
