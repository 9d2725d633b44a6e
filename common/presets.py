"""Every preset of a run config in one table: the six algorithms of the paper's Table I
(``VARIANTS``) and the two readings of Algorithm 1 (``READINGS``; DESIGN.md §5).

A run's ``variant`` and ``reading`` fill the fields listed here that the run does not set
itself (a config file or ``--set`` wins over a preset); ``RunConfig`` applies them when it is
validated, so a config built from a file, from ``--set`` pairs or from Python gets the same
fields. Every field a preset sets is listed below, section by section, and nowhere else.
"""

from __future__ import annotations

from typing import Any

_PATH = {"reward_mode": "path", "discount_mode": "step"}
_PLAIN = {"reward_mode": "pointwise", "discount_mode": "fixed"}
_ONLINE = {"enabled": True, "kind": "online"}  # every variant has a common stage (DESIGN.md §5)

VARIANTS: dict[str, dict[str, dict[str, Any]]] = {
    "rvsddpg": {
        "env": _PATH | {"step_mode": "variable"},
        "common": {"enabled": True},
        "replay": {"prioritized": True},
    },
    "rvsddpg-fd": {
        "env": {"reward_mode": "path", "discount_mode": "fixed", "step_mode": "variable"},
        "common": {"enabled": True},
        "replay": {"prioritized": True},
    },
    "rvsddpg-star": {
        "env": {"reward_mode": "pointwise", "discount_mode": "step", "step_mode": "variable"},
        "common": {"enabled": True},
        "replay": {"prioritized": True},
    },
    "ddpg-vs": {
        "env": _PLAIN | {"step_mode": "variable"},
        "common": _ONLINE,
        "replay": {"prioritized": False},
    },
    "ddpg-fs-0.6": {
        "env": _PLAIN | {"step_mode": "fixed", "fixed_step": 0.6},
        "common": _ONLINE,
        "replay": {"prioritized": False},
    },
    "ddpg-fs-2": {
        "env": _PLAIN | {"step_mode": "fixed", "fixed_step": 2.0},
        "common": _ONLINE,
        "replay": {"prioritized": False},
    },
}

# 'as_written': Algorithm 1 literally: no graph guidance, no actor terms beyond DDPG's (the
# plain actor loss −Q), networks of the raw position, one buffer B_j = B ∪ own (line 33),
# every UAV learning for all its episodes. 'guided': the defaults of those fields, and a
# floor on the step: the SCMDP's return cannot prefer a step length, and at the paper's
# Δs_min = 0.01 the critics' errors drive the actors there (docs/RESULTS.md, issue 27); a
# floor of 0.15 and a budget for routes at that step fly every hard map (issue 26).
READINGS: dict[str, dict[str, dict[str, Any]]] = {
    "guided": {"env": {"step_min": 0.15, "route_step": 0.15}},
    "as_written": {
        "guidance": {
            "graph_targets": False,
            "behaviour_weight": 0.0,
            "shortcut_hops": 0,
            "swarm": False,
            "own_targets": "bootstrap",
            "own_behaviour": False,
            "length_bonus": 0.0,
            "action_reg": 0.0,
            "swarm_length_bonus": 0.0,
            "swarm_action_reg": 0.0,
        },
        "agent": {"bc_weight": 0.0, "fourier_octaves": 0},
        "decentralized": {
            "own_fraction": None,
            "actor_warmup_episodes": 0,
            "keep_best": False,
            "stop_patience": 0,
            "stop_margin": None,
        },
    },
}


def preset(variant: str, reading: str) -> dict[str, dict[str, Any]]:
    """The fields the presets of ``variant`` and ``reading`` set, by section."""
    out: dict[str, dict[str, Any]] = {}
    for part in (VARIANTS[variant], READINGS[reading]):
        for section, fields in part.items():
            out[section] = out.get(section, {}) | fields
    return out
