"""Shared helpers for process tests. Child processes are started through lookout.procs (a Group
per test, the ``procs`` fixture, kills every process group it started at teardown, even when the
test fails); routers listen on port 0 and report the port they got (no free-port race)."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

from lookout.procs import ANY_ENDPOINT, ROUTER_ENDPOINT_FILE, Child, Group, lookout_argv, wait_for_endpoint

__all__ = [
    "ANY_ENDPOINT",
    "Child",
    "Group",
    "REPO",
    "Recorder",
    "CI_ENV",
    "line_tracking_bundle",
    "lookout_cmd",
    "read_jsonl",
    "skip_or_fail",
    "systemd_verify_problems",
    "train_endpoint",
    "wait_until",
]

REPO = Path(__file__).resolve().parent.parent


def lookout_cmd(*args: str) -> list[str]:
    return lookout_argv(*args)


def train_endpoint(run_dir: Path, train: Child, timeout: float = 60.0) -> str:
    """The endpoint of the router that ``lookout train --run-dir run_dir --router tcp/127.0.0.1:0``
    started, once it listens (lookout.procs)."""
    return wait_for_endpoint(Path(run_dir) / ROUTER_ENDPOINT_FILE, train, timeout)


def wait_until(pred: Callable[[], object], timeout: float, what: str | Callable[[], str], interval: float = 0.1):
    """Poll ``pred`` until truthy; fail with ``what`` after ``timeout`` seconds. ``what`` may be a
    callable, evaluated only at the failure, so a process log in it is read when it says most."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = pred()
        if value:
            return value
        time.sleep(interval)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what() if callable(what) else what}")


def read_jsonl(path: Path) -> list[dict]:
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


class Recorder:
    """Decoded messages per key, with the client's receive time: ``bus.subscribe(key,
    rec.handler(Cls))``, then ``rec.get(key, since)`` (messages) or ``rec.timed(key)`` ((t, msg))."""

    def __init__(self, max_bytes: int = 1 << 20) -> None:
        import threading

        self.lock = threading.Lock()
        self.items: dict[str, list[tuple[float, object]]] = {}
        self.max_bytes = max_bytes

    def handler(self, cls):
        from lookout import codec

        def h(key: str, data: bytes) -> None:
            msg = codec.decode(data, cls, max_bytes=self.max_bytes)
            with self.lock:
                self.items.setdefault(key, []).append((time.time(), msg))

        return h

    def timed(self, key: str) -> list[tuple[float, object]]:
        with self.lock:
            return list(self.items.get(key, []))

    def get(self, key: str, since: float = 0.0) -> list:
        return [m for t, m in self.timed(key) if t >= since]


def systemd_verify_problems(units: list[str]) -> list[str]:
    """What ``systemd-analyze verify`` finds wrong with unit files, less what only the robot has
    (its venv's python, its users, its paths)."""
    import subprocess

    r = subprocess.run(["systemd-analyze", "verify", "--man=no", *units], capture_output=True, text=True, timeout=60)
    return [
        line
        for line in (r.stdout + r.stderr).splitlines()
        if line.strip()
        and "venv/bin/python" not in line
        and "User" not in line
        and "Failed to prepare" not in line
        and "not found" not in line.lower()
    ]


#: set by .ci/run, which installs sshd and rsync and starts an engine with the image first
CI_ENV = "LOOKOUT_CI"


def skip_or_fail(why: str) -> None:
    """A test that needs what this machine lacks (``why``): skipped, but failed under CI, which
    provides it, so a real-engine or real-ssh test can never pass there by skipping."""
    import os

    import pytest

    if os.environ.get(CI_ENV):
        pytest.fail(f"{CI_ENV} is set, so this must run: {why}")
    pytest.skip(why)


def line_tracking_bundle(out: Path, version: int) -> Path:
    """A bundle of an untrained line-tracking policy at ``version`` in ``out`` (lookout export's
    writer), its config pointing at a training router, not the robot's."""
    from lookout.config import Config
    from lookout.deploy.export import export_bundle, task_layout
    from lookout.networks import build_policy

    cfg = Config()
    cfg.env.task = "line_tracking"
    cfg.transport.router_endpoint = "tcp/127.0.0.1:17447"
    layout, action = task_layout(cfg)
    export_bundle(cfg, build_policy(cfg, layout.shape, action["num_actions"]), version, out, {"test": True})
    return out
