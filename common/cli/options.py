"""Command-line pieces shared by the ``rvsdrl``, ``ground-server`` and ``uav-node`` commands."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.text import Text

from common.config import ConfigError, RunConfig, check_device_name
from common.config_files import build_config
from common.sim.default_scenarios import BUILTIN_SCENARIOS, load_scenario
from common.sim.scenario import Scenario, ScenarioError
from common.wire.transport import HOST_PORT_PROTOCOLS, ZENOH_PROTOCOLS, split_endpoint, zenoh_reason

console = Console()
err_console = Console(stderr=True)

_BUILTINS = ", ".join(BUILTIN_SCENARIOS)
RRT_BUDGET_S = 0.2  # OMPL RRT* seconds per start of the tables, in every command
ScenarioArg = Annotated[
    str, typer.Argument(help=f"Scenario JSON/TOML file, or a built-in name: {_BUILTINS}.")
]
ScenarioOpt = Annotated[
    str, typer.Option("--scenario", "-s", help=f"Scenario file or built-in name ({_BUILTINS}).")
]
ConfigOpt = Annotated[
    Path | None,
    typer.Option(
        "--config",
        "-c",
        help="Run config file (JSON or TOML): the sections env, agent, replay, common,"
        " decentralized and guidance, and the top-level fields variant, reading and seed"
        " (rvsdrl config show lists them all).",
    ),
]
SetOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--set", help="Override one config field, e.g. --set env.gamma0=0.98 (repeatable)."
    ),
]


def fail(message: str) -> typer.Exit:
    """Print an error on stderr and return the exit (code 2) for the caller to raise.

    One line, as given: no rich markup (``[nan, 8.0]`` is not a tag) and no wrapping.
    """
    err_console.print(Text.assemble(("error:", "bold red"), " ", message), soft_wrap=True)
    return typer.Exit(code=2)


def get_scenario(name: str, n_starts: int | None = None) -> Scenario:
    try:
        return load_scenario(name, n_starts)
    except ScenarioError as err:
        raise fail(str(err)) from None


def get_config(path: Path | None, overrides: list[str] | None) -> RunConfig:
    try:
        return build_config(RunConfig, path, overrides)
    except ConfigError as err:
        raise fail(str(err)) from None


RunIdOpt = Annotated[
    str,
    typer.Option(
        "--run-id",
        help="Run id: every key expression lives under rvsdrl/<run-id>/ (README: Topics).",
    ),
]
ConnectOpt = Annotated[
    list[str] | None,
    typer.Option(
        "--connect",
        help="Zenoh endpoint of a router to join, e.g. tcp/10.0.0.5:7447 (repeatable).",
    ),
]
LogLevelOpt = Annotated[
    str, typer.Option("--log-level", help="Python log level: debug, info, warning, error.")
]


def keys_for(run_id: str):
    """The key expressions of ``run_id``: one key chunk (``common.wire.keys.check_chunk``: letters,
    digits, ``_`` and ``-``, at most 64 characters), so ``a/b`` or ``*`` is refused."""
    from common.wire.keys import Keys

    try:
        return Keys.of_run(run_id)
    except ValueError as err:
        raise fail(str(err)) from None


def setup_logging(level: str) -> None:
    import logging

    if level.upper() not in ("DEBUG", "INFO", "WARNING", "ERROR"):
        raise fail(f"--log-level = {level!r}: use debug, info, warning or error")
    logging.basicConfig(
        level=level.upper(), format="%(asctime)s %(name)s %(levelname)s %(message)s"
    )


ThreadsOpt = Annotated[
    int,
    typer.Option(
        "--threads",
        min=1,
        help="CPU threads of this process (torch and the numba replay kernels). Keep"
        " threads × processes ≤ cores: oversubscribed threads slowed training ~45× here.",
    ),
]


def set_threads(n: int) -> None:
    """Threads of torch and of the numba kernels (parallel replay sampling) of this process."""
    import numba
    import torch

    torch.set_num_threads(n)
    numba.set_num_threads(min(n, numba.config.NUMBA_NUM_THREADS))


ZenohConfigOpt = Annotated[
    Path | None,
    typer.Option(
        "--zenoh-config",
        help="Zenoh JSON5 config file (TLS, user/password, access control; see deploy/)."
        " Mode and endpoints given here on the command line win over it.",
    ),
]


def check_endpoints(option: str, endpoints: list[str] | None) -> None:
    """Fail on an endpoint Zenoh would refuse (``--listen`` / ``--connect`` = ``option``).

    Each goes into a throwaway ``zenoh.Config`` (the check Zenoh itself does, at once instead
    of deep in a run), and ``tcp``-like ones need ``<host>:<port>``: a client given
    ``tcp/10.0.0.5`` or ``foo/host:1`` would otherwise wait for its router forever.
    """
    import zenoh

    key = "listen/endpoints" if option == "--listen" else "connect/endpoints"
    for ep in endpoints or []:
        try:
            zenoh.Config().insert_json5(key, json.dumps([ep]))
        except zenoh.ZError as err:
            reason = zenoh_reason(err).split(" (line ")[0]
            raise fail(f"{option} = {ep!r}: {reason.removesuffix(': ' + ep)}") from None
        proto, host, _ = split_endpoint(ep)
        if proto not in ZENOH_PROTOCOLS:
            raise fail(
                f"{option} = {ep!r}: unknown protocol {proto!r} (use {', '.join(ZENOH_PROTOCOLS)})"
            )
        if proto in HOST_PORT_PROTOCOLS and host is None:
            raise fail(f"{option} = {ep!r}: use {proto}/<host>:<port>, e.g. {proto}/10.0.0.5:7447")


def check_listen_free(option: str, endpoints: list[str] | None) -> None:
    """Fail on a ``tcp``/``tls`` endpoint that this machine cannot listen on (a port in use, an
    address not its own), before a run starts; Zenoh's own refusal stays the last word."""
    import socket

    for ep in endpoints or []:
        proto, host, port = split_endpoint(ep)
        if proto not in ("tcp", "tls") or host is None or port == 0:
            continue  # port 0: any free port
        try:
            family, kind, _, _, addr = socket.getaddrinfo(
                host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE
            )[0]
        except (OSError, UnicodeError):
            continue  # not resolvable here: left to Zenoh
        with socket.socket(family, kind) as probe:
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as Zenoh binds
            try:
                probe.bind(addr)
            except OSError as err:
                raise fail(f"{option} = {ep!r}: cannot listen there: {err.strerror}") from None


