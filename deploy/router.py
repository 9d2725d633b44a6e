"""A standalone Zenoh router in Python, for a fleet where the ground server should not be the hub.

    python deploy/router.py --listen tcp/0.0.0.0:7447 [--zenoh-config deploy/router-auth.json5]

The ground server then joins it with ``--connect tcp/ROUTER:7447`` like every UAV node. Runs
until SIGINT/SIGTERM and closes its session on the way out.
"""

from __future__ import annotations

import argparse
import logging
import sys

import typer

from common.cli.options import check_endpoints, check_listen_free, check_zenoh_config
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
    args = ap.parse_args()
    listen = args.listen or ["tcp/0.0.0.0:7447"]
    try:  # a bad argument: one "error: ..." line (printed by fail) and exit code 2
        check_endpoints("--listen", listen)
        check_listen_free("--listen", listen)
        zconf = check_zenoh_config(args.zenoh_config)
    except typer.Exit as exit_:
        sys.exit(exit_.exit_code)
    logging.basicConfig(level="INFO", format="%(asctime)s %(name)s %(message)s")
    stop = StopFlag()
    stop_on_signals(stop)
    try:
        with open_session(ZenohOptions(mode="router", listen=listen, config_file=zconf)) as s:
            logging.getLogger("rvsdrl.router").info("router %s listening on %s", s.zid(), listen)
            while not stop.wait(1.0):
                pass
    except ZenohOpenError as err:  # the port is taken, the address is not this machine's, ...
        print(f"error: {err}", file=sys.stderr)
        sys.exit(2)
    logging.getLogger("rvsdrl.router").info("stopped (%s)", stop.reason)


if __name__ == "__main__":
    main()
