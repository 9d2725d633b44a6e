"""A trained swarm, to plan paths with: ``Swarm.load(run)`` and ``swarm.plan(starts)``.

Any run folder loads: ``rvsdrl train`` (and an experiment's run), ``rvsdrl train-common`` (the
common agent alone), ``rvsdrl launch`` (the networks the server assembled from its nodes).
A plan flies a policy greedily from each start, through the same environment as training, and
re-scores every path with ``path_score.path_return``. Policies (``policy=``):

- ``best`` / ``best:N`` (default N = 4): the policies of the N UAVs whose training starts are
  nearest, all flown (one batched call); the shortest path that reaches the goal is kept. Where
  none of them reaches it, the next 2N nearest fly, then the next 4N, ..., until one does or
  every UAV has flown; then the path with the highest return is kept (as flown; equal to the
  re-scored one). Where still none does, the start *joins* the swarm's own paths: a straight
  free segment to a point of a UAV's greedy path that reached the goal (from its training start,
  ``eval.json``), then the rest of that path, which is what that UAV's greedy policy flies from
  there (the shortest such join of the nearest points; policy ``join:J``). Where still none
  does, the start joins the common stage's graph the same way and follows a vertex's shortest
  graph route to the goal (policy ``graph``; ``common.roadmap``);
- ``nearest``: the nearest UAV's policy alone; ``uav:J``: UAV J's; ``common``: the common agent.

``straighten=True`` cuts every corner of a reaching plan where the straight segment is free
(``roadmap.straightened``): the policies' paths wiggle, and a planner's user wants the short
path; the plan is re-scored as always.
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
from common.roadmap import GRAPH, Roads, straightened
from common.run_folder import load_run_config, load_swarm
from common.sim.default_scenarios import load_scenario
from common.sim.env import normalize_states
from common.sim.eval_file import read_eval_file
from common.sim.evaluation import fly
from common.sim.path_score import path_returns
from common.sim.scenario import Scenario
from common.types import Outcome, PlannedPath

DEFAULT_BEST = 4
GRAPH_WHO = np.iinfo(np.int64).min  # a flight's ``who`` where it joined the common graph
_LABELS = {int(o): o.label for o in Outcome}
CHUNK = 16384  # flights per batched call: bounds the trace's memory (max_steps + 1 points each)


class _Gathered:
    """The actors of the agents ``idx`` of an ensemble (repeats allowed) as one greedy policy
    of ``len(idx)`` members (``fly`` without an rng calls ``act`` only)."""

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
        common: EnsembleDDPG | None, uav_ids: list[int] | None = None,
    ) -> None:  # fmt: skip
        """``uav_ids``: the scenario's UAV of each member of ``uavs`` (default: all, in order;
        a node passes its own)."""
        if uavs is None and common is None:
            raise ValueError("a swarm needs trained UAV agents or a common agent")
        self.scenario, self.config, self.uavs, self.common = scenario, config, uavs, common
        k = uavs.k if uavs is not None else 0
        self.uav_ids = np.arange(k) if uav_ids is None else np.asarray(uav_ids, np.int64)
        if len(self.uav_ids) != k:
            raise ValueError(f"{len(self.uav_ids)} UAV ids for {k} trained agents")
        self.uav_starts = scenario.start_points[self.uav_ids]
        self._tree = cKDTree(self.uav_starts) if uavs is not None else None
        self._own: Roads | None = None  # the UAVs' own paths to the goal, if known
        self._graph: Roads | None = None  # the common stage's graph, if known

    def use_paths(self, paths: list[np.ndarray], reached: list[bool]) -> None:
        """Where each UAV flew greedily from its training start (member order) and whether it
        reached the goal: the paths a start that no policy brings home may join."""
        keep = [j for j, ok in enumerate(reached) if ok and len(paths[j]) > 1]
        own = [np.asarray(paths[j], np.float64) for j in keep]
        self._own = Roads.of_paths(own, keep) if keep else None

    def use_graph(self, verts: np.ndarray, src: np.ndarray, dst: np.ndarray) -> None:
        """The common stage's graph (vertices, edges): the roads of the very last resort."""
        self._graph = Roads.of_graph(verts, src, dst, self.scenario, self.config.env)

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
            found = load_checkpoint(run / "common")
            common = None if found is None else _common_of(found[0], config)
            if uavs is None and common is None:
                raise FileNotFoundError(f"{run}: no checkpoint of a trained swarm or agent")
            swarm = cls(scenario, config, uavs, common)
            if uavs is not None and (run / "eval.json").is_file():
                flown = read_eval_file(run / "eval.json").uavs
                if [u.id for u in flown] == list(range(uavs.k)):
                    swarm.use_paths([np.array(u.path) for u in flown],
                                    [u.outcome == "goal" for u in flown])  # fmt: skip
        else:
            found = load_checkpoint(run)
            if found is None or "config" not in found[1]:
                raise FileNotFoundError(f"{run}: not a run folder (no config.json, no checkpoint)")
            config = RunConfig.model_validate(found[1]["config"])  # a train-common folder
            scenario = Scenario.model_validate(found[1]["scenario"])
            swarm = cls(scenario, config, None, _common_of(found[0], config))
        if found is not None and "rrg.verts" in found[0]:
            st = found[0]
            swarm.use_graph(np.asarray(st["rrg.verts"]), np.asarray(st["rrg.src"]),
                            np.asarray(st["rrg.dst"]))  # fmt: skip
        return swarm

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

    def plan(
        self,
        starts,
        policy: str = "best",
        max_flights: int | None = None,
        straighten: bool = False,
    ) -> list[PlannedPath]:
        """A path from each start (one point, a list, an array), flown by ``policy``;
        ``max_flights`` bounds the flights of ``best:N``'s later rounds (a served query);
        ``straighten``: each reaching path with its corners cut where the cut is free."""
        pts = self.check_starts(starts)
        kind, arg = _parse_policy(policy, self.uav_ids)
        if kind == "common":
            if self.common is None:
                raise ValueError("this run has no common agent: use policy 'best' or 'uav:J'")
            best = _Best(len(pts))
            best.merge(
                np.arange(len(pts)),
                _flights(self, self.common, pts, np.zeros((len(pts), 1), np.int64)),
            )
            return self._planned(pts, best, "common", straighten)
        if self.uavs is None:
            raise ValueError("this run holds the common agent only: use policy 'common'")
        k = self.uavs.k
        if kind == "uav":
            order, n = np.full((len(pts), 1), arg, np.int64), 1
        elif kind == "nearest":
            order, n = self._tree.query(pts, k=1)[1].reshape(-1, 1).astype(np.int64), 1
        else:  # best:N, then the next 2N, 4N, ... nearest where none brought it home
            n = min(arg, k)
            order = self._tree.query(pts, k=k)[1].reshape(len(pts), k).astype(np.int64)
        best, pending = _Best(len(pts)), np.arange(len(pts))
        flown, lo = 0, 0
        while lo < order.shape[1]:  # rounds of N, 2N, 4N, ... more: few rounds, each batched
            cols = order[pending, lo : lo + n]
            best.merge(pending, _flights(self, self.uavs, pts[pending], cols))
            flown, lo, n = flown + cols.size, lo + n, 2 * n
            pending = pending[~best.reached[pending]]
            if not len(pending) or (max_flights is not None and flown >= max_flights):
                break
        if kind == "best" and len(pending) and (self._own or self._graph) is not None:
            self._join(pts, best, pending)  # the last resorts
        return self._planned(pts, best, "uav", straighten)

    def _join(self, pts: np.ndarray, best: _Best, pending: np.ndarray) -> None:
        """Join the pending starts onto the UAVs' own paths, then the ones still pending onto
        the common stage's graph. Only what the swarm brought from training is joined, never
        another start's plan: a start's plan does not depend on the other starts of the call."""
        if self._own is not None:
            best.merge(pending, _joined(self, self._own, pts[pending]))
            pending = pending[~best.reached[pending]]
        if self._graph is not None and len(pending):
            best.merge(pending, _joined(self, self._graph, pts[pending]))

    def _planned(
        self, pts: np.ndarray, best: _Best, label: str, straighten: bool
    ) -> list[PlannedPath]:
        """The kept flight of each start (straightened if asked), re-scored by ``path_returns``."""
        paths = best.paths
        if straighten:
            sc, env = self.scenario, self.config.env
            paths = [straightened(p, sc, env) if ok else p
                     for p, ok in zip(paths, best.reached, strict=True)]  # fmt: skip
        scores = path_returns(paths, self.scenario, self.config.env)
        out = []
        for i, sc in enumerate(scores):
            who = int(best.who[i])
            name = "common" if label == "common" else _name(who, self.uav_ids)
            out.append(PlannedPath(pts[i].tolist(), sc.path.tolist(), _LABELS[best.outcome[i]],
                                   float(sc.length), float(sc.ret), float(best.flown[i]), name))  # fmt: skip
        return out

    def act(self, positions, policy: str = "nearest") -> np.ndarray:
        """One greedy step's action (N, d+1) at each position (``nearest``, ``uav:J`` or
        ``common``)."""
        pts = self.check_starts(positions)
        kind, arg = _parse_policy(policy, self.uav_ids)
        if kind == "best":
            raise ValueError("act takes one policy: 'nearest', 'uav:J' or 'common'")
        agent = self.common if kind == "common" else self.uavs
        if agent is None:
            raise ValueError(f"this run has no agent for policy {policy!r}")
        if kind == "common":
            who = np.zeros(len(pts), np.int64)
        else:
            who = np.full(len(pts), arg) if kind == "uav" else self._tree.query(pts)[1]
        obs = _normalized(self.scenario, pts)[:, None, :]
        return _Gathered(agent, who).act(obs)[:, 0]


