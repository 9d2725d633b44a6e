"""What keep-best and the stop rule (``decentralized.keep_best``, ``stop_patience``,
``stop_tol``) would have given a run trained without them, replayed from its logged per-UAV
greedy evaluations (``train.jsonl``: ``greedy_completeness`` and ``greedy_return`` per UAV).

The replay is exact for what is kept: a kept policy is flown by the same deterministic greedy
episode that was logged. It is an estimate for the episode the stage would end at, since a UAV
that stops changes the random draws of the others from then on.

    .venv/bin/python bench/keep_best_replay.py docs/results/default-budget-before-keep/train.jsonl
"""

from __future__ import annotations

import argparse
import json

import numpy as np


def replay(path: str, patience: int, tol: float) -> dict[str, float]:
    """Kept completeness and return, and the episode the stage would end at."""
    with open(path) as f:
        rows = [json.loads(line) for line in f if line.strip()]
    ev = [r for r in rows if "greedy_completeness" in r]
    comp = np.array([r["greedy_completeness"] for r in ev])
    ret = np.array([r["greedy_return"] for r in ev])
    eps = [r["episode"] for r in ev]
    k = comp.shape[1]
    best_c, best_r = np.full(k, -1.0), np.full(k, -np.inf)
    calm, stopped = np.zeros(k, int), np.zeros(k, bool)
    end = eps[-1]
    for i, episode in enumerate(eps):
        learning = ~stopped
        same = comp[i] == best_c
        better = learning & ((comp[i] > best_c) | (same & (ret[i] > best_r)))
        rise = tol * np.abs(np.where(np.isfinite(best_r), best_r, 0.0))
        progress = (comp[i] > best_c) | (same & (ret[i] > best_r + rise))
        best_c, best_r = np.where(better, comp[i], best_c), np.where(better, ret[i], best_r)
        calm = np.where(learning, np.where(progress, 0, calm + 1), calm)
        if patience:
            stopped |= learning & (best_c >= 1.0) & (calm >= patience)
            if stopped.all():
                end = episode
                break
    return {
        "kept_completeness": float(best_c.mean()),
        "kept_return": float(best_r.mean()),
        "ends_at": end,
        "last_completeness": float(comp[-1].mean()),
        "last_return": float(ret[-1].mean()),
        "episodes": eps[-1],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("logs", nargs="+", help="train.jsonl files with per-UAV greedy evaluations")
    ap.add_argument("--tol", type=float, default=0.005, help="stop_tol")
    args = ap.parse_args()
    for path in args.logs:
        print(path)
        base = replay(path, 0, args.tol)
        print(
            f"  last evaluation (no keep-best): completeness {base['last_completeness']:.2f},"
            f" mean greedy return {base['last_return']:.2f}, at episode {base['episodes']}"
        )
        for patience in (0, 1, 2, 3, 5):
            r = replay(path, patience, args.tol)
            print(
                f"  keep-best, stop_patience {patience}: completeness {r['kept_completeness']:.2f},"
                f" mean greedy return {r['kept_return']:.2f}, the stage ends at episode"
                f" {r['ends_at']}"
            )


if __name__ == "__main__":
    main()
