"""The ``rvsdrl`` command and the public Python API of the project.

    from rvsdrl import Swarm
    swarm = Swarm.load("runs/train")
    paths = swarm.plan([[1.0, 2.0], [3.5, 0.5]])

Importing it also registers the gymnasium environment ``rvsdrl/Uav-v0``.

The command imports the algorithm package (``common.algorithm``), never a program package:
it starts the ground server and the nodes as processes (DESIGN.md §7).
"""

from __future__ import annotations

from typing import Any

import gymnasium

__all__ = ["PlannedPath", "Swarm"]

if "rvsdrl/Uav-v0" not in gymnasium.registry:  # gymnasium.make("rvsdrl/Uav-v0", scenario=...)
    gymnasium.register("rvsdrl/Uav-v0", entry_point="common.sim.gym_env:UavEnv")


def __getattr__(name: str) -> Any:
    """``Swarm`` and ``PlannedPath`` on first use (``import rvsdrl`` stays light for the CLI)."""
    if name in __all__:
        from common import swarm

        return getattr(swarm, name)
    raise AttributeError(f"module 'rvsdrl' has no attribute {name!r}")
