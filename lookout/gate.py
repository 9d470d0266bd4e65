"""Which robot commands (DriveCommand, PanTiltCommand) a robot acts on: one gate per command
stream, the same in the sim twin and the bridge, so a pilot gets the same answers from both.

A command is checked in this order; the first rule it breaks names its rejection:

1. ``malformed:<codec reason>``: over ``bridge.max_message_bytes`` (rejected unread) or failing
   the codec's checks;
2. ``stale:stamp``: stamped more than ``bridge.max_command_age_s`` ago (receiver's wall clock);
   ``future:stamp``: stamped more than :data:`FUTURE_TOLERANCE_S` ahead of it;
3. ``stale:seq``: its ``(incarnation, seq)`` is not after the last accepted one of the stream
   (compared lexicographically). A sender takes ``time.time_ns()`` at process start as its
   incarnation (:func:`new_incarnation`), so a restarted sender is accepted at once with seq
   from 0, and of two live senders the one started last wins;
4. the receiver's own refusal (the bridge's ``not_active:<STATE>``), counted as given.

The order is remembered only while it can matter: once the last accepted stamp is older than
``max_command_age_s``, anything older than that command already fails rule 2, so the gate forgets
it. A sender whose incarnation went backwards (a clock stepped back between restarts) is thus
accepted again after that much silence. The bridge's activation leaves the gate alone: a command
the gate passed while the bridge was inactive still counts for the order, and a restarted pilot
needs no re-activation to be heard.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Generic, TypeVar

from lookout import codec
from lookout.config import BridgeConfig
from lookout.messages import BridgeControl, DriveCommand, Estop, PanTiltCommand

#: a stamp may be this far ahead of the receiver's clock: the pilot usually runs on the robot's
#: own clock, and NTP keeps a LAN host within milliseconds; a sender further ahead has a wrong
#: clock, and its commands would stay fresh longer than max_command_age_s
FUTURE_TOLERANCE_S = 0.1

C = TypeVar("C", DriveCommand, PanTiltCommand)


def new_incarnation() -> int:
    """A command sender's incarnation: nanoseconds since the epoch at process start (63 bits
    until 2262), increasing across restarts."""
    return time.time_ns()


@dataclass
class CommandCounts:
    """Decisions on commands, shared by the gates of one robot (and the bridge's own refusals)."""

    accepted: int = 0
    rejected: int = 0
    malformed: int = 0
    stale: int = 0  # stale:*, future:*
    last_rejection: str = ""
    reasons: dict[str, int] = field(default_factory=dict)

    def reject(self, reason: str) -> None:
        kind = reason.split(":", 1)[0]
        self.rejected += 1
        self.malformed += kind == "malformed"
        self.stale += kind in ("stale", "future")
        self.reasons[reason] = self.reasons.get(reason, 0) + 1
        self.last_rejection = reason


class CommandGate(Generic[C]):
    """Decodes and admits the commands of one stream (see the module docstring for the rules)."""

    def __init__(
        self, cls: type[C], limits: BridgeConfig, counts: CommandCounts, wall_clock: Callable[[], float] = time.time
    ):
        self.cls: type[C] = cls
        self.counts, self.wall = counts, wall_clock
        self.max_bytes, self.max_age_s = limits.max_message_bytes, limits.max_command_age_s
        self.last: tuple[int, int] | None = None  # (incarnation, seq) of the last accepted command
        self.last_stamp = 0.0

    def admit(self, data: bytes, refuse: str = "") -> C | None:
        """The command in ``data`` if the robot should act on it, else None (the reason counted).
        ``refuse``: why the receiver cannot act on a valid command now; the command still counts
        for the order."""
        try:
            cmd = codec.decode(data, self.cls, max_bytes=self.max_bytes)
        except codec.DecodeError as e:
            self.counts.reject(f"malformed:{e.reason}")
            return None
        except Exception:  # the backstop: nothing one message holds may crash a robot's loop
            self.counts.reject("malformed:internal")
            return None
        reason = self._check(cmd) or refuse
        if reason:
            self.counts.reject(reason)
            return None
        self.counts.accepted += 1
        return cmd

    def _check(self, cmd: C) -> str:
        """'' when ``cmd`` is fresh and after the last accepted command (it becomes the last), else why not."""
        now = self.wall()
        if now - cmd.stamp > self.max_age_s:
            return "stale:stamp"
        if cmd.stamp - now > FUTURE_TOLERANCE_S:
            return "future:stamp"
        if self.last is not None and now - self.last_stamp > self.max_age_s:
            self.last = None  # every command older than the last accepted one is stale by now
        order = (cmd.incarnation, cmd.seq)
        if self.last is not None and order <= self.last:
            return "stale:seq"
        self.last, self.last_stamp = order, cmd.stamp
        return ""


class EstopLatch:
    """The e-stop of a robot without the bridge's lifecycle (the sim twin): anything on the
    e-stop key latches it, even bytes that do not decode; only a ``rearm`` on bridge/control
    clears it. While latched, commands are refused as ``not_active:ESTOP``, as the bridge does."""

    def __init__(self, limits: BridgeConfig, counts: CommandCounts):
        self.max_bytes, self.counts = limits.max_message_bytes, counts
        self.latched = False
        self.reason = ""
        self.refusal = ""

    @property
    def refuse(self) -> str:
        """The ``refuse`` argument for :meth:`CommandGate.admit`."""
        return "not_active:ESTOP" if self.latched else ""

    def on_estop(self, data: bytes) -> None:
        try:
            reason = codec.decode(data, Estop, max_bytes=self.max_bytes).reason
        except Exception as e:  # anything on the e-stop key stops
            reason = f"undecodable estop message ({getattr(e, 'reason', type(e).__name__)})"
        self.latched, self.reason = True, f"estop: {reason}"

    def on_control(self, data: bytes) -> None:
        try:
            req = codec.decode(data, BridgeControl, max_bytes=self.max_bytes).request
        except codec.DecodeError as e:
            self.counts.reject(f"malformed:{e.reason}")
            return
        except Exception:
            self.counts.reject("malformed:internal")
            return
        if req == "rearm":
            self.latched, self.reason, self.refusal = False, "", ""
        elif req == "activate" and self.latched:
            self.refusal = "activate: e-stop latched, rearm first"
        elif req not in ("configure", "activate", "deactivate"):
            self.refusal = f"unknown request {req!r}"
