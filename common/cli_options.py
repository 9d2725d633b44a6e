"""Command-line pieces shared by the ``rvsdrl``, ``ground-server`` and ``uav-node`` commands."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from common.config import ConfigError, RunConfig, build_config
from common.default_scenarios import BUILTIN_SCENARIOS
from common.scenario import Scenario, ScenarioError, load_scenario

console = Console()
err_console = Console(stderr=True)

_BUILTINS = ", ".join(BUILTIN_SCENARIOS)
ScenarioArg = Annotated[
    str, typer.Argument(help=f"Scenario JSON/TOML file, or a built-in name: {_BUILTINS}.")
]
ScenarioOpt = Annotated[
    str, typer.Option("--scenario", "-s", help=f"Scenario file or built-in name ({_BUILTINS}).")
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


RunIdOpt = Annotated[
    str,
    typer.Option(
        "--run-id",
        help="Run id: every key expression lives under rvsdrl/<run-id>/ (README: Topics).",
    ),
]
ConnectOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--connect",
        help="Zenoh endpoint of a router to join, e.g. tcp/10.0.0.5:7447 (repeatable).",
    ),
]
LogLevelOpt = Annotated[
    str, typer.Option("--log-level", help="Python log level: debug, info, warning, error.")
]


def keys_for(run_id: str):
    """The key expressions of ``run_id`` (a clear error for an unusable id)."""
    from common.keys import Keys

    try:
        return Keys(f"rvsdrl/{run_id}")
    except ValueError as err:
        raise fail(f"--run-id: {err}") from None


def setup_logging(level: str) -> None:
    import logging

    if level.upper() not in ("DEBUG", "INFO", "WARNING", "ERROR"):
        raise fail(f"--log-level = {level!r}: use debug, info, warning or error")
    logging.basicConfig(
        level=level.upper(), format="%(asctime)s %(name)s %(levelname)s %(message)s"
    )


ThreadsOpt = Annotated[
    int,
    typer.Option(
        "--threads",
        min=1,
        help="CPU threads of this process (torch and the numba replay kernels). Keep"
        " threads × processes ≤ cores: oversubscribed threads slowed training ~45× here.",
    ),
]


def set_threads(n: int) -> None:
    """Threads of torch and of the numba kernels (parallel replay sampling) of this process."""
    import numba
    import torch

    torch.set_num_threads(n)
    numba.set_num_threads(min(n, numba.config.NUMBA_NUM_THREADS))


ZenohConfigOpt = Annotated[
    Path | None,
    typer.Option(
        "--zenoh-config",
        help="Zenoh JSON5 config file (TLS, user/password, access control; see deploy/)."
        " Mode and endpoints given here on the command line win over it.",
    ),
]


VariantOpt = Annotated[
    str,
    typer.Option(
        help="Table I preset: rvsddpg, rvsddpg-fd, rvsddpg-star, ddpg-vs, ddpg-fs-0.6, ddpg-fs-2."
    ),
]


def get_variant_config(variant: str, path: Path | None, overrides: list[str] | None) -> RunConfig:
    """The variant's preset, then the file, then ``--set`` overrides (a clear error if invalid)."""
    from common.variants import variant_config

    try:
        return variant_config(variant, path, overrides)
    except ConfigError as err:
        raise fail(str(err)) from None
