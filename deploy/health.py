"""Container healthchecks (compose ``healthcheck.test``), dependency-free and fast.

``python -m lookout.deploy.health tcp HOST:PORT [HOST:PORT ...]``: every endpoint accepts TCP connections
(the router is up, or reachable from this container; the viewer's page and data ports). ``python -m lookout.deploy.health fresh FILE --max-age S``: FILE was
modified in the last S seconds (the learner writes metrics.jsonl every stats interval).
Exit 0 = healthy, 1 = not, with the reason on stderr.
"""

from __future__ import annotations

import argparse
import os
import socket
import sys
import time
from collections.abc import Sequence


def tcp_ok(host_port: str, timeout_s: float = 2.0) -> str:
    host, _, port = host_port.rpartition(":")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s):
            return ""
    except (OSError, ValueError) as e:
        return f"{host_port}: {e}"


def fresh_ok(path: str, max_age_s: float) -> str:
    try:
        age = time.time() - os.stat(path).st_mtime
    except OSError as e:
        return f"{path}: {e}"
    return "" if age <= max_age_s else f"{path} last written {age:.0f} s ago (> {max_age_s:.0f} s)"


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m lookout.deploy.health")
    sub = p.add_subparsers(dest="check", required=True)
    t = sub.add_parser("tcp")
    t.add_argument("address", nargs="+", help="HOST:PORT")
    f = sub.add_parser("fresh")
    f.add_argument("path")
    f.add_argument("--max-age", type=float, default=30.0)
    a = p.parse_args(argv)
    why = "; ".join(filter(None, map(tcp_ok, a.address))) if a.check == "tcp" else fresh_ok(a.path, a.max_age)
    if why:
        print(f"unhealthy: {why}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