def check_zenoh_config(path: Path | str | None) -> str | None:
    """The ``--zenoh-config`` file as a string, after Zenoh has read it (None: none given)."""
    if path is None:
        return None
    import zenoh

    name = str(path)
    if not Path(name).exists():
        raise fail(f"--zenoh-config = {name!r}: not found")
    if not Path(name).is_file():
        raise fail(f"--zenoh-config = {name!r}: not a file")
    try:
        zenoh.Config.from_file(name)
    except zenoh.ZError as err:
        raise fail(f"--zenoh-config = {name!r}: {zenoh_reason(err)}") from None
    return name


def check_device(option: str, device: str) -> None:
    """Fail unless ``device`` is ``cpu`` or ``cuda[:N]`` and this machine has it (for runs)."""
    try:
        check_device_name(device)
    except ValueError as err:
        raise fail(f"{option} = {device!r}: {err}") from None
    if device == "cpu":
        return
    import torch

    if not torch.cuda.is_available():
        why = "this torch build has no CUDA" if torch.version.cuda is None else "no GPU is visible"
        raise fail(f"{option} = {device!r}: {why} (torch.cuda.is_available() is False)")
    n = torch.cuda.device_count()
    index = int(device.partition(":")[2] or 0)
    if index >= n:
        raise fail(
            f"{option} = {device!r}: this machine has {n} CUDA device(s), cuda:0 to cuda:{n - 1}"
        )


VariantOpt = Annotated[
    str,
    typer.Option(
        help="Table I preset: rvsddpg, rvsddpg-fd, rvsddpg-star, ddpg-vs, ddpg-fs-0.6, ddpg-fs-2."
    ),
]


