"""``rvsdrl``: thin typer commands over plain functions (each command parses and delegates)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from common.cli.options import (
    RRT_BUDGET_S,
    IdentityOpt,
    RunIdOpt,
    ScenarioOpt,
    SecretsOpt,
    SecurityConfigOpt,
    SecurityOpt,
    SetOpt,
    VariantOpt,
    ZenohConfigOpt,
    check_endpoints,
    check_zenoh_config,
    console,
    fail,
    get_scenario,
    get_security,
    get_variant_config,
    keys_for,
    out_folder,
    security_settings,
)
from rvsdrl import plan_command, router_command, serve_command, train_commands
from rvsdrl.config_commands import config_app
from rvsdrl.deploy_commands import deploy_app
from rvsdrl.scenario_commands import scenario_app

app = typer.Typer(
    help="RVSDRL swarm planner: scenarios, training (common + decentralized stages), evaluation, reports.",
    no_args_is_help=True,
    add_completion=False,
)


def _print_version(value: bool) -> None:
    if value:
        from importlib.metadata import version

        console.print(f"rvsdrl {version('rvsdrl')}")
        raise typer.Exit()


@app.callback()
def _options(
    version: Annotated[
        bool,
        typer.Option(
            "--version", callback=_print_version, is_eager=True, help="Print the version and exit."
        ),
    ] = False,
) -> None:
    """RVSDRL swarm planner: scenarios, training (common + decentralized stages), evaluation,
    reports."""


app.add_typer(scenario_app, name="scenario")
app.command()(train_commands.rollout)
app.command("train-common")(train_commands.train_common)
app.command()(train_commands.train)
app.command()(train_commands.evaluate)
app.command()(plan_command.plan)
app.command()(serve_command.serve)
app.command()(router_command.router)
app.add_typer(config_app, name="config")
app.add_typer(deploy_app, name="deploy")


@app.command()
def steps(
    run: Annotated[
        Path, typer.Argument(help="A trained run folder (rvsdrl train, an experiment's run).")
    ],
    out: Annotated[
        Path | None,
        typer.Option(
            "--out",
            "-o",
            callback=out_folder,
            help="Folder for steps.png and steps.json (default: RUN).",
        ),
    ] = None,
    states: Annotated[
        int, typer.Option(min=1, max=8, help="States to draw: UAVs, first ones first.")
    ] = 4,
    failing: Annotated[
        bool,
        typer.Option(
            "--failing",
            help="Draw the UAVs whose greedy path missed the goal (eval.json), where it ended,"
            " instead of the first UAVs' starts: why a UAV hovers there.",
        ),
    ] = False,
) -> None:
    """Q against the step length along the greedy direction at a few states, beside the
    reference value (the step, then the exact shortest path), and the swarm's greedy step
    length over training: why the UAVs' steps go where they go."""
    from rvsdrl.step_analysis import write_step_analysis

    try:
        files = write_step_analysis(run, out or run, states, failing)
    except (FileNotFoundError, ValueError) as err:
        raise fail(str(err)) from None
    for f in files:
        console.print(f"wrote {f}")


@app.command()
def report(
    runs: Annotated[
        list[Path],
        typer.Argument(help="Run folders written by rvsdrl train (any variants, seeds)."),
    ],
    out: Annotated[
        Path,
        typer.Option(
            "--out", "-o", callback=out_folder, help="Folder for the PNG pictures and table.md."
        ),
    ] = Path("runs/report"),
    rrt_budget: Annotated[
        float,
        typer.Option(min=0.01, help="OMPL RRT* seconds per start for the path difference."),
    ] = RRT_BUDGET_S,
    pool_differing: Annotated[
        bool,
        typer.Option(
            help="Pool runs of one variant, reading and map into one row even where their"
            " settings differ beyond the seed (refused by default, naming the fields)."
        ),
    ] = False,
) -> None:
    """Learning curves, value maps with test paths, the RRG, and a Table II in Markdown."""
    from rvsdrl.report import make_report, pooling_conflicts

    missing = [str(r) for r in runs if not (r / "eval.json").is_file()]
    if missing:
        raise fail(f"no eval.json in {', '.join(missing)}: train (or evaluate) these runs first")
    conflicts = [] if pool_differing else pooling_conflicts(runs)
    if conflicts:
        raise fail(
            "these runs would be pooled as seeds of one row, but their settings differ: "
            + "; ".join(conflicts)
            + ". Report them separately, or pass --pool-differing"
        )
    for path in make_report(runs, out, rrt_budget):
        console.print(f"wrote {path}")
    console.print((out / "table.md").read_text())


