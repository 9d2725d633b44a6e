"""Command-line pieces shared by the ``rvsdrl``, ``ground-server`` and ``uav-node`` commands."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from common.config import ConfigError, RunConfig, build_config
from common.scenario import Scenario, ScenarioError, load_scenario

console = Console()
err_console = Console(stderr=True)

ScenarioArg = Annotated[
    str, typer.Argument(help="Scenario JSON/TOML file, or a built-in name: default-2d, default-3d.")
]
ScenarioOpt = Annotated[
    str,
    typer.Option(
        "--scenario", "-s", help="Scenario file or built-in name (default-2d, default-3d)."
    ),
]
ConfigOpt = Annotated[
    Path | None,
    typer.Option(
        "--config",
        "-c",
        help="Run config file (JSON or TOML) with sections env, agent, replay, common, decentralized.",
    ),
]
SetOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--set", help="Override one config field, e.g. --set env.gamma0=0.98 (repeatable)."
    ),
]


def fail(message: str) -> typer.Exit:
    """Print an error on stderr and return the exit (code 2) for the caller to raise."""
    err_console.print(f"[bold red]error:[/] {message}", highlight=False)
    return typer.Exit(code=2)


def get_scenario(name: str) -> Scenario:
    try:
        return load_scenario(name)
    except ScenarioError as err:
        raise fail(str(err)) from None


def get_config(path: Path | None, overrides: list[str] | None) -> RunConfig:
    try:
        return build_config(RunConfig, path, overrides)
    except ConfigError as err:
        raise fail(str(err)) from None
