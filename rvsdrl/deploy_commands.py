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


@deploy_app.command("drill")
def drill(
    out: Annotated[Path, typer.Argument(help="Folder for the logs, secrets and results.")],
    security: Annotated[
        str, typer.Option(help="tls, tls-password, password or open (on the hosts' addresses).")
    ] = "tls",
    lease_ms: Annotated[int, typer.Option(min=500, help="The nodes' Zenoh lease.")] = 2000,
    cut_s: Annotated[
        float, typer.Option(min=0.5, help="How long node-1's link is cut (beyond the lease).")
    ] = 6.0,
    delay_ms: Annotated[float, typer.Option(min=0, help="node-0's link delay, each way.")] = 50.0,
    loss_pct: Annotated[
        float, typer.Option(min=0, max=50, help="node-0's link loss, per frame, each way.")
    ] = 5.0,
    timeout: Annotated[float, typer.Option(min=10, help="Seconds allowed to each wait.")] = 120.0,
) -> None:
    """An outage drill on three hosts made here (network namespaces; needs root and iproute2):
    the ground server and two nodes over their own links, one link delayed and lossy, one cut
    for longer than the lease, the server killed and restarted, then stopped. Prints what
    happened and whether the server's metrics log holds every episode of every UAV exactly
    once; exits 1 if a check fails."""
    from rich.table import Table

    from rvsdrl.drill import DrillOptions, run_drill
    from rvsdrl.hosts import HostsError

    if security not in ("tls", "tls-password", "password", "open"):
        raise fail(f"--security = {security!r}: use tls, tls-password, password or open")
    opts = DrillOptions(out=out, lease_ms=lease_ms, cut_s=cut_s, delay_ms=delay_ms,
                        loss_pct=loss_pct, timeout_s=timeout, security=security)  # fmt: skip
    try:
        result = run_drill(opts)
    except (HostsError, TimeoutError) as err:
        raise fail(f"{err} (logs in {out})") from None
    table = Table("what happened", "s")
    for what, seconds in result.phases:
        table.add_row(what, f"{seconds:.1f}" if seconds else "")
    console.print(table)
    checks = Table("check", "", "detail")
    for what, ok, detail in result.checks:
        checks.add_row(what, "[green]ok[/]" if ok else "[red]FAILED[/]", detail)
    console.print(checks)
    raise typer.Exit(0 if result.ok else 1)
