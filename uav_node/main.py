"""``uav-node``: trains one or many UAVs (one ensemble) from a ground server's common stage.

This release takes the common agent and buffer from the ground server's run folder on disk;
fetching them over Zenoh is the next step of the distributed system.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from common.agent import EnsembleDDPG
from common.checkpoint import load_checkpoint, numpy_of
from common.cli_options import SetOpt, console, fail
from common.config import ConfigError, RunConfig, build_config
from common.eval_file import eval_file_from_rollout, write_eval_file
from common.evaluation import fly
from common.replay import TransitionStore
from common.scenario import Scenario
from uav_node.decentralized import DecentralizedStage, run_decentralized_stage

app = typer.Typer(add_completion=False)


def parse_ids(spec: str, n: int) -> list[int]:
    """``0-24,30,40-41`` → sorted UAV ids, each < n."""
    ids: set[int] = set()
    for part in filter(None, spec.split(",")):
        lo, _, hi = part.partition("-")
        try:
            a, b = int(lo), int(hi or lo)
        except ValueError:
            raise ValueError(
                f"--uav-ids = {spec!r}: {part!r} is not an id or a range a-b"
            ) from None
        if a > b or a < 0 or b >= n:
            raise ValueError(f"--uav-ids = {spec!r}: {part!r} is outside 0-{n - 1}")
        ids.update(range(a, b + 1))
    if not ids:
        raise ValueError(f"--uav-ids = {spec!r} names no UAV")
    return sorted(ids)


@app.command()
def main(
    server: Annotated[Path, typer.Option(help="The ground server's run folder (common stage).")],
    uav_ids: Annotated[
        str, typer.Option("--uav-ids", help="UAVs of this node, e.g. 0-24 or 3,7,9.")
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="This node's folder.")] = Path(
        "runs/node"
    ),
    set_: SetOpt = None,
    fresh: Annotated[
        bool, typer.Option(help="Ignore this node's checkpoint and start over.")
    ] = False,
) -> None:
    """Copy the common agent to each UAV, train them on their own rollouts, evaluate them."""
    found = load_checkpoint(server)
    if found is None or found[1].get("stage") != "common":
        raise fail(f"{server}: no common-stage checkpoint")
    state, meta = found
    try:
        cfg = build_config(RunConfig, overrides=set_, base=meta["config"])
        sc = Scenario.model_validate(meta["scenario"])
        ids = parse_ids(uav_ids, len(sc.starts))
    except (ConfigError, ValueError) as err:
        raise fail(str(err)) from None
    d = sc.dim
    common = EnsembleDDPG(1, d, d + 1, cfg.agent, seed=cfg.seed)
    common.load_state_dict(state["agent"])
    store = TransitionStore.from_state_dict(
        {k.removeprefix("store."): v for k, v in numpy_of(state, "store.").items()}
    )
    starts = sc.start_points[ids][:, None, :]
    stage = DecentralizedStage(
        sc, cfg, common.replicate(len(ids), cfg.seed), starts, store, seed=cfg.seed + 1 + ids[0]
    )
    run_decentralized_stage(stage, out, fresh)
    roll = fly(sc, cfg.env, stage.agent, starts)
    ev = eval_file_from_rollout(
        roll, starts.reshape(-1, d), sc.name or "scenario", cfg.variant, ids
    )
    write_eval_file(ev, out / "eval.json")
    console.print(
        f"UAVs {uav_ids}: completeness {ev.summary.completeness:.2f} → {out / 'eval.json'}"
    )


def run() -> None:
    """Console-script entry point."""
    app()
