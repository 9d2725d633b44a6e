"""The common training stage (Algorithm 1, lines 3–29): grow the RRG, turn each iteration's new
edges into transitions, and train the common agent on the growing buffer ``B``.

Resumable: ``checkpoint()`` saves the graph, the buffer with its priorities, the agent with its
optimiser, every RNG state and the iteration; a stage rebuilt from that checkpoint continues
bit-identically to one that was never interrupted.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from common.agent import EnsembleDDPG
from common.checkpoint import (
    check_identity,
    load_checkpoint,
    numpy_of,
    save_checkpoint,
)
from common.config import RunConfig, config_identity
from common.env import Dynamics
from common.replay import SwarmReplay
from common.scenario import Scenario
from common.types import Guidance
from ground_server.graph_transitions import edge_transitions
from ground_server.graph_values import (
    edge_targets,
    graph_backup,
    greedy_edges,
    shortcut_actions,
)
from ground_server.rrg import RRG, kf_zeta

METRICS_FILE = "common.jsonl"
# config fields a common-stage checkpoint does not depend on (its resume may change them)
COMMON_DROP = ("decentralized", "agent.device", "common.checkpoint_every")


def common_agent(scenario: Scenario, config: RunConfig) -> EnsembleDDPG:
    """A new common agent (Algorithm 1 line 3) for ``scenario``: observations the position,
    actions the step length and direction. Seeded by ``config.seed``."""
    d = scenario.dim
    return EnsembleDDPG(1, d, d + 1, config.agent, seed=config.seed)


class CommonStage:
    """State and one-iteration step of the common training stage."""

    def __init__(self, scenario: Scenario, config: RunConfig) -> None:
        self.scenario, self.config = scenario, config
        env, d = config.env, scenario.dim
        self.dynamics = Dynamics(scenario, env)
        cs = config.common
        self.zeta = cs.zeta if cs.zeta is not None else kf_zeta(scenario) * cs.zeta_scale
        self.rrg = RRG(scenario, env.step_min, env.step_max, self.zeta, margin=cs.sample_margin)
        self.replay = SwarmReplay.from_config(config.replay, d)
        self.agent = common_agent(scenario, config)
        self.rng = np.random.default_rng(config.seed)
        self.iteration = 0
        self.updates = 0
        self.collisions = 0
        # per stored transition: the edge it came from (for the graph backup)
        self._edge_chunks: list[tuple[np.ndarray, np.ndarray]] = []  # merged on demand
        self._edges = (np.zeros(0, np.int64), np.zeros(0, np.int64))
        self._target_src = np.zeros(0, np.int64)  # edge_src as of the last graph backup
        self.vertex_values = np.zeros(0)
        self.targets = np.zeros(0, np.float32)
        self.best_actions = np.zeros((0, scenario.dim + 1), np.float32)  # per vertex

    def step(self) -> dict[str, Any]:
        """One RRG iteration, its transitions, and ``updates_per_iteration`` agent updates."""
        cs = self.config.common
        pts, steps = self.rrg.sample(1, self.rng, cs.step_dist)
        edges = self.rrg.grow(pts, steps)
        t, stats = edge_transitions(self.dynamics, self.rrg.vertices, edges.src, edges.dst)
        if stats.transitions:
            self.replay.add(np.zeros(stats.transitions, np.int64), t)
            self._edge_chunks.append((edges.src[stats.kept], edges.dst[stats.kept]))
        if cs.graph_targets and (self.iteration + 1) % cs.graph_backup_every == 0:
            self.refresh_targets()
        self.collisions += stats.collisions
        metrics: dict[str, Any] = {
            "iteration": self.iteration + 1, "vertices": self.rrg.n,
            "transitions": int(self.replay.size[0]), "new_transitions": stats.transitions,
        }  # fmt: skip
        if self.replay.size[0] >= max(cs.warmup_transitions, 1):
            losses, qs = [], []
            for _ in range(cs.updates_per_iteration):
                batch = self.replay.sample(self.config.agent.batch_size, self.rng)
                fixed, bc = self.graph_guidance(batch.index)
                st = self.agent.update(batch, fixed, bc, cs.graph_bc)
                self.replay.update_priorities(batch.index, st.td_error)
                losses.append(float(st.critic_loss[0]))
                qs.append(float(st.q_mean[0]))
                self.updates += 1
            if losses:
                metrics |= {"critic_loss": float(np.mean(losses)), "q_mean": float(np.mean(qs))}
        metrics["updates"] = self.updates
        self.iteration += 1
        return metrics

    def _merged_edges(self) -> tuple[np.ndarray, np.ndarray]:
        """(src, dst) vertex of every stored transition (appending per iteration is O(1))."""
        if self._edge_chunks:
            src, dst = zip(*self._edge_chunks, strict=True)
            self._edges = (
                np.concatenate([self._edges[0], *src]),
                np.concatenate([self._edges[1], *dst]),
            )
            self._edge_chunks = []
        return self._edges

    @property
    def edge_src(self) -> np.ndarray:
        return self._merged_edges()[0]

    @property
    def edge_dst(self) -> np.ndarray:
        return self._merged_edges()[1]

    def graph_guidance(self, idx: np.ndarray) -> tuple[np.ndarray | None, np.ndarray | None]:
        """Graph-backup critic targets and graph-greedy actions for sampled store indices."""
        cs = self.config.common
        if not cs.graph_targets or not len(self.targets):
            return None, None
        known = idx < len(self.targets)
        safe = np.minimum(idx, len(self.targets) - 1)
        fixed = np.where(known, self.targets[safe], np.nan)
        bc = None
        if cs.graph_bc > 0 and len(self.best_actions):
            v = self._target_src[safe]
            bc = np.where((known & (v < len(self.best_actions)))[..., None],
                          self.best_actions[np.minimum(v, len(self.best_actions) - 1)], np.nan)  # fmt: skip
        return fixed, bc

    def guidance(self) -> Guidance:
        """The graph's targets and best actions for every stored row (a fresh backup first)."""
        if len(self.targets) < self.replay.store.size:
            self.refresh_targets()
        n = self.replay.store.size
        action = np.full((n, self.scenario.dim + 1), np.nan, np.float32)
        m = len(self._target_src)
        if len(self.best_actions):
            action[:m] = self.best_actions[self._target_src]
        target = np.full(n, np.nan, np.float32)
        target[: len(self.targets)] = self.targets
        return Guidance(target, action)

    def refresh_targets(self) -> None:
        """Back up the graph (warm-started from the last values) and recompute edge targets."""
        t = self.replay.store.view()
        n = len(self.edge_src)
        self.vertex_values = graph_backup(
            self.edge_src, self.edge_dst, t.reward[:n], t.discount[:n], t.terminal[:n],
            self.rrg.n, self.vertex_values,
        )  # fmt: skip
        self.targets = edge_targets(
            self.vertex_values, self.edge_dst, t.reward[:n], t.discount[:n], t.terminal[:n]
        )
        best = greedy_edges(self.vertex_values, self.edge_src, self.edge_dst, t.reward[:n],
                            t.discount[:n], t.terminal[:n], self.rrg.n)  # fmt: skip
        hops = self.config.common.shortcut_hops
        if hops > 0:
            actions = shortcut_actions(self.dynamics, self.rrg.vertices, self.vertex_values,
                                       best, self.edge_dst, hops)  # fmt: skip
        else:
            actions = np.full((self.rrg.n, self.scenario.dim + 1), np.nan, np.float32)
            actions[best >= 0] = t.action[best[best >= 0]]
        self.best_actions = actions
        self._target_src = self.edge_src.copy()

    # ------------------------------------------------------------ persistence
    def _identity(self) -> dict[str, Any]:
        return {
            "config": config_identity(self.config.model_dump(mode="json"), COMMON_DROP),
            "scenario": self.scenario.model_dump(mode="json"),
        }

    def save(self, folder: Path) -> None:
        state = self.rrg.state_dict() | self.replay.state_dict()
        state["agent"] = self.agent.state_dict()
        state |= {"graph.edge_src": self.edge_src, "graph.edge_dst": self.edge_dst,
                  "graph.values": self.vertex_values, "graph.targets": self.targets,
                  "graph.best_actions": self.best_actions}  # fmt: skip
        meta = self._identity() | {
            "stage": "common", "iteration": self.iteration, "updates": self.updates,
            "collisions": self.collisions, "zeta": self.zeta, "rng": self.rng.bit_generator.state,
        }  # fmt: skip
        save_checkpoint(folder, state, meta)

    def restore(self, folder: Path) -> bool:
        """Load the checkpoint in ``folder`` if there is one; False if there is none."""
        found = load_checkpoint(folder)
        if found is None:
            return False
        state, meta = found
        normalise = {"config": lambda c: config_identity(c, COMMON_DROP)}
        check_identity(folder, meta, self._identity(), normalise)
        self.rrg.load_state_dict(numpy_of(state, "rrg."))
        self.replay.load_state_dict(numpy_of(state, "replay.") | numpy_of(state, "store."))
        self.agent.load_state_dict(state["agent"])
        g = numpy_of(state, "graph.")
        self._edges, self._edge_chunks = (g["graph.edge_src"], g["graph.edge_dst"]), []
        self.vertex_values, self.targets = g["graph.values"], g["graph.targets"]
        self.best_actions = g["graph.best_actions"]
        self._target_src = self._edges[0][: len(self.targets)].copy()
        self.rng.bit_generator.state = meta["rng"]
        self.iteration, self.updates = meta["iteration"], meta["updates"]
        self.collisions, self.zeta = meta["collisions"], meta["zeta"]
        return True