@app.command()
def diagnose(
    run: Annotated[
        Path, typer.Argument(help="Run folder written by rvsdrl train (with eval.json).")
    ],
    out: Annotated[
        Path | None,
        typer.Option(
            "--out", "-o", help="Folder for diagnosis.{png,md,json} (default RUN/diagnosis)."
        ),
    ] = None,
) -> None:
    """Why failing UAVs fail: where and how, the graph's own path from their start, and the
    actor's step against the graph's best step at the failure point; a table of causes."""
    from rvsdrl.diagnose import write_diagnosis

    if not (run / "eval.json").is_file():
        raise fail(f"no eval.json in {run}: train (or evaluate) the run first")
    try:
        paths = write_diagnosis(run, out or run / "diagnosis")
    except (FileNotFoundError, ValueError) as err:
        raise fail(str(err)) from None
    for path in paths:
        console.print(f"wrote {path}")
    console.print((paths[1]).read_text())


@app.command()
def monitor(
    connect: Annotated[
        list[str] | None, typer.Option(help="Zenoh router endpoint (repeatable).")
    ] = None,
    run_id: RunIdOpt = "default",
    once: Annotated[bool, typer.Option(help="Print one snapshot and exit.")] = False,
    as_json: Annotated[
        bool, typer.Option("--json", help="With --once: the snapshot as JSON (for scripts).")
    ] = False,
    wait: Annotated[
        float, typer.Option(min=0.1, help="With --once: seconds to listen before printing.")
    ] = 2.0,
    zenoh_config: ZenohConfigOpt = None,
    security: SecurityOpt = None,
    secrets: SecretsOpt = None,
    identity: IdentityOpt = None,
    security_config: SecurityConfigOpt = None,
) -> None:
    """Live table of a running swarm: stage, UAVs alive, per-UAV episode/return/completeness."""
    from common.wire.transport import DEFAULT_LISTEN, StopFlag, ZenohOpenError, stop_on_signals
    from rvsdrl.monitor import run_monitor

    keys = keys_for(run_id)
    check_endpoints("--connect", connect)
    zconf = check_zenoh_config(zenoh_config)
    sec = get_security(security, secrets, identity, False, security_config)
    connect = connect or [DEFAULT_LISTEN]
    secured = security_settings(sec, "monitor", router=False, connect=connect)
    stop = StopFlag()
    stop_on_signals(stop)
    try:
        run_monitor(
            keys, connect, once, as_json, wait, stop=stop, config_file=zconf, secured=secured
        )
    except ZenohOpenError as err:  # no router in time, a refused session
        raise fail(str(err)) from None


