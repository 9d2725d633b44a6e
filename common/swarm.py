"""A trained swarm, to plan paths with: ``Swarm.load(run)`` and ``swarm.plan(starts)``.

Any run folder loads: ``rvsdrl train`` (and an experiment's run), ``rvsdrl train-common`` (the
common agent alone), ``rvsdrl launch`` (the networks the server assembled from its nodes).
A plan flies a policy greedily from each start, through the same environment as training, and
re-scores every path with ``path_score.path_return``. Policies (``policy=``):

- ``best`` / ``best:N`` (default N = 4): the policies of the N UAVs whose training starts are
  nearest, all flown (one batched call); the shortest path that reaches the goal is kept, else
  the one with the highest return (as flown; equal to the re-scored one);
- ``nearest``: the nearest UAV's policy alone; ``uav:J``: UAV J's; ``common``: the common agent.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree

from common.checkpoint import load_checkpoint
from common.config import RunConfig
from common.learning.agent import EnsembleDDPG
from common.learning.stacked_mlp import _forward
from common.run_folder import load_run_config, load_swarm
from common.sim.default_scenarios import load_scenario
from common.sim.env import normalize_states
from common.sim.evaluation import fly
from common.sim.path_score import path_return
from common.sim.scenario import Scenario
from common.types import Outcome

DEFAULT_BEST = 4
CHUNK = 4096  # flights per batched call: bounds the gathered actors' memory


@dataclass
class PlannedPath:
    """One start's plan: the visited points, how it ended, and who flew it."""

    start: list[float]
    path: list[list[float]]
    outcome: str
    length: float
    ret: float  # eq. 16, re-scored by path_return
    flown_return: float  # the return the environment paid while it was flown
    policy: str  # "uav:J" or "common"

    def as_dict(self) -> dict:
        return {"start": self.start, "path": self.path, "outcome": self.outcome,
                "length": self.length, "return": self.ret, "policy": self.policy}  # fmt: skip


class _Gathered:
    """The actors of the agents ``idx`` of an ensemble (repeats allowed) as one greedy policy
    of ``len(idx)`` members, each flying one UAV (``fly`` without an rng calls ``act`` only)."""

    def __init__(self, agent: EnsembleDDPG, idx: np.ndarray) -> None:
        t = torch.as_tensor(idx)
        self.agent = agent
        self.weights = [w.detach()[t] for w in agent.actor.weights]
        self.biases = [b.detach()[t] for b in agent.actor.biases]

    @torch.no_grad()
    def act(self, obs: np.ndarray) -> np.ndarray:
        x = self.agent.features(torch.as_tensor(obs, dtype=torch.float32))
        return torch.tanh(_forward(x, self.weights, self.biases)).numpy()


