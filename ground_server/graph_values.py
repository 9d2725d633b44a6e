"""The graph's own values: a Bellman backup over the RRG's transitions (beyond the paper).

``V(v) = max over out-edges e of r_e + (1 − terminal_e)·γ_e·V(dst_e)``, iterated from a start
value to a fixed point (the step discount makes it a contraction, Theorem 2). Its values are
those of the best paths inside the graph; the common stage can use them as critic targets of
the graph transitions, and ``bench/learning.py`` compares them with the critic's.
"""

from __future__ import annotations

import numpy as np

UNREACHED = -1e9


def graph_backup(
    src: np.ndarray,
    dst: np.ndarray,
    reward: np.ndarray,
    discount: np.ndarray,
    terminal: np.ndarray,
    n_vertices: int,
    values: np.ndarray | None = None,
    sweeps: int = 1000,
    tol: float = 1e-6,
) -> np.ndarray:
    """Vertex values (n_vertices,) by value iteration over the directed edge transitions."""
    order = np.argsort(src, kind="stable")
    src, dst = src[order], dst[order]
    reward, discount, terminal = reward[order], discount[order], terminal[order]
    heads = np.flatnonzero(np.r_[True, src[1:] != src[:-1]]) if len(src) else np.zeros(0, int)
    v = np.full(n_vertices, UNREACHED)
    if values is not None:
        v[: len(values)] = values[:n_vertices]
    bootstrap = np.where(terminal, 0.0, discount)
    for _ in range(sweeps):
        q = reward + bootstrap * v[dst]
        new = np.full(n_vertices, UNREACHED)
        if len(heads):
            new[src[heads]] = np.maximum.reduceat(q, heads)
        done = np.abs(new - v).max(initial=0.0) <= tol
        v = new
        if done:
            break
    return v


def edge_targets(v: np.ndarray, dst, reward, discount, terminal) -> np.ndarray:
    """Critic targets r + (1 − terminal)·γ·V(dst) of edge transitions (NaN where V unknown)."""
    y = reward + np.where(terminal, 0.0, discount * v[dst])
    return np.where(terminal | (v[dst] > UNREACHED / 2), y, np.nan).astype(np.float32)


def greedy_edges(
    v: np.ndarray, src, dst, reward, discount, terminal, n_vertices: int
) -> np.ndarray:
    """Index of each vertex's best out-edge under ``v`` (argmax of r + γ·V(dst)); −1 if none."""
    q = reward + np.where(terminal, 0.0, discount * v[dst])
    order = np.lexsort((-q, src))  # by vertex, best edge first
    first = np.r_[True, src[order][1:] != src[order][:-1]]
    best = np.full(n_vertices, -1, np.int64)
    best[src[order][first]] = order[first]
    return best
