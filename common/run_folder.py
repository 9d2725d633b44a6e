"""What a finished (or interrupted) run folder holds, read back: its config, its swarm."""

from __future__ import annotations

import json
from pathlib import Path

from common.checkpoint import load_checkpoint
from common.config import RunConfig
from common.config_migrations import saved_run_config
from common.learning.agent import EnsembleDDPG
from common.sim.eval_file import EvalFile, eval_file_from_rollout
from common.sim.evaluation import fly
from common.sim.scenario import Scenario

SWARM_FOLDERS = ("decentralized", "swarm")  # a training run's checkpoint, a server's assembly


def load_run_config(run: Path) -> RunConfig:
    """The config a training run ran with (its ``config.json``)."""
    cfg_file = run / "config.json"
    if not cfg_file.is_file():
        raise FileNotFoundError(f"{run}: not a training run (no config.json)")
    return RunConfig.model_validate(saved_run_config(json.loads(cfg_file.read_text())))


def load_swarm(run: Path, config: RunConfig) -> EnsembleDDPG:
    """The trained swarm of a run folder: its decentralized-stage checkpoint, or the networks a
    ground server assembled from its nodes (``swarm/``)."""
    for name in SWARM_FOLDERS:
        found = load_checkpoint(run / name)
        if found is not None:
            return EnsembleDDPG.from_state(
                found[0]["agent"], config.agent, terms=config.swarm_terms()
            )
    raise FileNotFoundError(f"{run}: no decentralized-stage checkpoint yet")


def load_swarm_agent(run: Path) -> tuple[RunConfig, EnsembleDDPG]:
    """The trained swarm (config and K-agent ensemble) of a finished or interrupted run."""
    config = load_run_config(run)
    return config, load_swarm(run, config)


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
        roll,
        scenario.start_points,
        scenario.name or "scenario",
        config.variant,
        reading=config.reading.value,
    )
