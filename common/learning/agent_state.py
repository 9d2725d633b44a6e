"""Agent states as plain tensor trees: per-agent slices, copies and stacks of an ensemble's
state dict (weights stacked along a leading K axis)."""

from __future__ import annotations

import numpy as np
import torch


def map_stacked(state, k: int, fn):
    """Apply ``fn`` to every tensor of a state dict whose leading dimension is the K agents."""
    if isinstance(state, dict):
        return {key: map_stacked(v, k, fn) for key, v in state.items()}
    if isinstance(state, list):
        return [map_stacked(v, k, fn) for v in state]
    if isinstance(state, torch.Tensor) and state.dim() >= 2 and state.shape[0] == k:
        return fn(state)
    return state


def tile_state(state, k_old: int, k_new: int):
    """Repeat agent 0 of every stacked tensor (leading dim k_old) k_new times."""
    return map_stacked(state, k_old, lambda t: t[:1].repeat(k_new, *([1] * (t.dim() - 1))).clone())


def stack_networks(members: list[tuple[dict, int]]) -> dict[str, dict]:
    """The networks of a swarm from its members: ``(networks state, j)`` picks agent ``j``
    of that state (e.g. of a node's final weights); the result has one agent per member."""

    def pick(path: tuple[str, ...]) -> torch.Tensor:
        parts = []
        for tree, j in members:
            for key in path:
                tree = tree[key]
            parts.append(tree[j : j + 1])
        return torch.cat(parts)

    first = members[0][0]
    return {net: {name: pick((net, name)) for name in first[net]} for net in ("actor", "critics")}


def torch_tree(tree):
    """A state tree with numpy leaves (a wire message's) as one with tensors."""
    if isinstance(tree, dict):
        return {k: torch_tree(v) for k, v in tree.items()}
    if isinstance(tree, list):
        return [torch_tree(v) for v in tree]
    if isinstance(tree, np.ndarray):
        return torch.from_numpy(tree)
    return tree
