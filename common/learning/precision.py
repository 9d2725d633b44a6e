"""Which arithmetic the networks' hidden products use: ``AgentConfig.precision`` resolved for a
device and a network. ``bf16`` is oneDNN's: the fp32 products of the hidden layers run with
bf16 operands and fp32 sums on the CPU's matrix units (``stacked_mlp.bf16_products``), only on
a CPU that multiplies bf16 natively (AMX / AVX512-BF16; elsewhere, and on CUDA, torch keeps
them fp32). It pays only where the products dominate: 1.6× a 100-agent update at 2×256, 1.1–1.2×
at 2×64 (``bench/ensemble.py``), and how an update comes out differs between processes of one
machine. So ``auto`` measures: on a native CPU with hidden layers at least ``PROBE_MIN_WIDTH``
wide it times a few updates of each precision at the run's shapes and takes bf16 only if that
is ``PROBE_MARGIN`` × faster. Narrower networks (the defaults, 2×64) stay fp32 without a probe,
so their runs are reproducible bit for bit. What was chosen, and the probe's figures, are
logged and written to the stage's ``runtime.json``; a resumed stage keeps the precision it
started in."""

from __future__ import annotations

import functools
import json
import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from common.config import AgentConfig, Precision
from common.learning.stacked_mlp import bf16_products
from common.types import Batch, Transitions

log = logging.getLogger("rvsdrl.precision")
RUNTIME_FILE = "runtime.json"  # in a stage's folder: the precision it ran in, and why


def bf16_native(device: torch.device) -> bool:
    """Whether ``device`` runs the bf16 products: a CPU that oneDNN finds multiplying bf16 in
    hardware, and where its bf16 setting takes effect on a product (``_bf16_engages``)."""
    return (
        device.type == "cpu"
        and bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
        and _bf16_engages()
    )


@functools.cache
def _bf16_engages() -> bool:
    """Whether a product under ``bf16_products`` comes out other than fp32's. On an AMD Zen 4
    (AVX512-BF16, no AMX) torch reports bf16 support, yet its products stay fp32 bit for bit:
    a bf16 run there would be an fp32 run under another name, so it counts as not native."""
    gen = torch.Generator().manual_seed(0)
    a, b = torch.randn(1, 64, 64, generator=gen), torch.randn(1, 64, 64, generator=gen)
    fp32 = torch.bmm(a, b)
    with bf16_products():
        out = torch.bmm(a, b)
    return not torch.equal(out, fp32)


PROBE_MIN_WIDTH = 128  # narrower hidden layers: auto keeps fp32 without timing anything
PROBE_MARGIN = 1.2  # bf16 must be this much faster in the probe for auto to take it


def resolve(
    requested: Precision,
    device: torch.device,
    hidden: list[int],
    measure: Callable[[], dict[str, float]] | None = None,
    native: bool | None = None,
) -> tuple[Precision, dict[str, float] | None]:
    """``fp32`` or ``bf16`` for ``requested`` on ``device`` with hidden layers ``hidden``, and
    the probe's timings (None where nothing was timed). ``measure`` times one update of each
    precision (``{"fp32_ms": …, "bf16_ms": …}``); without it a wide network on a native device
    takes fp32. ``native`` overrides the hardware check (tests)."""
    requested = Precision(requested)
    if requested is not Precision.AUTO:
        return requested, None
    native = bf16_native(device) if native is None else native
    if not native or max(hidden) < PROBE_MIN_WIDTH or measure is None:
        return Precision.FP32, None
    timings = measure()
    faster = timings["fp32_ms"] >= PROBE_MARGIN * timings["bf16_ms"]
    return (Precision.BF16 if faster else Precision.FP32), timings


def describe(agent: Any) -> dict:
    """What an ``EnsembleDDPG`` runs in and why, for the log and ``runtime.json``."""
    cfg = agent.config
    return {
        "precision": agent.precision.value,
        "requested": cfg.precision.value,
        "device": str(agent.device),
        "bf16_native": bf16_native(agent.device),
        "hidden": list(cfg.hidden),
        "probe": agent.precision_probe,
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
    }


