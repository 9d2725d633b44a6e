"""Replay for K agents: one shared read-only common part plus each agent's own transitions.

Rank-based prioritized experience replay (Schaul et al. 2016, arXiv:1511.05952; eq. 10 of the
paper): ``P(t) = D_t^α / Σ_k D_k^α`` with ``D_t = 1/rank(t)`` by ``|δ|`` (rank 1 = largest),
new transitions at the top, importance-sampling weights ``w = (N·P(t))^-β / max w`` with ``β``
annealed linearly to 1. Uniform replay is the same class with ``prioritized=False``.

Cost (N = one agent's buffer size, B = batch size):
* sampling is stratified over B equal-mass segments of the rank distribution (Schaul §3.3):
  a binary search in the cumulative table of ``i^-α`` per sample, O(B log N), for all agents
  in one vectorised call;
* a priority update writes B values, O(B); the updated transitions keep their previous rank
  (they are "stale") until the next re-rank;
* a re-rank of one agent merges its stale and new transitions (sorted, O(U log U)) into the
  still-sorted rest (O(N)). It runs when the stale and new transitions reach ``rerank_fraction``
  of the buffer, i.e. after ≥ rerank_fraction·N/B updates: amortised O(B·log N / fraction) per
  batch, sub-linear in N, and at most that fraction of ranks is ever out of date (Schaul et al.
  themselves rank with an approximately sorted heap).

Agent ``k``'s buffer index ``i`` is the common transition ``i`` for ``i < n_common`` and its own
``i − n_common``-th transition after that. ``B_j ← B`` of Algorithm 1 thus costs no copy.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from common.config import ReplayConfig
from common.learning.rank_kernels import (
    GUIDE_CELLS,
    INDEX,
    mark_stale,
    rerank_agents,
    rerank_ranks,
    sample_ranks,
)
from common.learning.transition_store import TransitionStore
from common.types import Batch, Transitions  # buffer indices (< 2^31 transitions per agent)


def _index(sampled: Batch | np.ndarray) -> np.ndarray:
    return sampled.index if isinstance(sampled, Batch) else sampled


def _agents(sampled: Batch | np.ndarray, k: int) -> np.ndarray:
    """The agent of each row of a batch (or of indices: all K in order)."""
    agents = sampled.agents if isinstance(sampled, Batch) else None
    return np.arange(k) if agents is None else agents


def _full_index(sampled: Batch | np.ndarray, k: int) -> np.ndarray:
    """The indices of a batch as (K, B), −1 in the rows of agents it does not hold."""
    index = _index(sampled)
    if not isinstance(sampled, Batch) or sampled.agents is None:
        return index
    full = np.full((k, index.shape[1]), -1, index.dtype)
    full[sampled.agents] = index
    return full


class SwarmReplay:
    """Replay of K agents over a shared common store; each agent has its own priorities."""

    @classmethod
    def from_config(
        cls, config: ReplayConfig, obs_dim: int, n_agents: int = 1,
        common: TransitionStore | None = None,
    ) -> SwarmReplay:  # fmt: skip
        """The replay that ``config`` (``RunConfig.replay``) describes, for actions of
        ``obs_dim + 1`` (step length and direction)."""
        return cls(
            obs_dim, obs_dim + 1, n_agents, common, prioritized=config.prioritized,
            alpha=config.alpha, beta0=config.beta0, beta_steps=config.beta_steps,
            rerank_fraction=config.rerank_fraction,
        )  # fmt: skip

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        n_agents: int = 1,
        common: TransitionStore | None = None,
        prioritized: bool = True,
        alpha: float = 0.7,
        beta0: float = 0.5,
        beta_steps: int = 100_000,
        rerank_fraction: float = 0.1,
    ) -> None:
        self.k = n_agents
        self.store = common if common is not None else TransitionStore(obs_dim, act_dim)
        self.n_common = self.store.size
        self.prioritized, self.alpha = prioritized, alpha
        self.beta0, self.beta_steps, self.rerank_fraction = beta0, beta_steps, rerank_fraction
        self.samples_drawn = 0
        # per agent and local index: prio 4 + order 4 + stale 1 bytes (a 100-UAV swarm over
        # 1.9 M common transitions holds 1.7 GB of them), + fresh 4 + own 4 per own transition;
        # room for 1024 own transitions before growing
        n, cap = self.n_common, self.n_common + 1024
        self.size = np.full(n_agents, n, np.int64)
        self.own = np.zeros((n_agents, cap - n), INDEX)  # local → store row
        self.prio = np.full((n_agents, cap), np.inf, np.float32)  # |δ|, inf = never replayed
        self.order = np.zeros((n_agents, cap), INDEX)
        self.fresh = np.zeros((n_agents, cap - n), INDEX)  # new own transitions (local ≥ n)
        self.n_fresh = np.zeros(n_agents, np.int64)
        self.stale = np.zeros((n_agents, cap), bool)
        # the common transitions start at the top for every agent, in store order: ranked, and
        # all stale so that the first update re-ranks them (no per-agent "new" list over them)
        self.order[:, :n] = np.arange(n, dtype=INDEX)
        self.n_sorted = np.full(n_agents, n, np.int64)
        self.stale[:, :n] = True
        self.n_stale = np.full(n_agents, n, np.int64)
        self._cum = np.zeros(1)
        self._log_rank = np.zeros(1)
        self._guide = np.zeros(2, np.int64)
        self._grow_cum(cap)

    # ----------------------------------------------------------------- growth
    def _grow_cum(self, n: int) -> None:
        """Cumulative table C[i] = Σ_{j ≤ i} j^-α (C[0] = 0), the rank distribution's CDF."""
        if len(self._cum) <= n:
            ranks = np.arange(1, 2 * n + 2, dtype=np.float64)
            self._cum = np.concatenate([[0.0], np.cumsum(ranks**-self.alpha)])
            self._log_rank = np.log(ranks)  # log(r + 1) at index r: IS weights without pow
            marks = np.linspace(0.0, self._cum[-1], GUIDE_CELLS + 1)
            self._guide = np.searchsorted(self._cum, marks, side="left").astype(np.int64)

    def _grow_agents(self, need: int) -> None:
        cap = self.prio.shape[1]
        if need <= cap:
            return
        new_cap = max(cap + cap // 4, need)  # the common part may be most of it: grow by 1/4

        def widen(a: np.ndarray, fill) -> np.ndarray:
            out = np.full((self.k, new_cap), fill, a.dtype)
            out[:, :cap] = a
            return out

        self.prio = widen(self.prio, np.inf)
        self.order, self.stale = widen(self.order, 0), widen(self.stale, False)
        fresh = np.zeros((self.k, new_cap - self.n_common), INDEX)
        fresh[:, : self.fresh.shape[1]] = self.fresh
        self.fresh = fresh
        self._grow_cum(new_cap)

    # ------------------------------------------------------------------- add
    def add(self, agent: np.ndarray, t: Transitions) -> None:
        """Append transitions; ``agent[i]`` (N,) is the agent whose own buffer gets row i."""
        agent = np.asarray(agent, np.int64)
        idx = self.store.append(t)
        counts = np.bincount(agent, minlength=self.k)
        self._grow_agents(int((self.size + counts).max()))
        own_need = int((self.size + counts).max()) - self.n_common
        if own_need > self.own.shape[1]:
            own = np.zeros((self.k, max(2 * self.own.shape[1], own_need)), INDEX)
            own[:, : self.own.shape[1]] = self.own
            self.own = own
        # position of each row among its agent's new rows, in order
        order = np.argsort(agent, kind="stable")
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        rank_in_agent = np.empty(len(agent), np.int64)
        rank_in_agent[order] = np.arange(len(agent)) - np.repeat(starts, counts)
        local = self.size[agent] + rank_in_agent
        self.own[agent, local - self.n_common] = idx
        self.prio[agent, local] = np.inf
        f = self.n_fresh[agent] + rank_in_agent
        self.fresh[agent, f] = local
        self.n_fresh += counts
        self.size += counts

    # ---------------------------------------------------------------- sample
    @property
    def beta(self) -> float:
        """β of the next batch (annealed linearly from β0 to 1 over ``beta_steps`` batches)."""
        return self.beta_at(self.samples_drawn)

    def beta_at(self, batches: int) -> float:
        return self.beta0 + (1.0 - self.beta0) * min(1.0, batches / self.beta_steps)

    def probabilities(self, agent: int = 0) -> np.ndarray:
        """P(t) of eq. 10 for each local index of ``agent`` (uniform when not prioritized)."""
        n = int(self.size[agent])
        p = np.zeros(n)
        if not self.prioritized:
            p[:] = 1.0 / n
            return p
        ranked = self.ranked(agent)
        p[ranked] = np.arange(1, n + 1, dtype=np.float64) ** -self.alpha / self._cum[n]
        return p

    def ranked(self, agent: int = 0) -> np.ndarray:
        """Local indices of ``agent`` in rank order (rank 1 first), as sampling sees them."""
        f = int(self.n_fresh[agent])
        return np.concatenate(
            [self.fresh[agent, :f][::-1], self.order[agent, : self.n_sorted[agent]]]
        )

    def draw(
        self, batch_size: int, rng: np.random.Generator, agents: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Which transitions a batch takes, per agent: (local indices, store rows, IS weights),
        each (K, B), or (len(agents), B) for the agents ``agents`` only; stratified over ranks
        by eq. 10, or uniform."""
        k, n = self.k, self.size
        if (n == 0).any():
            raise ValueError("cannot sample: an agent's replay buffer is empty")
        self.samples_drawn += 1
        ids = np.arange(k) if agents is None else np.asarray(agents, np.int64)
        if self.prioritized:
            u = (np.arange(batch_size) + rng.random((len(ids), batch_size))) / batch_size
            return sample_ranks(
                self._cum, self._log_rank, self._guide, ids, n, self.n_fresh, self.fresh, self.order,
                self.own, self.n_common, u, float(self.alpha),
                float(self.beta_at(self.samples_drawn - 1)),
            )  # fmt: skip
        local = (rng.random((len(ids), batch_size)) * n[ids, None]).astype(np.int64)
        own = np.clip(local - self.n_common, 0, None)
        rows = np.where(local < self.n_common, local, self.own[ids[:, None], own])
        return local, rows, np.ones((len(ids), batch_size), np.float32)

    def sample(
        self, batch_size: int, rng: np.random.Generator, agents: np.ndarray | None = None
    ) -> Batch:
        """B transitions per agent (of ``agents`` only, if given): ``draw`` and the gathered
        rows."""
        local, rows, weight = self.draw(batch_size, rng, agents)
        return Batch(self.store.gather(rows), weight, local, agents=agents)

    def common_rows(self, sampled: Batch | np.ndarray) -> np.ndarray:
        """Store row of each sampled index (a batch's, or indices) that is a common transition,
        else −1."""
        index = _index(sampled)
        return np.where(index < self.n_common, index, -1)

    def own_rows(self, sampled: Batch | np.ndarray) -> np.ndarray:
        """Position among the rows added after the common ones (``add`` order), else −1."""
        index = _index(sampled)
        rows = _agents(sampled, self.k)[:, None]
        own = np.clip(index - self.n_common, 0, None)
        return np.where(index < self.n_common, -1, self.own[rows, own] - self.n_common)

    def update_priorities(
        self, sampled: Batch | np.ndarray, td_error: np.ndarray, active: np.ndarray | None = None
    ) -> None:
        """Set |δ| of the sampled transitions (K, B) (of a batch, or at indices); re-rank the
        agents whose ranks grew stale. ``active`` (K bools): only those agents' priorities."""
        if not self.prioritized:
            return
        index = _full_index(sampled, self.k)
        if active is not None and not np.all(active):
            index = np.where(np.asarray(active, bool)[:, None], index, -1)
        mark_stale(self.prio, self.stale, self.n_stale, np.ascontiguousarray(index, np.int64),
                    np.ascontiguousarray(td_error, np.float64))  # fmt: skip
        due = self.n_stale + self.n_fresh >= np.maximum(self.rerank_fraction * self.size, 1)
        if due.any():
            agents = np.flatnonzero(due)
            rerank_agents(agents, self.order, self.n_sorted, self.prio, self.stale, self.fresh,
                           self.n_fresh, self.size)  # fmt: skip
            self.n_stale[agents] = 0

    def rerank(self, agent: int) -> None:
        """Sort ``agent``'s ranks by current priorities (merge of stale/new into the rest)."""
        n = int(self.size[agent])
        self.n_sorted[agent] = rerank_ranks(
            self.order[agent], int(self.n_sorted[agent]), self.prio[agent], self.stale[agent],
            self.fresh[agent], int(self.n_fresh[agent]), n,
        )  # fmt: skip
        self.n_fresh[agent] = 0
        self.n_stale[agent] = 0

    def bytes_per_agent(self) -> float:
        """Bytes of the arrays each agent holds alone (priorities, ranks, own rows), on average;
        the common store they share is not counted."""
        per_agent = (self.prio, self.order, self.fresh, self.stale, self.own)
        return sum(a.nbytes for a in per_agent) / self.k

    # --------------------------------------------------------------- persist
    _STATE = ("size", "own", "prio", "order", "n_sorted", "fresh", "n_fresh", "stale", "n_stale")

    def state_dict(self, include_common: bool = True) -> dict[str, np.ndarray]:
        """Everything needed to continue bit-identically (arrays only).

        The per-agent arrays are views of the live ones, trimmed to the used columns (a
        checkpoint writes them at once: at the default budget a copy is 1.4 GB of fresh
        memory). With ``include_common=False`` the shared common transitions are left out (the
        loader already holds them): only the rows appended after them are saved.
        """
        n = int(self.size.max())
        width = {"own": n - self.n_common, "prio": n, "stale": n,
                 "order": int(self.n_sorted.max()), "fresh": int(self.n_fresh.max())}  # fmt: skip
        state = {
            f"replay.{k}": getattr(self, k)[:, : width[k]]
            if k in width
            else getattr(self, k).copy()
            for k in self._STATE
        }
        state["replay.meta"] = np.array([self.n_common, self.samples_drawn], np.int64)
        if include_common:
            state |= {f"store.{k}": v for k, v in self.store.state_dict().items()}
        else:
            own = self.store.state_dict(start=self.n_common)
            state |= {f"own_store.{k}": v for k, v in own.items()}
        return state

    def load_state_dict(self, state: dict[str, np.ndarray]) -> None:
        """Restore; an ``own_store`` state is appended to the common rows this replay holds."""
        if "store.obs" in state:
            self.store = TransitionStore.from_state_dict(
                {k.removeprefix("store."): v for k, v in state.items() if k.startswith("store.")}
            )
        elif "own_store.obs" in state:
            n_common = int(state["replay.meta"][0])
            if self.store.size < n_common:
                raise ValueError(
                    f"replay holds {self.store.size} common rows, the state needs {n_common}"
                )
            self.store.size = n_common
            own = {
                k.removeprefix("own_store."): v
                for k, v in state.items()
                if k.startswith("own_store.")
            }
            self.store.append(Transitions(*(own[k] for k in Transitions._fields)))
        for k in self._STATE:
            setattr(self, k, np.array(state[f"replay.{k}"]))
        self.k = len(self.size)
        self.n_common, self.samples_drawn = (int(v) for v in state["replay.meta"])
        # the saved arrays are trimmed to what is used (older checkpoints: full width)
        cap = max(int(self.size.max()) + 1024, self.prio.shape[1])

        def pad(a: np.ndarray, width: int, fill) -> np.ndarray:
            out = np.full((self.k, width), fill, a.dtype)
            out[:, : a.shape[1]] = a
            return out

        self.prio, self.stale = pad(self.prio, cap, np.inf), pad(self.stale, cap, False)
        self.order = pad(self.order, cap, 0)
        # older checkpoints also kept the common part's "new" list: never wider than saved
        self.fresh = pad(self.fresh, max(cap - self.n_common, self.fresh.shape[1]), 0)
        self.own = pad(self.own, cap - self.n_common, 0)
        self._grow_cum(cap)


class MixedReplay:
    """Two rank-based (or uniform) replays, common and own, mixed at a fixed share per batch.

    ``own_fraction`` of every batch comes from the agents' own transitions and the rest from
    the shared common part; within each part sampling follows eq. 10 and the IS weights are
    those of the part. A batch records its split (``Batch.split``: its first columns are the
    common part). The agents marked in ``common_only`` draw all of their batch from the common
    part: their last columns are a second common draw (``Batch.common_tail``). (The paper's
    reading is one buffer ``B_j = B ∪ own``: ``SwarmReplay``.)
    """

    def __init__(self, common: SwarmReplay, own: SwarmReplay, own_fraction: float) -> None:
        self.common, self.own, self.own_fraction = common, own, own_fraction
        self.common_only = np.zeros(len(common.size), bool)

    @property
    def size(self) -> np.ndarray:
        return self.common.size + self.own.size

    @property
    def store(self) -> TransitionStore:
        return self.common.store

    def add(self, agent: np.ndarray, t: Transitions) -> None:
        self.own.add(agent, t)

    def bytes_per_agent(self) -> float:
        return self.common.bytes_per_agent() + self.own.bytes_per_agent()

    def sample(
        self, batch_size: int, rng: np.random.Generator, agents: np.ndarray | None = None
    ) -> Batch:
        ids = slice(None) if agents is None else agents
        only = self.common_only[ids]
        has_own = self.own.size[ids].min() > 0 and not only.all()
        n_own = round(self.own_fraction * batch_size) if has_own else 0
        split = batch_size - n_own
        if n_own == 0:
            return self.common.sample(batch_size, rng, agents)._replace(split=split)
        parts = [self.common.sample(split, rng, agents)] if split else []
        tail = self.own.sample(n_own, rng, agents)
        if only.any():  # their tail: a common draw of its own (eq. 10 within the common part)
            more = self.common.sample(n_own, rng, agents)
            tail = tail._replace(**{f: _rows_where(only, getattr(more, f), getattr(tail, f))
                                    for f in ("data", "weight", "index")})  # fmt: skip
        parts.append(tail)
        data = Transitions(
            *(np.concatenate(x, 1) for x in zip(*(p.data for p in parts), strict=True))
        )
        weight = np.concatenate([p.weight for p in parts], 1)
        index = np.concatenate([p.index for p in parts], 1)
        return Batch(data, weight, index, split, agents, only.copy() if only.any() else None)

    def common_rows(self, batch: Batch) -> np.ndarray:
        """Store row of each sampled index that is a common transition, else −1."""
        s, index, common = batch.split, batch.index, _common_tail(batch)
        tail = np.where(common, self.common.common_rows(index[:, s:]), -1)
        return np.concatenate([self.common.common_rows(index[:, :s]), tail], axis=1)

    def own_rows(self, batch: Batch) -> np.ndarray:
        """Position of each sampled own transition in ``add`` order, else −1."""
        s, index, common = batch.split, batch.index, _common_tail(batch)
        own = self.own.own_rows(batch._replace(index=np.where(common, 0, index[:, s:])))
        return np.concatenate([np.full_like(index[:, :s], -1), np.where(common, -1, own)], axis=1)

    def update_priorities(
        self, batch: Batch, td_error: np.ndarray, active: np.ndarray | None = None
    ) -> None:
        k = len(self.size)
        s, index, common = batch.split, _full_index(batch, k), _common_tail(batch, k)
        self.common.update_priorities(index[:, :s], td_error[:, :s], active)
        if index.shape[1] > s:
            tail, td = index[:, s:], td_error[:, s:]
            if common.any():
                self.common.update_priorities(np.where(common, tail, -1), td, active)
            self.own.update_priorities(np.where(common, -1, tail), td, active)


def _common_tail(batch: Batch, k: int | None = None) -> np.ndarray:
    """(rows, 1) bools: the rows whose last columns are common (``Batch.common_tail``), of the
    batch's rows, or of all ``k`` agents."""
    rows = len(batch.index) if k is None else k
    if batch.common_tail is None:
        return np.zeros((rows, 1), bool)
    if k is None or batch.agents is None:
        return batch.common_tail[:, None]
    full = np.zeros(k, bool)
    full[batch.agents] = batch.common_tail
    return full[:, None]


def _rows_where(rows: np.ndarray, a: Any, b: Any) -> Any:
    """Row k of ``a`` where ``rows[k]``, else of ``b`` (arrays, or tuples of arrays, (K, …))."""
    if isinstance(a, tuple):
        return type(a)(*(_rows_where(rows, x, y) for x, y in zip(a, b, strict=True)))
    return np.where(rows.reshape(-1, *[1] * (a.ndim - 1)), a, b)
