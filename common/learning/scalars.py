"""TensorBoard scalars of a stage's metrics (the optional ``tensorboard`` extra), beside its
JSONL log: every number of a step's metrics as ``<stage>/<name>`` at the step's count."""

from __future__ import annotations

import numbers
from pathlib import Path
from typing import Any


class Scalars:
    """A TensorBoard writer for one stage's metrics (``stage``: the tag prefix; ``key``: the
    metric that counts the steps). A resume's redone steps replace the old ones."""

    def __init__(self, folder: Path, stage: str, key: str, resumed_at: int = 0) -> None:
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:
            raise RuntimeError(
                "tensorboard = true needs the TensorBoard package: pip install"
                " 'rvsdrl[tensorboard]' (or pip install tensorboard)"
            ) from None
        self.stage, self.key = stage, key
        self.writer = SummaryWriter(str(folder), purge_step=resumed_at + 1 if resumed_at else None)

    def write(self, metrics: dict[str, Any]) -> None:
        step = int(metrics[self.key])
        for name, value in metrics.items():
            if name != self.key and isinstance(value, numbers.Real) and not isinstance(value, bool):
                self.writer.add_scalar(f"{self.stage}/{name}", float(value), step)

    def flush(self) -> None:
        self.writer.flush()

    def close(self) -> None:
        self.writer.close()
