"""``rvsdrl scenario check|show|export``: validate, draw and write scenario files."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import numpy as np
import typer
from rich.table import Table

from common.cli.options import ScenarioArg, console, fail, get_scenario
from common.config import EnvConfig
from common.sim.scenario import Scenario, save_scenario

scenario_app = typer.Typer(help="Check, draw and export scenario files.", no_args_is_help=True)


def scenario_summary(sc: Scenario) -> Table:
    """A one-screen rich table describing a scenario."""
    from common.sim.path_score import path_return

    table = Table(title=f"scenario {sc.name or ''}", show_header=False)
    table.add_row("dim", str(sc.dim))
    table.add_row("bounds", "  ".join(f"[{lo:g}, {hi:g}]" for lo, hi in sc.bounds))
    table.add_row("obstacles", f"{len(sc.obstacles)} balls, radii {_range(sc.obstacle_radii)}")
    table.add_row("goal", f"centre {sc.goal.center}, radius {sc.goal.radius:g}")
    table.add_row("starts", f"{len(sc.starts)} UAVs")
    d_goal = np.linalg.norm(sc.start_points - sc.goal_center, axis=1)
    table.add_row("start → goal", f"straight-line distance {_range(d_goal)}")
    blocked = sum(
        path_return(np.stack([p, sc.goal_center]), sc, EnvConfig()).outcome.label != "goal"
        for p in sc.start_points
    )
    table.add_row(
        "blocked", f"{blocked} of {len(sc.starts)} straight lines to the goal hit something"
    )
    free = sc.free_volume_estimate(50_000)
    table.add_row("free volume", f"{free:.3g} of {np.prod(sc.high - sc.low):.3g} (Monte Carlo)")
    return table


def _range(v: np.ndarray) -> str:
    return "—" if len(v) == 0 else f"{v.min():.3g} – {v.max():.3g}"


@scenario_app.command("check")
def scenario_check(file: ScenarioArg) -> None:
    """Validate a scenario against FORMATS.md and print a summary (exit code 2 on error)."""
    console.print(scenario_summary(get_scenario(file)))


@scenario_app.command("show")
def scenario_show(
    file: ScenarioArg,
    out: Annotated[Path, typer.Option("--out", "-o", help="PNG file to write.")] = Path(
        "scenario.png"
    ),
) -> None:
    """Draw a scenario (obstacles, goal, starts) to a PNG file."""
    from common.sim.drawing import draw_scenario, new_axes, save_figure

    sc = get_scenario(file)
    fig, ax = new_axes(sc)
    draw_scenario(ax, sc)
    ax.set_title(sc.name or str(file))
    try:
        path = save_figure(fig, out)
    except OSError as err:
        raise fail(f"cannot write {out}: {err.strerror or err}") from None
    except ValueError as err:  # matplotlib: an image format it does not know
        raise fail(f"--out = {str(out)!r}: {err}") from None
    console.print(f"wrote {path}")


@scenario_app.command("export")
def scenario_export(
    name: ScenarioArg,
    out: Annotated[Path, typer.Argument(help="JSON file to write.")],
) -> None:
    """Write a scenario (e.g. a built-in one) as a FORMATS.md JSON file."""
    sc = get_scenario(name)
    try:
        save_scenario(sc, out)
    except OSError as err:
        raise fail(f"cannot write {out}: {err.strerror or err}") from None
    console.print(f"wrote {out}")


@scenario_app.command("generate")
def scenario_generate(
    out: Annotated[Path, typer.Argument(help="JSON file to write.")],
    kind: Annotated[
        str,
        typer.Option(
            help="discs (random balls), walls (walls with gaps), dense (discs r 0.3-0.6 with"
            " passages down to 0.2), maze (walls whose gaps alternate ends) or cup (a cup"
            " around the goal, open away from the starts)."
        ),
    ] = "discs",
    dim: Annotated[int, typer.Option(min=2, help="Dimension of the box.")] = 2,
    extent: Annotated[
        str | None,
        typer.Option(help="The box's side per axis, e.g. 16,10 (default 10 on every axis)."),
    ] = None,
    seed: Annotated[int, typer.Option(help="Seed: the same arguments give the same map.")] = 0,
    obstacles: Annotated[
        int | None,
        typer.Option(
            min=1,
            help="discs, dense: balls (sparse 11 … dense 40; default 11); walls, maze: walls"
            " (default 2); cup: balls scattered besides the cup (default 11).",
        ),
    ] = None,
    starts: Annotated[
        str,
        typer.Option(
            help="spread over the free space, clustered, or far (beyond 0.6 of the diagonal"
            " from the goal, the straight line to it blocked)."
        ),
    ] = "spread",
    uavs: Annotated[
        int, typer.Option(min=1, help="Number of starts (each checked to reach the goal).")
    ] = 100,
) -> None:
    """Generate a seeded map of a family (docs/FORMATS.md); every start reaches the goal."""
    from common.sim.map_families import MapSpec, generate

    try:
        box = tuple(float(v) for v in extent.split(",")) if extent else ()
    except ValueError:
        raise fail(f"--extent = {extent!r}: give the sides as numbers, e.g. 16,10") from None
    try:
        count = obstacles if obstacles is not None else (2 if kind in ("walls", "maze") else 11)
        sc = generate(MapSpec(kind, dim, seed, count, starts, uavs, extent=box))
    except ValueError as err:
        raise fail(str(err)) from None
    _write(sc, out)


@scenario_app.command("suite")
def scenario_suite(
    out: Annotated[
        Path, typer.Argument(help="Folder: OUT/tuning/*.json, OUT/held-out/*.json.")
    ] = Path("scenarios/suite"),
) -> None:
    """Write the fixed suite of tuning and held-out maps (the SUITE table of
    common/sim/map_families.py)."""
    from common.sim.map_families import SUITE, generate

    for part, specs in SUITE.items():
        try:
            (out / part).mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise fail(f"cannot write {out / part}: {err.strerror}") from None
        for spec in specs:
            _write(generate(spec), out / part / f"{spec.name}.json")


@scenario_app.command("schema")
def scenario_schema() -> None:
    """The scenario file format (docs/FORMATS.md) as a JSON schema."""
    import json

    print(json.dumps(Scenario.model_json_schema(), indent=1))


def _write(sc: Scenario, out: Path) -> None:
    try:
        save_scenario(sc, out)
    except OSError as err:
        raise fail(f"cannot write {out}: {err.strerror}") from None
    console.print(f"wrote {out} ({len(sc.obstacles)} obstacles, {len(sc.starts)} starts)")