@app.command()
def launch(
    scenario: ScenarioOpt = "default-2d",
    out: Annotated[
        Path,
        typer.Option(
            "--out",
            "-o",
            callback=out_folder,
            help="Folder: server/, nodes/, logs/, eval.json, report/.",
        ),
    ] = Path("runs/launch"),
    uavs: Annotated[
        int | None,
        typer.Option(
            min=1,
            help="Fly the first N starts of the scenario (default: all of them); a built-in map"
            " is drawn with N starts when N is above its 100 (e.g. --uavs 1000).",
        ),
    ] = None,
    procs: Annotated[int, typer.Option(min=1, help="UAV node processes (UAVs split evenly).")] = 4,
    variant: VariantOpt = "rvsddpg",
    preset: Annotated[
        str,
        typer.Option(
            help="Budget: demo (14,000 RRG iterations, at most 150 episodes: what ./dev.sh demo trains"
            " 100 UAVs with), small (8,000 iterations, 30 short episodes: the whole system in a"
            " few minutes), default (the config defaults) or paper-episodes (the"
            " paper's 5,000 common + 35,000 decentralized episodes, the common ones read as RRG"
            " iterations: about 21 hours for 100 UAVs on 2 cores)."
            " Precedence: --preset < --config file < --set and --seed."
        ),
    ] = "small",
    seed: Annotated[int | None, typer.Option(help="Seed of the run (default 0).")] = None,
    config: Annotated[
        Path | None,
        typer.Option(
            "--config",
            "-c",
            help="Run config file (JSON or TOML) with sections env, agent, replay, common,"
            " decentralized, guidance and the top-level fields (reading, seed). Its fields win"
            " over --preset's; --set wins over both.",
        ),
    ] = None,
    set_: SetOpt = None,
    port: Annotated[
        int | None,
        typer.Option(help="Port of the server's router on 127.0.0.1 (default: a free one)."),
    ] = None,
    run_id: Annotated[str | None, typer.Option(help="Run id (default launch-<port>).")] = None,
    live: Annotated[bool, typer.Option(help="Show the live monitor while it runs.")] = True,
    timeout: Annotated[
        float | None, typer.Option(min=1, help="Stop everything after this many seconds.")
    ] = None,
    rrt_budget: Annotated[
        float, typer.Option(min=0.01, help="OMPL RRT* seconds per start for the report's table.")
    ] = RRT_BUDGET_S,
    security: SecurityOpt = None,
    secrets: Annotated[
        Path | None,
        typer.Option(
            help="Secrets folder (rvsdrl deploy init); default OUT/secrets, made or completed"
            " with a credential per node."
        ),
    ] = None,
) -> None:
    """The main job: a ground server (embedded router) and UAV node processes on this machine.

    Shows the live monitor, then writes OUT/eval.json (FORMATS.md), prints the result table and
    draws the report pictures (learning curves, value map with paths, RRG) into OUT/report.
    """
    from common.config import ConfigError
    from common.wire.transport import StopFlag, stop_on_signals
    from rvsdrl.launch import LaunchPlan, launch_overrides, report_launch
    from rvsdrl.launch import launch as run_launch

    try:
        overrides = launch_overrides(preset, config, set_, seed)
    except ConfigError as err:
        raise fail(str(err)) from None
    sc = get_scenario(scenario, uavs)
    if uavs is not None:
        if uavs > len(sc.starts):
            raise fail(f"--uavs = {uavs}: the scenario has {len(sc.starts)} starts")
        sc = sc.model_copy(update={"starts": sc.starts[:uavs]})
    get_variant_config(variant, config, overrides)  # a bad config fails here, before any process
    stop = StopFlag()
    stop_on_signals(stop)
    sec = get_security(security, secrets, None, False)
    plan = LaunchPlan(sc, out, procs, variant, overrides, config, port, run_id, live, timeout,
                      sec.mode, sec.secrets)  # fmt: skip
    try:
        ev = run_launch(plan, stop)
    except RuntimeError as err:
        raise fail(str(err)) from None
    if ev is None:
        raise fail(
            f"no evaluation ({stop.reason or 'the server ended without one'}); logs in {out / 'logs'}"
        )
    train_commands.print_eval(ev)
    train_commands.print_memory(out)
    console.print(f"wrote {out / 'eval.json'}")
    for path in report_launch(out, rrt_budget):
        console.print(f"wrote {path}")
    console.print((out / "report" / "table.md").read_text())


@app.command()
def experiment(
    file: Annotated[Path, typer.Argument(help="Experiment file (TOML): the grid and folders.")],
    report_only: Annotated[
        bool,
        typer.Option(help="Run nothing: tables and pictures from the kept results only."),
    ] = False,
    rrt_budget: Annotated[
        float, typer.Option(min=0.01, help="OMPL RRT* seconds per start for the table.")
    ] = RRT_BUDGET_S,
    threads: Annotated[
        int | None,
        typer.Option(min=1, help="Threads for all runs together (the file's `threads` if unset)."),
    ] = None,
    prune: Annotated[
        bool,
        typer.Option(
            help="After the report, delete the UAVs' checkpoints of every finished run whose"
            " results are kept (frees GBs a run; the run can no longer be planned from)."
        ),
    ] = False,
) -> None:
    """Run a grid of trainings side by side (finished runs skipped, unfinished resumed), keep
    their small results and regenerate the tables, pictures and document block."""
    from common.config import ConfigError
    from rvsdrl import experiment as ex
    from rvsdrl import experiment_tables as tables

    try:
        spec = ex.load_spec(file)
    except ConfigError as err:
        raise fail(str(err)) from None
    if threads is not None:
        spec = spec.model_copy(update={"threads": threads})
    if not report_only:
        failed = ex.run_grid(spec, log=console.print)
        if failed:
            console.print(
                f"[red]{len(failed)} runs failed:[/] " + ", ".join(r.name for r in failed)
            )
    kept = ex.keep_results(spec)
    console.print(f"kept the small results of {len(kept)} runs in {spec.results}")
    files = tables.report(spec, rrt_budget)
    doc = tables.write_document(spec, files)
    for f in [*files, *([doc] if doc else [])]:
        console.print(f"wrote {f}")
    if prune:
        console.print(f"pruned {ex.prune(spec) / 2**30:.1f} GiB of finished runs' checkpoints")
    if not report_only and failed:
        raise typer.Exit(1)


def main() -> None:
    """Console-script entry point."""
    app()


if __name__ == "__main__":
    main()
