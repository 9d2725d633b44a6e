"""One full 100-agent ensemble update in fp32 and with bf16 products (``agent.precision``), at
several widths, in one process: the bf16 speed as a ratio against fp32 (why ``auto`` times
both only from ``precision.PROBE_MIN_WIDTH``).

    python bench/precision.py [--agents 100] [--batch 256] [--hidden 64 128 192 256]
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from ensemble import batch  # bench/ensemble.py (scripts run from bench/)
from timing import timed

from common.config import AgentConfig
from common.learning.agent import EnsembleDDPG
from common.learning.precision import bf16_native


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", type=int, default=100)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--hidden", type=int, nargs="+", default=[64, 128, 192, 256])
    args = ap.parse_args()
    if not bf16_native(torch.device("cpu")):
        print("bf16 is not native on this CPU: nothing to compare")
        return
    rng = np.random.default_rng(0)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, K = {args.agents}")
    for h in args.hidden:
        b = batch(rng, args.agents, args.batch)
        ms = {}
        for p in ("fp32", "bf16"):
            ens = EnsembleDDPG(
                args.agents, 2, 3, AgentConfig(hidden=[h, h], precision=p, fourier_octaves=0)
            )
            ms[p] = timed(lambda ens=ens, b=b: ens.update(b), 20 if h <= 128 else 6) * 1e3
        print(
            f"hidden 2×{h}: fp32 {ms['fp32']:7.1f} ms, bf16 {ms['bf16']:7.1f} ms,"
            f" bf16 speed {ms['fp32'] / ms['bf16']:4.2f} ×"
        )


if __name__ == "__main__":
    main()
