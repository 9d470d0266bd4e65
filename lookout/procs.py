"""Child processes, started and stopped one way: by the supervisor (``lookout train``), the benches
and evaluations, and the process tests.

- :class:`Child`: one process (usually ``python -m lookout.cli <role> ...``, see :func:`lookout_argv`)
  in its own session / process group, its stdout and stderr appended to its log file. ``stop()``
  sends SIGTERM to the whole group, then SIGKILL to the group and to every descendant (children
  that started sessions of their own, like ``lookout train``'s router, learner and actors) after a
  grace period. A ``Child`` is a context manager: leaving the block stops it.
- :class:`Group`: the children of one launcher, logs in one folder; a context manager that stops
  everything it started (all groups signalled together, one shared grace period), also when the
  block raises.
- Router endpoints: :func:`start_router` / :func:`wait_for_endpoint`.

The port race, and how it is avoided: picking a free port by binding port 0 and closing the
socket (:func:`free_port`), then telling a child to listen there, races with every other process
on the machine that binds between the two moments (the child then fails with EADDRINUSE, or,
worse, a client connects to whoever took the port). So a router is started on port 0 instead
(:data:`ANY_ENDPOINT`, ``tcp/127.0.0.1:0``): the kernel gives it a free port atomically when it
binds, and the router (``lookout router --ready-file PATH``) writes the endpoint it actually
listens on to PATH (atomically, via a rename) once it is listening. The launcher waits for that
file, or for the router's exit, and only then starts clients on the endpoint it read. Because the
file is written by our own router process, a listener that belongs to someone else is never
mistaken for it (a TCP connect probe, :func:`wait_for_port`, cannot tell them apart).
``lookout train --router tcp/127.0.0.1:0`` does the same for its router and leaves the endpoint in
``<run_dir>/router.endpoint`` (:data:`ROUTER_ENDPOINT_FILE`) and in ``<run_dir>/config.yaml``; a
restarted router binds the same port again. :func:`free_port` stays for what cannot report a
bound port (a Docker published port, a unique number).
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import IO

#: listen on a port the kernel picks; the router reports which (module docstring)
ANY_ENDPOINT = "tcp/127.0.0.1:0"
#: where ``lookout train`` leaves its router's endpoint, in the run dir
ROUTER_ENDPOINT_FILE = "router.endpoint"


def lookout_argv(*args: str) -> list[str]:
    """``python -m lookout.cli <args>`` with this interpreter."""
    return [sys.executable, "-m", "lookout.cli", *args]


# --- endpoints ---


def free_port(host: str = "127.0.0.1") -> int:
    """A port that was free a moment ago. Racy (module docstring): prefer :data:`ANY_ENDPOINT`."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def _split(endpoint: str) -> tuple[str, int]:
    host, _, port = endpoint.split("/", 1)[1].rpartition(":")
    return host, int(port)


def port_is_free(endpoint: str) -> bool:
    """True when nothing listens on a tcp/ or tls/ endpoint (port 0, other transports: True)."""
    if not endpoint.startswith(("tcp/", "tls/")):
        return True
    host, port = _split(endpoint)
    if port == 0:
        return True
    with socket.socket(socket.AF_INET6 if host.startswith("[") else socket.AF_INET) as s:
        # as the router binds: a port whose last run's connections linger in TIME_WAIT (about a
        # minute after a run ends) is free; one with a listener is not
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host.strip("[]"), port))
        except OSError:
            return False
    return True


def wait_for(pred, timeout_s: float, what: str, interval_s: float = 0.05) -> None:
    """Poll ``pred`` until it is true; TimeoutError naming ``what`` after ``timeout_s`` seconds."""
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out waiting for {what}")
        time.sleep(interval_s)


def wait_for_port(endpoint: str, timeout_s: float) -> None:
    """Block until something accepts TCP connections on ``endpoint`` (it cannot say who: for a
    router we started, :func:`wait_for_endpoint` is the reliable wait)."""
    host, port = _split(endpoint)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with socket.create_connection((host.strip("[]"), port), timeout=0.5):
                return
        except OSError:
            time.sleep(0.1)
    raise ConnectionError(f"nothing opened {endpoint} within {timeout_s:.0f} s")