def get_variant_config(variant: str, path: Path | None, overrides: list[str] | None) -> RunConfig:
    """The variant's preset, then the file, then ``--set`` overrides (a clear error if invalid)."""
    from common.config_files import variant_config

    try:
        return variant_config(variant, path, overrides)
    except ConfigError as err:
        raise fail(str(err)) from None


def out_folder(path: Path | None) -> Path | None:
    """An ``--out`` folder (an option callback): made if missing; a file in its place, or a
    place that cannot be written, is a one-line error and exit 2, before any work."""
    if path is None:
        return path
    if path.exists() and not path.is_dir():
        raise fail(f"--out {path}: that is a file, not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / ".rvsdrl-write-check"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as err:
        raise fail(f"--out {path}: cannot write there ({err.strerror or err})") from None
    return path


def stop_flag():
    """A ``StopFlag`` set by SIGINT / SIGTERM (a command checkpoints and ends when it is set)."""
    from common.wire.transport import StopFlag, stop_on_signals

    stop = StopFlag()
    stop_on_signals(stop)
    return stop


def stopped(stop, saved: str) -> typer.Exit:
    """Say what a stopped command saved and how to go on; exit 128 + the signal's number."""
    import sys

    console.print(f"stopped by {stop.reason}: {saved}; run the same command again to resume")
    sys.stdout.flush()
    return typer.Exit(code=stop.exit_code() or 1)


ConnectTimeoutOpt = Annotated[
    float | None,
    typer.Option(
        "--connect-timeout",
        min=0.1,
        help="Seconds to wait for the router before giving up with an error (default: wait"
        " until it is up; SIGINT/SIGTERM end the wait within a second).",
    ),
]


SecurityOpt = Annotated[
    str | None,
    typer.Option(
        "--security",
        help="open (loopback only, the default), password (a Zenoh user/password per process),"
        " tls (mutual TLS with the project CA) or tls-password (both); README: Security.",
    ),
]
SecretsOpt = Annotated[
    Path | None,
    typer.Option("--secrets", help="Secrets folder written by `rvsdrl deploy init`."),
]
IdentityOpt = Annotated[
    str | None,
    typer.Option(
        "--identity", help="Whose credential in --secrets (default: ground, monitor, the node id)."
    ),
]
AllowOpenOpt = Annotated[
    bool,
    typer.Option(
        "--allow-open-network",
        help="With --security open, listen on an address other than loopback anyway.",
    ),
]
SecurityConfigOpt = Annotated[
    Path | None,
    typer.Option(
        "--security-config",
        help="File (TOML/JSON) of the security fields mode, secrets, identity,"
        " allow_open_network; the options above win over it.",
    ),
]


def get_security(
    mode: str | None,
    secrets: Path | None,
    identity: str | None,
    allow_open: bool,
    file: Path | None = None,
):
    """The process's ``Security`` (file, then command line), a one-line error if invalid."""
    from common.wire.security import Security, SecurityMode

    if mode is not None and mode not in SecurityMode.__members__.values():
        modes = ", ".join(m.value for m in SecurityMode)
        raise fail(f"--security = {mode!r}: use one of {modes}")
    overrides = [f"{k}={v}" for k, v in (("mode", mode), ("secrets", secrets),
                                         ("identity", identity)) if v is not None]  # fmt: skip
    if allow_open:
        overrides.append("allow_open_network=true")
    try:
        return build_config(Security, file, overrides)
    except ConfigError as err:
        raise fail(str(err)) from None


def security_settings(sec, name: str, router: bool, listen=None, connect=None) -> dict:
    """``ZenohOptions`` fields of ``sec``: ``extra`` (the Zenoh config entries of
    ``common.wire.security.zenoh_settings``) and ``note`` (what the log says); or exit 2."""
    from common.wire.security import SecurityError, describe, zenoh_settings

    try:
        extra = zenoh_settings(sec, name, router, listen, connect)
    except SecurityError as err:
        raise fail(str(err)) from None
    return {"extra": extra, "note": describe(sec, name, router)}
