"""Resident memory of this process, and what a stage's UAVs cost on top of what they share.

Linux reads ``/proc/self/status`` (VmRSS, VmHWM); elsewhere the peak comes from ``getrusage``
and the current size is not known (0).
"""

from __future__ import annotations

import json
import resource
import sys
from pathlib import Path
from typing import Any

MEMORY_FILE = "memory.json"


def _status_kb(field: str, pid: int | str = "self") -> int | None:
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1])
    except OSError:
        return None
    return None


def rss_bytes() -> int:
    """Resident set size of this process now (0 where the platform does not say)."""
    kb = _status_kb("VmRSS")
    return 0 if kb is None else kb * 1024


def peak_rss_bytes() -> int:
    """Largest resident set size of this process so far."""
    kb = _status_kb("VmHWM")
    if kb is not None:
        return kb * 1024
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak if sys.platform == "darwin" else peak * 1024  # macOS counts bytes, Linux KiB


def peak_rss_of(pid: int) -> int | None:
    """Largest resident set size so far of another process (None where unknown)."""
    kb = _status_kb("VmHWM", pid)
    return None if kb is None else kb * 1024


def write_memory(out: Path, uavs: int, shared_rss: int, checkpoint: int, **extra: Any) -> dict:
    """Write ``out/memory.json``: peak resident memory, the part above ``shared_rss`` (what the
    process held before its UAVs' stage existed: the common buffer, the guidance, torch) per
    UAV, and the ``checkpoint``'s bytes per UAV (it never holds the shared common rows)."""
    peak = peak_rss_bytes()
    ckpt = checkpoint
    info = {
        "uavs": uavs,
        "peak_rss_bytes": peak,
        "shared_rss_bytes": shared_rss,
        "rss_bytes_per_uav": (peak - shared_rss) / max(uavs, 1),
        "checkpoint_bytes": ckpt,
        "checkpoint_bytes_per_uav": ckpt / max(uavs, 1),
        **extra,
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / MEMORY_FILE).write_text(json.dumps(info, indent=1))
    return info


def read_memory(folder: Path) -> dict | None:
    """The ``memory.json`` of a process's folder, or None."""
    f = folder / MEMORY_FILE
    return json.loads(f.read_text()) if f.is_file() else None
