"""`blindhex auth init DIR`: only authorised peers in command. A small PKI (a CA, and a
certificate per role: robot, operator, viewer, made with `cryptography`), and one zenoh
config per role: mutual TLS on every link, and on the robot's router an access control
list that denies by default:

- robot (the router, and every service it runs: `up` gives its children DIR/robot.json5):
  everything under hexapod/**;
- operator: sees everything; may put servo/command, cmd/walk, cmd/estop, cmd/release and
  the gait's own keys (gait/**), announce itself, and ask the leveling queryable: it may
  run the gait, drive, estop and release it from a laptop;
- viewer: sees everything; may put cmd/estop only: anyone let in may stop the robot, only
  an operator may release it (a release is its own key, so the ACL can tell them apart);
- no certificate from this CA: no session at all.

zenoh (1.10) matches subjects by the certificate's common name. A router's ACL filters what
crosses its links, not traffic inside one session: up's own session (status, recording)
is the robot's.
"""

from __future__ import annotations

import argparse
import datetime
import ipaddress
import json
import os
import re
import socket
from pathlib import Path

ROLES = ("robot", "operator", "viewer")
DEFAULT_PORT = 7447
CONFIG_FILES = ("router.json5", "robot.json5", "operator.json5", "viewer.json5")  # written by init()
DAYS = 825  # the longest validity a TLS library is happy with; renew with a new `auth init`

_ALL_MESSAGES = ["put", "delete", "declare_subscriber", "query", "reply", "declare_queryable", "liveliness_token",
                 "declare_liveliness_subscriber", "liveliness_query"]


def access_control() -> dict:
    """The router's ACL. ingress: from the peer into the router; egress: out to it. Seeing a
    key needs the subscription in and the samples out; a query needs the query in and its
    replies out (measured, one rule removed at a time)."""
    rules = [
        {"id": "everything", "permission": "allow", "flows": ["ingress", "egress"], "messages": _ALL_MESSAGES,
         "key_exprs": ["hexapod/**"]},
        {"id": "subscribe", "permission": "allow", "flows": ["ingress"],
         "messages": ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"],
         "key_exprs": ["hexapod/**"]},
        {"id": "receive", "permission": "allow", "flows": ["egress"], "messages": ["put", "delete", "liveliness_token"],
         "key_exprs": ["hexapod/**"]},
        # A declared publisher sends only where it knows of a subscriber: the subscribers'
        # declarations must reach the peers that publish (measured: an operator's gait status
        # reached nobody without it).
        {"id": "learn_subscribers", "permission": "allow", "flows": ["egress"], "messages": ["declare_subscriber"],
         "key_exprs": ["hexapod/**"]},
        {"id": "estop", "permission": "allow", "flows": ["ingress"], "messages": ["put"],
         "key_exprs": ["hexapod/*/cmd/estop"]},
        {"id": "command", "permission": "allow", "flows": ["ingress"], "messages": ["put"],
         "key_exprs": ["hexapod/*/servo/command", "hexapod/*/cmd/walk", "hexapod/*/cmd/release"]},
        {"id": "gait_out", "permission": "allow", "flows": ["ingress"], "messages": ["put"],
         "key_exprs": ["hexapod/*/gait/**"]},  # a gait on the operator's laptop: its status, events, feet
        {"id": "announce", "permission": "allow", "flows": ["ingress"], "messages": ["liveliness_token"],
         "key_exprs": ["hexapod/*/alive/**"]},
        {"id": "ask_leveling", "permission": "allow", "flows": ["ingress"], "messages": ["query"],
         "key_exprs": ["hexapod/*/leveling"]},
        {"id": "leveling_replies", "permission": "allow", "flows": ["egress"], "messages": ["reply"],
         "key_exprs": ["hexapod/*/leveling"]},
    ]
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": [{"id": role, "cert_common_names": [role]} for role in ROLES],
            "policies": [
                {"id": "robot", "rules": ["everything"], "subjects": ["robot"]},
                {"id": "operator", "subjects": ["operator"],
                 "rules": ["subscribe", "receive", "learn_subscribers", "estop", "command", "gait_out", "announce",
                           "ask_leveling", "leveling_replies"]},
                {"id": "viewer", "subjects": ["viewer"], "rules": ["subscribe", "receive", "learn_subscribers", "estop"]},
            ]}


def _tls(pki: Path, role: str, side: str) -> dict:
    return {"root_ca_certificate": str(pki / "ca.pem"), f"{side}_private_key": str(pki / f"{role}.key"),
            f"{side}_certificate": str(pki / f"{role}.pem"), "enable_mtls": True}


def router_config(pki: Path, listen: str) -> dict:
    return {"mode": "router", "listen": {"endpoints": [listen]},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
            "transport": {"link": {"protocols": ["tls"], "tls": _tls(pki, "robot", "listen")}},
            "access_control": access_control()}


def client_config(pki: Path, role: str, connect: str) -> dict:
    return {"mode": "client", "connect": {"endpoints": [connect]},
            "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
            "transport": {"link": {"tls": _tls(pki, role, "connect")}}}


def _write_private(path: Path, data: bytes) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.chmod(path, 0o600)  # also when the file was there with other bits