class Swarm:
    """A trained swarm (its UAVs' agents and/or the common agent) on its map."""

    def __init__(
        self, scenario: Scenario, config: RunConfig, uavs: EnsembleDDPG | None,
        common: EnsembleDDPG | None,
    ) -> None:  # fmt: skip
        if uavs is None and common is None:
            raise ValueError("a swarm needs trained UAV agents or a common agent")
        self.scenario, self.config, self.uavs, self.common = scenario, config, uavs, common
        self.uav_starts = scenario.start_points
        self._tree = cKDTree(self.uav_starts) if uavs is not None else None

    # ---------------------------------------------------------------- loading
    @classmethod
    def load(cls, run: str | Path) -> Swarm:
        """The swarm of a run folder of any kind (train, train-common, launch, experiment)."""
        run = Path(run)
        if not run.is_dir():
            raise FileNotFoundError(f"{run}: no such run folder")
        if (run / "server" / "config.json").is_file():  # rvsdrl launch
            run = run / "server"
        if (run / "config.json").is_file():
            config = load_run_config(run)
            scenario = load_scenario(run / "scenario.json")
            uavs = _try(lambda: load_swarm(run, config))
            common = _load_common(run / "common", config)
            if uavs is None and common is None:
                raise FileNotFoundError(f"{run}: no checkpoint of a trained swarm or agent")
            return cls(scenario, config, uavs, common)
        found = load_checkpoint(run)
        if found is None or "config" not in found[1]:
            raise FileNotFoundError(f"{run}: not a run folder (no config.json, no checkpoint)")
        config = RunConfig.model_validate(found[1]["config"])  # a train-common folder
        scenario = Scenario.model_validate(found[1]["scenario"])
        return cls(scenario, config, None, _common_of(found[0], config))

    # --------------------------------------------------------------- planning
    def check_starts(self, starts) -> np.ndarray:
        """Starts as an (N, d) array: one point or many; each inside the box, outside every
        obstacle and outside the goal (ValueError naming the start otherwise)."""
        pts = np.asarray(starts, dtype=np.float64)
        d = self.scenario.dim
        if pts.ndim == 1:
            pts = pts[None]
        if pts.ndim != 2 or pts.shape[1] != d or not len(pts):
            raise ValueError(f"starts of shape {tuple(np.shape(starts))}: the map is {d}-D,"
                             f" give a point of {d} coordinates or a list of them")  # fmt: skip
        if not np.isfinite(pts).all():
            raise ValueError("a start is not a finite point")
        sc = self.scenario
        for bad, what in ((~sc.in_bounds(pts), "outside the box"),
                          (sc.in_obstacle(pts), "inside an obstacle"),
                          (sc.in_goal(pts), "inside the goal region already")):  # fmt: skip
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                raise ValueError(f"start {i} {pts[i].round(4).tolist()} is {what}")
        return pts

    def plan(self, starts, policy: str = "best") -> list[PlannedPath]:
        """A path from each start (one point, a list, an array), flown by ``policy``."""
        pts = self.check_starts(starts)
        kind, arg = _parse_policy(policy, self.uavs.k if self.uavs is not None else 0)
        if kind == "common":
            if self.common is None:
                raise ValueError("this run has no common agent: use policy 'best' or 'uav:J'")
            return self._fly(pts, self.common, np.zeros((len(pts), 1), np.int64), "common")
        if self.uavs is None:
            raise ValueError("this run holds the common agent only: use policy 'common'")
        if kind == "uav":
            who = np.full((len(pts), 1), arg, np.int64)
        else:
            n = 1 if kind == "nearest" else min(arg, self.uavs.k)
            who = self._tree.query(pts, k=n)[1].reshape(len(pts), n).astype(np.int64)
        return self._fly(pts, self.uavs, who, "uav")

    def act(self, positions, policy: str = "nearest") -> np.ndarray:
        """One greedy step's action (N, d+1) at each position (``nearest``, ``uav:J`` or
        ``common``)."""
        pts = self.check_starts(positions)
        kind, arg = _parse_policy(policy, self.uavs.k if self.uavs is not None else 0)
        if kind == "best":
            raise ValueError("act takes one policy: 'nearest', 'uav:J' or 'common'")
        agent = self.common if kind == "common" else self.uavs
        if agent is None:
            raise ValueError(f"this run has no agent for policy {policy!r}")
        who = np.zeros(len(pts), np.int64) if kind == "common" else (
            np.full(len(pts), arg) if kind == "uav" else self._tree.query(pts)[1])  # fmt: skip
        obs = _normalized(self.scenario, pts)[:, None, :]
        return _Gathered(agent, who).act(obs)[:, 0]

    def _fly(
        self, pts: np.ndarray, agent: EnsembleDDPG, who: np.ndarray, label: str
    ) -> list[PlannedPath]:
        """Fly agent ``who[i, j]`` from start i for every j; keep each start's best flight."""
        s, n = who.shape
        flat_who, flat_start = who.ravel(), np.repeat(np.arange(s), n)
        outcomes, lengths, returns, paths = [], [], [], []
        for lo in range(0, len(flat_who), CHUNK):
            idx = slice(lo, lo + CHUNK)
            roll = fly(self.scenario, self.config.env, _Gathered(agent, flat_who[idx]),
                       pts[flat_start[idx]][:, None, :])  # fmt: skip
            outcomes.append(roll.outcome)
            lengths.append(roll.lengths)
            returns.append(roll.returns)
            paths += roll.paths
        outcome = np.concatenate(outcomes).reshape(s, n)
        length = np.concatenate(lengths).reshape(s, n)
        flown = np.concatenate(returns).reshape(s, n)
        reached = outcome == Outcome.GOAL
        score = np.where(reached, -length, -np.inf)
        best = np.where(reached.any(1), score.argmax(1), 0)
        out = []
        for i in range(s):
            j = int(best[i]) if reached[i].any() else int(flown[i].argmax())
            path = paths[i * n + j]
            scored = path_return(path, self.scenario, self.config.env)
            name = "common" if label == "common" else f"uav:{int(who[i, j])}"
            out.append(PlannedPath(pts[i].tolist(), path.tolist(), Outcome(outcome[i, j]).label,
                                   float(scored.length), float(scored.ret),
                                   float(flown[i, j]), name))  # fmt: skip
        return out


def _parse_policy(policy: str, k: int) -> tuple[str, int]:
    m = re.fullmatch(r"(best)(?::(\d+))?|(nearest)|(common)|uav:(\d+)", policy.strip())
    if m is None:
        raise ValueError(f"policy {policy!r}: use best[:N], nearest, uav:J or common")
    if m[1]:
        n = int(m[2]) if m[2] else DEFAULT_BEST
        if n < 1:
            raise ValueError(f"policy {policy!r}: N must be at least 1")
        return "best", n
    if m[3] or m[4]:
        return (m[3] or m[4]), 0
    j = int(m[5])
    if j >= k:
        raise ValueError(f"policy {policy!r}: the swarm has UAVs 0–{k - 1}")
    return "uav", j


def _normalized(scenario: Scenario, pts: np.ndarray) -> np.ndarray:
    return normalize_states(scenario, pts).astype(np.float32)


def _try(load):
    try:
        return load()
    except FileNotFoundError:
        return None


def _common_of(state: dict, config: RunConfig) -> EnsembleDDPG:
    return EnsembleDDPG.from_state(state["agent"], config.agent, terms=config.common_terms())


def _load_common(folder: Path, config: RunConfig) -> EnsembleDDPG | None:
    found = load_checkpoint(folder)
    return None if found is None else _common_of(found[0], config)
