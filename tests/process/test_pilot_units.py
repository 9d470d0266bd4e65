"""The bridge's systemd watchdog (deploy.status_watchdog) with the real bridge on a virtual CAN
bus: READY=1 on its first status, WATCHDOG=1 while its status keeps coming, none while the bridge
is frozen (SIGSTOP), again after SIGCONT; SIGTERM reaches the bridge and both exit."""

from __future__ import annotations

import signal
import socket
import sys
import tempfile
import threading
import time
from pathlib import Path

import psutil
import pytest

from helpers import lookout_cmd, wait_until


class NotifySocket(threading.Thread):
    def __init__(self) -> None:
        super().__init__(daemon=True)
        self.path = str(Path(tempfile.mkdtemp(prefix="lk-", dir="/tmp")) / "n.sock")
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(self.path)
        self.sock.settimeout(0.1)
        self.got: list[tuple[float, str]] = []
        self.done = threading.Event()

    def run(self) -> None:
        while not self.done.is_set():
            try:
                self.got.append((time.monotonic(), self.sock.recv(256).decode()))
            except TimeoutError:
                pass

    def count(self, text: str, since: float) -> int:
        return sum(1 for t, m in list(self.got) if t >= since and m.startswith(text))


@pytest.mark.timeout(60)
def test_bridge_unit_watchdog_follows_bridge_status(procs, router):
    notify = NotifySocket()
    notify.start()
    bridge = lookout_cmd(
        "bridge",
        "--robot-id",
        "wd1",
        "--router",
        router,
        "--can-interface",
        "virtual",
        "--can-channel",
        f"wd-{time.monotonic_ns()}",
        "--set",
        "bridge.auto_configure=false",
    )
    wrapper = procs.start(
        "wrapper",
        [
            sys.executable,
            "-m",
            "lookout.deploy.status_watchdog",
            "--robot-id",
            "wd1",
            "--router",
            router,
            "--",
            *bridge,
        ],
        env={"NOTIFY_SOCKET": notify.path, "WATCHDOG_USEC": "400000"},
    )
    try:
        wait_until(lambda: notify.count("READY=1", 0), 40, lambda: "READY=1: " + procs.log("wrapper")[-2000:])
        t = time.monotonic()  # every 0.2 s (half of WATCHDOG_USEC) while status is fresh: waited for
        wait_until(lambda: notify.count("WATCHDOG=1", t) >= 3, 30, "3 x WATCHDOG=1 while the bridge runs")
        child = psutil.Process(wrapper.pid).children()[0]
        assert "bridge" in " ".join(child.cmdline())
        # --- frozen bridge: no status, no WATCHDOG=1 (systemd would kill and restart the unit) ---
        child.send_signal(signal.SIGSTOP)
        time.sleep(0.4)
        t = time.monotonic()
        time.sleep(1.2)
        assert notify.count("WATCHDOG=1", t) == 0
        child.send_signal(signal.SIGCONT)
        wait_until(lambda: notify.count("WATCHDOG=1", t + 1.2), 30, "WATCHDOG=1 after SIGCONT")
        # --- stop: the signal reaches the bridge, both exit ---
        wrapper.send_signal(signal.SIGTERM)
        wrapper.wait(15)
        assert not child.is_running() or child.status() == psutil.STATUS_ZOMBIE
    finally:
        notify.done.set()
