"""Balls on a grid of cells: each ball's squared distances over only the cells near it.

The route budget (``common.sim.routes``) and the suite's reach check
(``common.sim.map_families.GoalReach``) both ask which cell centres lie near which balls; a
map of thousands of balls (the 3-D walls) is then a few thousand small boxes instead of as many
passes over every cell.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np


def ball_boxes(
    low: np.ndarray, h: float, shape: tuple[int, ...], centres: np.ndarray, radii
) -> Iterator[tuple[tuple[slice, ...], np.ndarray, float]]:
    """For each ball ``(c, r)``: the slice of the grid's cells within ``r`` of ``c`` on every
    axis (a cell ``i`` has its centre at ``low + h·(i + 0.5)``), the squared distances of those
    cells' centres to ``c``, and ``r``. Balls wholly outside the grid are skipped."""
    top = np.array(shape)
    for c, r in zip(centres, radii, strict=True):
        lo = np.clip(np.floor((c - r - low) / h).astype(int), 0, top)
        hi = np.clip(np.ceil((c + r - low) / h).astype(int) + 1, 0, top)
        if np.any(hi <= lo):
            continue
        axes = [low[i] + h * (np.arange(lo[i], hi[i]) + 0.5) for i in range(len(c))]
        sq = sum(np.square(a - c[i]).reshape([-1 if j == i else 1 for j in range(len(c))])
                 for i, a in enumerate(axes))  # fmt: skip
        yield tuple(slice(a, b) for a, b in zip(lo, hi, strict=True)), sq, float(r)