def record(folder: Path, agent: Any) -> dict:
    """Log the precision a stage's agent runs in and write it to ``folder/runtime.json``."""
    info = describe(agent)
    probe = info["probe"]
    timed = (
        f"; probe: fp32 {probe['fp32_ms']:.1f} ms, bf16 {probe['bf16_ms']:.1f} ms" if probe else ""
    )
    log.info(
        "agent precision: %s (requested %s; bf16 native here: %s%s)",
        info["precision"],
        info["requested"],
        info["bf16_native"],
        timed,
    )
    if info["precision"] == Precision.BF16.value and not info["bf16_native"]:
        log.warning(
            "bf16 asked for on %s, which has no bf16 products (a CPU with AMX or"
            " AVX512-BF16): the products run in fp32",
            agent.device,
        )
    folder.mkdir(parents=True, exist_ok=True)
    (folder / RUNTIME_FILE).write_text(json.dumps(info, indent=1) + "\n")
    return info


def checkpoint_meta(agent: Any) -> dict[str, str]:
    """What a stage's checkpoint keeps of its agent's precision."""
    return {"precision": agent.precision.value}


def resume(agent: Any, meta: dict) -> None:
    """A resumed stage keeps the precision ``auto`` chose when it started (not a new probe's)."""
    if agent.config.precision is Precision.AUTO and "precision" in meta:
        agent.set_precision(Precision(meta["precision"]))


PROBE_AGENTS = 100  # the probe's ensemble: at most this many agents (the ratio barely moves with K)


def synthetic_batch(rng: np.random.Generator, k: int, b: int, obs_dim: int, act_dim: int) -> Batch:
    """Random transitions of the right shapes for timing updates (the probe, the benchmarks)."""
    f = np.float32
    data = Transitions(
        rng.uniform(-1, 1, (k, b, obs_dim)).astype(f),
        rng.uniform(-1, 1, (k, b, act_dim)).astype(f),
        rng.normal(size=(k, b)).astype(f),
        rng.uniform(-1, 1, (k, b, obs_dim)).astype(f),
        np.full((k, b), 0.9, f),
        rng.random((k, b)) < 0.1,
    )
    return Batch(data, np.ones((k, b), f), np.zeros((k, b), np.int64))


@functools.cache
def _probe(
    make: Callable[..., Any], k: int, obs_dim: int, act_dim: int, config_json: str, threads: int
) -> dict[str, float]:
    config = AgentConfig.model_validate_json(config_json)
    batch = synthetic_batch(np.random.default_rng(0), k, config.batch_size, obs_dim, act_dim)
    agents = {
        p: make(k, obs_dim, act_dim, config.model_copy(update={"precision": p}))
        for p in (Precision.FP32, Precision.BF16)
    }
    best = dict.fromkeys(agents, float("inf"))
    cuda = torch.device(config.device).type == "cuda"
    for rnd in range(4):  # interleaved; the first round warms up, the fastest of three counts
        for p, agent in agents.items():
            t0 = time.perf_counter()
            agent.update(batch)
            if cuda:  # the kernels run asynchronously: wait for them
                torch.cuda.synchronize()
            if rnd:
                best[p] = min(best[p], time.perf_counter() - t0)
    return {f"{p.value}_ms": round(t * 1e3, 2) for p, t in best.items()}


def probe(
    make: Callable[..., Any], k: int, obs_dim: int, act_dim: int, config: AgentConfig
) -> dict[str, float]:
    """Milliseconds of one update in fp32 and in bf16 of an ensemble ``make(k, obs_dim,
    act_dim, config)`` of ``min(k, PROBE_AGENTS)`` agents with ``config``'s networks and batch
    (random data), once per process and shape."""
    cfg = config.model_copy(update={"precision": Precision.FP32}).model_dump_json()
    return _probe(make, min(k, PROBE_AGENTS), obs_dim, act_dim, cfg, torch.get_num_threads())
