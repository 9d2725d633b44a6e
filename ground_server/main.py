"""``ground-server``: common stage, then map, weights and buffer served to the swarm over Zenoh."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from common.cli.options import (
    AllowOpenOpt,
    ConfigOpt,
    ConnectOpt,
    ConnectTimeoutOpt,
    IdentityOpt,
    LogLevelOpt,
    RunIdOpt,
    ScenarioOpt,
    SecretsOpt,
    SecurityConfigOpt,
    SecurityOpt,
    SetOpt,
    ThreadsOpt,
    VariantOpt,
    ZenohConfigOpt,
    check_device,
    check_endpoints,
    check_listen_free,
    check_zenoh_config,
    console,
    fail,
    get_scenario,
    get_security,
    get_variant_config,
    keys_for,
    security_settings,
    set_threads,
    setup_logging,
)
from common.wire.transport import (
    DEFAULT_LISTEN,
    ConnectStopped,
    StopFlag,
    ZenohOpenError,
    ZenohOptions,
    stop_on_signals,
)

app = typer.Typer(add_completion=False)


@app.command()
def main(
    variant: VariantOpt = "rvsddpg",
    scenario: ScenarioOpt = "default-2d",
    out: Annotated[
        Path, typer.Option("--out", "-o", help="Server folder: common stage, logs, results.")
    ] = Path("runs/server"),
    config: ConfigOpt = None,
    set_: SetOpt = None,
    run_id: RunIdOpt = "default",
    listen: Annotated[
        list[str] | None,
        typer.Option(
            help=f"Endpoint of the embedded Zenoh router (repeatable; default {DEFAULT_LISTEN})."
        ),
    ] = None,
    connect: ConnectOpt = None,
    connect_timeout: ConnectTimeoutOpt = None,
    chunk_rows: Annotated[
        int, typer.Option(min=1, help="Transitions per common-buffer chunk on the wire.")
    ] = 65_536,
    stop_nodes: Annotated[
        bool, typer.Option(help="On SIGINT/SIGTERM, also send the nodes a stop command.")
    ] = True,
    linger: Annotated[
        float, typer.Option(min=0, help="Seconds to keep serving after the last evaluation.")
    ] = 2.0,
    serve_plans: Annotated[
        bool,
        typer.Option(
            help="Answer plan queries (rvsdrl plan --connect): from the common agent once it"
            " is trained, from the swarm once every evaluation is in; then keep serving until"
            " SIGINT/SIGTERM instead of exiting.",
        ),
    ] = False,
    fresh: Annotated[
        bool, typer.Option(help="Ignore the common-stage checkpoint in --out and start over.")
    ] = False,
    zenoh_config: ZenohConfigOpt = None,
    security: SecurityOpt = None,
    secrets: SecretsOpt = None,
    identity: IdentityOpt = None,
    allow_open_network: AllowOpenOpt = False,
    security_config: SecurityConfigOpt = None,
    threads: ThreadsOpt = 1,
    log_level: LogLevelOpt = "info",
) -> None:
    """Run the common stage (or resume it), serve the swarm, collect its evaluation.

    By default the server embeds a Zenoh router listening on --listen; with --connect it joins
    an existing router as a client instead. Results: OUT/eval.json (FORMATS.md), OUT/summary.md,
    OUT/metrics.jsonl (every metric received, each episode of each UAV once), OUT/reports.json
    (the nodes' reports it holds, by number), OUT/final/<node>/ (the nodes' final weights).
    """
    setup_logging(log_level)
    keys = keys_for(run_id)  # every bad argument fails here, before the common stage
    check_endpoints("--listen", listen)
    check_endpoints("--connect", connect)
    if not connect:
        check_listen_free("--listen", listen or [DEFAULT_LISTEN])  # before the common stage
    zconf = check_zenoh_config(zenoh_config)
    sec = get_security(security, secrets, identity, allow_open_network, security_config)
    listen = None if connect else listen or [DEFAULT_LISTEN]
    secured = security_settings(sec, "ground", router=not connect, listen=listen, connect=connect)
    sc = get_scenario(scenario)
    cfg = get_variant_config(variant, config, set_)
    check_device("agent.device", cfg.agent.device)
    set_threads(threads)
    zopts = (
        ZenohOptions(mode="client", connect=connect, config_file=zconf, **secured,
                     connect_timeout_s=connect_timeout)
        if connect
        else ZenohOptions(mode="router", listen=listen, config_file=zconf, **secured)
    )  # fmt: skip
    from common.checkpoint import CheckpointError  # torch: after every argument is checked
    from ground_server.server import GroundServer, ServerOptions

    opts = ServerOptions(out=out, keys=keys, zenoh=zopts, chunk_rows=chunk_rows, fresh=fresh,
                         stop_nodes_on_exit=stop_nodes, linger_s=linger, serve_plans=serve_plans)  # fmt: skip
    stop = StopFlag()
    stop_on_signals(stop)
    try:
        ev = GroundServer(sc, cfg, opts).run(stop)
    except (CheckpointError, ZenohOpenError) as err:  # ZenohOpenError: port in use, ...
        raise fail(str(err)) from None
    except ConnectStopped:  # SIGINT / SIGTERM while waiting for the router of --connect
        ev = None
    if ev is None and stop:
        saved = out / "common"
        console.print(
            f"stopped ({stop.reason}): the common stage's checkpoint is in {saved}; "
            "run the same command again to resume or serve it"
        )
        raise typer.Exit(stop.exit_code())
    if ev is None:
        console.print("stopped (no evaluation received)")
    else:
        s = ev.summary
        console.print(
            f"{len(ev.uavs)} UAVs evaluated: completeness {s.completeness:.2f}, "
            f"mean return {s.mean_return:.2f} → {out / 'eval.json'}"
        )
    raise typer.Exit(stop.exit_code())  # a signal: 128 + its number, even after the evaluation


def run() -> None:
    """Console-script entry point."""
    app()


if __name__ == "__main__":
    run()
