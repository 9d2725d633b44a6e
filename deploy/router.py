"""A standalone Zenoh router in Python, for a fleet where the ground server should not be the hub.

    python deploy/router.py --listen tls/0.0.0.0:7447 --security tls --secrets DIR

It enforces the access policy of ``DIR`` (``rvsdrl deploy init``) outside open mode.
The ground server then joins it with ``--connect tcp/ROUTER:7447`` like every UAV node. Runs
until SIGINT/SIGTERM and closes its session on the way out.
"""

from __future__ import annotations

import argparse
import logging
import sys

import typer

from common.cli.options import (
    check_endpoints,
    check_listen_free,
    check_zenoh_config,
    get_security,
    security_settings,
)
from common.wire.transport import (
    StopFlag,
    ZenohOpenError,
    ZenohOptions,
    open_session,
    stop_on_signals,
)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--listen", action="append", help="Endpoint to listen on (repeatable).")
    ap.add_argument("--zenoh-config", help="Zenoh JSON5 config (TLS, auth); --listen wins over it.")
    ap.add_argument("--security", help="open (default), password, tls or tls-password.")
    ap.add_argument("--secrets", help="Secrets folder of `rvsdrl deploy init`.")
    ap.add_argument("--identity", help="Whose certificate in --secrets (default: router).")
    ap.add_argument("--allow-open-network", action="store_true", help="open mode off loopback.")
    ap.add_argument("--security-config", help="File of the security fields.")
    args = ap.parse_args()
    logging.basicConfig(level="INFO", format="%(asctime)s %(name)s %(message)s")
    listen = args.listen or ["tcp/127.0.0.1:7447"]
    try:  # a bad argument: one "error: ..." line (printed by fail) and exit code 2
        check_endpoints("--listen", listen)
        check_listen_free("--listen", listen)
        zconf = check_zenoh_config(args.zenoh_config)
        sec = get_security(args.security, args.secrets, args.identity, args.allow_open_network,
                           args.security_config)  # fmt: skip
        extra = security_settings(sec, "router", router=True, listen=listen)
    except typer.Exit as exit_:
        sys.exit(exit_.exit_code)
    stop = StopFlag()
    stop_on_signals(stop)
    options = ZenohOptions(mode="router", listen=listen, config_file=zconf, extra=extra)
    try:
        with open_session(options) as s:
            logging.getLogger("rvsdrl.router").info("router %s listening on %s", s.zid(), listen)
            while not stop.wait(1.0):
                pass
    except ZenohOpenError as err:  # the port is taken, the address is not this machine's, ...
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    logging.getLogger("rvsdrl.router").info("stopped (%s)", stop.reason)
    sys.exit(stop.exit_code())


if __name__ == "__main__":
    main()
