"""``ground-server``: the ground server process.

This release runs the common training stage (RRG + common agent) into a run folder, from
which ``uav-node`` processes take the weights and the common buffer; serving them over Zenoh
is the next step of the distributed system.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from common.cli_options import (
    ConfigOpt,
    ScenarioOpt,
    SetOpt,
    console,
    fail,
    get_config,
    get_scenario,
)
from ground_server.common_stage import CheckpointMismatch, run_common_stage

app = typer.Typer(add_completion=False)


@app.command()
def main(
    scenario: ScenarioOpt = "default-2d",
    out: Annotated[Path, typer.Option("--out", "-o", help="Folder of the common stage.")] = Path(
        "runs/server"
    ),
    config: ConfigOpt = None,
    set_: SetOpt = None,
    fresh: Annotated[
        bool, typer.Option(help="Ignore a checkpoint in --out and start over.")
    ] = False,
) -> None:
    """Run (or resume) the common training stage and leave weights + buffer in --out."""
    sc = get_scenario(scenario)
    cfg = get_config(config, set_)
    try:
        stage = run_common_stage(sc, cfg, out, fresh=fresh)
    except CheckpointMismatch as err:
        raise fail(str(err)) from None
    console.print(
        f"common stage: {stage.rrg.n:,} vertices, {stage.replay.store.size:,} transitions → {out}"
    )


def run() -> None:
    """Console-script entry point."""
    app()
