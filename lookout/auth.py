"""Who may say what: credentials, Zenoh TLS with client certificates, and access control.

``lookout secrets init DIR`` writes a CA and one certificate per identity (its common name is
the identity) into DIR, every file 0600. With ``security.secrets_dir`` set, every session Lookout
opens speaks TLS and presents its identity's certificate (mutual TLS: a client without a
certificate signed by the CA is refused during the handshake), and the router enforces the
access-control rules of :func:`acl_config` per key expression and identity, deny by default:

- anyone authenticated may subscribe, query and put ``robot/*/estop``;
- the learner alone may put weights, learner stats, control and credit, and serve ``weights_latest``;
- ``actor-K`` only ``transitions/K`` and ``stats/actor/K``;
- on the robot, only ``pilot`` may put ``cmd/*``, only ``operator`` ``bridge/control``
  (activate, rearm); the bridge and the sim twin their state and status, cameras their frames.

Which identity a process is: ``security.identity``, else the one of its command
(:data:`COMMAND_IDENTITY`; ``lookout actor --id K`` is ``actor-K``). :func:`use` records it for the
process when its flags are parsed; :mod:`lookout.transport` builds every session from it.

A router that would listen beyond loopback refuses to start without a secrets dir unless
``security.insecure`` (``--insecure``) is set; on loopback it may stay open and says so.
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
import re
import shutil
import stat
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from lookout import keys

#: command -> the identity its process presents when security.identity is empty
COMMAND_IDENTITY = {
    "router": "router",
    "train": "supervisor",
    "learner": "learner",
    "sim": "sim",
    "bridge": "bridge",
    "pilot": "pilot",
    "camera": "camera",
    "interest": "interest",
}
OBSERVER = "observer"  # any other command: may read, and put an e-stop
FIXED_IDENTITIES = (
    "router",
    "learner",
    "supervisor",
    "pilot",
    "operator",
    "bridge",
    "sim",
    "camera",
    "interest",
    OBSERVER,
)
MANIFEST = "identities.json"
_IDENTITY = re.compile(r"^[a-z][a-z0-9-]{0,62}$")


def actor_identity(actor_id: int | str) -> str:
    return f"actor-{actor_id}"


# --- what each identity may put / serve (ingress), besides what everyone may ---


def _may_put(identity: str) -> list[str]:
    if identity == "learner":
        return [keys.weights("*"), keys.learner_stats("*"), keys.control("*"), keys.credit("*")]
    if identity.startswith("actor-"):
        k = identity[len("actor-") :]
        return [keys.transitions("*", k), keys.actor_stats("*", k)]
    if identity == "pilot":
        # the pilot's identity also runs lookout sdm repeat (deploy/view_robot.py): its status key
        return [
            keys.robot_cmd_drive("*"),
            keys.robot_cmd_pan_tilt("*"),
            keys.robot_pilot_status("*"),
            keys.robot_sdm_status("*"),
        ]
    if identity == "operator":
        # activate / rearm a bridge, and mark views seen enough for a fleet's interest memories
        return [keys.robot_bridge_control("*"), keys.fleet_uninteresting("*")]
    if identity == "bridge":
        return [keys.robot_state_drive("*"), keys.robot_state_pan_tilt("*"), keys.robot_bridge_status("*")]
    if identity == "sim":
        return [
            keys.robot_state_drive("*"),
            keys.robot_state_pan_tilt("*"),
            keys.robot_bridge_status("*"),
            keys.robot_camera("*", "*"),
        ]
    if identity == "camera":
        return [keys.robot_camera("*", "*")]
    if identity == "interest":
        return [keys.robot_interest("*"), keys.fleet_uninteresting("*")]
    return []  # router, supervisor, observer: read only


def _may_serve(identity: str) -> list[str]:
    return [keys.weights_latest("*")] if identity == "learner" else []


READ_MESSAGES = ["declare_subscriber", "query", "declare_liveliness_subscriber", "liveliness_query"]
DELIVER_MESSAGES = [
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "declare_queryable",
    "reply",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
]


def acl_config(identities: Iterable[str]) -> dict[str, Any]:
    """Zenoh ``access_control`` for these identities (certificate common names), deny by default."""
    ids = sorted(set(identities))
    rules: list[dict[str, Any]] = [
        {
            "id": "read",
            "permission": "allow",
            "flows": ["ingress"],
            "messages": READ_MESSAGES,
            "key_exprs": [keys.everything()],
        },
        {
            "id": "deliver",
            "permission": "allow",
            "flows": ["egress"],
            "messages": DELIVER_MESSAGES,
            "key_exprs": [keys.everything()],
        },
        {
            "id": "estop",
            "permission": "allow",
            "flows": ["ingress"],
            "messages": ["put"],
            "key_exprs": [keys.robot_estop("*")],
        },
    ]
    subjects: list[dict[str, Any]] = [{"id": "authenticated", "cert_common_names": ids}]
    policies: list[dict[str, Any]] = [{"rules": ["read", "deliver", "estop"], "subjects": ["authenticated"]}]
    for ident in ids:
        own = []
        if puts := _may_put(ident):
            rules.append(
                {
                    "id": f"put:{ident}",
                    "permission": "allow",
                    "flows": ["ingress"],
                    "messages": ["put"],
                    "key_exprs": puts,
                }
            )
            own.append(f"put:{ident}")
        if serves := _may_serve(ident):
            rules.append(
                {
                    "id": f"serve:{ident}",
                    "permission": "allow",
                    "flows": ["ingress"],
                    "messages": ["declare_queryable", "reply"],
                    "key_exprs": serves,
                }
            )
            own.append(f"serve:{ident}")
        if own:
            subjects.append({"id": f"id:{ident}", "cert_common_names": [ident]})
            policies.append({"rules": own, "subjects": [f"id:{ident}"]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


# --- the process's own credentials ---


@dataclass
class Credentials:
    secrets_dir: str = ""
    identity: str = ""
    insecure: bool = False

    @property
    def enabled(self) -> bool:
        return bool(self.secrets_dir)


_current = Credentials()


def use(command: str, security: Any, actor_id: int | None = None) -> Credentials:
    """Record the credentials of this process (called once its flags are parsed)."""
    identity = security.identity or (
        actor_identity(actor_id) if command == "actor" and actor_id is not None else COMMAND_IDENTITY.get(command, "")
    )
    _current.secrets_dir, _current.identity, _current.insecure = (
        security.secrets_dir,
        identity or OBSERVER,
        security.insecure,
    )
    return _current


def current() -> Credentials:
    return _current


def identities(secrets_dir: str | Path) -> list[str]:
    """The identities a secrets dir holds certificates for."""
    path = Path(secrets_dir) / MANIFEST
    if not path.exists():
        raise FileNotFoundError(f"{path}: not a secrets dir (make one with `lookout secrets init {secrets_dir}`)")
    return list(json.loads(path.read_text())["identities"])


def _file(secrets_dir: str | Path, name: str) -> str:
    path = Path(secrets_dir) / name
    if not path.exists():
        raise FileNotFoundError(f"{path} is missing (lookout secrets init / add)")
    return str(path.resolve())


def tls_client(secrets_dir: str | Path, identity: str) -> dict[str, Any]:
    """``transport/link/tls`` of a client presenting ``identity``'s certificate."""
    return {
        "root_ca_certificate": _file(secrets_dir, "ca.pem"),
        "connect_certificate": _file(secrets_dir, f"{identity}.pem"),
        "connect_private_key": _file(secrets_dir, f"{identity}.key"),
        "enable_mtls": True,
        "verify_name_on_connect": True,
    }


