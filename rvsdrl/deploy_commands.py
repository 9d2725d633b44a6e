"""``rvsdrl deploy init DIR``: the secrets of a secured swarm (README: Security)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from common.cli.options import console, fail

deploy_app = typer.Typer(help="Secrets and access policy of a deployment.", no_args_is_help=True)


@deploy_app.command("init")
def init(
    folder: Annotated[Path, typer.Argument(help="Secrets folder (made if missing).")],
    nodes: Annotated[
        int, typer.Option(min=0, help="Node credentials node-0 … node-<N-1> (node ids).")
    ] = 0,
    node: Annotated[
        list[str] | None, typer.Option(help="A node credential of another name (repeatable).")
    ] = None,
    host: Annotated[
        list[str] | None,
        typer.Option(
            help="Name or address at which the router (ground server or rvsdrl router) is"
            " reached, put in its certificate (repeatable; localhost and 127.0.0.1 always)."
        ),
    ] = None,
) -> None:
    """Write (or complete) the project CA, a certificate, key and password for the ground
    server, the router, the monitor and every node, the router's user dictionary and the
    access policy. Secrets are readable by their owner only; a second run adds what is missing
    and replaces nothing."""
    from common.wire.credentials import init_secrets

    try:
        added = init_secrets(folder, nodes, node, host)
    except (ValueError, OSError) as err:
        raise fail(str(err)) from None
    console.print(f"{folder}: added {', '.join(added)}" if added else f"{folder}: nothing to add")
    if host and "router" not in added:
        console.print(
            "[yellow]note:[/] the ground and router certificates exist and were not re-issued"
            " for --host; delete their folders and run this again to re-issue them"
        )
    console.print(
        "copy ca.pem and <name>/ to each machine; the router also needs users.txt and"
        " access.json5; keep ca.key on the machine that adds nodes"
    )
