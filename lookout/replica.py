"""Actor ids for replicated containers (``lookout actor --id auto``).

Replicas of one service share one command and one environment, so ``--id auto`` takes
``LOOKOUT_ACTOR_ID`` when it is set, else claims the lowest free id in the run dir, which every
replica mounts (compose's ``runs`` volume): id K is taken while a live process holds an exclusive
``flock`` on ``<run_dir>/actor-ids/K.lock``. The kernel drops the lock when the process ends,
however it ends, so two live actors never share an id, and a restarted replica takes a free one
again (its old one, while the others hold theirs). Nothing here depends on the container's name,
its network (the host network of the tests included) or a DNS server; it needs the replicas'
run dir on one machine's file system (a local volume; not NFS, whose flock may not be shared).
"""

from __future__ import annotations

import argparse
import fcntl
import os
import socket
from pathlib import Path

ACTOR_ID_ENV = "LOOKOUT_ACTOR_ID"
AUTO = "auto"
IDS_DIR = "actor-ids"
MAX_IDS = 1024


def parse_id(text: str) -> int | str:
    """argparse type for ``--id``: an integer >= 0, or ``auto``."""
    if text == AUTO:
        return AUTO
    try:
        k = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--id must be an integer or 'auto', got {text!r}") from None
    if k < 0:
        raise argparse.ArgumentTypeError(f"--id must be >= 0, got {k}")
    return k


class IdClaim:
    """An actor id held for the life of this process (or until :meth:`release`)."""

    def __init__(self, actor_id: int, fd: int | None = None, path: Path | None = None):
        self.actor_id, self._fd, self.path = actor_id, fd, path

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing drops the flock
            self._fd = None


def claim(run_dir: str | Path, limit: int = MAX_IDS) -> IdClaim:
    """The lowest id in ``[0, limit)`` whose lock file in ``run_dir/actor-ids`` no live process
    holds; the lock stays held while the returned claim (its file descriptor) lives."""
    if not str(run_dir):
        raise ValueError(f"--id auto needs run.run_dir (the folder the replicas share), or {ACTOR_ID_ENV}")
    d = Path(run_dir) / IDS_DIR
    d.mkdir(parents=True, exist_ok=True)
    for k in range(limit):
        path = d / f"{k}.lock"
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o600)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            continue
        os.ftruncate(fd, 0)
        os.write(fd, f"pid {os.getpid()} on {socket.gethostname()}\n".encode())  # who holds it, for people
        return IdClaim(k, fd, path)
    raise ValueError(f"--id auto: all {limit} actor ids in {d} are held by live actors")


def resolve(requested: int | str, run_dir: str | Path) -> IdClaim:
    """``--id K`` as given; ``--id auto``: ``LOOKOUT_ACTOR_ID`` when set, else a claim in ``run_dir``."""
    if requested != AUTO:
        return IdClaim(int(requested))
    env = os.environ.get(ACTOR_ID_ENV, "").strip()
    if env:
        try:
            k = parse_id(env)
        except argparse.ArgumentTypeError as e:
            raise ValueError(f"{ACTOR_ID_ENV}: {e}") from None
        if k == AUTO:
            raise ValueError(f"{ACTOR_ID_ENV} must be an integer, got 'auto'")
        return IdClaim(int(k))
    return claim(run_dir)
