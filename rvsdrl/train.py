"""The whole algorithm in one process: common stage, decentralized stage, evaluation.

The distributed system runs exactly these stage functions, split over a ground server and UAV
nodes. Folder layout of a run: ``common/`` (common-stage checkpoint and ``common.jsonl``),
``decentralized/`` (swarm checkpoint), ``train.jsonl`` (per-episode swarm metrics),
``eval.json`` (FORMATS.md evaluation), ``config.json``.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from common.config import RunConfig, saved_run_config
from common.learning.agent import EnsembleDDPG, load_swarm
from common.sim.eval_file import EvalFile, eval_file_from_rollout, write_eval_file
from common.sim.evaluation import fly
from common.sim.scenario import Scenario, save_scenario
from ground_server.common_stage import common_agent, common_iterations, run_common_stage
from uav_node.decentralized import (
    DecentralizedStage,
    evaluate,
    run_decentralized_stage,
)


def build_swarm(
    scenario: Scenario, config: RunConfig, out: Path, fresh: bool = False,
    on_iteration: Callable[[dict[str, Any]], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
) -> DecentralizedStage | None:  # fmt: skip
    """Run (or resume) the common stage if enabled, then give every UAV a copy (line 29).
    None if ``should_stop`` ended the common stage (checkpointed) before its end."""
    n = len(scenario.starts)
    if not config.common.enabled:
        common = common_agent(scenario, config).state_dict()
        return DecentralizedStage.from_common(scenario, config, common, list(range(n)))
    stage = run_common_stage(scenario, config, out / "common", fresh, on_iteration=on_iteration,
                             should_stop=should_stop)  # fmt: skip
    if stage.iteration < common_iterations(config):
        return None
    guidance = stage.guidance() if config.guidance.swarm else None
    return DecentralizedStage.from_common(scenario, config, stage.agent.state_dict(),
                                          list(range(n)), stage.replay.store, guidance)  # fmt: skip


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
    if not stage.complete:
        return stage, None
    ev = evaluate(stage)
    write_eval_file(ev, out / "eval.json")
    return stage, ev


def load_run_config(run: Path) -> RunConfig:
    """The config a training run ran with (its ``config.json``)."""
    cfg_file = run / "config.json"
    if not cfg_file.is_file():
        raise FileNotFoundError(f"{run}: not a training run (no config.json)")
    return RunConfig.model_validate(saved_run_config(json.loads(cfg_file.read_text())))


def load_swarm_agent(run: Path) -> tuple[RunConfig, EnsembleDDPG]:
    """The trained swarm (config and K-agent ensemble) of a finished or interrupted run."""
    config = load_run_config(run)
    return config, load_swarm(run, config.agent)


def evaluate_run(run: Path, scenario: Scenario) -> EvalFile:
    """Greedy evaluation of a trained swarm on ``scenario`` (same number of starts)."""
    config, agent = load_swarm_agent(run)
    if len(scenario.starts) != agent.k:
        raise ValueError(
            f"{scenario.name}: {len(scenario.starts)} starts, the swarm has {agent.k} UAVs"
        )
    starts = scenario.start_points[:, None, :]
    roll = fly(scenario, config.env, agent, starts)
    return eval_file_from_rollout(roll, scenario.start_points, scenario.name or "scenario",
                                  config.variant, reading=config.reading.value)  # fmt: skip
