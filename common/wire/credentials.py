"""``rvsdrl deploy init``: a swarm's secrets folder — a project CA, one certificate, key and
password per process, the router's user dictionary and the access policy.

Layout of ``DIR`` (README: Security)::

    ca.pem                 the project CA's certificate (public: every process needs it)
    ca.key                 the CA's key (owner only; needed to add nodes later, keep it off UAVs)
    identities.json        name → role (server, router, monitor, node)
    users.txt              the router's dictionary "name:password" (owner only)
    access.json5           the router's Zenoh access control (``security.access_policy``)
    <name>/cert.pem        the identity's certificate (common name = <name>)
    <name>/key.pem         its key (owner only)
    <name>/password        its Zenoh password (owner only)

A machine gets ``ca.pem`` and its own ``<name>/`` folder (the router: ``users.txt`` and
``access.json5`` too). Running ``init`` again adds what is missing and replaces nothing.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import json
import os
import secrets
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from common.wire.keys import check_chunk
from common.wire.security import MONITOR, NODE, ROUTER, SERVER, access_policy

FIXED = {"ground": SERVER, "router": ROUTER, "monitor": MONITOR}  # name → role
CA_DAYS, LEAF_DAYS = 3650, 825
DEFAULT_HOSTS = ("localhost", "127.0.0.1", "::1")


def node_names(nodes: int, names: list[str] | None = None) -> list[str]:
    """``node-0`` … ``node-<nodes-1>``, then ``names`` (each a key chunk: it is the node id)."""
    out = [f"node-{i}" for i in range(nodes)] + list(names or [])
    for name in out:
        check_chunk(name, "node name")
        if name in FIXED:
            raise ValueError(f"node name = {name!r}: that name is the {FIXED[name]}'s")
    return out


def _private(path: Path, data: bytes) -> None:
    """Write a file only its owner can read (created so: never world-readable, not even briefly)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def _pem_key(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )


def _name(cn: str) -> x509.Name:
    return x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, cn)])


def _ca(folder: Path) -> tuple[ec.EllipticCurvePrivateKey, x509.Certificate]:
    """The folder's CA, made on first use."""
    key_file, cert_file = folder / "ca.key", folder / "ca.pem"
    if key_file.exists():
        key = serialization.load_pem_private_key(key_file.read_bytes(), None)
        return key, x509.load_pem_x509_certificate(cert_file.read_bytes())  # type: ignore[return-value]
    key = ec.generate_private_key(ec.SECP256R1())
    now = dt.datetime.now(dt.UTC)
    usage = dict.fromkeys(
        ("content_commitment", "key_encipherment", "data_encipherment", "key_agreement"), False
    )
    cert = (
        x509.CertificateBuilder()
        .subject_name(_name(f"rvsdrl CA {folder.resolve().name}"))
        .issuer_name(_name(f"rvsdrl CA {folder.resolve().name}"))
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=CA_DAYS))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                key_cert_sign=True,
                crl_sign=True,
                encipher_only=False,
                decipher_only=False,
                **usage,
            ),
            critical=True,
        )
        .sign(key, hashes.SHA256())
    )
    _private(key_file, _pem_key(key))
    cert_file.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
    return key, cert


def _alt_names(hosts: list[str]) -> list[x509.GeneralName]:
    out: list[x509.GeneralName] = []
    for host in hosts:
        try:
            out.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            out.append(x509.DNSName(host))
    return out


def _leaf(folder: Path, name: str, hosts: list[str], ca_key, ca_cert: x509.Certificate) -> None:
    """``folder/name/{cert.pem,key.pem}`` (CN = name; the hosts as subject alternative names)."""
    key = ec.generate_private_key(ec.SECP256R1())
    now = dt.datetime.now(dt.UTC)
    cert = (
        x509.CertificateBuilder()
        .subject_name(_name(name))
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - dt.timedelta(minutes=5))
        .not_valid_after(now + dt.timedelta(days=LEAF_DAYS))
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            x509.ExtendedKeyUsage(
                [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
            ),
            critical=False,
        )
        .add_extension(x509.SubjectAlternativeName(_alt_names([name, *hosts])), critical=False)
        .sign(ca_key, hashes.SHA256())
    )
    _private(folder / name / "key.pem", _pem_key(key))
    (folder / name / "cert.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))


def init_secrets(
    folder: Path, nodes: int = 0, names: list[str] | None = None, hosts: list[str] | None = None
) -> list[str]:
    """Create or complete ``folder``: the CA, ``ground``, ``router``, ``monitor`` and the nodes
    (``node_names``), each with certificate, key and password; ``users.txt`` and
    ``access.json5`` rewritten from every identity. ``hosts``: the names and addresses at which
    the router (the ground server or ``rvsdrl router``) is reached, in their certificates.
    Returns the identities added."""
    wanted = FIXED | dict.fromkeys(node_names(nodes, names), NODE)
    folder.mkdir(parents=True, exist_ok=True)
    folder.chmod(0o700)
    index = folder / "identities.json"
    known: dict[str, str] = json.loads(index.read_text()) if index.exists() else {}
    ca_key, ca_cert = _ca(folder)
    routers = [*DEFAULT_HOSTS, *(hosts or [])]
    added = []
    for name, role in wanted.items():
        if name in known and (folder / name / "key.pem").exists():
            continue
        (folder / name).mkdir(mode=0o700, exist_ok=True)
        _leaf(folder, name, routers if role in (SERVER, ROUTER) else [], ca_key, ca_cert)
        _private(folder / name / "password", secrets.token_urlsafe(24).encode())
        known[name] = role
        added.append(name)
    index.write_text(json.dumps(known, indent=1, sort_keys=True) + "\n")
    users = folder / "users.txt"
    users.unlink(missing_ok=True)
    _private(
        users,
        "".join(
            f"{n}:{(folder / n / 'password').read_text().strip()}\n"
            for n, r in sorted(known.items())
            if r != ROUTER
        ).encode(),
    )
    (folder / "access.json5").write_text(json.dumps(access_policy(known), indent=1) + "\n")
    return added
