"""Checkpoints: a torch file of plain tensors (loads with ``weights_only=True``) + a manifest.

A checkpoint is one atomic unit: ``state-<seq>.pt`` is written (temporary file, fsync,
``os.replace``) first, its SHA-256 taken as it is written (torch's own CRC-32 of each record
is off: the hash covers the file), then the manifest ``checkpoint.json`` that names it with
its SHA-256 and holds the JSON metadata. The manifest before it is kept as
``checkpoint.prev.json`` with its state file. A process killed anywhere leaves a manifest naming a complete state file; at load
a torn or corrupt newest checkpoint (missing file, other hash, unreadable) is reported with a
log line and the previous good one is used. The last checkpoint of a finished stage drops that
fallback (``drop_previous``): a run's decentralized state is gigabytes at the default budget.
A write that fails (disk full) removes its partial file, leaves the checkpoints before it as
they were and raises ``CheckpointError`` saying how much space was free.
"""

from __future__ import annotations

import contextlib
import copy
import errno
import hashlib
import json
import logging
import mmap
import os
import shutil
import signal
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from common.config import RunConfig

MANIFEST = "checkpoint.json"
PREVIOUS = "checkpoint.prev.json"
LEGACY_STATE = "checkpoint.pt"  # before manifests: checkpoint.pt + checkpoint.json (meta only)
FORMAT = 2
# Test hook: "kill-between-writes:N" SIGKILLs this process at its N-th save, after the state
# file and before the manifest (tests/test_checkpoint.py).
FAULT_ENV = "RVSDRL_CHECKPOINT_FAULT"
ROWS = "__rows__"  # a 2-D array written as its rows (``_to_torch``)

log = logging.getLogger("rvsdrl.checkpoint")
_saves = 0


class CheckpointError(ValueError):
    """A run folder whose checkpoint cannot be resumed; the text says why and what to do."""


class CheckpointMismatch(CheckpointError):
    """A checkpoint made with another config or scenario than the run resuming it."""


class CheckpointCorrupt(CheckpointError):
    """A folder whose checkpoints are all torn or corrupt."""


def _to_torch(obj: Any) -> Any:
    """Tensors sharing the arrays' memory; a 2-D view of some columns of a wider array (a
    replay's per-agent arrays) as its rows (``ROWS``), each contiguous: no copy to write."""
    if isinstance(obj, np.ndarray):
        rows = obj.ndim == 2 and len(obj) > 1 and obj.strides[1] == obj.itemsize
        if rows and not obj.flags.c_contiguous:
            return {ROWS: [torch.from_numpy(r) for r in obj]}
        return torch.from_numpy(np.ascontiguousarray(obj))
    if isinstance(obj, dict):
        return {k: _to_torch(v) for k, v in obj.items()}
    return obj


def _from_rows(obj: Any) -> Any:
    """``_to_torch``'s rows back as one tensor."""
    if isinstance(obj, dict):
        if set(obj) == {ROWS}:
            return torch.stack(obj[ROWS])
        return {k: _from_rows(v) for k, v in obj.items()}
    return obj