class _Best:
    """Each start's best flight so far: the shortest that reached the goal, else the one with
    the highest return."""

    def __init__(self, s: int) -> None:
        self.reached = np.zeros(s, bool)
        self.length = np.full(s, np.inf)
        self.flown = np.full(s, -np.inf)
        self.outcome = np.zeros(s, np.int8)
        self.who = np.zeros(s, np.int64)
        self.paths: list[np.ndarray] = [np.empty(0)] * s

    def merge(self, rows: np.ndarray, flights: _Flights) -> None:
        reached = flights.outcome == Outcome.GOAL
        score = np.where(reached, -flights.length, -np.inf)
        j = np.where(reached.any(1), score.argmax(1), flights.flown.argmax(1))
        r = np.arange(len(rows))
        got_goal, length, flown = reached[r, j], flights.length[r, j], flights.flown[r, j]
        better = np.where(
            got_goal,
            ~self.reached[rows] | (length < self.length[rows]),
            ~self.reached[rows] & (flown > self.flown[rows]),
        )
        n = flights.outcome.shape[1]
        for i in np.flatnonzero(better):
            row = rows[i]
            self.reached[row], self.length[row], self.flown[row] = got_goal[i], length[i], flown[i]
            self.outcome[row], self.who[row] = flights.outcome[i, j[i]], flights.who[i, j[i]]
            self.paths[row] = flights.paths[i * n + j[i]]


