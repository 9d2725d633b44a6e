"""The training commands of ``rvsdrl``: ``rollout``, ``train-common``, ``train``, ``evaluate``
(registered by ``rvsdrl.cli``), and the tables they print."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import numpy as np
import typer
from rich.table import Table

from common.cli.options import (
    ConfigOpt,
    ScenarioOpt,
    SetOpt,
    VariantOpt,
    check_device,
    console,
    fail,
    get_config,
    get_scenario,
    get_variant_config,
    out_folder,
    set_threads,
    stop_flag,
    stopped,
)
from common.memory import read_memory
from common.sim.routes import budget_words
from common.unseen import UNSEEN_STARTS

if TYPE_CHECKING:
    from common.config import RunConfig
    from common.sim.eval_file import EvalFile
    from common.sim.scenario import Scenario

UnseenOpt = Annotated[
    int,
    typer.Option(
        min=0,
        help="Random starts the swarm was not trained on (reachable, seeded), flown by the"
        " nearest UAV and by the planner after the evaluation: RUN/unseen.json. 0: none.",
    ),
]


def rollout(
    scenario: ScenarioOpt = "default-2d",
    out: Annotated[
        Path, typer.Option("--out", "-o", callback=out_folder, help="Folder for rollout.png.")
    ] = Path("runs/rollout"),
    policy: Annotated[
        str, typer.Option(help="random: uniform actions; straight: longest step towards the goal.")
    ] = "random",
    seed: Annotated[int, typer.Option(help="Seed of the random policy.")] = 0,
    config: ConfigOpt = None,
    set_: SetOpt = None,
) -> None:
    """Roll out a scripted policy from every start; print outcomes and draw the paths."""
    from common.sim.drawing import draw_paths, draw_scenario, new_axes, save_figure
    from rvsdrl.rollout import outcome_counts, random_policy, straight_policy
    from rvsdrl.rollout import rollout as run_rollout

    sc = get_scenario(scenario)
    cfg = get_config(config, set_).env
    if policy == "random":
        pol = random_policy(sc.dim, np.random.default_rng(seed))
    elif policy == "straight":
        pol = straight_policy(sc, cfg)
    else:
        raise fail(f"--policy = {policy!r}: use random or straight")
    res = run_rollout(sc, cfg, pol)
    table = Table(title=f"{policy} policy on {sc.name}")
    for k in ("UAVs", *outcome_counts(res.outcome), "mean return", "mean length", "mean steps"):
        table.add_column(k, justify="right")
    counts = outcome_counts(res.outcome)
    table.add_row(
        str(len(res.paths)), *map(str, counts.values()), f"{res.returns.mean():.3f}",
        f"{res.lengths.mean():.3f}", f"{res.steps.mean():.1f}",
    )  # fmt: skip
    console.print(table)
    if sc.dim <= 3:
        fig, ax = new_axes(sc)
        draw_scenario(ax, sc)
        draw_paths(ax, res.paths)
        ax.set_title(f"{policy} policy: {counts['goal']} of {len(res.paths)} reach the goal")
        console.print(f"wrote {save_figure(fig, out / 'rollout.png')}")


def train_common(
    scenario: ScenarioOpt = "default-2d",
    out: Annotated[
        Path,
        typer.Option(
            "--out", "-o", callback=out_folder, help="Run folder: checkpoint, common.jsonl."
        ),
    ] = Path("runs/common"),
    config: ConfigOpt = None,
    set_: SetOpt = None,
    fresh: Annotated[
        bool, typer.Option(help="Ignore a checkpoint in --out and start over.")
    ] = False,
) -> None:
    """Common training stage: grow the RRG for common.iterations while training the common agent.

    Resumes from the checkpoint in --out after an interruption (same config and scenario).
    """
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    from common.algorithm.algorithm1 import common_iterations, run_common_stage
    from common.checkpoint import CheckpointError

    sc = get_scenario(scenario)
    cfg = get_config(config, set_)
    columns = (TextColumn("common stage"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
               TextColumn("{task.fields[info]}"), TimeRemainingColumn())  # fmt: skip
    with Progress(*columns, console=console) as bar:
        task = bar.add_task("common", total=common_iterations(cfg), info="")

        def show(m: dict) -> None:
            info = _common_info(m)
            if "critic_loss" in m:
                info += f" loss={m['critic_loss']:.3g}"
            bar.update(task, completed=m["iteration"], info=info)

        stop = stop_flag()
        try:
            stage = run_common_stage(sc, cfg, out, fresh=fresh, on_iteration=show,
                                     should_stop=lambda: bool(stop))  # fmt: skip
        except CheckpointError as err:
            raise fail(str(err)) from None
    if stop:
        raise stopped(stop, f"checkpoint of iteration {stage.iteration} in {out}")
    console.print(
        f"common stage done: {stage.rrg.n:,} vertices, {stage.replay.store.size:,} transitions "
        f"({stage.collisions:,} collisions), {stage.updates:,} updates → {out}"
    )


def train(
    variant: VariantOpt = "rvsddpg",
    scenario: ScenarioOpt = "default-2d",
    out: Annotated[
        Path,
        typer.Option(
            "--out", "-o", callback=out_folder, help="Run folder (checkpoints, logs, eval.json)."
        ),
    ] = Path("runs/train"),
    seed: Annotated[
        int | None, typer.Option(help="Seed of the run (default: config's seed, 0).")
    ] = None,
    device: Annotated[
        str | None,
        typer.Option(help="torch device: cpu or cuda[:N] (default: agent.device, cpu)."),
    ] = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    fresh: Annotated[
        bool, typer.Option(help="Ignore checkpoints in --out and start over.")
    ] = False,
    threads: Annotated[
        int | None,
        typer.Option(
            min=1,
            help="CPU threads of torch and of the numba replay kernels (default: torch's, e.g."
            " OMP_NUM_THREADS). Keep threads × runs ≤ cores: oversubscribed, a run slowed ~40×.",
        ),
    ] = None,
    unseen: UnseenOpt = UNSEEN_STARTS,
) -> None:
    """Train a swarm: common stage (if the variant has one), decentralized stage, evaluation.

    Killed and run again with the same arguments, it resumes from its last checkpoints.
    """
    import torch
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    from common.algorithm.algorithm1 import common_iterations, run_training
    from common.checkpoint import CheckpointError

    set_threads(threads or torch.get_num_threads())  # numba as many as torch, not all cores

    if device is not None:
        check_device("--device", device)
    sc = get_scenario(scenario)
    extra = (
        list(set_ or [])
        + ([f"agent.device={device}"] if device is not None else [])
        + ([f"seed={seed}"] if seed is not None else [])
    )
    cfg = get_variant_config(variant, config, extra)
    check_device("agent.device", cfg.agent.device)  # from --config or --set
    columns = (TextColumn("{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
               TextColumn("{task.fields[info]}"), TimeRemainingColumn())  # fmt: skip
    with Progress(*columns, console=console) as bar:
        common = bar.add_task(
            "common stage", total=common_iterations(cfg), info="", visible=cfg.common.enabled
        )
        dec = bar.add_task("decentralized", total=cfg.decentralized.episodes, info="")

        def on_iteration(m: dict) -> None:
            bar.update(common, completed=m["iteration"], info=_common_info(m))

        def on_episode(m: dict) -> None:
            info = f"return={m['swarm_return']:.2f} complete={m['swarm_completeness']:.2f}"
            if "kept_swarm_completeness" in m:
                info += f" kept={m['kept_swarm_completeness']:.2f} stopped={m['stopped']}"
            bar.update(dec, completed=m["episode"], info=info)

        stop = stop_flag()
        try:
            stage, ev = run_training(sc, cfg, out, fresh, on_iteration, on_episode,
                                     should_stop=lambda: bool(stop))  # fmt: skip
        except CheckpointError as err:
            raise fail(str(err)) from None
    if stop:
        where = "the common stage" if stage is None else f"episode {stage.episodes}"
        raise stopped(stop, f"checkpoint of {where} in {out}")
    print_run_end(sc, cfg, stage.stop_reason(), ev, out)
    evaluate_unseen_starts(out, unseen)


def print_run_end(sc: Scenario, cfg: RunConfig, stop_reason: str, ev: EvalFile, out: Path) -> None:
    """What ended each stage, the step budget, and the greedy evaluation."""
    from common.algorithm.algorithm1 import common_iterations

    if cfg.common.enabled:
        console.print(f"common stage: the {common_iterations(cfg):,} iterations of its budget")
    console.print(f"decentralized stage: episodes of up to {budget_words(sc, cfg.env)}")
    console.print(f"decentralized stage: {stop_reason}")
    print_eval(ev)
    console.print(f"wrote {out / 'eval.json'}")


def evaluate_unseen_starts(run: Path, n: int) -> None:
    """Fly ``n`` random starts the swarm was not trained on; print and keep the result."""
    if n <= 0:
        return
    from common.swarm import Swarm
    from common.unseen import evaluate_unseen, unseen_line, write_unseen

    result = evaluate_unseen(Swarm.load(run), n)
    console.print(f"{unseen_line(result)} → {write_unseen(run, result)}")


def _common_info(m: dict) -> str:
    """A common-stage step for the progress bar: graph and buffer (RRG), or the swarm's
    exploring completeness and buffer (online)."""
    if "vertices" in m:
        return f"V={m['vertices']:,} B={m['transitions']:,}"
    return f"complete={m['swarm_completeness']:.2f} B={m['transitions']:,}"


def print_eval(ev) -> None:
    s = ev.summary
    table = Table(title=f"{ev.variant} on {ev.scenario}")
    for col in ("UAVs", "completeness", "mean return", "mean feasible length"):
        table.add_column(col, justify="right")
    length = "—" if s.mean_length_feasible is None else f"{s.mean_length_feasible:.3f}"
    table.add_row(str(len(ev.uavs)), f"{s.completeness:.3f}", f"{s.mean_return:.3f}", length)
    console.print(table)


def print_memory(out: Path) -> None:
    """The launch's memory figures (``out/memory.json``), if it wrote them."""
    m = read_memory(out)
    if m is None or not m.get("uavs"):
        return
    mib = 2.0**20
    table = Table(title="memory (MiB; per UAV: above what a node's UAVs share)")
    for col in ("procs", "UAVs", "peak RSS, all", "RSS/UAV", "ckpt/UAV", "replay/UAV", "agent/UAV"):
        table.add_column(col, justify="right")
    table.add_row(str(m["processes"]), str(m["uavs"]), f"{m['peak_rss_bytes_sum'] / mib:,.0f}",
                  *(f"{m[k] / mib:.2f}" for k in ("rss_bytes_per_uav", "checkpoint_bytes_per_uav",
                                                  "replay_bytes_per_uav", "agent_bytes_per_uav")))  # fmt: skip
    console.print(table)


def evaluate(
    run: Annotated[Path, typer.Argument(help="Run folder written by rvsdrl train.")],
    scenario: Annotated[
        str | None,
        typer.Option(
            "--scenario", "-s", help="Evaluate on this map instead (same number of starts)."
        ),
    ] = None,
    out: Annotated[
        Path | None, typer.Option("--out", "-o", help="Evaluation file (default RUN/eval.json).")
    ] = None,
    unseen: UnseenOpt = UNSEEN_STARTS,
) -> None:
    """Greedy test episode of every UAV; writes the FORMATS.md evaluation file and prints metrics."""
    from common.run_folder import evaluate_run
    from common.sim.eval_file import write_eval_file

    sc = get_scenario(scenario if scenario is not None else str(run / "scenario.json"))
    try:
        ev = evaluate_run(run, sc)
    except (FileNotFoundError, ValueError) as err:
        raise fail(str(err)) from None
    path = write_eval_file(ev, out or run / "eval.json")
    print_eval(ev)
    console.print(f"wrote {path}")
    if scenario is None:  # the random starts are of the run's own map
        evaluate_unseen_starts(run, unseen)
