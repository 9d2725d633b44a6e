"""Numba kernels of rank-based replay (``common.learning.replay``): sorting priorities,
merging stale ranks back, stratified sampling of ranks with importance weights."""

from __future__ import annotations

import numpy as np
from numba import njit, prange

INDEX = np.int32  # buffer indices (< 2^31 transitions per agent)


@njit(cache=True)
def argsort_desc(values):
    """Stable argsort of non-negative float32 values, largest first (LSD radix on their bits:
    for x ≥ 0, inf included, the IEEE bit patterns order as the numbers do); O(n)."""
    n = values.shape[0]
    key = np.empty(n, np.uint32)
    bits = values.view(np.uint32)
    for j in range(n):
        key[j] = np.uint32(0xFFFFFFFF) - bits[j]
    idx = np.arange(n)
    tmp = np.empty(n, np.int64)
    count = np.empty(257, np.int64)
    for shift in range(0, 32, 8):
        count[:] = 0
        for j in range(n):
            count[((key[idx[j]] >> shift) & 255) + 1] += 1
        for b in range(256):
            count[b + 1] += count[b]
        for j in range(n):
            i = idx[j]
            d = (key[i] >> shift) & 255
            tmp[count[d]] = i
            count[d] += 1
        idx, tmp = tmp, idx
    return idx


@njit(cache=True)
def rerank_ranks(order, n_sorted, prio, stale, fresh, n_fresh, size):
    """Merge stale and new transitions into the sorted order (descending priority)."""
    keep = np.empty(n_sorted, order.dtype)
    keep_p = np.empty(n_sorted, prio.dtype)  # their priorities, contiguous for the merge
    moved = np.empty(size, order.dtype)
    nk = nm = 0
    for j in range(n_fresh - 1, -1, -1):  # most recent first among equal (top) priorities
        moved[nm] = fresh[j]
        nm += 1
    for j in range(n_sorted):
        o = order[j]
        if stale[o]:
            moved[nm] = o
            nm += 1
        else:
            keep[nk] = o
            keep_p[nk] = prio[o]
            nk += 1
    moved_p = np.empty(nm, prio.dtype)
    for j in range(nm):
        moved_p[j] = prio[moved[j]]
    perm = argsort_desc(moved_p)
    a = b = out = 0
    while a < nk or b < nm:
        if b >= nm or (a < nk and keep_p[a] >= moved_p[perm[b]]):
            order[out] = keep[a]
            a += 1
        else:
            order[out] = moved[perm[b]]
            b += 1
        out += 1
    for j in range(nm):
        stale[moved[j]] = False
    return out


@njit(cache=True, parallel=True)
def rerank_agents(agents, order, n_sorted, prio, stale, fresh, n_fresh, size):
    """``rerank_ranks`` of several agents, in parallel; resets their fresh and stale counts."""
    for q in prange(len(agents)):
        a = agents[q]
        n_sorted[a] = rerank_ranks(
            order[a], n_sorted[a], prio[a], stale[a], fresh[a], n_fresh[a], size[a]
        )
        n_fresh[a] = 0


GUIDE_CELLS = 1 << 16


@njit(cache=True, parallel=True)
def sample_ranks(
    cum, log_rank, guide, agents, size, n_fresh, fresh, order, own, n_common, u, alpha, beta
):
    """Stratified eq. 10 sampling for the agents ``agents`` (row q of ``u`` and of the result
    is agent ``agents[q]``): (local indices, store rows, IS weights), each (len(agents), B).

    The rank of a draw t ∈ (0, C[n]] is the r with C[r] < t ≤ C[r+1]; ``guide`` (the first
    index of each of GUIDE_CELLS equal-mass cells of the whole table) narrows the binary search
    to a few entries, whatever the buffer size. P(rank r) ∝ r^-α, so the IS weight
    (N·P)^-β / max (N·P)^-β is (r/N)^(αβ). Agents run in parallel. The ranks of an agent's
    batch are all found before its ``order`` is read: those reads (random, mostly cache misses
    in a large buffer) are then independent of each other and overlap in the memory system.
    """
    k_agents, batch = u.shape
    local = np.empty((k_agents, batch), np.int64)
    rows = np.empty((k_agents, batch), np.int64)
    weight = np.empty((k_agents, batch), np.float32)
    cells = guide.shape[0] - 1
    scale = cells / cum[cum.shape[0] - 1]
    ab = alpha * beta
    for q in prange(k_agents):
        k = agents[q]
        n = size[k]
        total = cum[n]
        f = n_fresh[k]
        log_n = log_rank[n - 1]
        ranks = np.empty(batch, np.int64)
        for j in range(batch):
            t = u[q, j] * total
            c = min(int(t * scale), cells - 1)
            lo, hi = guide[c], min(guide[c + 1] + 1, n + 1)  # first i ≥ lo with C[i] ≥ t
            while lo < hi:
                mid = (lo + hi) // 2
                if cum[mid] < t:
                    lo = mid + 1
                else:
                    hi = mid
            r = min(max(lo - 1, 0), n - 1)
            ranks[j] = r
            weight[q, j] = np.exp(ab * (log_rank[r] - log_n))  # ((r + 1)/n)^(αβ)
        ok = order[k]
        fk = fresh[k]
        for j in range(batch):
            r = ranks[j]
            local[q, j] = fk[f - 1 - r] if r < f else ok[r - f]
        for j in range(batch):
            i = local[q, j]
            rows[q, j] = i if i < n_common else own[k, i - n_common]
    return local, rows, weight


@njit(cache=True)
def mark_stale(prio, stale, n_stale, index, td):
    """Write |δ| of sampled transitions and count newly stale ranks (duplicates once); an
    index < 0 is skipped (an agent that was not updated)."""
    for k in range(index.shape[0]):
        for j in range(index.shape[1]):
            i = index[k, j]
            if i < 0:
                continue
            if not stale[k, i]:
                stale[k, i] = True
                n_stale[k] += 1
            prio[k, i] = abs(td[k, j])
