"""Algorithm 1 of the paper (RVSDRL), top to bottom, for one process.

Input (line 1): the goal region χ_goal and free space χ_free (the scenario), N UAVs (its
starts), N_epi (``decentralized.episodes``), N_Inc (``common.iterations``), Δs_max and Δs_min
(``env``). Output (line 2): trained Agent_1 … Agent_N, one ensemble (``EnsembleDDPG``).

Each line of the pseudocode is cited once, where it runs. The guidance beyond the paper is one
call per stage, ``stage.guide.targets(batch)``, handed to ``agent.update``; the stores tell the
guide what they added (``guide.observe``). The null guide of ``reading = 'as_written'`` answers
both with nothing, and the updates are the paper's. The ground server and the UAV nodes run
these same functions, split between them (``ground_server/``, ``uav_node/``).

Folder layout of a run: ``common/`` (common-stage checkpoint and ``common.jsonl``),
``decentralized/`` (swarm checkpoint), ``train.jsonl`` (per-episode swarm metrics),
``eval.json`` (FORMATS.md evaluation), ``config.json``, ``scenario.json``.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from common.algorithm.common_stage import METRICS_FILE, CommonStage, common_agent
from common.algorithm.decentralized import TRAIN_LOG, DecentralizedStage, evaluate
from common.algorithm.graph_transitions import edge_transitions
from common.algorithm.guide import Guide, NewRows
from common.algorithm.online_stage import OnlineCommonStage, online_episodes
from common.config import CommonKind, RunConfig
from common.learning import precision
from common.learning.agent import EnsembleDDPG, UpdateStats
from common.learning.replay import MixedReplay, SwarmReplay
from common.learning.run_loop import run_resumable
from common.learning.transition_store import TransitionStore
from common.sim.eval_file import EvalFile, write_eval_file
from common.sim.evaluation import fly, step_transitions
from common.sim.routes import budget_words
from common.sim.scenario import Scenario, save_scenario
from common.types import Guidance, Outcome

log = logging.getLogger(__name__)

Metrics = dict[str, Any]
OnStep = Callable[[Metrics], None] | None
ShouldStop = Callable[[], bool] | None


def train(
    agent: EnsembleDDPG,
    replay: SwarmReplay | MixedReplay,
    guide: Guide,
    rng: np.random.Generator,
    updates: int,
    active: np.ndarray | None = None,
    train_actor: bool = True,
) -> list[UpdateStats]:
    """``Agent.train(B)``: ``updates`` times, a batch of n_B by eq. 10 (lines 35–36 for a UAV),
    the guide's targets for it, one update (eq. 9), the priorities of its TD errors."""
    subset = None if active is None or active.all() else np.flatnonzero(active)
    stats = []
    for _ in range(updates):
        batch = replay.sample(agent.config.batch_size, rng, subset)
        st = agent.update(batch, guide.targets(batch), train_actor=train_actor, active=active)
        replay.update_priorities(batch, st.td_error, active)
        stats.append(st)
    return stats


# ------------------------------------------------------------------ common stage (lines 3–28)
def common_iteration(stage: CommonStage) -> Metrics:
    """One pass of lines 6–27: grow the RRG, store its new edges as transitions, train."""
    cs = stage.config.common
    s_rand, ds_rand = stage.rrg.sample(1, stage.rng, cs.step_dist)  # lines 6–7
    edges = stage.rrg.grow(s_rand, ds_rand)  # lines 8–15: Nearest, Steer, Near, V and E grow
    t, stats = edge_transitions(stage.dynamics, stage.rrg.vertices, edges.src, edges.dst)  # 16–24
    if stats.transitions:
        stage.replay.add(np.zeros(stats.transitions, np.int64), t)  # line 25
    stage.guide.observe(
        NewRows(t, stage.iteration + 1, edges.src[stats.kept], edges.dst[stats.kept])
    )
    stage.collisions += stats.collisions
    m: Metrics = {
        "iteration": stage.iteration + 1,
        "vertices": stage.rrg.n,
        "transitions": int(stage.replay.size[0]),
        "new_transitions": stats.transitions,
    }
    if stage.replay.size[0] >= max(cs.warmup_transitions, 1):
        # line 27: Agent_com.train(B)
        done = train(stage.agent, stage.replay, stage.guide, stage.rng, cs.updates_per_iteration)
        stage.updates += len(done)
        if done:
            m |= {
                "critic_loss": float(np.mean([float(s.critic_loss[0]) for s in done])),
                "q_mean": float(np.mean([float(s.q_mean[0]) for s in done])),
            }
    m["updates"] = stage.updates
    stage.iteration += 1
    return m