def make_pki(pki: Path, robot_names: list[str], days: int = DAYS) -> None:
    """ca.pem/ca.key and <role>.pem/<role>.key for each role, EC P-256, keys 0600. Every
    certificate names the robot's addresses (robot_names: IPs or DNS names): clients check
    the router's name against them (rustls, as zenoh uses it, will not connect without)."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    pki.mkdir(parents=True, exist_ok=True)
    now = datetime.datetime.now(datetime.timezone.utc)
    start, end = now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=days)

    def pem_key(key) -> bytes:
        return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                 serialization.NoEncryption())

    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "blindhex robot CA")])
    ca = (x509.CertificateBuilder().subject_name(ca_name).issuer_name(ca_name).public_key(ca_key.public_key())
          .serial_number(x509.random_serial_number()).not_valid_before(start).not_valid_after(end)
          .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
          .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=True, crl_sign=True,
                                       content_commitment=False, key_encipherment=False, data_encipherment=False,
                                       key_agreement=False, encipher_only=False, decipher_only=False), critical=True)
          .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), critical=False)
          .sign(ca_key, hashes.SHA256()))
    _write_private(pki / "ca.key", pem_key(ca_key))
    (pki / "ca.pem").write_bytes(ca.public_bytes(serialization.Encoding.PEM))

    sans: list[x509.GeneralName] = []
    for n in robot_names:
        try:
            sans.append(x509.IPAddress(ipaddress.ip_address(n)))
        except ValueError:
            sans.append(x509.DNSName(n))
    for role in ROLES:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (x509.CertificateBuilder()
                .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, role)]))
                .issuer_name(ca_name).public_key(key.public_key()).serial_number(x509.random_serial_number())
                .not_valid_before(start).not_valid_after(end)
                .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
                .add_extension(x509.KeyUsage(digital_signature=True, key_cert_sign=False, crl_sign=False,
                                             content_commitment=False, key_encipherment=False, data_encipherment=False,
                                             key_agreement=False, encipher_only=False, decipher_only=False),
                               critical=True)
                .add_extension(x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                               critical=False)
                .add_extension(x509.SubjectAlternativeName(sans), critical=False)
                .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
                .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False)
                .sign(ca_key, hashes.SHA256()))
        _write_private(pki / f"{role}.key", pem_key(key))
        (pki / f"{role}.pem").write_bytes(cert.public_bytes(serialization.Encoding.PEM))


def _address_or_name(n: str) -> bool:
    try:
        ipaddress.ip_address(n)
        return True
    except ValueError:
        return bool(re.fullmatch(r"(?=.{1,253}$)[A-Za-z0-9](?:[A-Za-z0-9-]{0,61}[A-Za-z0-9])?"
                                 r"(?:\.[A-Za-z0-9](?:[A-Za-z0-9-]{0,61}[A-Za-z0-9])?)*", n))


def _json5(cfg: dict, what: str) -> str:
    return f"// {what}\n// Written by `blindhex auth init`; the endpoints can be overridden with --zenoh-listen / --zenoh-connect.\n" \
           + json.dumps(cfg, indent=2) + "\n"


def init(out: Path, robot_address: str, port: int = DEFAULT_PORT, extra_names: tuple[str, ...] = (),
         force: bool = False) -> list[Path]:
    """Write the PKI and the four configs into `out`; the files written."""
    if out.exists() and not force and any((out / n).exists() for n in (*CONFIG_FILES, "pki")):
        raise ValueError(f"{out} already holds a PKI or configs (keys are not overwritten without --force)")
    if not 1 <= port <= 65535:
        raise ValueError(f"--port must be within 1..65535, got {port}")
    for n in (robot_address, *extra_names):
        if not _address_or_name(n):
            raise ValueError(f"{n!r} is not a valid address or name for the robot (an IP, or a DNS name)")
    names = list(dict.fromkeys([robot_address, "localhost", "127.0.0.1", socket.gethostname(), *extra_names]))
    out.mkdir(parents=True, exist_ok=True)
    pki = (out / "pki").resolve()
    make_pki(pki, names)
    here = f"tls/127.0.0.1:{port}"
    texts = {
        "router.json5": _json5(router_config(pki, f"tls/0.0.0.0:{port}"),
                               "The robot side: the router (blindhex up, or a servo bridge in router mode)."),
        "robot.json5": _json5(client_config(pki, "robot", here),
                              "The robot's own services connecting to its router (up hands it to its children)."),
        "operator.json5": _json5(client_config(pki, "operator", f"tls/{robot_address}:{port}"),
                                 "An operator's laptop: drive, estop (and release), the gait, anything that watches."),
        "viewer.json5": _json5(client_config(pki, "viewer", f"tls/{robot_address}:{port}"),
                               "A viewer: status, the logger and dashboard, and estop (not its release)."),
    }
    written = []
    for name, text in texts.items():
        (out / name).write_text(text)
        written.append(out / name)
    return written


def add_auth_args(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="auth_command", required=True)
    i = sub.add_parser("init", help="write a CA, certificates for robot, operator and viewer, and their zenoh configs")
    i.add_argument("dir", help="where to write them (DIR/pki, DIR/router.json5, robot.json5, operator.json5, "
                               "viewer.json5)")
    i.add_argument("--robot-address", default="127.0.0.1",
                   help="the robot computer's address as laptops reach it (IP or DNS name; default 127.0.0.1)")
    i.add_argument("--also-name", action="append", default=[], metavar="NAME",
                   help="another address or name of the robot (repeatable)")
    i.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"the router's TLS port (default {DEFAULT_PORT})")
    i.add_argument("--force", action="store_true", help="overwrite an existing PKI and configs in DIR")


def cmd_auth(a: argparse.Namespace) -> int:
    written = init(Path(a.dir), a.robot_address, a.port, tuple(a.also_name), a.force)
    for w in written:
        print(w)
    print(f"keys (0600) in {Path(a.dir) / 'pki'}; keep ca.key off the robot once you are done issuing")
    return 0
