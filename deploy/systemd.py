"""systemd integration without extra dependencies: ``sd_notify`` over the ``NOTIFY_SOCKET``
datagram socket, and the unit files ``lookout deploy`` installs.

A unit of ``Type=notify`` with ``WatchdogSec=`` expects READY=1 once the process is up, then
WATCHDOG=1 more often than every WatchdogSec; if the loop stalls, systemd kills and (with
``Restart=on-failure``) restarts it. The pilot and the camera notify from their loops. The bridge
does not notify itself: its unit runs it under :mod:`lookout.deploy.status_watchdog`, which notifies while
the bridge's status messages keep coming. The router's unit is ``Type=simple``.
"""

from __future__ import annotations

import os
import socket
import time
from dataclasses import dataclass


def sd_notify(state: str) -> bool:
    """Send ``state`` (e.g. "READY=1", "WATCHDOG=1", "STATUS=...") to systemd; False when not under systemd."""
    addr = os.environ.get("NOTIFY_SOCKET", "")
    if not addr:
        return False
    if addr[0] == "@":  # abstract namespace
        addr = "\0" + addr[1:]
    try:
        with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC) as s:
            s.setblocking(False)  # a full receive queue must never stall a control loop
            s.sendto(state.encode(), addr)
    except OSError:  # includes BlockingIOError: this notification is dropped
        return False
    return True


class Watchdog:
    """Call from a loop: READY=1 once (``ready()``), then WATCHDOG=1 at half of WATCHDOG_USEC."""

    def __init__(self) -> None:
        usec = int(os.environ.get("WATCHDOG_USEC", "0") or 0)
        self.interval = usec / 2e6 if usec else 1.0
        self.enabled = bool(os.environ.get("NOTIFY_SOCKET"))
        self._last = -float("inf")

    def ready(self, status: str = "") -> None:
        if self.enabled:
            sd_notify("READY=1" + (f"\nSTATUS={status}" if status else ""))

    def __call__(self) -> None:
        now = time.monotonic()
        if self.enabled and now - self._last >= self.interval:
            self._last = now
            sd_notify("WATCHDOG=1")


# --- unit files ---


@dataclass(frozen=True)
class Unit:
    name: str  # e.g. lookout-pilot.service
    description: str
    exec_start: list[str]
    notify: bool  # Type=notify + WatchdogSec (the process calls sd_notify)
    after: tuple[str, ...] = ()


def render(unit: Unit, *, user: str, workdir: str, pythonpath: str, watchdog_sec: float) -> str:
    """The text of one systemd service unit."""
    after = " ".join(("network-online.target", *unit.after))
    lines = [
        "# Installed by lookout deploy; edit /etc/lookout/config.yaml, not this file.",
        "[Unit]",
        f"Description={unit.description}",
        f"After={after}",
        f"Wants={' '.join(('network-online.target', *unit.after))}",
        "StartLimitIntervalSec=60",
        "StartLimitBurst=10",
        "",
        "[Service]",
        f"Type={'notify' if unit.notify else 'simple'}",
        *([f"WatchdogSec={watchdog_sec:g}", "NotifyAccess=main"] if unit.notify else []),
        f"ExecStart={' '.join(unit.exec_start)}",
        "Restart=on-failure",
        "RestartSec=2",
        "TimeoutStopSec=10",
        "KillSignal=SIGINT",
        f"User={user}",
        f"WorkingDirectory={workdir}",
        f"Environment=PYTHONPATH={pythonpath}",
        "Environment=PYTHONUNBUFFERED=1",
        "",
        "[Install]",
        "WantedBy=multi-user.target",
        "",
    ]
    return "\n".join(lines)