def online_episode(stage: OnlineCommonStage) -> Metrics:
    """The baselines' common stage instead of lines 5–28: one exploring episode of the whole
    swarm, flown by the one agent, into ``B``, then its updates."""
    cs = stage.config.common

    def store(obs: np.ndarray, act: np.ndarray, step) -> None:
        moved = step_transitions(stage.scenario, stage.config.env, obs, act, step)
        if moved is not None:
            stage.replay.add(np.zeros(int(moved[0].sum()), np.int64), moved[1])
            stage.env_steps += int(moved[0].sum())

    roll = fly(stage.scenario, stage.config.env, stage.agent, stage.starts, stage.rng, store)
    goal = roll.outcome == Outcome.GOAL
    stage.collisions += int((roll.outcome == Outcome.COLLISION).sum())
    m: Metrics = {
        "iteration": stage.iteration + 1,
        "transitions": int(stage.replay.size[0]),
        "swarm_return": float(roll.returns.mean()),
        "swarm_completeness": float(goal.mean()),
    }
    if stage.replay.size[0] >= max(cs.warmup_transitions, 1):
        done = train(
            stage.agent, stage.replay, stage.guide, stage.rng, cs.online_updates_per_episode
        )
        stage.updates += len(done)
        m["critic_loss"] = float(np.mean([float(s.critic_loss[0]) for s in done]))
    m |= {"updates": stage.updates, "env_steps": stage.env_steps}
    stage.iteration += 1
    return m


def common_iterations(config: RunConfig) -> int:
    """The common stage's length in its own iterations: N_Inc RRG iterations, or the online
    stage's swarm episodes."""
    if config.common.kind is CommonKind.ONLINE:
        return online_episodes(config)
    return config.common.iterations


def run_common_stage(
    scenario: Scenario,
    config: RunConfig,
    out: Path,
    fresh: bool = False,
    stop_after: int | None = None,
    on_iteration: OnStep = None,
    should_stop: ShouldStop = None,
) -> CommonStage | OnlineCommonStage:
    """Lines 3–28, resumable in ``out`` (a checkpoint every ``common.checkpoint_every``).

    ``stop_after`` ends the run after that many iterations in total (the stage resumes from
    its last checkpoint); ``should_stop`` is asked after every iteration: a stop checkpoints
    the iterations done so far and returns."""
    if config.common.kind is CommonKind.ONLINE:
        stage: CommonStage | OnlineCommonStage = OnlineCommonStage(scenario, config)
        step = lambda: online_episode(stage)  # noqa: E731
    else:
        stage = CommonStage(scenario, config)  # line 4: V ← {χ_goal}, E ← {}, B ← {}
        step = lambda: common_iteration(stage)  # noqa: E731
    total = common_iterations(config)
    total = total if stop_after is None else min(stop_after, total)
    run_resumable(
        stage,
        step,
        out,
        out / METRICS_FILE,
        "iteration",
        total,  # lines 5, 28
        config.common.checkpoint_every,
        fresh,
        on_iteration,
        should_stop,
        on_start=lambda: precision.record(out, stage.agent),
        tensorboard=out / "tensorboard" if config.tensorboard else None,
    )
    if stage.iteration >= common_iterations(config):
        log.info("common stage: the %d iterations of its budget", stage.iteration)
    return stage


# ---------------------------------------------------------------------------- line 29
def copy_common(
    scenario: Scenario,
    config: RunConfig,
    common: dict[str, Any],
    uav_ids: list[int],
    store: TransitionStore | None = None,
    guidance: Guidance | None = None,
) -> DecentralizedStage:
    """Line 29, ``Agent_j ← Agent_com`` for the UAVs ``uav_ids``: each agent a copy of the
    common agent's state ``common``, the one seed rule of the swarm, wherever it runs.
    ``store`` and ``guidance``: what the common stage left (ignored without one)."""
    agent = EnsembleDDPG.from_state(common, config.agent, seed=config.seed)
    swarm = agent.replicate(len(uav_ids), seed=config.seed, terms=config.swarm_terms())
    starts = scenario.start_points[uav_ids][:, None, :]
    has_common = config.common.enabled and store is not None and store.size > 0
    return DecentralizedStage(
        scenario,
        config,
        swarm,
        starts,
        store if has_common else None,
        seed=config.seed + 1 + uav_ids[0],
        guidance=guidance,
        uav_ids=uav_ids,
    )