@dataclass
class _Flights:
    """Flight (i, j): start i flown by agent ``who[i, j]``; ``paths`` in row-major order."""

    who: np.ndarray
    outcome: np.ndarray
    length: np.ndarray
    flown: np.ndarray
    paths: list[np.ndarray]


def _flights(swarm: Swarm, agent: EnsembleDDPG, pts: np.ndarray, who: np.ndarray) -> _Flights:
    """Fly agent ``who[i, j]`` from start i for every (i, j), in batched calls: the flights
    sorted by agent, each agent's cut into rows of about the mean count (so that few rows are
    padding), every row one member of a gathered ensemble."""
    s, n = who.shape
    flat_who, flat_start = who.ravel(), np.repeat(np.arange(s), n)
    outcome, length, flown = (np.empty(s * n, t) for t in (np.int8, float, float))
    paths: list[np.ndarray] = [np.empty(0)] * (s * n)
    for lo in range(0, s * n, CHUNK):
        flight = np.arange(lo, min(lo + CHUNK, s * n))
        flight = flight[np.argsort(flat_who[flight], kind="stable")]
        agents, first, count = np.unique(flat_who[flight], return_index=True, return_counts=True)
        width = max(1, -(-len(flight) // len(agents)))
        rows = -(-count // width)  # rows of each agent
        member = np.repeat(agents, rows)
        # slot of each flight: its agent's first row, plus its place among the agent's flights
        place = np.arange(len(flight)) - np.repeat(first, count)
        row = np.repeat(np.cumsum(rows) - rows, count) + place // width
        col = place % width
        grid = np.full((len(member), width), -1)
        grid[row, col] = flight
        fill = np.where(grid >= 0, grid, grid.max(1, keepdims=True))  # padding: a real flight
        roll = fly(swarm.scenario, swarm.config.env, _Gathered(agent, member),
                   pts[flat_start[fill]])  # fmt: skip
        real = (grid >= 0).ravel()
        ids = grid.ravel()[real]
        outcome[ids] = roll.outcome[real]
        length[ids] = roll.lengths[real]
        flown[ids] = roll.returns[real]
        for f, p in zip(
            ids, (p for p, ok in zip(roll.paths, real, strict=True) if ok), strict=True
        ):
            paths[f] = p
    shape = (s, n)
    return _Flights(who, outcome.reshape(shape), length.reshape(shape), flown.reshape(shape), paths)


def _joined(swarm: Swarm, roads: Roads, pts: np.ndarray) -> _Flights:
    """The joins of ``roads.join``, re-scored, as one flight per start (no join: never kept)."""
    j = roads.join(swarm.scenario, swarm.config.env, pts)
    scores = path_returns(j.paths, swarm.scenario, swarm.config.env)
    who = np.where(j.member == GRAPH, GRAPH_WHO, -1 - j.member)
    ret = np.where(j.joined, [x.ret for x in scores], -np.inf)
    col = (len(pts), 1)
    return _Flights(who.reshape(col), np.array([int(x.outcome) for x in scores], np.int8).reshape(col),
                    np.array([x.length for x in scores]).reshape(col), ret.reshape(col),
                    [x.path for x in scores])  # fmt: skip


def _name(who: int, uav_ids: np.ndarray) -> str:
    if who >= 0:
        return f"uav:{uav_ids[who]}"
    return "graph" if who == GRAPH_WHO else f"join:{uav_ids[-1 - who]}"


def _parse_policy(policy: str, uav_ids: np.ndarray) -> tuple[str, int]:
    """The policy's kind and argument: N of best:N, the member flying uav:J."""
    m = re.fullmatch(r"(best)(?::(\d+))?|(nearest|common)|uav:(\d+)", policy.strip())
    if m is None:
        raise ValueError(f"policy {policy!r}: use best[:N], nearest, uav:J or common")
    if m[1]:
        n = int(m[2]) if m[2] else DEFAULT_BEST
        if n < 1:
            raise ValueError(f"policy {policy!r}: N must be at least 1")
        return "best", n
    if m[3]:
        return m[3], 0
    j = np.flatnonzero(uav_ids == int(m[4]))
    if not len(j):
        contiguous = len(uav_ids) and uav_ids[-1] - uav_ids[0] == len(uav_ids) - 1
        held = (f"{uav_ids[0]}–{uav_ids[-1]}" if contiguous else
                ", ".join(map(str, uav_ids[:10])) + (" …" if len(uav_ids) > 10 else ""))  # fmt: skip
        raise ValueError(f"policy {policy!r}: the swarm has UAVs {held or 'none'}")
    return "uav", int(j[0])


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