def tls_router(secrets_dir: str | Path) -> dict[str, Any]:
    """``transport/link/tls`` of the router: its certificate, and client certificates required."""
    return {
        "root_ca_certificate": _file(secrets_dir, "ca.pem"),
        "listen_certificate": _file(secrets_dir, "router.pem"),
        "listen_private_key": _file(secrets_dir, "router.key"),
        "enable_mtls": True,
    }


def secure_endpoint(endpoint: str) -> str:
    """``tcp/host:port`` as ``tls/host:port`` (TLS endpoints and others unchanged)."""
    return "tls/" + endpoint[4:] if endpoint.startswith("tcp/") else endpoint


def is_loopback(endpoint: str) -> bool:
    """True when ``endpoint`` (proto/host:port) is only reachable from this machine."""
    try:
        host = endpoint.split("/", 1)[1].rpartition(":")[0].strip("[]")
    except IndexError:
        return False
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class InsecureListen(RuntimeError):
    """A router asked to listen beyond loopback without authentication."""


def check_listen(endpoint: str, creds: Credentials | None = None) -> str:
    """Refuse (InsecureListen) to listen beyond loopback without auth unless insecure; returns
    the line that says how the router is secured."""
    creds = creds or _current
    if creds.enabled:
        return f"authenticated: mutual TLS with certificates from {creds.secrets_dir}, access control on"
    if is_loopback(endpoint):
        return "OPEN: no authentication (loopback only; pass --secrets DIR to require certificates)"
    if creds.insecure:
        return "OPEN BEYOND LOOPBACK: no authentication (--insecure): anyone who reaches the port may say anything"
    raise InsecureListen(
        f"refusing to listen on {endpoint} without authentication: make credentials with "
        f"`lookout secrets init DIR` and pass --secrets DIR (or --insecure on a network you trust)"
    )


