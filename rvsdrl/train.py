"""The whole algorithm in one process: common stage, decentralized stage, evaluation.

The distributed system runs exactly these stage functions, split over a ground server and UAV
nodes. Folder layout of a run: ``common/`` (common-stage checkpoint and ``common.jsonl``),
``decentralized/`` (swarm checkpoint), ``train.jsonl`` (per-episode swarm metrics),
``eval.json`` (FORMATS.md evaluation), ``config.json``.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

from common.agent import EnsembleDDPG
from common.config import RunConfig
from common.eval_file import EvalFile, eval_file_from_rollout, write_eval_file
from common.evaluation import fly
from common.scenario import Scenario, save_scenario
from ground_server.common_stage import run_common_stage
from uav_node.decentralized import DecentralizedStage, run_decentralized_stage


def build_swarm(
    scenario: Scenario, config: RunConfig, out: Path, fresh: bool = False,
    on_iteration: Callable[[dict[str, Any]], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> DecentralizedStage | None:  # fmt: skip
    """Run (or resume) the common stage if enabled, then give every UAV a copy (line 29).
    None if ``should_stop`` ended the common stage (checkpointed) before its end."""
    d, n = scenario.dim, len(scenario.starts)
    if config.common.enabled:
        common = run_common_stage(scenario, config, out / "common", fresh,
                                  on_iteration=on_iteration, should_stop=should_stop)  # fmt: skip
        if common.iteration < config.common.iterations:
            return None
        agent, store = common.agent, common.replay.store
        guidance = common.guidance() if config.decentralized.graph_guidance else None
    else:
        agent, store, guidance = (
            EnsembleDDPG(1, d, d + 1, config.agent, seed=config.seed),
            None,
            None,
        )
    swarm = agent.replicate(n, seed=config.seed, config=config.swarm_agent())
    starts = scenario.start_points[:, None, :]
    return DecentralizedStage(scenario, config, swarm, starts, common=store, seed=config.seed + 1,
                              guidance=guidance)  # fmt: skip


def run_training(
    scenario: Scenario, config: RunConfig, out: Path, fresh: bool = False,
    on_iteration: Callable[[dict[str, Any]], None] | None = None,
    on_episode: Callable[[dict[str, Any]], None] | None = None,
    checkpoint_every: int | None = None, stop_after: int | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> tuple[DecentralizedStage | None, EvalFile | None]:  # fmt: skip
    """Both stages (resumable), then the greedy evaluation written to ``out/eval.json``.

    ``should_stop`` is asked after every iteration and episode: a stop checkpoints the stage in
    progress and returns without an evaluation (and without a stage if in the common one)."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(config.model_dump_json(indent=1))
    save_scenario(scenario, out / "scenario.json")
    stage = build_swarm(scenario, config, out, fresh, on_iteration, should_stop)
    if stage is None:
        return None, None
    run_decentralized_stage(stage, out, fresh, on_episode, checkpoint_every, stop_after,
                            should_stop)  # fmt: skip
    if stage.episodes < config.decentralized.episodes:
        return stage, None
    return stage, evaluate_stage(stage, scenario_name=scenario.name or "scenario", out=out)


def evaluate_stage(
    stage: DecentralizedStage, scenario_name: str, out: Path | None = None
) -> EvalFile:
    """Greedy episode of every UAV from its start; FORMATS.md evaluation (written to out)."""
    roll = fly(stage.scenario, stage.config.env, stage.agent, stage.starts)
    ev = eval_file_from_rollout(roll, stage.starts.reshape(-1, stage.scenario.dim), scenario_name,
                                stage.config.variant)  # fmt: skip
    if out is not None:
        write_eval_file(ev, out / "eval.json")
    return ev


def load_swarm_agent(run: Path) -> tuple[RunConfig, EnsembleDDPG]:
    """The trained swarm (config and K-agent ensemble) of a finished or interrupted run."""
    from common.checkpoint import load_checkpoint

    cfg_file = run / "config.json"
    if not cfg_file.is_file():
        raise FileNotFoundError(f"{run}: not a training run (no config.json)")
    config = RunConfig.model_validate_json(cfg_file.read_text())
    # a training run's checkpoint, or the networks a ground server assembled from its nodes
    found = load_checkpoint(run / "decentralized") or load_checkpoint(run / "swarm")
    if found is None:
        raise FileNotFoundError(f"{run}: no decentralized-stage checkpoint yet")
    state, meta = found
    actor_w = state["agent"]["actor"]["weights.0"]
    agent = EnsembleDDPG(meta["agents"], actor_w.shape[1], state["agent"]["actor"][
        f"weights.{len(config.agent.hidden)}"].shape[2], config.agent)  # fmt: skip
    if "actor_opt" in state["agent"]:
        agent.load_state_dict(state["agent"])
    else:
        agent.actor.load_state_dict(state["agent"]["actor"])
        agent.critics.load_state_dict(state["agent"]["critics"])
    return config, agent


def evaluate_run(run: Path, scenario: Scenario) -> EvalFile:
    """Greedy evaluation of a trained swarm on ``scenario`` (same number of starts)."""
    config, agent = load_swarm_agent(run)
    if len(scenario.starts) != agent.k:
        raise ValueError(
            f"{scenario.name}: {len(scenario.starts)} starts, the swarm has {agent.k} UAVs"
        )
    starts = scenario.start_points[:, None, :]
    roll = fly(scenario, config.env, agent, starts)
    return eval_file_from_rollout(
        roll, scenario.start_points, scenario.name or "scenario", config.variant
    )
