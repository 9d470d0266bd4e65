"""Process lifecycle shared by every long-running Lookout process: a stop flag set by SIGINT /
SIGTERM (so Ctrl-C ends a loop at a clean point, with a final checkpoint or stats message), and by
the death of a supervising parent (so a killed ``lookout train`` never leaves orphans)."""

from __future__ import annotations

import logging
import os
import signal
import threading
import time

log = logging.getLogger(__name__)

#: set by the supervisor in its children's environment: stop when the supervisor is gone
SUPERVISED_ENV = "LOOKOUT_SUPERVISOR_PID"
#: written into the run dir by the learner when it ends the run; the supervisor restarts an actor
#: that exits 0 unless this file is there (a control message could be forged, a file cannot)
RUN_ENDED_FILE = "run.ended"


class StopFlag:
    def __init__(self, install_signals: bool = True):
        self._event = threading.Event()
        self.reason = ""
        self._parent = int(os.environ.get(SUPERVISED_ENV, "0") or 0)
        if install_signals and threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, self._on_signal)
            signal.signal(signal.SIGTERM, self._on_signal)

    def _on_signal(self, signum: int, _frame) -> None:
        self.set(signal.Signals(signum).name)

    @staticmethod
    def stopped_cleanly() -> None:
        """The loop has stopped and saved what it owns: from here SIGINT / SIGTERM are ignored.
        Python's shutdown puts the default action back on signals that have a Python handler
        (not on ignored ones), so a stop sent while the process closes its sessions and exits
        (``docker compose up --exit-code-from learner`` stops everything the moment the first
        actor ends) would otherwise kill a clean exit 0 into 143."""
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, signal.SIG_IGN)
            signal.signal(signal.SIGTERM, signal.SIG_IGN)

    def set(self, reason: str) -> None:
        if not self._event.is_set():
            self.reason = reason
            log.info("stopping: %s", reason)
        self._event.set()

    def __bool__(self) -> bool:
        if not self._event.is_set() and self._parent and os.getppid() != self._parent:
            self.set("supervisor is gone")
        return self._event.is_set()

    def wait(self, seconds: float) -> bool:
        """Sleep up to ``seconds``; True if stop was requested."""
        end = time.monotonic() + seconds
        while not self:
            left = end - time.monotonic()
            if left <= 0:
                return False
            self._event.wait(min(left, 0.5))
        return True


class Every:
    """True once per ``interval_s`` (monotonic clock): ``if stats_due(): ...``."""

    def __init__(self, interval_s: float, start_due: bool = False):
        self.interval = interval_s
        self.last = -float("inf") if start_due else time.monotonic()

    @classmethod
    def always(cls) -> Every:
        """Due at every call, for a loop that must not read the clock (serial mode)."""
        return cls(-1.0)

    def __call__(self) -> bool:
        if self.interval < 0:
            return True
        now = time.monotonic()
        if self.interval > 0 and now - self.last >= self.interval:
            self.last = now
            return True
        return False