# --- lookout secrets init ---


def write_private(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` readable by its owner alone (0600 from the moment it exists)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    try:
        os.write(fd, data)
    finally:
        os.close(fd)
    os.chmod(path, stat.S_IRUSR | stat.S_IWUSR)


def copy_private(src: Path, names: Iterable[str], dst: Path) -> None:
    """Make ``dst`` (0700) hold exactly ``names``, copied from ``src`` (0600 each); anything else
    in it goes (a rotated-out identity's key must not linger). ValueError when one is missing."""
    names = list(names)
    dst.mkdir(parents=True, exist_ok=True)
    os.chmod(dst, 0o700)
    for old in dst.iterdir():
        if old.name not in names:
            shutil.rmtree(old) if old.is_dir() and not old.is_symlink() else old.unlink()
    for name in names:
        f = src / name
        if not f.is_file():
            raise ValueError(f"{f} is missing (lookout secrets init {src})")
        write_private(dst / name, f.read_bytes())


def init_secrets(
    secrets_dir: str | Path,
    actors: int = 2,
    hosts: Sequence[str] = (),
    days: int = 365,
    extra: Sequence[str] = (),
) -> list[str]:
    """A CA and a certificate + key per identity in ``secrets_dir`` (files 0600, dir 0700).
    ``hosts``: names and addresses the router is reached at besides localhost / 127.0.0.1 (its
    certificate's subject alternative names). Returns the identities. An existing CA is reused,
    so adding actors or rotating leaf certificates keeps the others valid."""
    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    out = Path(secrets_dir)
    out.mkdir(parents=True, exist_ok=True)
    os.chmod(out, 0o700)
    now = datetime.datetime.now(datetime.UTC)
    start, end = now - datetime.timedelta(minutes=5), now + datetime.timedelta(days=days)

    def pem_key(k: Any) -> bytes:
        return k.private_bytes(
            serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
        )

    ca_key_path, ca_path = out / "ca.key", out / "ca.pem"
    if ca_key_path.exists() and ca_path.exists():
        ca_key = serialization.load_pem_private_key(ca_key_path.read_bytes(), None)
        ca = x509.load_pem_x509_certificate(ca_path.read_bytes())
    else:
        ca_key = ec.generate_private_key(ec.SECP256R1())
        name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "lookout-ca")])
        ca = (
            x509.CertificateBuilder()
            .subject_name(name)
            .issuer_name(name)
            .public_key(ca_key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(start)
            .not_valid_after(now + datetime.timedelta(days=10 * days))
            .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
            .add_extension(
                x509.KeyUsage(
                    digital_signature=True,
                    key_cert_sign=True,
                    crl_sign=True,
                    content_commitment=False,
                    key_encipherment=False,
                    data_encipherment=False,
                    key_agreement=False,
                    encipher_only=False,
                    decipher_only=False,
                ),
                critical=True,
            )
            .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), critical=False)
            .sign(ca_key, hashes.SHA256())  # type: ignore[arg-type]
        )
        write_private(ca_key_path, pem_key(ca_key))
        write_private(ca_path, ca.public_bytes(serialization.Encoding.PEM))

    wanted = [*FIXED_IDENTITIES, *(actor_identity(k) for k in range(actors)), *extra]
    for ident in wanted:
        if not _IDENTITY.match(ident):
            raise ValueError(f"identity {ident!r}: lower-case letters, digits and '-' only")
        key = ec.generate_private_key(ec.SECP256R1())
        sans: list[x509.GeneralName] = [x509.DNSName(ident)]
        if ident == "router":
            sans += [x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]
            for h in hosts:
                try:
                    sans.append(x509.IPAddress(ipaddress.ip_address(h)))
                except ValueError:
                    sans.append(x509.DNSName(h))
        cert = (
            x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, ident)]))
            .issuer_name(ca.subject)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(start)
            .not_valid_after(end)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False)  # type: ignore[arg-type]
            .add_extension(
                x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
                critical=False,
            )
            .add_extension(x509.SubjectAlternativeName(sans), critical=False)
            .sign(ca_key, hashes.SHA256())  # type: ignore[arg-type]
        )
        write_private(out / f"{ident}.key", pem_key(key))
        write_private(out / f"{ident}.pem", cert.public_bytes(serialization.Encoding.PEM))
    known = set(wanted)
    if (out / MANIFEST).exists():
        known |= set(identities(out))
    write_private(out / MANIFEST, json.dumps({"identities": sorted(known)}, indent=1).encode())
    write_compose_mounts(out)
    return sorted(known)


#: ``<secrets dir>/compose/<service>/``: what each compose.yaml service mounts read-only at /secrets
COMPOSE_MOUNTS = "compose"


def compose_mount_files(identities_: Iterable[str]) -> dict[str, list[str]]:
    """Per compose service, the files of the secrets dir it gets: the CA certificate and its own
    identity's pair (the router: also identities.json, for its rules). Actor replicas share one
    service, so the ``actor`` mount holds every ``actor-K`` pair (docs/security.md). Never
    ``ca.key``."""
    actors = sorted(i for i in identities_ if i.startswith("actor-"))

    def pair(identity: str) -> list[str]:
        return [f"{identity}.pem", f"{identity}.key"]

    return {
        "router": ["ca.pem", *pair("router"), MANIFEST],
        "learner": ["ca.pem", *pair("learner")],
        "actor": ["ca.pem", *(f for a in actors for f in pair(a))],
    }


#: the identities whose processes run on a robot (lookout deploy's units, and the interest scorer)
ROBOT_IDENTITIES = ("router", "bridge", "camera", "pilot", "interest")
_ROBOT_OPTIONAL = ("interest",)  # a secrets dir made before the interest identity existed lacks it


def robot_mount_files(identities_: Iterable[str]) -> list[str]:
    """The files of a secrets dir that ``lookout deploy --secrets`` puts on a robot: the CA
    certificate, identities.json (the robot's router builds its access rules from it) and the pairs
    of :data:`ROBOT_IDENTITIES`. Never ``ca.key``, and no operator, learner, actor or supervisor
    key. ValueError when a required robot identity has no certificate."""
    have = set(identities_)
    missing = [i for i in ROBOT_IDENTITIES if i not in have and i not in _ROBOT_OPTIONAL]
    if missing:
        raise ValueError(f"the secrets dir has no certificates for {', '.join(missing)} (lookout secrets init DIR)")
    return ["ca.pem", MANIFEST, *(f for i in ROBOT_IDENTITIES if i in have for f in (f"{i}.pem", f"{i}.key"))]


def write_compose_mounts(secrets_dir: str | Path) -> dict[str, list[str]]:
    """(Re)write ``<secrets_dir>/compose/<service>/`` as copies (files 0600, dirs 0700), so each
    service mounts only its own credentials; stale files there are removed."""
    out = Path(secrets_dir)
    files = compose_mount_files(identities(out))
    root = out / COMPOSE_MOUNTS
    root.mkdir(exist_ok=True)
    os.chmod(root, 0o700)
    for service, names in files.items():
        copy_private(out, names, root / service)
    return files


def secrets_main(argv: Sequence[str]) -> int:
    """``lookout secrets init DIR [--actors N] [--host H ...] [--identity NAME ...]``."""
    import argparse

    p = argparse.ArgumentParser(prog="lookout secrets", description="credentials for authenticated Zenoh")
    sub = p.add_subparsers(dest="cmd", required=True)
    init = sub.add_parser("init", help="write (or rotate) a CA and per-identity certificates into DIR, files 0600")
    init.add_argument("dir")
    init.add_argument("--actors", type=int, default=2, help="actor identities actor-0 .. actor-(N-1)")
    init.add_argument("--host", action="append", default=[], help="a name or address the router is reached at")
    init.add_argument("--identity", action="append", default=[], help="an extra identity (read-only + e-stop)")
    init.add_argument("--days", type=int, default=365, help="validity of the identity certificates")
    args = p.parse_args(list(argv))
    ids = init_secrets(args.dir, args.actors, args.host, args.days, args.identity)
    print(f"wrote a CA and certificates for {len(ids)} identities into {args.dir} (files 0600): {', '.join(ids)}")
    print(
        f"use: lookout train --secrets {args.dir} ...; processes elsewhere: --secrets DIR "
        "with the CA certificate and their own identity's pair"
    )
    print(
        f"compose.yaml mounts {args.dir}/{COMPOSE_MOUNTS}/<service>/ read-only at /secrets (LOOKOUT_SECRETS={args.dir})"
    )
    return 0
