"""The common stage of a variant without the RVSDRL framework (``common.kind = 'online'``,
DESIGN.md §5): one shared agent flies every UAV of the swarm with exploration noise, all their
transitions go into one buffer ``B`` (no RRG samples), and the agent is updated after each
episode (``algorithm1.online_episode``). The decentralized stage then starts from copies of
that agent and buffer, as it does after the RRG stage. Its budget is the RRG stage's number of
updates. One iteration of this stage is one episode of the swarm; resumable like
``CommonStage``.
"""

from __future__ import annotations

import math

from common.algorithm.common_stage import COMMON_DROP, CommonStageState
from common.config import RunConfig
from common.sim.scenario import Scenario


def online_episodes(config: RunConfig) -> int:
    """Episodes of the online stage: the RRG stage's updates, ``online_updates_per_episode``
    after each episode."""
    cs = config.common
    return max(
        1, math.ceil(cs.iterations * cs.updates_per_iteration / cs.online_updates_per_episode)
    )


class OnlineCommonStage(CommonStageState):
    """The online common stage: no graph, the null guide; the whole swarm flown by one agent."""

    STAGE = "common-online"
    COUNTERS = ("iteration", "updates", "env_steps", "collisions")

    def __init__(self, scenario: Scenario, config: RunConfig) -> None:
        super().__init__(scenario, config, COMMON_DROP)
        self.starts = scenario.start_points[None]  # (1, M, d): the one agent flies every UAV
