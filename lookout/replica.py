"""Actor ids for replicated containers (``lookout actor --id auto``).

Compose replicas of one service share one command and one environment, so the id comes from the
container: ``LOOKOUT_ACTOR_ID`` when set, else the replica ordinal in the container's name
(``<project>-actor-<n>``, which Docker's embedded DNS returns for a reverse lookup of the
container's own address): replica n gets id n - 1.
"""

from __future__ import annotations

import argparse
import os
import re
import socket

ACTOR_ID_ENV = "LOOKOUT_ACTOR_ID"
_ORDINAL = re.compile(r"[-_](\d+)$")


def ordinal_of(name: str) -> int | None:
    """``lookout-actor-3.lookout_default`` -> 3 (the replica number compose gives containers)."""
    m = _ORDINAL.search(name.split(".", 1)[0])
    return int(m.group(1)) if m else None


def container_name() -> str:
    """This container's name as Docker's DNS knows it (reverse lookup of its own address)."""
    return socket.gethostbyaddr(socket.gethostbyname(socket.gethostname()))[0]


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
        raise argparse.ArgumentTypeError(f"--id auto: no {ACTOR_ID_ENV} and no container name ({e})") from None
    n = ordinal_of(name)
    if n is None or n < 1:
        raise argparse.ArgumentTypeError(
            f"--id auto: container name {name!r} has no replica number; set {ACTOR_ID_ENV} or pass --id K"
        )
    return n - 1
