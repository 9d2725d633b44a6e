"""``rvsdrl plan RUN``: paths of a trained swarm from any starts, as a table, JSON or a picture."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import numpy as np
import typer
from rich.table import Table

from common.cli.options import (
    IdentityOpt,
    SecretsOpt,
    SecurityOpt,
    ThreadsOpt,
    console,
    fail,
    get_security,
    security_settings,
    set_threads,
)

SHOWN_ROWS = 20  # the table lists this many starts; the summary counts them all


def parse_point(text: str) -> list[float]:
    """``"1.5,2"`` → ``[1.5, 2.0]`` (a clear error otherwise)."""
    try:
        return [float(x) for x in text.split(",")]
    except ValueError:
        raise fail(
            f"--start {text!r}: give the coordinates as numbers separated by commas"
        ) from None


def read_starts(path: Path) -> list[list[float]]:
    """A JSON list of points, or a scenario-style file (JSON or TOML) with a ``starts`` list."""
    from common.config_files import read_mapping

    try:
        data = json.loads(path.read_text()) if path.suffix.lower() == ".json" else None
    except (OSError, json.JSONDecodeError) as err:
        raise fail(f"--starts {path}: {err}") from None
    if data is None or isinstance(data, dict):
        try:
            data = (data if isinstance(data, dict) else read_mapping(path)).get("starts")
        except ValueError as err:
            raise fail(f"--starts {path}: {err}") from None
    if not isinstance(data, list) or not data:
        raise fail(f"--starts {path}: expected a list of points or an object with 'starts'")
    return data


def plan(
    run: Annotated[
        Path | None,
        typer.Argument(
            help="Run folder (train, train-common, launch, experiment); not with --connect."
        ),
    ] = None,
    start: Annotated[
        list[str] | None, typer.Option("--start", help="A start X,Y[,Z] (repeatable).")
    ] = None,
    starts: Annotated[
        Path | None,
        typer.Option(help="JSON list of points, or a scenario-style file with a 'starts' list."),
    ] = None,
    random: Annotated[
        int, typer.Option("--random", min=0, help="Also N random free starts of the map.")
    ] = 0,
    seed: Annotated[int, typer.Option(help="Seed of --random.")] = 0,
    policy: Annotated[
        str,
        typer.Option(
            help="best[:N] (the shortest reaching path of the N nearest UAVs' policies; where"
            " none reaches the goal, the next 2N, 4N, ..., then a straight join onto a UAV's own"
            " path to the goal), nearest, uav:J or common."
        ),
    ] = "best",
    straighten: Annotated[
        bool,
        typer.Option(
            help="Cut every corner of a reaching path where the straight segment is free (the"
            " policies' paths wiggle); with --connect the serving process does it."
        ),
    ] = False,
    out: Annotated[
        Path | None, typer.Option("--out", "-o", help="paths.json (every path) or paths.png.")
    ] = None,
    connect: Annotated[
        list[str] | None,
        typer.Option(
            "--connect",
            help="Ask a served swarm over Zenoh instead (rvsdrl serve, ground-server or"
            " uav-node --serve-plans), through the router at this endpoint.",
        ),
    ] = None,
    run_id: Annotated[
        str, typer.Option("--run-id", help="With --connect: the run's id.")
    ] = "default",
    node: Annotated[
        str | None, typer.Option(help="With --connect: ask this node's plans, not the server's.")
    ] = None,
    timeout: Annotated[
        float, typer.Option(min=0.1, help="With --connect: seconds to wait.")
    ] = 60.0,
    security: SecurityOpt = None,
    secrets: SecretsOpt = None,
    identity: IdentityOpt = None,
    threads: ThreadsOpt = 1,
) -> None:
    """Plan paths with a trained swarm from any starts: a table, and optionally every path as
    JSON or drawn over the map. Locally from a run folder, or over Zenoh with --connect."""
    if (run is None) == (not connect):
        raise fail("give a run folder, or --connect ENDPOINT --run-id ID (not both)")
    set_threads(threads)
    if connect:
        sec = get_security(security, secrets, identity, False)
        secured = security_settings(sec, "monitor", router=False, connect=connect)
        _plan_remote(connect, run_id, node, timeout, start, starts, random, seed, policy, out,
                     secured, straighten)  # fmt: skip
        return
    from common.swarm import Swarm

    try:
        swarm = Swarm.load(run)
    except (FileNotFoundError, ValueError) as err:
        raise fail(str(err)) from None
    pts = _starts(start, starts, random, seed, swarm.scenario)
    try:
        paths = swarm.plan(pts, policy, straighten=straighten)
    except ValueError as err:
        raise fail(str(err)) from None
    _show(swarm.scenario, paths, out)


def _starts(start, starts, random, seed, scenario) -> list[list[float]]:
    pts = [parse_point(s) for s in start or []] + (read_starts(starts) if starts else [])
    if random:
        if scenario is None:
            raise fail("--random needs the map: the served run answers no map query")
        from common.unseen import random_free_starts

        pts += random_free_starts(scenario, random, seed).tolist()
    if not pts:
        raise fail("no start: give --start X,Y, --starts FILE or --random N")
    return pts


def _show(scenario, paths, out: Path | None) -> None:
    console.print(plan_table(paths))
    if out is not None:
        write_plans(scenario, paths, out)
        console.print(f"wrote {out}")


def _plan_remote(connect, run_id, node, timeout, start, starts, random, seed, policy, out,
                 secured, straighten) -> None:  # fmt: skip
    """``plan --connect``: the map (for --random and pictures) and the plans, over Zenoh (as
    the monitor: a query is a read)."""
    from common.cli.options import check_endpoints, keys_for
    from common.plan_service import PlanError, ask_plan
    from common.sim.scenario import Scenario
    from common.wire.messages import MapMsg
    from common.wire.transport import ZenohOpenError, ZenohOptions, open_session, query

    keys = keys_for(run_id)
    check_endpoints("--connect", connect)
    key = keys.plan if node is None else keys.node_plan(node)
    try:
        with open_session(
            ZenohOptions(mode="client", connect=connect, connect_timeout_s=timeout, **secured)
        ) as session:
            maps = query(session, keys.map, MapMsg, keys.prefix, timeout=min(timeout, 5.0))
            scenario = Scenario.model_validate(maps[0].msg.scenario) if maps else None
            pts = _starts(start, starts, random, seed, scenario)
            paths = ask_plan(session, key, keys.prefix, pts, policy, timeout, straighten)
    except (ZenohOpenError, PlanError, ValueError) as err:
        raise fail(str(err)) from None
    if out is not None and out.suffix.lower() == ".png" and scenario is None:
        raise fail(f"--out {out}: a picture needs the map, and the served run answers no map query")
    _show(scenario, paths, out)


def plan_table(paths) -> Table:
    reached = [p for p in paths if p.outcome == "goal"]
    mean = np.mean([p.length for p in reached]) if reached else float("nan")
    table = Table(title=f"{len(paths)} starts: {len(reached) / len(paths):.3f} reach the goal,"
                        f" mean length of those {mean:.3f}")  # fmt: skip
    for col in ("start", "outcome", "length", "return", "policy"):
        table.add_column(col, justify="right")
    for p in paths[:SHOWN_ROWS]:
        table.add_row(", ".join(f"{x:.2f}" for x in p.start), p.outcome, f"{p.length:.3f}",
                      f"{p.ret:.3f}", p.policy)  # fmt: skip
    if len(paths) > SHOWN_ROWS:
        table.add_row(f"… {len(paths) - SHOWN_ROWS} more", "", "", "", "")
    return table


def write_plans(scenario, paths, out: Path) -> None:
    """``paths.json`` (one entry per start, in order) or a PNG of the paths over the map."""
    if out.suffix.lower() == ".json":
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps([p.as_dict() for p in paths], indent=1))
        return
    if out.suffix.lower() != ".png":
        raise fail(f"--out {out}: use a .json or a .png file")
    from common.sim.drawing import draw_paths, draw_scenario, new_axes, save_figure

    fig, ax = new_axes(scenario)
    draw_scenario(ax, scenario, starts=False)
    colors = ["tab:green" if p.outcome == "goal" else "tab:red" for p in paths]
    draw_paths(ax, [np.array(p.path) for p in paths], colors)
    ax.set_title(f"{len(paths)} planned paths: green reach the goal, red do not")
    save_figure(fig, out)