def _trim_log(path: Path, iteration: int) -> None:
    """Keep the metric lines up to ``iteration`` (those after it are redone on resume)."""
    if not path.exists():
        return
    lines = path.read_text().splitlines()
    kept = [ln for ln in lines if ln.strip() and json.loads(ln).get("iteration", 0) <= iteration]
    path.write_text("".join(ln + "\n" for ln in kept))


def run_common_stage(
    scenario: Scenario,
    config: RunConfig,
    out: Path,
    fresh: bool = False,
    stop_after: int | None = None,
    on_iteration: Callable[[dict[str, Any]], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> CommonStage:
    """Run (or resume) the common stage in ``out``; checkpoint every ``checkpoint_every``.

    ``stop_after`` ends the run after that many iterations in total (for tests and for
    splitting long runs); the stage then resumes from its last checkpoint. ``should_stop`` is
    asked after every iteration: a stop checkpoints the iterations done so far and returns.
    """
    out.mkdir(parents=True, exist_ok=True)
    stage = CommonStage(scenario, config)
    if not fresh:
        stage.restore(out)
    log = out / METRICS_FILE
    if fresh and log.exists():
        log.unlink()
    _trim_log(log, stage.iteration)
    total = (
        config.common.iterations
        if stop_after is None
        else min(stop_after, config.common.iterations)
    )
    t0 = time.perf_counter()
    with log.open("a") as f:
        while stage.iteration < total:
            m = stage.step()
            m["wall_s"] = round(time.perf_counter() - t0, 4)
            f.write(json.dumps(m) + "\n")
            if on_iteration:
                on_iteration(m)
            stopping = should_stop is not None and should_stop()
            if (
                stage.iteration % config.common.checkpoint_every == 0
                or stage.iteration == total
                or stopping
            ):
                f.flush()
                stage.save(out)
            if stopping:
                break
    return stage
