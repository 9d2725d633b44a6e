"""``rvsdrl serve RUN``: a finished run folder answers plan queries over Zenoh until stopped."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Annotated

import typer

from common.cli.options import (
    ConnectOpt,
    IdentityOpt,
    LogLevelOpt,
    SecretsOpt,
    SecurityOpt,
    ThreadsOpt,
    ZenohConfigOpt,
    check_endpoints,
    check_listen_free,
    check_zenoh_config,
    console,
    fail,
    get_security,
    keys_for,
    security_settings,
    set_threads,
    setup_logging,
    stop_flag,
)

log = logging.getLogger(__name__)
DEFAULT_SERVE_LISTEN = "tcp/127.0.0.1:7448"


def serve(
    run: Annotated[
        Path, typer.Argument(help="Run folder (train, train-common, launch, experiment).")
    ],
    run_id: Annotated[
        str | None,
        typer.Option(
            "--run-id",
            help="Serve under rvsdrl/<run-id>/ (default: the run folder's name; for a launch"
            " run, the --run-id it trained under is the natural choice).",
        ),
    ] = None,
    listen: Annotated[
        list[str] | None,
        typer.Option(
            help=f"Endpoint of the embedded Zenoh router (repeatable; default"
            f" {DEFAULT_SERVE_LISTEN})."
        ),
    ] = None,
    connect: ConnectOpt = None,
    zenoh_config: ZenohConfigOpt = None,
    security: SecurityOpt = None,
    secrets: SecretsOpt = None,
    identity: IdentityOpt = None,
    log_level: LogLevelOpt = "info",
    threads: ThreadsOpt = 1,
) -> None:
    """Answer plan queries (``rvsdrl plan --connect``) from a trained run folder, and its map,
    until SIGINT or SIGTERM. Embeds a router on --listen, or joins one with --connect."""
    from common.plan_service import PlanService
    from common.swarm import Swarm
    from common.wire.messages import MapMsg, encode
    from common.wire.transport import ConnectStopped, ZenohOpenError, ZenohOptions, open_session
    from common.wire.transport import serve as serve_key

    setup_logging(log_level)
    set_threads(threads)
    keys = keys_for(run_id if run_id is not None else run.resolve().name)
    check_endpoints("--listen", listen)
    check_endpoints("--connect", connect)
    listen = None if connect else listen or [DEFAULT_SERVE_LISTEN]
    if not connect:
        check_listen_free("--listen", listen)
    zconf = check_zenoh_config(zenoh_config)
    sec = get_security(security, secrets, identity, False)
    secured = security_settings(sec, "ground", router=not connect, listen=listen, connect=connect)
    try:
        swarm = Swarm.load(run)
    except (FileNotFoundError, ValueError) as err:
        raise fail(str(err)) from None
    zopts = (
        ZenohOptions(mode="client", connect=connect, config_file=zconf, **secured)
        if connect
        else ZenohOptions(mode="router", listen=listen, config_file=zconf, **secured)
    )
    map_msg = encode(MapMsg(run=keys.prefix, sender="serve", config=swarm.config.model_dump(
        mode="json"), scenario=swarm.scenario.model_dump(mode="json")))  # fmt: skip
    stop = stop_flag()
    try:
        with open_session(zopts, stop) as session:
            service = PlanService(session, keys.plan, keys.prefix, "server")
            service.use(swarm)
            map_queryable = serve_key(session, keys.map, lambda q: map_msg)
            where = ", ".join(connect or listen)
            uavs = f"{swarm.uavs.k} UAVs" if swarm.uavs is not None else "the common agent"
            console.print(f"serving plans of {run} ({uavs}) on {keys.plan} at {where}\n  ask:"
                          f" rvsdrl plan --connect {where.split(',')[0]} --run-id"
                          f" {keys.prefix.split('/', 1)[1]} --start X,Y")  # fmt: skip
            while not stop.wait(1.0):
                pass
            map_queryable.undeclare()
            service.close()
            console.print(f"stopped by {stop.reason}: {service.answered} plan queries answered")
    except ConnectStopped:
        console.print(f"stopped by {stop.reason} while waiting for the router")
    except ZenohOpenError as err:
        raise fail(str(err)) from None
    raise typer.Exit(stop.exit_code())
