"""Append-only columnar storage of transitions: the common buffer ``B`` and every agent's own."""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from common.types import Transitions

_FIELDS = Transitions._fields


class TransitionStore:
    """Append-only columnar storage of transitions (capacity doubles as needed)."""

    def __init__(self, obs_dim: int, act_dim: int, capacity: int = 1024) -> None:
        self.obs_dim, self.act_dim = obs_dim, act_dim
        self.size = 0
        self._arrays = self._alloc(max(capacity, 1))

    def _alloc(self, cap: int) -> dict[str, np.ndarray]:
        d, a = self.obs_dim, self.act_dim
        return {
            "obs": np.zeros((cap, d), np.float32),
            "action": np.zeros((cap, a), np.float32),
            "reward": np.zeros(cap, np.float32),
            "next_obs": np.zeros((cap, d), np.float32),
            "discount": np.zeros(cap, np.float32),
            "terminal": np.zeros(cap, bool),
        }

    @property
    def capacity(self) -> int:
        return len(self._arrays["reward"])

    def append(self, t: Transitions) -> np.ndarray:
        """Append N transitions; return their indices."""
        n = len(t.reward)
        if self.size + n > self.capacity:
            new = self._alloc(max(2 * self.capacity, self.size + n))
            for k, arr in self._arrays.items():
                new[k][: self.size] = arr[: self.size]
            self._arrays = new
        for k, v in zip(_FIELDS, t, strict=True):
            self._arrays[k][self.size : self.size + n] = v
        idx = np.arange(self.size, self.size + n)
        self.size += n
        return idx

    def get(self, index: np.ndarray) -> Transitions:
        """Gather transitions at ``index`` (any shape)."""
        return Transitions(*(self._arrays[k][index] for k in _FIELDS))

    def gather(self, index: np.ndarray) -> Transitions:
        """``get`` for a (K, B) index, all fields in one parallel pass each."""
        return Transitions(*_gather(*(self._arrays[k] for k in _FIELDS), index))

    def view(self) -> Transitions:
        """All stored transitions (views, no copy)."""
        return Transitions(*(self._arrays[k][: self.size] for k in _FIELDS))

    def state_dict(self, start: int = 0) -> dict[str, np.ndarray]:
        """Copies of the rows from ``start`` on."""
        return {k: v[start : self.size].copy() for k, v in self._arrays.items()}

    @classmethod
    def from_state_dict(cls, state: dict[str, np.ndarray]) -> TransitionStore:
        n, d = state["obs"].shape
        store = cls(d, state["action"].shape[1], n)
        store.append(Transitions(*(state[k] for k in _FIELDS)))
        return store


@njit(cache=True, parallel=True)
def _gather(obs, action, reward, next_obs, discount, terminal, index):
    """All fields of the transitions at a (K, B) index, in one parallel pass."""
    k, b = index.shape
    o = np.empty((k, b, obs.shape[1]), obs.dtype)
    a = np.empty((k, b, action.shape[1]), action.dtype)
    r = np.empty((k, b), reward.dtype)
    n = np.empty((k, b, next_obs.shape[1]), next_obs.dtype)
    g = np.empty((k, b), discount.dtype)
    t = np.empty((k, b), terminal.dtype)
    for q in prange(k * b):
        i, j = q // b, q % b
        row = index[i, j]
        o[i, j] = obs[row]
        a[i, j] = action[row]
        r[i, j] = reward[row]
        n[i, j] = next_obs[row]
        g[i, j] = discount[row]
        t[i, j] = terminal[row]
    return o, a, r, n, g, t
