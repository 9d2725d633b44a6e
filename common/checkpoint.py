"""Checkpoints: a torch file of plain tensors (loads with ``weights_only=True``) + JSON metadata.

Written atomically (temporary file, then ``os.replace``), so a process killed mid-write leaves
the previous checkpoint intact.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

STATE_FILE = "checkpoint.pt"
META_FILE = "checkpoint.json"


class CheckpointMismatch(ValueError):
    """A checkpoint made with another config or scenario than the run resuming it."""


def _to_torch(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(obj))
    if isinstance(obj, dict):
        return {k: _to_torch(v) for k, v in obj.items()}
    return obj


def _atomic_write(path: Path, write) -> None:
    tmp = path.with_name(path.name + ".tmp")
    write(tmp)
    os.replace(tmp, path)


def save_checkpoint(folder: Path, state: dict[str, Any], meta: dict[str, Any]) -> None:
    """Write ``state`` (tensors / numpy arrays, nested dicts) and ``meta`` (JSON) to ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    _atomic_write(folder / STATE_FILE, lambda p: torch.save(_to_torch(state), p))
    _atomic_write(folder / META_FILE, lambda p: p.write_text(json.dumps(meta, indent=1)))


def load_checkpoint(folder: Path) -> tuple[dict[str, Any], dict[str, Any]] | None:
    """(state, meta) of the checkpoint in ``folder``, or None if there is none."""
    if not (folder / STATE_FILE).is_file() or not (folder / META_FILE).is_file():
        return None
    state = torch.load(folder / STATE_FILE, weights_only=True, map_location="cpu")
    meta = json.loads((folder / META_FILE).read_text())
    return state, meta


def numpy_of(state: dict[str, Any], prefix: str) -> dict[str, np.ndarray]:
    """The entries of ``state`` whose key starts with ``prefix``, as numpy arrays."""
    return {k: v.numpy() for k, v in state.items() if k.startswith(prefix)}


def check_identity(
    folder: Path, meta: dict[str, Any], new: dict[str, Any],
    normalise: dict[str, Callable[[Any], Any]] | None = None,
) -> None:  # fmt: skip
    """Refuse to resume from ``folder`` if an identity entry (config, scenario) of its ``meta``
    differs from ``new`` (after ``normalise[key]``, if given); the error names every changed
    field with both values. Entries the checkpoint lacks (made before this version recorded
    them) are not checked."""
    for key, value in new.items():
        if key not in meta:
            continue
        old = meta[key]
        if normalise and key in normalise and isinstance(old, dict):
            old = normalise[key](old)
        if old != value:
            changed = ", ".join(_differences(old, value)) or key
            raise CheckpointMismatch(
                f"{folder}: the checkpoint was made with another {key} ({changed}); "
                "use another --out folder or --fresh to start over"
            )


def _differences(old: Any, new: Any, path: str = "") -> list[str]:
    """Dotted paths where two JSON-like values differ, with both values."""
    if isinstance(old, dict) and isinstance(new, dict):
        out = []
        for k in sorted(set(old) | set(new)):
            out += _differences(old.get(k), new.get(k), f"{path}.{k}" if path else k)
        return out
    return [] if old == new else [f"{path}: {old!r} → {new!r}"]
