"""Actor ids for replicated containers (``lookout actor --id auto``).

Compose replicas of one service share one command and one environment, so the id comes from the
container: ``LOOKOUT_ACTOR_ID`` when set, else the replica ordinal in the container's name
(``<project>-actor-<n>`` under Compose v2, ``<project>_actor_<n>`` under v1): replica n gets id
n - 1.

The name comes from a reverse (PTR) lookup of the container's own address, asked of Docker's
embedded DNS server directly (the ``nameserver`` lines of ``/etc/resolv.conf``, ``127.0.0.11`` on
a compose network). The system resolver alone is not enough: with ``hosts: files dns`` in
``/etc/nsswitch.conf`` it answers from ``/etc/hosts``, where the engine maps the address to the
container id (``6af7683f96f1``), and never asks Docker's DNS, which knows ``lookout_actor_1``.
"""

from __future__ import annotations

import argparse
import os
import re
import socket
import struct
from collections.abc import Callable, Iterable
from pathlib import Path

ACTOR_ID_ENV = "LOOKOUT_ACTOR_ID"
_ORDINAL = re.compile(r"[-_](\d+)$")
RESOLV_CONF = Path("/etc/resolv.conf")
DNS_TIMEOUT_S = 2.0
DNS_PORT = 53


def ordinal_of(name: str) -> int | None:
    """``lookout-actor-3.lookout_default`` -> 3 (the replica number compose gives containers)."""
    m = _ORDINAL.search(name.split(".", 1)[0])
    return int(m.group(1)) if m else None


def nameservers(resolv_conf: Path | None = None) -> list[str]:
    """The IPv4 ``nameserver`` addresses of a resolv.conf (``RESOLV_CONF``), in order."""
    try:
        lines = (RESOLV_CONF if resolv_conf is None else resolv_conf).read_text().splitlines()
    except OSError:
        return []
    out = []
    for line in lines:
        parts = line.split("#", 1)[0].split()
        if len(parts) >= 2 and parts[0] == "nameserver" and re.fullmatch(r"\d+\.\d+\.\d+\.\d+", parts[1]):
            out.append(parts[1])
    return out


def _ptr_query(ip: str, qid: int) -> bytes:
    name = ".".join(reversed(ip.split("."))) + ".in-addr.arpa"
    qname = b"".join(bytes([len(p)]) + p.encode() for p in name.split(".")) + b"\0"
    return struct.pack("!HHHHHH", qid, 0x0100, 1, 0, 0, 0) + qname + struct.pack("!HH", 12, 1)  # PTR, IN


def _read_name(msg: bytes, off: int, depth: int = 0) -> tuple[str, int]:
    """A (possibly compressed) domain name at ``off``; returns it and the offset after it."""
    labels = []
    while True:
        if off >= len(msg) or depth > 16:
            raise ValueError("malformed DNS name")
        n = msg[off]
        if n & 0xC0 == 0xC0:
            ptr = struct.unpack("!H", msg[off : off + 2])[0] & 0x3FFF
            rest, _ = _read_name(msg, ptr, depth + 1)
            labels.append(rest)
            return ".".join(x for x in labels if x), off + 2
        off += 1
        if n == 0:
            return ".".join(labels), off
        labels.append(msg[off : off + n].decode("ascii", "replace"))
        off += n


def parse_ptr_answer(msg: bytes, qid: int) -> list[str]:
    """The PTR names in a DNS response to query ``qid`` (empty for NXDOMAIN or no answer)."""
    if len(msg) < 12:
        return []
    rid, flags, qd, an, _, _ = struct.unpack("!HHHHHH", msg[:12])
    if rid != qid or not flags & 0x8000 or flags & 0x000F:
        return []
    off = 12
    for _ in range(qd):
        _, off = _read_name(msg, off)
        off += 4
    names = []
    for _ in range(an):
        _, off = _read_name(msg, off)
        rtype, _, _, rdlen = struct.unpack("!HHIH", msg[off : off + 10])
        off += 10
        if rtype == 12:
            names.append(_read_name(msg, off)[0])
        off += rdlen
    return names


def dns_reverse(ip: str, server: str, port: int | None = None, timeout: float | None = None) -> list[str]:
    """Ask ``server`` (one DNS server, by UDP) for the PTR names of ``ip``."""
    qid = int.from_bytes(os.urandom(2), "big")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(DNS_TIMEOUT_S if timeout is None else timeout)
        s.sendto(_ptr_query(ip, qid), (server, DNS_PORT if port is None else port))
        msg, _ = s.recvfrom(4096)
    return parse_ptr_answer(msg, qid)


def resolve_name(
    ip: str,
    system_reverse: Callable[[str], str],
    servers: Iterable[str],
    ask: Callable[[str, str], list[str]] = dns_reverse,
) -> tuple[str | None, list[str]]:
    """The first name for ``ip`` that carries a replica number, from the system resolver and then
    from each DNS server asked directly; else (None, what was seen, for the error)."""
    seen = []
    try:
        name = system_reverse(ip)
        if ordinal_of(name) is not None:
            return name, [name]
        seen.append(f"{name!r} (system resolver)")
    except OSError as e:
        seen.append(f"system resolver: {e}")
    for server in servers:
        try:
            for name in ask(ip, server):
                if ordinal_of(name) is not None:
                    return name, seen
                seen.append(f"{name!r} (DNS {server})")
        except (OSError, ValueError, struct.error) as e:
            seen.append(f"DNS {server}: {e}")
    return None, seen


def container_name() -> str:
    """This container's name as Docker's DNS knows it (reverse lookup of its own address)."""
    ip = socket.gethostbyname(socket.gethostname())
    name, seen = resolve_name(ip, lambda a: socket.gethostbyaddr(a)[0], nameservers())
    if name is None:
        raise OSError(f"no replica name for {ip}: " + "; ".join(seen))
    return name


def actor_id(text: str) -> int:
    """argparse type for ``--id``: an integer, or ``auto``."""
    if text != "auto":
        try:
            return int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"--id must be an integer or 'auto', got {text!r}") from None
    if os.environ.get(ACTOR_ID_ENV, "").strip():
        return actor_id(os.environ[ACTOR_ID_ENV].strip())
    try:
        name = container_name()
    except OSError as e:
        raise argparse.ArgumentTypeError(
            f"--id auto: no {ACTOR_ID_ENV} and no container name with a replica number ({e}); "
            f"set {ACTOR_ID_ENV} or pass --id K"
        ) from None
    n = ordinal_of(name)
    if n is None or n < 1:
        raise argparse.ArgumentTypeError(
            f"--id auto: container name {name!r} has no replica number; set {ACTOR_ID_ENV} or pass --id K"
        )
    return n - 1
