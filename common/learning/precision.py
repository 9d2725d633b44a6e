"""Which arithmetic the networks' hidden products use: ``AgentConfig.precision`` resolved for a
device and a network. bf16 pays only where the hardware multiplies it natively (elsewhere it is
emulated and slower than fp32) and only for wide layers: the products get 6–8× faster, but the
update's elementwise passes (ReLU, its backward, casts) get slower in bf16 on CPU, and below
``BF16_MIN_WIDTH`` they outweigh the products. A 100-agent update, batch 256, 2 threads, bf16
speed over fp32: 2×64 0.90×, 2×128 1.05×, 2×192 1.45×, 2×256 1.58× (``bench/ensemble.py``).
``auto`` picks fp32 below 192."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import torch

from common.config import AgentConfig, Precision

log = logging.getLogger("rvsdrl.precision")
RUNTIME_FILE = "runtime.json"  # in a stage's folder: the precision it ran in, and why


def bf16_native(device: torch.device) -> bool:
    """Whether ``device`` multiplies bf16 in hardware (CPU: oneDNN's AVX512-BF16/AMX check)."""
    if device.type == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported(including_emulation=False)
    if device.type == "cpu":
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    return False


BF16_MIN_WIDTH = 192  # the narrowest hidden layer for which ``auto`` takes bf16 (measured)


def resolve(
    requested: Precision, device: torch.device, hidden: list[int] | None = None,
    native: bool | None = None,
) -> Precision:  # fmt: skip
    """``fp32`` or ``bf16`` for ``requested`` on ``device`` with hidden layers ``hidden``;
    ``native`` overrides the hardware check (tests)."""
    if requested is not Precision.AUTO:
        return requested
    native = bf16_native(device) if native is None else native
    wide = hidden is None or max(hidden) >= BF16_MIN_WIDTH
    return Precision.BF16 if native and wide else Precision.FP32


def compute_dtype(precision: Precision) -> torch.dtype | None:
    """The dtype ``StackedMLP.compute_dtype`` takes for a resolved precision (None: fp32)."""
    return torch.bfloat16 if precision is Precision.BF16 else None


def describe(requested: Precision, device: torch.device, hidden: list[int]) -> dict:
    """What was chosen and why, for the log and the run folder's ``runtime.json``."""
    chosen = resolve(requested, device, hidden)
    return {
        "precision": chosen.value,
        "requested": requested.value,
        "device": str(device),
        "bf16_native": bf16_native(device),
        "hidden": list(hidden),
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
    }


def record(folder: Path, agent_config: AgentConfig, device: torch.device) -> dict:
    """Log the precision a stage runs in and write it to ``folder/runtime.json``."""
    info = describe(agent_config.precision, device, agent_config.hidden)
    log.info("agent precision: %s (requested %s; bf16 native here: %s)", info["precision"],
             info["requested"], info["bf16_native"])  # fmt: skip
    if info["precision"] == Precision.BF16.value and not info["bf16_native"]:
        log.warning("bf16 asked for on %s, which does not multiply bf16 natively: torch emulates"
                    " it, many times slower than fp32 (22-55x on an AMD EPYC Zen 3); 'auto' takes fp32",
                    device)  # fmt: skip
    folder.mkdir(parents=True, exist_ok=True)
    (folder / RUNTIME_FILE).write_text(json.dumps(info, indent=1) + "\n")
    return info
