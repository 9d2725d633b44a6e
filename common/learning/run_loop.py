"""The one resumable loop both training stages run in: resume, log, checkpoint, stop.

A stage counts its steps (``progress``: RRG iterations or episodes) and saves / restores itself
in a folder; ``step()`` takes one step of it and returns its metrics (``key`` = the new count). The loop
restores it unless ``fresh``, trims the metrics log to the checkpoint (the steps after it are
redone), appends one JSON line a step, checkpoints every ``every`` steps, at the end (also an
early one, when ``done()`` says so) and when ``should_stop()`` says so.
"""

from __future__ import annotations

import contextlib
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

from common.checkpoint import drop_previous
from common.learning.scalars import Scalars


class Resumable(Protocol):
    @property
    def progress(self) -> int: ...

    def save(self, folder: Path) -> None: ...

    def restore(self, folder: Path) -> bool: ...


def trim_log(path: Path, key: str, upto: int) -> None:
    """Keep the lines of a JSON-lines log whose ``key`` is at most ``upto``."""
    if path.exists():
        lines = [ln for ln in path.read_text().splitlines() if ln.strip()]
        path.write_text("".join(ln + "\n" for ln in lines if json.loads(ln).get(key, 0) <= upto))


def run_resumable(
    stage: Resumable,
    step: Callable[[], dict[str, Any]],
    folder: Path,
    log: Path,
    key: str,
    total: int,
    every: int,
    fresh: bool = False,
    on_step: Callable[[dict[str, Any]], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
    done: Callable[[], bool] | None = None,
    on_start: Callable[[], None] | None = None,
    tensorboard: Path | None = None,
) -> None:
    """Step ``stage`` until its ``progress`` reaches ``total``, ``done()`` says it has ended
    early (a stop rule of the stage's own), or a stop, resumably. ``on_start`` runs once the
    stage is restored, before its first step. Every step's metrics go to ``log`` (JSONL) and,
    with ``tensorboard`` (a folder), its numbers to TensorBoard scalars ``<log stem>/<name>``."""
    folder.mkdir(parents=True, exist_ok=True)
    if not fresh:
        stage.restore(folder)
    if on_start is not None:
        on_start()
    if fresh and log.exists():
        log.unlink()
    trim_log(log, key, stage.progress)
    board = None if tensorboard is None else Scalars(tensorboard, log.stem, key, stage.progress)
    t0 = time.perf_counter()
    with log.open("a") as f, contextlib.closing(board or _Nothing()):
        while stage.progress < total and not (done is not None and done()):
            m = step()
            m["wall_s"] = round(time.perf_counter() - t0, 4)
            f.write(json.dumps(m) + "\n")
            if board is not None:
                board.write(m)
            if on_step:
                on_step(m)
            stopping = should_stop is not None and should_stop()
            ended = stage.progress == total or (done is not None and done())
            if stage.progress % every == 0 or ended or stopping:
                f.flush()
                if board is not None:
                    board.flush()
                stage.save(folder)
            if ended:
                drop_previous(folder)
            if stopping:
                return


class _Nothing:
    def close(self) -> None:
        pass
