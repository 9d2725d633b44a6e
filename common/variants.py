"""The six algorithms of the paper's Table I as presets over the same flags (DESIGN.md §5).

A preset only sets fields; every one of them can also be set alone with ``--set``, and
``--set`` wins over the preset.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from common.config import ConfigError, RunConfig
from common.config_files import build_config

_PATH = {"reward_mode": "path", "discount_mode": "step"}
_ONLINE = {"enabled": True, "kind": "online"}  # every variant has a common stage (DESIGN.md §5)
_PLAIN = {"reward_mode": "pointwise", "discount_mode": "fixed"}

VARIANTS: dict[str, dict[str, Any]] = {
    "rvsddpg": {"env": _PATH | {"step_mode": "variable"}, "common": {"enabled": True},
                "replay": {"prioritized": True}},
    "rvsddpg-fd": {"env": {"reward_mode": "path", "discount_mode": "fixed", "step_mode": "variable"},
                   "common": {"enabled": True}, "replay": {"prioritized": True}},
    "rvsddpg-star": {"env": {"reward_mode": "pointwise", "discount_mode": "step", "step_mode": "variable"},
                     "common": {"enabled": True}, "replay": {"prioritized": True}},
    "ddpg-vs": {"env": _PLAIN | {"step_mode": "variable"}, "common": _ONLINE,
                "replay": {"prioritized": False}},
    "ddpg-fs-0.6": {"env": _PLAIN | {"step_mode": "fixed", "fixed_step": 0.6},
                    "common": _ONLINE, "replay": {"prioritized": False}},
    "ddpg-fs-2": {"env": _PLAIN | {"step_mode": "fixed", "fixed_step": 2.0},
                  "common": _ONLINE, "replay": {"prioritized": False}},
}  # fmt: skip


def variant_config(
    variant: str, path: str | Path | None = None, overrides: list[str] | None = None
) -> RunConfig:
    """RunConfig of ``variant``: its preset, then the config file, then ``key=value`` overrides."""
    if variant not in VARIANTS:
        raise ConfigError(f"variant = {variant!r}: use one of {', '.join(VARIANTS)}")
    return build_config(RunConfig, path, overrides, base=VARIANTS[variant] | {"variant": variant})