# ----------------------------------------------------------- decentralized stage (30–39)
def decentralized_episode(stage: DecentralizedStage) -> Metrics:
    """One pass of lines 32–38 for all K agents at once (one ensemble): every UAV flies with
    exploration noise into its own buffer, then every agent that is learning trains."""
    t0 = time.perf_counter()
    dc = stage.config.decentralized
    # line 33: B_j ← B is the replay's view of the shared common rows (``stage.replay``)
    roll = fly(
        stage.scenario, stage.config.env, stage.agent, stage.starts, stage.rng, stage.store
    )  # line 34
    t1 = time.perf_counter()
    # a UAV's agent learns once its own buffer holds the warm-up size, until it stops: its
    # updates do not depend on which UAVs share this process
    active = (stage.replay.size >= dc.warmup_transitions) & ~stage.stopped
    if dc.own_until_goal and isinstance(stage.replay, MixedReplay):
        stage.replay.common_only = stage.best_completeness >= 1.0
    losses = []
    if active.any():
        warm = stage.episodes < dc.actor_warmup_episodes
        done = train(
            stage.agent,
            stage.replay,
            stage.guide,
            stage.rng,  # lines 35–37
            dc.updates_per_episode,
            active,
            train_actor=not warm,
        )
        losses = [st.critic_loss[active] for st in done]  # the others' are NaN
        stage.updates += len(done)
    stage.episodes += 1
    m = stage.metrics(roll, losses)
    t2 = time.perf_counter()
    m |= {"rollout_s": round(t1 - t0, 4), "update_s": round(t2 - t1, 4)}
    if dc.eval_every and (stage.episodes % dc.eval_every == 0 or stage.episodes == dc.episodes):
        m |= stage.greedy_metrics()
        stage.judge(*(np.array(m[f"greedy_{x}"]) for x in ("completeness", "return", "length")))
        m |= {
            "kept_swarm_completeness": float(np.clip(stage.best_completeness, 0, 1).mean()),
            "stopped": int(stage.stopped.sum()),
            "eval_s": round(time.perf_counter() - t2, 4),
        } | stage.stop_counts()
    if stage.complete:
        m["stop_reason"] = stage.stop_reason()
        log.info("decentralized stage: %s", m["stop_reason"])
    return m


def run_decentralized_stage(
    stage: DecentralizedStage,
    out: Path,
    fresh: bool = False,
    on_episode: OnStep = None,
    checkpoint_every: int | None = None,
    stop_after: int | None = None,
    should_stop: ShouldStop = None,
    on_start: Callable[[], None] | None = None,
) -> DecentralizedStage:
    """Lines 30–39, resumable from ``out/decentralized``, logging to ``out/train.jsonl``; ends
    early when every UAV has stopped learning (``decentralized.stop_patience``).
    ``should_stop`` is asked after every episode; a stop checkpoints the episodes done so far.
    ``on_start`` runs once the stage is restored (its checkpoint accepted), before an episode."""
    dc = stage.config.decentralized
    total = dc.episodes if stop_after is None else min(dc.episodes, stop_after)  # line 31
    folder = out / "decentralized"

    def started() -> None:
        precision.record(folder, stage.agent)
        log.info("episodes of up to %s", budget_words(stage.scenario, stage.config.env))
        if on_start is not None:
            on_start()

    run_resumable(
        stage,
        lambda: decentralized_episode(stage),
        folder,
        out / TRAIN_LOG,
        "episode",
        total,
        checkpoint_every or dc.checkpoint_every,
        fresh,
        on_episode,
        should_stop,
        done=lambda: stage.done,
        on_start=started,
        tensorboard=out / "tensorboard" if stage.config.tensorboard else None,
    )
    return stage


# ------------------------------------------------------------------------- the whole run
def build_swarm(
    scenario: Scenario,
    config: RunConfig,
    out: Path,
    fresh: bool = False,
    on_iteration: OnStep = None,
    should_stop: ShouldStop = None,
) -> DecentralizedStage | None:
    """The common stage (if enabled), then line 29 for every UAV. None if ``should_stop``
    ended the common stage (checkpointed) before its end."""
    ids = list(range(len(scenario.starts)))
    if not config.common.enabled:
        return copy_common(scenario, config, common_agent(scenario, config).state_dict(), ids)
    stage = run_common_stage(
        scenario, config, out / "common", fresh, on_iteration=on_iteration, should_stop=should_stop
    )
    if stage.iteration < common_iterations(config):
        return None
    guidance = stage.guide.rows() if config.guidance.swarm else None
    return copy_common(
        scenario, config, stage.agent.state_dict(), ids, stage.replay.store, guidance
    )


def run_training(
    scenario: Scenario,
    config: RunConfig,
    out: Path,
    fresh: bool = False,
    on_iteration: OnStep = None,
    on_episode: OnStep = None,
    checkpoint_every: int | None = None,
    stop_after: int | None = None,
    should_stop: ShouldStop = None,
) -> tuple[DecentralizedStage | None, EvalFile | None]:
    """Lines 1–39 (resumable), then the greedy evaluation written to ``out/eval.json``.

    ``config.json`` and ``scenario.json`` are written once both stages have accepted what
    ``out`` holds: a refused resume leaves the run folder as it was. ``should_stop`` is asked
    after every iteration and episode: a stop checkpoints the stage in progress and returns
    without an evaluation (and without a stage if in the common one)."""
    out.mkdir(parents=True, exist_ok=True)
    stage = build_swarm(scenario, config, out, fresh, on_iteration, should_stop)
    if stage is None:
        return None, None

    def record_run() -> None:
        (out / "config.json").write_text(config.model_dump_json(indent=1))
        save_scenario(scenario, out / "scenario.json")

    run_decentralized_stage(
        stage, out, fresh, on_episode, checkpoint_every, stop_after, should_stop, record_run
    )
    if not stage.complete:
        return stage, None
    ev = evaluate(stage)
    write_eval_file(ev, out / "eval.json")
    return stage, ev