def bound_endpoint(requested: str, timeout_s: float = 5.0) -> str:
    """In the process that listens: ``requested`` with port 0 replaced by the port this process
    listens on (found among its own listening sockets); other endpoints unchanged."""
    if not requested.startswith(("tcp/", "tls/")):
        return requested
    proto = requested.split("/", 1)[0]
    host, port = _split(requested)
    if port != 0:
        return requested
    import psutil

    want = host.strip("[]")
    deadline = time.monotonic() + timeout_s
    while True:
        ports = sorted(
            {
                c.laddr.port
                for c in psutil.Process().net_connections(kind="tcp")
                if c.status == psutil.CONN_LISTEN and (want in ("0.0.0.0", "::") or c.laddr.ip == want)
            }
        )
        if len(ports) == 1:
            return f"{proto}/{host}:{ports[0]}"
        if len(ports) > 1:
            raise RuntimeError(f"{requested}: this process listens on several ports {ports}")
        if time.monotonic() > deadline:
            raise RuntimeError(f"{requested}: this process listens on no port of {host}")
        time.sleep(0.05)


def report_endpoint(path: str | Path, endpoint: str) -> None:
    """Write ``endpoint`` to ``path`` atomically (a reader sees all of it or no file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}-{os.getpid()}")
    tmp.write_text(endpoint + "\n")
    os.replace(tmp, path)


def wait_for_endpoint(path: str | Path, child: Child | None, timeout_s: float) -> str:
    """The endpoint a router reported in ``path`` (:func:`report_endpoint`). Raises RuntimeError
    when ``child`` (the router, or the launcher that starts it) exits first, TimeoutError after
    ``timeout_s``."""
    path = Path(path)
    deadline = time.monotonic() + timeout_s
    while True:
        if path.exists():
            text = path.read_text().strip()
            if text:
                return text
        if child is not None and child.poll() is not None:
            raise RuntimeError(
                f"{child.name} exited with {child.returncode} before reporting its endpoint; "
                f"log {child.log_path}:\n{child.log()[-2000:]}"
            )
        if time.monotonic() > deadline:
            raise TimeoutError(
                f"no endpoint in {path} within {timeout_s:.0f} s"
                + (f"; log {child.log_path}:\n{child.log()[-2000:]}" if child is not None else "")
            )
        time.sleep(0.05)


# --- processes ---


class Child:
    """One process in its own session (process group), output appended to ``log_path``.

    ``env`` is applied over ``os.environ``; a value of None removes that variable. ``start()`` may
    be called again after the process ended (the supervisor's restarts; ``restarts`` counts them
    for it)."""

    def __init__(
        self,
        name: str,
        argv: Sequence[str],
        log_path: str | Path,
        env: Mapping[str, str | None] | None = None,
        cwd: str | Path | None = None,
        stdin: int | IO | None = subprocess.DEVNULL,
        stdout: int | IO | None = None,
    ):
        self.name, self.argv = name, list(argv)
        self.log_path = Path(log_path)
        self.env, self.cwd = dict(env or {}), cwd
        self.stdin, self.stdout = stdin, stdout
        self.proc: subprocess.Popen | None = None
        self.restarts = 0

    # --- start ---
    def start(self, extra: Sequence[str] = ()) -> Child:
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        env = {**os.environ, "PYTHONUNBUFFERED": "1", **self.env}
        with self.log_path.open("ab") as log:
            # own session: a terminal's Ctrl-C reaches only the launcher, which stops its children
            # in order; and the whole group can be signalled at once
            self.proc = subprocess.Popen(
                [*self.argv, *extra],
                stdin=self.stdin,
                stdout=log if self.stdout is None else self.stdout,
                stderr=log,
                cwd=self.cwd,
                start_new_session=True,
                env={k: v for k, v in env.items() if v is not None},
            )
        return self

    # --- state ---
    @property
    def pid(self) -> int:
        if self.proc is None:
            raise RuntimeError(f"{self.name} was not started")
        return self.proc.pid

    @property
    def returncode(self) -> int | None:
        return None if self.proc is None else self.proc.returncode

    def poll(self) -> int | None:
        return None if self.proc is None else self.proc.poll()

    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def wait(self, timeout: float | None = None) -> int | None:
        """The exit status, or None when it still runs after ``timeout`` seconds."""
        if self.proc is None:
            return None
        try:
            return self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            return None

    def log(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""

    # --- signals ---
    def send_signal(self, sig: int) -> None:
        """Signal the process itself (not its group), if it still runs."""
        if self.running():
            try:
                self.proc.send_signal(sig)  # type: ignore[union-attr]
            except ProcessLookupError:
                pass

    def signal_group(self, sig: int) -> None:
        """Signal its whole process group (what a terminal's Ctrl-C would reach)."""
        if self.proc is not None:
            try:
                os.killpg(self.proc.pid, sig)
            except (ProcessLookupError, PermissionError):
                pass

    # --- stop ---
    def _descendants(self) -> list:
        import psutil

        if not self.running():
            return []
        try:
            return psutil.Process(self.proc.pid).children(recursive=True)  # type: ignore[union-attr]
        except psutil.NoSuchProcess:
            return []

    def _kill_rest(self, descendants: list) -> None:
        """SIGKILL what is left of the group and the descendants, and reap."""
        import psutil

        if self.proc is None:
            return
        self.signal_group(signal.SIGKILL)  # what is left in the group, also once the leader is gone
        self.wait(5.0)
        for d in descendants:
            try:
                d.kill()
            except psutil.NoSuchProcess:
                pass
        psutil.wait_procs(descendants, timeout=5)

    def stop(self, grace: float = 5.0) -> int | None:
        """SIGTERM to the group, SIGKILL to the group and all descendants after ``grace``
        seconds; returns the exit status (None: never started)."""
        if self.proc is None:
            return None
        descendants = self._descendants()
        if self.running():
            self.signal_group(signal.SIGTERM)
            self.wait(grace)
        self._kill_rest(descendants)
        return self.returncode

    def __enter__(self) -> Child:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def __repr__(self) -> str:
        return f"Child({self.name!r}, pid={self.proc.pid if self.proc else None}, rc={self.returncode})"


class Group:
    """The children of one launcher, logs in ``log_dir/<name>.log``; ``close()`` (or leaving the
    ``with`` block, also on an exception) stops them all. ``env`` and ``cwd`` apply to every child
    (``start`` may override them)."""

    def __init__(self, log_dir: str | Path, env: Mapping[str, str | None] | None = None, cwd: str | Path | None = None):
        self.log_dir = Path(log_dir)
        self.env, self.cwd = dict(env or {}), cwd
        self.children: list[Child] = []

    def start(
        self,
        name: str,
        argv: Sequence[str],
        env: Mapping[str, str | None] | None = None,
        cwd: str | Path | None = None,
        **kw,
    ) -> Child:
        return self.add(
            Child(name, argv, self.log_dir / f"{name}.log", {**self.env, **(env or {})}, cwd or self.cwd, **kw)
        ).start()

    def add(self, child: Child) -> Child:
        """Track a child (started or not) so ``close()`` stops it."""
        self.children.append(child)
        return child

    def get(self, name: str) -> Child:
        return next(c for c in reversed(self.children) if c.name == name)

    def log(self, name: str) -> str:
        path = self.log_dir / f"{name}.log"
        return path.read_text(errors="replace") if path.exists() else ""

    def close(self, grace: float = 5.0) -> None:
        """SIGTERM every group at once, then SIGKILL groups and descendants of those still there
        after one shared ``grace``."""
        found = [(c, c._descendants()) for c in self.children]
        for c, _ in found:
            if c.running():
                c.signal_group(signal.SIGTERM)
        deadline = time.monotonic() + grace
        for c, _ in found:
            c.wait(max(0.05, deadline - time.monotonic()))
        for c, descendants in found:
            c._kill_rest(descendants)

    def __enter__(self) -> Group:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def start_router(
    group: Group, name: str = "router", endpoint: str = ANY_ENDPOINT, extra: Sequence[str] = (), timeout_s: float = 30.0
) -> tuple[Child, str]:
    """``lookout router`` on ``endpoint`` (default: a port the kernel picks) in ``group``; returns
    it and the endpoint it listens on, once it listens (module docstring)."""
    ready = group.log_dir / f"{name}.endpoint"
    ready.unlink(missing_ok=True)
    child = group.start(name, lookout_argv("router", "--router", endpoint, "--ready-file", str(ready), *extra))
    return child, wait_for_endpoint(ready, child, timeout_s)
