"""``rvsdrl monitor``: a live table of a running swarm (or one JSON snapshot for scripts)."""

from __future__ import annotations

import json
import time
from typing import Any

from rich.console import Group
from rich.live import Live
from rich.table import Table
from rich.text import Text

from common.wire.keys import Keys
from common.wire.swarm_view import SwarmObserver
from common.wire.transport import StopFlag, ZenohOptions, open_session


def _fmt(x: float | None, spec: str = ".2f") -> str:
    return "—" if x is None else format(x, spec)


def render(snap: dict[str, Any], max_rows: int = 40) -> Group:
    """The monitor's picture of a ``SwarmView.snapshot()``."""
    head = Text.assemble(
        ("stage ", "bold"),
        f"{snap['stage']} ({snap['progress']:.0%})  ",
        ("server ", "bold"),
        "up" if snap["server_alive"] else "DOWN",
        "  ",
        ("UAVs alive ", "bold"),
        f"{snap['uavs_alive']}/{snap['n_uavs']}  ",
        ("evaluated ", "bold"),
        f"{snap['evaluated']}  ",
        ("swarm return ", "bold"),
        _fmt(snap["swarm_return"]),
        "  ",
        ("completeness ", "bold"),
        _fmt(snap["swarm_completeness"]),
    )
    nodes = Table(title="nodes", expand=False)
    for col in ("node", "alive", "state", "UAVs", "reports (unacknowledged)", "dropped"):
        nodes.add_column(col)
    for name, n in snap["nodes"].items():
        ids = n["uav_ids"]
        span = f"{ids[0]}–{ids[-1]} ({len(ids)})" if ids else "—"
        nodes.add_row(
            name,
            "yes" if n["alive"] else "[red]no",
            n["state"],
            span,
            f"{n['reports']} ({n['unacknowledged']})",
            str(sum(n["dropped"].values())),
        )
    uavs = Table(title="UAVs", expand=False)
    for col in ("uav", "node", "alive", "episode", "return", "completeness", "last seen"):
        uavs.add_column(col, justify="right")
    for u in snap["uavs"][:max_rows]:
        seen = "—" if u["last_seen_s"] is None else f"{u['last_seen_s']:.1f} s"
        uavs.add_row(
            str(u["uav_id"]),
            u["node"],
            "yes" if u["alive"] else "[red]no",
            str(u["episode"]),
            _fmt(u["return"]),
            _fmt(u["completeness"]),
            seen,
        )
    if len(snap["uavs"]) > max_rows:
        uavs.caption = f"… {len(snap['uavs']) - max_rows} more (use --json for all)"
    return Group(head, nodes, uavs)


def run_monitor(
    keys: Keys,
    connect: list[str],
    once: bool = False,
    as_json: bool = False,
    wait: float = 2.0,
    interval: float = 0.5,
    stop: StopFlag | None = None,
    config_file: str | None = None,
    secured: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Watch the swarm until ``stop`` (or for ``wait`` seconds with ``once``); last snapshot.

    ``config_file``: a Zenoh JSON5 config; ``secured``: the security mode's ``ZenohOptions``
    fields (``common.cli.options.security_settings``) to join a secured deployment.
    """
    stop = stop or StopFlag()
    opts = ZenohOptions(
        mode="client",
        connect=connect,
        connect_timeout_s=5.0,
        config_file=config_file,
        **(secured or {}),
    )
    with open_session(opts) as session:
        obs = SwarmObserver(session, keys)
        try:
            if once:
                end = time.monotonic() + wait  # liveliness history and one status round
                while time.monotonic() < end and not stop:
                    obs.update(0.1)
                snap = obs.view.snapshot()
                if as_json:
                    print(json.dumps(snap, indent=1))
                else:
                    from rich.console import Console

                    Console().print(render(snap))
                return snap
            with Live(render(obs.view.snapshot()), refresh_per_second=4) as live:
                while not stop:
                    obs.update(interval)
                    live.update(render(obs.view.snapshot()))
            return obs.view.snapshot()
        finally:
            obs.close()
