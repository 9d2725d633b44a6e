"""The graph's own values: a Bellman backup over the RRG's transitions (beyond the paper).

``V(v) = max over out-edges e of r_e + (1 − terminal_e)·γ_e·V(dst_e)``, iterated from a start
value to a fixed point (the step discount makes it a contraction, Theorem 2). Its values are
those of the best paths inside the graph; the common stage can use them as critic targets of
the graph transitions, and ``bench/learning.py`` compares them with the critic's.
"""

from __future__ import annotations

import numpy as np

from common.types import Outcome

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


def shortcut_actions(
    dynamics,
    verts: np.ndarray,
    v: np.ndarray,
    best: np.ndarray,
    dst: np.ndarray,
    hops: int = 16,
    tol: float = 1e-3,
) -> np.ndarray:
    """Per vertex, the longest straight step along its greedy graph path that loses nothing.

    From ``u`` the greedy path visits ``w_1 = dst[best[u]], w_2, …``; the step ``u → w_h`` is
    taken for the largest ``h ≤ hops`` with ``‖w_h − u‖ ≤ Δs_max``, a step that stays in free
    space (or enters the goal) and ``r + (1 − terminal)·γ·V(w_h) ≥ V(u) − tol·|V(u)|``.
    In the SCMDP a straight cut of a path keeps (or, being shorter, raises) its return, so this
    is the graph's own best action for a variable-step agent. Returns actions (n, d+1), NaN
    where a vertex has no out-edge.
    """
    n, dim = verts.shape
    cfg = dynamics.config
    succ = np.where(best >= 0, dst[np.maximum(best, 0)], -1)
    has = succ >= 0
    chain = np.full((n, hops), -1, np.int64)
    cur = succ.copy()
    for h in range(hops):
        chain[:, h] = cur
        cur = np.where(cur >= 0, succ[np.maximum(cur, 0)], -1)
    u_idx, h_idx = np.nonzero(chain >= 0)
    w = chain[u_idx, h_idx]
    vec = verts[w] - verts[u_idx]
    dist = np.linalg.norm(vec, axis=1)
    ok = (dist > 0) & (dist <= cfg.step_max)
    u_idx, h_idx, w, vec, dist = u_idx[ok], h_idx[ok], w[ok], vec[ok], dist[ok]
    dirs = vec / dist[:, None]
    lengths = np.clip(dist, cfg.step_min, cfg.step_max)
    res = dynamics.move(verts[u_idx], dirs, lengths)
    q = res.reward + np.where(res.terminal, 0.0, res.discount * v[w])
    free = (res.outcome == Outcome.MOVED) | (res.outcome == Outcome.GOAL)
    good = free & (q >= v[u_idx] - tol * np.abs(v[u_idx]))
    first_hop = h_idx == 0  # the greedy edge itself is always acceptable
    good |= first_hop
    score = np.where(good, h_idx, -1)
    order = np.lexsort((-score, u_idx))
    top = order[np.r_[True, u_idx[order][1:] != u_idx[order][:-1]]]
    top = top[score[top] >= 0]
    actions = np.full((n, dim + 1), np.nan, np.float32)
    actions[u_idx[top]] = dynamics.encode(dirs[top], lengths[top])
    actions[~has] = np.nan
    return actions