def _atomic_write(path: Path, write: Callable[[Path], None]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    write(tmp)
    with tmp.open("rb+") as f:
        os.fsync(f.fileno())
    os.replace(tmp, path)


class _DirectFile:
    """A new file written in whole aligned chunks with ``O_DIRECT`` where its file system
    allows it (else buffered), hashing (SHA-256) what is written: no second read of a gigabyte
    file for the manifest's hash. The page cache is bypassed because on these VMs its fresh
    pages fill at ~60–120 MB/s, against ~1.3 GB/s for the disk itself
    (``bench/checkpoint.py``). torch's zip writer writes sequentially."""

    CHUNK = 8 << 20  # a multiple of every logical block size (O_DIRECT's alignment)

    def __init__(self, path: Path) -> None:
        self.path, self.sha256 = path, hashlib.sha256()
        try:
            self.fd, self.direct = self._open(getattr(os, "O_DIRECT", 0)), hasattr(os, "O_DIRECT")
        except OSError:  # tmpfs and others refuse O_DIRECT
            self.fd, self.direct = self._open(0), False
        self.buf = mmap.mmap(-1, self.CHUNK)  # page-aligned, as O_DIRECT needs
        self.fill = self.size = 0

    def _open(self, extra: int) -> int:
        return os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | extra, 0o644)

    def write(self, data: Any) -> int:
        data = memoryview(data).cast("B")
        self.sha256.update(data)
        pos = 0
        while pos < len(data):
            take = min(len(data) - pos, self.CHUNK - self.fill)
            self.buf[self.fill : self.fill + take] = data[pos : pos + take]
            self.fill, pos = self.fill + take, pos + take
            if self.fill == self.CHUNK:
                self._write_out(self.CHUNK)
                self.size, self.fill = self.size + self.CHUNK, 0
        return len(data)

    def flush(self) -> None:
        pass  # chunks go out whole; the last one in close()

    def _write_out(self, n: int) -> None:
        """Write the chunk buffer's first ``n`` bytes; a file system that opened with
        ``O_DIRECT`` but refuses its writes (EINVAL) gets the file again, buffered."""
        try:
            self._write_all(n)
        except OSError as err:
            if not (self.direct and self.size == 0 and err.errno == errno.EINVAL):
                raise
            os.close(self.fd)
            self.fd, self.direct = self._open(0), False
            self._write_all(n)

    def _write_all(self, n: int) -> None:
        done = 0
        with memoryview(self.buf) as whole, whole[:n] as view:
            while done < n:
                done += os.write(self.fd, view[done:])

    def close(self) -> None:
        """Write the last partial chunk (padded to whole blocks, then cut), fsync, close."""
        try:
            if self.fill:
                n = -(-self.fill // 4096) * 4096 if self.direct else self.fill
                self.buf[self.fill : n] = bytes(n - self.fill)
                self._write_out(n)
                self.size, self.fill = self.size + self.fill, 0
                os.ftruncate(self.fd, self.size)
            os.fsync(self.fd)
        finally:
            os.close(self.fd)
            self.buf.close()


def _save_tensors(state: dict[str, Any], f: _DirectFile) -> None:
    """``torch.save`` without its CRC-32 of every record (a full pass over the data, which the
    manifest's SHA-256 already covers); the process's CRC option is restored after."""
    crc = torch.serialization.get_crc32_options()
    torch.serialization.set_crc32_options(False)
    try:
        torch.save(_to_torch(state), f)
    finally:
        torch.serialization.set_crc32_options(crc)


def _write_state(path: Path, state: dict[str, Any]) -> str:
    """Write the state file atomically; its SHA-256."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        f = _DirectFile(tmp)
        try:
            _save_tensors(state, f)
        finally:
            f.close()
        os.replace(tmp, path)
        return f.sha256.hexdigest()
    except (OSError, RuntimeError) as err:  # torch reports a failed write as a RuntimeError
        tmp.unlink(missing_ok=True)
        free = shutil.disk_usage(path.parent).free
        raise CheckpointError(
            f"{path}: the checkpoint could not be written ({free / 2**20:.0f} MiB free on its "
            f"disk: {str(err).splitlines()[0][:200]}); the checkpoints before it are intact: "
            "free some space and run the same command again to resume"
        ) from err


def _sha256(path: Path) -> str:
    with path.open("rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def _fault(point: str) -> None:
    spec = os.environ.get(FAULT_ENV, "")
    name, _, nth = spec.partition(":")
    if name == point and _saves == int(nth or 1):
        os.kill(os.getpid(), signal.SIGKILL)


def _read_json(path: Path) -> dict[str, Any] | None:
    try:
        value = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return value if isinstance(value, dict) else None


STATE_GLOB = "state-*.pt"  # the state files save_checkpoint writes


def save_checkpoint(folder: Path, state: dict[str, Any], meta: dict[str, Any]) -> None:
    """Write ``state`` (tensors / numpy arrays, nested dicts) and ``meta`` (JSON) to ``folder``."""
    global _saves
    _saves += 1
    folder.mkdir(parents=True, exist_ok=True)
    old = _read_json(folder / MANIFEST)
    old = old if old is not None and old.get("format") == FORMAT else None
    seq = old["seq"] + 1 if old else 1
    name = f"state-{seq:06d}.pt"
    digest = _write_state(folder / name, state)
    manifest = {"format": FORMAT, "seq": seq, "state_file": name, "sha256": digest, "meta": meta}
    _fault("kill-between-writes")
    if old:
        _atomic_write(folder / PREVIOUS, lambda p: p.write_text(json.dumps(old, indent=1)))
    _atomic_write(folder / MANIFEST, lambda p: p.write_text(json.dumps(manifest, indent=1)))
    keep = {name, old["state_file"] if old else None}
    for f in folder.glob(STATE_GLOB):
        if f.name not in keep:
            f.unlink(missing_ok=True)
    (folder / LEGACY_STATE).unlink(missing_ok=True)


def drop_previous(folder: Path) -> None:
    """Remove the fallback of the newest checkpoint (for the last one of a finished stage)."""
    manifest = _read_json(folder / MANIFEST)
    if manifest is None or manifest.get("format") != FORMAT:
        return
    (folder / PREVIOUS).unlink(missing_ok=True)
    for f in folder.glob(STATE_GLOB):
        if f.name != manifest["state_file"]:
            f.unlink(missing_ok=True)


def delete_states(folder: Path) -> int:
    """Delete every state file of the checkpoint in ``folder`` (its manifest stays, so a load
    then fails as a missing file); returns the bytes freed."""
    freed = 0
    for f in folder.glob(STATE_GLOB):
        freed += f.stat().st_size
        f.unlink()
    return freed


def checkpoint_bytes(folder: Path) -> int:
    """Size of the latest checkpoint's state file in ``folder`` (0 if none)."""
    manifest = _read_json(folder / MANIFEST)
    if manifest is None or "state_file" not in manifest:
        return 0
    f = folder / manifest["state_file"]
    return f.stat().st_size if f.is_file() else 0


def _load_one(folder: Path, manifest_name: str) -> tuple[dict[str, Any], dict[str, Any]] | str:
    """The checkpoint a manifest names, or why it cannot be used."""
    m = _read_json(folder / manifest_name)
    if m is None:
        return f"{manifest_name} is unreadable"
    if "format" not in m:  # a checkpoint of an earlier version: meta only, no hash
        path, meta = folder / LEGACY_STATE, m
    else:
        path, meta = folder / str(m.get("state_file")), m.get("meta")
        if not path.is_file():
            return f"{path.name} is missing"
        if _sha256(path) != m.get("sha256"):
            return f"{path.name} does not match its SHA-256 (torn or corrupt)"
    try:
        state = _from_rows(torch.load(path, weights_only=True, map_location="cpu"))
    except Exception as err:  # torch raises several types on a damaged file
        return f"{path.name} cannot be read ({type(err).__name__})"
    return state, meta


def load_checkpoint(folder: Path) -> tuple[dict[str, Any], dict[str, Any]] | None:
    """(state, meta) of the newest good checkpoint in ``folder``, or None if there is none."""
    tried = []
    for name in (MANIFEST, PREVIOUS):
        if not (folder / name).exists():
            continue
        found = _load_one(folder, name)
        if not isinstance(found, str):
            if tried:
                log.warning("%s: %s; resuming from the previous checkpoint", folder, tried[0])
            return found
        tried.append(found)
    if tried:
        raise CheckpointCorrupt(
            f"{folder}: no usable checkpoint ({'; '.join(tried)}); use --fresh to start over"
        )
    return None


def config_identity(data: dict[str, Any], drop: tuple[str, ...] = ()) -> dict[str, Any]:
    """A run config (as JSON data) as a checkpoint records it: fields it lacks (added to the
    code after it was written) take their defaults, fields that moved their new names, and
    the dotted fields in ``drop`` (those a resumed run may change) are left out."""
    with contextlib.suppress(ValueError):  # not a valid config of this version: kept as it is
        data = RunConfig.model_validate(data).model_dump(mode="json")
    data = copy.deepcopy(data)
    for path in drop:
        *parents, last = path.split(".")
        node = data
        for p in parents:
            node = node.get(p, {}) if isinstance(node, dict) else {}
        if isinstance(node, dict):
            node.pop(last, None)
    return data


def run_identity(config: Any, scenario: Any, drop: tuple[str, ...]) -> dict[str, Any]:
    """What a stage's checkpoint must share with the run resuming it: the config (less the
    dotted fields in ``drop``, which a resume may change) and the scenario."""
    return {
        "config": config_identity(config.model_dump(mode="json"), drop),
        "scenario": scenario.model_dump(mode="json"),
    }


def load_checked(
    folder: Path, identity: dict[str, Any], drop: tuple[str, ...]
) -> tuple[dict[str, Any], dict[str, Any]] | None:
    """``load_checkpoint``, refused (``CheckpointMismatch``) if the checkpoint's identity is
    not ``identity`` (``run_identity`` of the resuming run)."""
    found = load_checkpoint(folder)
    if found is not None:
        normalise = {"config": lambda c: config_identity(c, drop)}
        check_identity(folder, found[1], identity, normalise)
    return found


def numpy_of(state: dict[str, Any], prefix: str) -> dict[str, np.ndarray]:
    """The entries of ``state`` whose key starts with ``prefix``, as numpy arrays."""
    return {k: v.numpy() for k, v in state.items() if k.startswith(prefix)}


def check_identity(
    folder: Path,
    meta: dict[str, Any],
    new: dict[str, Any],
    normalise: dict[str, Callable[[Any], Any]] | None = None,
) -> None:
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


MAX_SHOWN_DIFFERENCES = 5  # a mismatch names at most this many fields, then counts the rest


def _differences(old: Any, new: Any, path: str = "") -> list[str]:
    """Dotted paths where two JSON-like values differ, with both values (lists item by item,
    long values shortened, at most ``MAX_SHOWN_DIFFERENCES`` of them and a count)."""
    found = list(_walk_differences(old, new, path))
    if len(found) > MAX_SHOWN_DIFFERENCES:
        more = len(found) - MAX_SHOWN_DIFFERENCES
        found = [*found[:MAX_SHOWN_DIFFERENCES], f"{more} more"]
    return found


def _walk_differences(old: Any, new: Any, path: str):
    if isinstance(old, dict) and isinstance(new, dict):
        for k in sorted(set(old) | set(new)):
            yield from _walk_differences(old.get(k), new.get(k), f"{path}.{k}" if path else k)
    elif isinstance(old, list) and isinstance(new, list) and len(old) != len(new):
        yield f"{path}: {len(old)} items → {len(new)}"
    elif isinstance(old, list) and isinstance(new, list):
        for i, (a, b) in enumerate(zip(old, new, strict=True)):
            yield from _walk_differences(a, b, f"{path}[{i}]")
    elif old != new:
        yield f"{path}: {_short(old)} → {_short(new)}"


def _short(value: Any, most: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= most else text[: most - 1] + "…"
