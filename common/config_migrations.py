"""Run configs of earlier versions, read as they ran: fields that moved keep loading under
their new names (config files, ``--set`` pairs, saved ``config.json`` and checkpoints)."""

from __future__ import annotations

import copy
from typing import Any

# (old section, old name) → the field's name in ``guidance``
MOVED_TO_GUIDANCE = {
    ("common", "graph_targets"): "graph_targets",
    ("common", "graph_backup_every"): "backup_every",
    ("common", "graph_bc"): "behaviour_weight",
    ("common", "shortcut_hops"): "shortcut_hops",
    ("decentralized", "graph_guidance"): "swarm",
    ("decentralized", "own_targets"): "own_targets",
    ("decentralized", "own_bc"): "own_behaviour",
    ("decentralized", "lookahead_neighbours"): "lookahead_neighbours",
    ("agent", "length_bonus"): "length_bonus",
    ("agent", "action_reg"): "action_reg",
    ("decentralized", "length_bonus"): "swarm_length_bonus",
    ("decentralized", "action_reg"): "swarm_action_reg",
}
# a swarm field that was None meant "the common agent's": (swarm field, common field)
SWARM_OF_COMMON = {"swarm_length_bonus": "length_bonus", "swarm_action_reg": "action_reg"}


def saved_run_config(data: dict[str, Any]) -> dict[str, Any]:
    """A run's saved ``config.json`` data as it ran: a field it lacks was added later, with a
    default that may differ from what the run used (``agent.fourier_octaves``: 0 before;
    ``decentralized.keep_best`` and ``stop_patience``, then ``stop_margin``: off before)."""
    data = copy.deepcopy(data)
    agent = data.get("agent") if isinstance(data, dict) else None
    if isinstance(agent, dict) and "fourier_octaves" not in agent:
        agent["fourier_octaves"] = 0
    dec = data.get("decentralized") if isinstance(data, dict) else None
    if isinstance(dec, dict) and "keep_best" not in dec:
        dec |= {"keep_best": False, "stop_patience": 0}
    if isinstance(dec, dict) and "stop_margin" not in dec:
        dec["stop_margin"] = None
    return data


def migrate_config(data: Any) -> Any:
    """A run config's data with the fields of ``MOVED_TO_GUIDANCE`` under their new names (an
    old name wins over a new one given in the same data)."""
    if not isinstance(data, dict) or not any(
        isinstance(data.get(sec), dict) and old in data[sec] for sec, old in MOVED_TO_GUIDANCE
    ):
        return data
    data = copy.deepcopy(data)
    guidance = data.setdefault("guidance", {})
    if not isinstance(guidance, dict):
        return data
    for (section, old), new in MOVED_TO_GUIDANCE.items():
        part = data.get(section)
        if isinstance(part, dict) and old in part:
            guidance[new] = part.pop(old)
    return data


def swarm_of_common(data: dict[str, Any], defaults: dict[str, Any]) -> dict[str, Any]:
    """A whole config's data with each old "None = the common agent's" swarm field resolved
    (to the common field as given, else its default)."""
    guidance = data.get("guidance")
    if not isinstance(guidance, dict):
        return data
    for swarm, common in SWARM_OF_COMMON.items():
        if swarm in guidance and guidance[swarm] is None:
            guidance[swarm] = guidance.get(common, defaults[common])
    return data
