"""Security modes of a swarm's Zenoh sessions (README: Security): ``open``, ``password``
(Zenoh user/password, one credential per process), ``tls`` (mutual TLS with the project CA) and
``tls-password`` (both), from a secrets folder written by ``rvsdrl deploy init``
(``common.wire.credentials``).

The router of a swarm (the ground server, or ``rvsdrl router``) also enforces the access
policy (``access_policy``) with Zenoh's own access control: only the ground server writes the
server's keys, a node writes only its own ``node/<id>/…`` and ``alive/node/<id>``, the monitor
only reads. A refused put is not delivered to anyone.
"""

from __future__ import annotations

import ipaddress
import json
from enum import StrEnum
from pathlib import Path
from typing import Any

from pydantic import Field

from common.config_base import StrictModel
from common.wire.keys import ROOT
from common.wire.transport import split_endpoint

SERVER, ROUTER, MONITOR, NODE = "server", "router", "monitor", "node"  # roles of identities


class SecurityMode(StrEnum):
    OPEN = "open"
    PASSWORD = "password"
    TLS = "tls"
    TLS_PASSWORD = "tls-password"


class SecurityError(ValueError):
    """A security setting that cannot work; the message names the option and the value."""


class Security(StrictModel):
    """How one process authenticates (command line: ``--security``, ``--secrets``,
    ``--identity``, ``--allow-open-network``; or a ``--security-config`` file of these fields)."""

    mode: SecurityMode = Field(SecurityMode.OPEN, description="open, password, tls, tls-password.")
    secrets: Path | None = Field(None, description="Secrets folder of `rvsdrl deploy init`.")
    identity: str | None = Field(
        None, description="Whose credential: default ground / monitor / the node id."
    )
    allow_open_network: bool = Field(
        False, description="open mode: allow listening on an address other than loopback."
    )

    @property
    def tls(self) -> bool:
        return self.mode in (SecurityMode.TLS, SecurityMode.TLS_PASSWORD)

    @property
    def password(self) -> bool:
        return self.mode in (SecurityMode.PASSWORD, SecurityMode.TLS_PASSWORD)


# Zenoh access-control message kinds: what a reader sends in, and what reaches it.
READ_IN = ["declare_subscriber", "query", "declare_liveliness_subscriber", "liveliness_query"]
READ_OUT = ["put", "delete", "reply", "liveliness_token"]
WRITE_IN = ["put", "delete", "declare_queryable", "reply", "liveliness_token"]
EVERY = sorted({*READ_IN, *READ_OUT, *WRITE_IN})


def access_policy(identities: dict[str, str]) -> dict[str, Any]:
    """Zenoh ``access_control`` for ``identities`` (name → role): deny by default; the server
    everything under ``rvsdrl/``; every other identity reads; a node writes (puts, replies,
    declares queryables and its liveliness token) only under its own keys. Each identity is a
    subject twice, by user name and by certificate common name, so one policy serves every mode."""
    everything = [f"{ROOT}/**"]
    rules: list[dict[str, Any]] = [
        _rule("server", ["ingress", "egress"], EVERY, everything),
        _rule("read-in", ["ingress"], READ_IN, everything),
        _rule("read-out", ["egress"], READ_OUT, everything),
    ]
    subjects, policies = [], []
    for name, role in sorted(identities.items()):
        if role == ROUTER:
            continue
        subjects += [
            {"id": f"{name}-user", "usernames": [name]},
            {"id": f"{name}-cert", "cert_common_names": [name]},
        ]
        granted = ["server"] if role == SERVER else ["read-in", "read-out"]
        if role == NODE:
            own = [f"{ROOT}/*/node/{name}/**", f"{ROOT}/*/alive/node/{name}"]
            rules += [
                _rule(f"{name}-writes", ["ingress"], WRITE_IN, own),
                _rule(f"{name}-is-asked", ["egress"], ["query"], own[:1]),
            ]
            granted += [f"{name}-writes", f"{name}-is-asked"]
        policies.append(
            {"id": name, "rules": granted, "subjects": [f"{name}-user", f"{name}-cert"]}
        )
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def _rule(rid: str, flows: list[str], messages: list[str], keys: list[str]) -> dict[str, Any]:
    return {
        "id": rid,
        "permission": "allow",
        "flows": flows,
        "messages": messages,
        "key_exprs": keys,
    }


def is_loopback(endpoint: str) -> bool:
    """A ``<proto>/<host>:<port>`` endpoint on this machine only (127.0.0.0/8, ::1, localhost)."""
    _, host, _ = split_endpoint(endpoint)
    if host is None:
        return False
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.split("%")[0]).is_loopback
    except ValueError:
        return False


def _read(path: Path, what: str) -> str:
    if not path.is_file():
        raise SecurityError(f"--secrets: {path} not found ({what}; `rvsdrl deploy init` writes it)")
    return path.read_text().strip()


def zenoh_settings(
    sec: Security,
    role_name: str,
    router: bool,
    listen: list[str] | None = None,
    connect: list[str] | None = None,
) -> dict[str, Any]:
    """The Zenoh config entries (``ZenohOptions.extra``) of ``sec`` for the process whose
    identity defaults to ``role_name``; ``router``: it listens and enforces the policy.

    Checks first (``SecurityError``): open mode listens on loopback only unless
    ``allow_open_network``; a tls mode needs ``tls/`` endpoints; the secrets must be there."""
    endpoints = [*(listen or []), *(connect or [])]
    if sec.mode is SecurityMode.OPEN:
        public = [ep for ep in listen or [] if not is_loopback(ep)]
        if public and not sec.allow_open_network:
            raise SecurityError(
                f"--listen = {public[0]!r}: --security open listens on loopback only (anyone"
                " who reaches this address could read and steer the swarm); use --security"
                " password or tls, or --allow-open-network to accept that"
            )
        return {}
    if sec.secrets is None:
        raise SecurityError(f"--security {sec.mode.value}: give --secrets DIR (rvsdrl deploy init)")
    name = sec.identity or role_name
    folder = sec.secrets
    out: dict[str, Any] = {}
    if sec.tls:
        plain = [ep for ep in endpoints if split_endpoint(ep)[0] != "tls"]
        if plain:
            raise SecurityError(
                f"--security {sec.mode.value}: endpoint {plain[0]!r} is not tls/<host>:<port>"
            )
        _read(folder / "ca.pem", "the project CA")
        tls: dict[str, Any] = {"root_ca_certificate": str(folder / "ca.pem"), "enable_mtls": True}
        cert, key = folder / name / "cert.pem", folder / name / "key.pem"
        _read(cert, f"{name}'s certificate")
        _read(key, f"{name}'s key")
        side = "listen" if router else "connect"
        tls |= {f"{side}_certificate": str(cert), f"{side}_private_key": str(key)}
        out["transport/link/tls"] = tls
    if router:
        if sec.password:
            _read(folder / "users.txt", "the router's users")
            out["transport/auth/usrpwd"] = {"dictionary_file": str(folder / "users.txt")}
        policy = _read(folder / "access.json5", "the access policy")
        out["access_control"] = json.loads(policy)
    elif sec.password:
        password = _read(folder / name / "password", f"{name}'s password")
        out["transport/auth/usrpwd"] = {"user": name, "password": password}
    return out


def describe(sec: Security, role_name: str, router: bool) -> str:
    """One line for the log once a session is open: the mode and whose credential."""
    if sec.mode is SecurityMode.OPEN:
        return "open mode: no authentication, no encryption (README: Security)"
    where = " (router: enforcing the access policy)" if router else ""
    return f"security: {sec.mode.value} as {sec.identity or role_name}{where}"
