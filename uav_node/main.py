"""``uav-node``: trains one or many UAVs (one ensemble) of a swarm served over Zenoh."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from common.cli_options import (
    ConnectOpt,
    LogLevelOpt,
    RunIdOpt,
    SetOpt,
    ThreadsOpt,
    ZenohConfigOpt,
    console,
    fail,
    keys_for,
    set_threads,
    setup_logging,
)
from common.config import ConfigError
from common.transport import DEFAULT_LISTEN, StopFlag, ZenohOptions, stop_on_signals
from uav_node.node import NodeOptions, UavNode, parse_ids

app = typer.Typer(add_completion=False)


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
    lease_ms: Annotated[
        int, typer.Option(min=500, help="Zenoh lease: how soon a frozen node is declared gone.")
    ] = 10_000,
    zenoh_config: ZenohConfigOpt = None,
    threads: ThreadsOpt = 1,
    log_level: LogLevelOpt = "info",
) -> None:
    """Join the swarm at --connect, fetch map, common weights and buffer, train, evaluate.

    Restarted with the same --out it resumes from its checkpoint (no server needed for that).
    --set overrides the server's config for this node (e.g. --set decentralized.episodes=50).
    """
    setup_logging(log_level)
    set_threads(threads)
    zconf = str(zenoh_config) if zenoh_config else None
    try:
        ids = parse_ids(uav_ids)
    except ValueError as err:
        raise fail(str(err)) from None
    name = node_id or f"node-{ids[0]}"
    opts = NodeOptions(
        node_id=name, uav_ids=ids, out=out or Path("runs") / name, keys=keys_for(run_id),
        zenoh=ZenohOptions(mode="client", connect=connect or [DEFAULT_LISTEN], lease_ms=lease_ms,
                           config_file=zconf),
        overrides=set_, linger_s=linger, checkpoint_every=checkpoint_every,
    )  # fmt: skip
    stop = StopFlag()
    stop_on_signals(stop)
    try:
        node = UavNode(opts)
        episodes = node.run(stop)
    except (ConfigError, ValueError) as err:
        raise fail(str(err)) from None
    console.print(f"{name}: {episodes} episodes" + (f" (stopped: {stop.reason})" if stop else ""))


def run() -> None:
    """Console-script entry point."""
    app()


if __name__ == "__main__":
    run()
