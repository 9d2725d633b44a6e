"""``rvsdrl router``: a standalone Zenoh router, for a fleet where the ground server should not
be the hub (the ground server then joins it with ``--connect`` like every UAV node). Outside
open mode it enforces the access policy of ``--secrets`` (README: Security). Runs until SIGINT
or SIGTERM, closes its session on the way out and exits 128 + the signal's number."""

from __future__ import annotations

import logging
from typing import Annotated

import typer

from common.cli.options import (
    AllowOpenOpt,
    IdentityOpt,
    LogLevelOpt,
    SecretsOpt,
    SecurityConfigOpt,
    SecurityOpt,
    ZenohConfigOpt,
    check_endpoints,
    check_listen_free,
    check_zenoh_config,
    fail,
    get_security,
    security_settings,
    setup_logging,
    stop_flag,
)

log = logging.getLogger("rvsdrl.router")


def router(
    listen: Annotated[
        list[str] | None,
        typer.Option(help="Endpoint to listen on (repeatable; default tcp/127.0.0.1:7447)."),
    ] = None,
    zenoh_config: ZenohConfigOpt = None,
    security: SecurityOpt = None,
    secrets: SecretsOpt = None,
    identity: IdentityOpt = None,
    allow_open_network: AllowOpenOpt = False,
    security_config: SecurityConfigOpt = None,
    log_level: LogLevelOpt = "info",
) -> None:
    """A standalone Zenoh router that enforces the swarm's access policy."""
    from common.wire.transport import ZenohOpenError, ZenohOptions, open_session

    setup_logging(log_level)
    listen = listen or ["tcp/127.0.0.1:7447"]
    check_endpoints("--listen", listen)
    check_listen_free("--listen", listen)
    zconf = check_zenoh_config(zenoh_config)
    sec = get_security(security, secrets, identity, allow_open_network, security_config)
    secured = security_settings(sec, "router", router=True, listen=listen)
    stop = stop_flag()
    options = ZenohOptions(mode="router", listen=listen, config_file=zconf, **secured)
    try:
        with open_session(options) as s:
            log.info("router %s listening on %s", s.zid(), ", ".join(listen))
            while not stop.wait(1.0):
                pass
    except ZenohOpenError as err:  # the port is taken, the address is not this machine's, ...
        raise fail(str(err)) from None
    log.info("stopped (%s)", stop.reason)
    raise typer.Exit(stop.exit_code())
