"""``uav-node``: trains one or many UAVs (one ensemble) of a swarm served over Zenoh."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from common.cli.options import (
    AllowOpenOpt,
    ConnectOpt,
    ConnectTimeoutOpt,
    IdentityOpt,
    LogLevelOpt,
    RunIdOpt,
    SecretsOpt,
    SecurityConfigOpt,
    SecurityOpt,
    SetOpt,
    ThreadsOpt,
    ZenohConfigOpt,
    check_device,
    check_endpoints,
    check_zenoh_config,
    console,
    fail,
    get_security,
    keys_for,
    security_settings,
    set_threads,
    setup_logging,
)
from common.config import ConfigError, RunConfig
from common.config_files import build_config, parse_overrides
from common.wire.keys import check_chunk
from common.wire.transport import (
    DEFAULT_LISTEN,
    StopFlag,
    ZenohOpenError,
    ZenohOptions,
    stop_on_signals,
)
from uav_node.uav_ids import parse_ids

app = typer.Typer(add_completion=False)


def check_overrides(overrides: list[str] | None) -> None:
    """``--set`` over the defaults, before connecting: a malformed pair, an unknown field or a
    bad value fails at once. They apply for real over the server's config once it is fetched;
    only rules across fields (env.step_min ≤ env.step_max, ...) wait for that config."""
    if not overrides:
        return
    try:
        cfg = build_config(RunConfig, overrides=overrides)
    except ConfigError as err:
        if not _only_cross_field_errors(overrides):
            raise fail(str(err)) from None
        return
    check_device("agent.device", cfg.agent.device)


def _only_cross_field_errors(overrides: list[str]) -> bool:
    """Whether the defaults + ``overrides`` break only model-level (cross-field) rules."""
    from pydantic import ValidationError

    try:
        RunConfig.model_validate(parse_overrides(overrides))
    except ValidationError as err:
        return all(len(e["loc"]) <= 1 and e["type"] == "value_error" for e in err.errors())
    except ConfigError:
        return False
    return True


@app.command()
def main(
    uav_ids: Annotated[
        str, typer.Option("--uav-ids", help="UAVs of this node, e.g. 0-24 or 3,7,9.")
    ],
    node_id: Annotated[
        str | None,
        typer.Option("--node-id", help="Name of this node in the swarm; default node-<first id>."),
    ] = None,
    out: Annotated[
        Path | None,
        typer.Option(
            "--out", "-o", help="This node's folder (cache, checkpoint); default runs/<node-id>."
        ),
    ] = None,
    connect: ConnectOpt = None,
    connect_timeout: ConnectTimeoutOpt = None,
    run_id: RunIdOpt = "default",
    set_: SetOpt = None,
    linger: Annotated[
        float,
        typer.Option(min=0, help="Seconds to wait for the server to take the evaluation."),
    ] = 600.0,
    checkpoint_every: Annotated[
        int | None,
        typer.Option(
            min=1,
            help="Episodes between local checkpoints (default: decentralized.checkpoint_every).",
        ),
    ] = None,
    serve_plans: Annotated[
        bool,
        typer.Option(
            help="Once trained, answer plan queries from this node's UAVs (rvsdrl plan --connect"
            " --node ID) until SIGINT/SIGTERM, instead of exiting when the server has the"
            " evaluation.",
        ),
    ] = False,
    lease_ms: Annotated[
        int, typer.Option(min=500, help="Zenoh lease: how soon a frozen node is declared gone.")
    ] = 10_000,
    zenoh_config: ZenohConfigOpt = None,
    security: SecurityOpt = None,
    secrets: SecretsOpt = None,
    identity: IdentityOpt = None,
    allow_open_network: AllowOpenOpt = False,
    security_config: SecurityConfigOpt = None,
    threads: ThreadsOpt = 1,
    log_level: LogLevelOpt = "info",
) -> None:
    """Join the swarm at --connect, fetch map, common weights and buffer, train, evaluate.

    Restarted with the same --out it resumes from its checkpoint (no server needed for that).
    Its reports wait in OUT/outbox/ until the server acknowledges them (sent again after an
    outage, never counted twice).
    --set overrides the server's config for this node (e.g. --set decentralized.episodes=50).
    """
    setup_logging(log_level)
    try:
        ids = parse_ids(uav_ids)
    except ValueError as err:
        raise fail(str(err)) from None
    keys = keys_for(run_id)  # every bad argument fails here, before connecting
    check_endpoints("--connect", connect)
    zconf = check_zenoh_config(zenoh_config)
    check_overrides(set_)
    set_threads(threads)
    name = node_id or f"node-{ids[0]}"
    try:
        check_chunk(name, "--node-id")
    except ValueError as err:
        raise fail(str(err)) from None
    sec = get_security(security, secrets, identity, allow_open_network, security_config)
    connect = connect or [DEFAULT_LISTEN]
    secured = security_settings(sec, name, router=False, connect=connect)
    from uav_node.node import NodeOptions, UavNode  # torch: after every argument is checked

    opts = NodeOptions(
        node_id=name,
        uav_ids=ids,
        out=out or Path("runs") / name,
        keys=keys,
        zenoh=ZenohOptions(
            mode="client",
            connect=connect,
            lease_ms=lease_ms,
            config_file=zconf,
            **secured,
            connect_timeout_s=connect_timeout,
        ),
        overrides=set_,
        linger_s=linger,
        checkpoint_every=checkpoint_every,
        serve_plans=serve_plans,
    )
    stop = StopFlag()
    stop_on_signals(stop)
    try:
        node = UavNode(opts)
        episodes = node.run(stop)
    except (ConfigError, ValueError, ZenohOpenError) as err:
        raise fail(str(err)) from None
    console.print(f"{name}: {episodes} episodes" + (f" (stopped: {stop.reason})" if stop else ""))
    raise typer.Exit(stop.exit_code())


def run() -> None:
    """Console-script entry point."""
    app()


if __name__ == "__main__":
    run()
