"""The state of the common training stage (Algorithm 1, lines 3–29), and its checkpoint.

``CommonStage`` holds the RRG, the buffer ``B``, the common agent, the RNG, the counters and
the guide; ``OnlineCommonStage`` (``online_stage``) the same without the RRG. What one step
does is ``algorithm1.common_iteration``. Resumable: ``save`` keeps the graph, the buffer with
its priorities, the agent with its optimiser, the guide's columns, every RNG state and the
counters; a stage restored from that checkpoint continues bit-identically to one that was
never interrupted.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from common.algorithm.graph_guide import GraphGuide
from common.algorithm.guide import Guide, NullGuide, guide_columns
from common.algorithm.rrg import RRG, kf_zeta
from common.checkpoint import load_checked, numpy_of, run_identity, save_checkpoint
from common.config import RunConfig
from common.learning import precision
from common.learning.agent import EnsembleDDPG
from common.learning.replay import SwarmReplay
from common.sim.env import Dynamics
from common.sim.scenario import Scenario

METRICS_FILE = "common.jsonl"
# config fields a common-stage checkpoint does not depend on (its resume may change them)
# (guidance.swarm stays: with it the stage keeps the graph's edges even without graph targets)
COMMON_DROP = (
    "decentralized",
    "tensorboard",
    "agent.device",
    "agent.precision",
    "common.checkpoint_every",
    "guidance.own_targets",
    "guidance.own_behaviour",
    "guidance.own_behaviour_length",
    "guidance.lookahead_neighbours",
    "guidance.swarm_length_bonus",
    "guidance.swarm_action_reg",
)


def common_agent(scenario: Scenario, config: RunConfig) -> EnsembleDDPG:
    """A new common agent (Algorithm 1 line 3) for ``scenario``: observations the position,
    actions the step length and direction. Seeded by ``config.seed``."""
    d = scenario.dim
    return EnsembleDDPG(1, d, d + 1, config.agent, seed=config.seed, terms=config.common_terms())


class CommonStageState:
    """What both common stages hold (agent, ``B``, RNG, counters, guide) and how they save it.

    A stage names its extra counters in ``COUNTERS`` and its extra checkpoint arrays in
    ``_arrays`` / ``_load_arrays``.
    """

    STAGE = "common"
    COUNTERS: tuple[str, ...] = ("iteration", "updates", "collisions")

    def __init__(self, scenario: Scenario, config: RunConfig, drop: tuple[str, ...]) -> None:
        self.scenario, self.config, self._drop = scenario, config, drop
        self.replay = SwarmReplay.from_config(config.replay, scenario.dim)
        self.agent = common_agent(scenario, config)
        self.rng = np.random.default_rng(config.seed)
        self.guide: Guide = NullGuide(lambda: self.replay.store.size, scenario.dim + 1)
        for name in self.COUNTERS:
            setattr(self, name, 0)

    @property
    def progress(self) -> int:
        return self.iteration

    def _arrays(self) -> dict[str, Any]:
        return {}

    def _load_arrays(self, state: dict[str, Any]) -> None:
        return None

    def save(self, folder: Path) -> None:
        state = self._arrays() | self.replay.state_dict() | {"agent": self.agent.state_dict()}
        state |= self.guide.state_dict()
        meta = run_identity(self.config, self.scenario, self._drop) | {"stage": self.STAGE}
        meta |= {name: getattr(self, name) for name in self.COUNTERS}
        meta |= {"rng": self.rng.bit_generator.state} | precision.checkpoint_meta(self.agent)
        save_checkpoint(folder, state, meta)

    def restore(self, folder: Path) -> bool:
        """Load the checkpoint in ``folder`` if there is one; False if there is none."""
        found = load_checked(
            folder, run_identity(self.config, self.scenario, self._drop), self._drop
        )
        if found is None:
            return False
        state, meta = found
        self._load_arrays(state)
        self.replay.load_state_dict(numpy_of(state, "replay.") | numpy_of(state, "store."))
        self.agent.load_state_dict(state["agent"])
        precision.resume(self.agent, meta)
        self.guide.load_state_dict(guide_columns(self.guide, state))
        self.rng.bit_generator.state = meta["rng"]
        for name in self.COUNTERS:
            setattr(self, name, meta[name])
        return True


class CommonStage(CommonStageState):
    """The RVSDRL common stage: the RRG rooted at the goal (line 4) and its guide."""

    COUNTERS = ("iteration", "updates", "collisions", "zeta")

    def __init__(self, scenario: Scenario, config: RunConfig) -> None:
        super().__init__(scenario, config, COMMON_DROP)
        env, cs = config.env, config.common
        self.dynamics = Dynamics(scenario, env)
        self.zeta = cs.zeta if cs.zeta is not None else kf_zeta(scenario) * cs.zeta_scale
        self.rrg = RRG(scenario, env.step_min, env.step_max, self.zeta, margin=cs.sample_margin)
        g = config.guidance
        if g.graph_targets or g.swarm:
            self.guide = GraphGuide(g, self.dynamics, self.replay, self.rrg)

    def _arrays(self) -> dict[str, Any]:
        return self.rrg.state_dict()

    def _load_arrays(self, state: dict[str, Any]) -> None:
        self.rrg.load_state_dict(numpy_of(state, "rrg."))
