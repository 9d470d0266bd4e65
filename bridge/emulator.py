"""A device emulator of the robot's four CAN Simple axes (``lookout can-sim``).

Each axis behaves like an ODrive axis as far as the bridge can tell: a heartbeat every heartbeat
period, encoder estimates every encoder period, an axis state machine (idle / closed loop; an
axis error forces idle and refuses closed loop until Clear_Errors), first-order motion toward the
commanded velocity or position, and its own watchdog (any frame addressed to the axis feeds it;
in closed loop, no frame for ``axis_watchdog_s`` -> watchdog error, idle). Faults can be
injected: ``silence`` (the axis sends nothing), ``error``, ``garbage`` (malformed frames),
``bus_error`` (an error frame on the bus), and ``clear`` (undo silence / garbage).

As a process it runs on a python-can bus from the config, or (``--slcan-pty``) as the adapter end
of an slcan line on a new pty whose path it prints; it reads fault commands on stdin
(``fault silence 2``, ``fault error 0``, ``fault garbage 1``, ``fault bus_error``, ``clear 2``,
``report``) and answers ``report`` with one JSON line.
"""

from __future__ import annotations

import json
import logging
import math
import random
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import can

from lookout.bridge import protocol as P
from lookout.config import BridgeConfig

log = logging.getLogger(__name__)

FAULTS = ("silence", "error", "garbage", "bus_error", "clear")


@dataclass
class AxisSim:
    """One emulated axis. Positions in motor turns, velocities in turns/s."""

    node: int
    state: int = P.AXIS_STATE_IDLE
    error: int = 0
    control_mode: int = P.CONTROL_MODE_VELOCITY
    pos: float = 0.0
    vel: float = 0.0
    input_pos: float = 0.0
    input_vel: float = 0.0
    last_feed: float = 0.0
    silent: bool = False
    next_heartbeat: float = 0.0
    next_encoder: float = 0.0
    frames_in: int = 0

    def to_dict(self) -> dict:
        return {
            "state": self.state,
            "error": self.error,
            "mode": self.control_mode,
            "pos": self.pos,
            "vel": self.vel,
            "silent": self.silent,
            "frames_in": self.frames_in,
        }


class Emulator:
    """The axes on one bus. ``step`` is called in a loop (``run``); frames are handled as they come."""

    def __init__(
        self, bus: can.BusABC, nodes: Sequence[int], cfg: BridgeConfig, clock: Callable[[], float] = time.monotonic
    ):
        self.bus = bus
        self.cfg = cfg
        self.clock = clock
        self.proto = P.CanSimple()
        now = clock()
        self.axes = {n: AxisSim(n, last_feed=now, next_heartbeat=now, next_encoder=now) for n in nodes}
        self._last_step = now
        self._lock = threading.Lock()
        self._pending_faults: list[tuple[str, int | None]] = []
        self.frames_sent = 0
        self.send_errors = 0

    # --- faults ---
    def inject(self, fault: str, node: int | None = None) -> None:
        """Queue a fault for the emulator's thread: one of FAULTS, on ``node`` (None = every axis)."""
        if fault not in FAULTS:
            raise ValueError(f"fault {fault!r} is not one of {FAULTS}")
        with self._lock:
            self._pending_faults.append((fault, node))

    def _apply_faults(self) -> None:
        with self._lock:
            faults, self._pending_faults = self._pending_faults, []
        for fault, node in faults:
            targets = [self.axes[node]] if node is not None else list(self.axes.values())
            for ax in targets:
                if fault == "silence":
                    ax.silent = True
                elif fault == "clear":
                    ax.silent = False
                elif fault == "error":
                    ax.error |= P.AXIS_ERROR_INJECTED
                    ax.state = P.AXIS_STATE_IDLE
                elif fault == "garbage":
                    self._send_garbage(ax.node)
            if fault == "bus_error":
                # a bus-off error frame as SocketCAN reports it (CAN_ERR_BUSOFF in the id)
                self._send(can.Message(arbitration_id=0x40, is_error_frame=True, data=bytes(8)))

    def _send_garbage(self, node: int) -> None:
        for arb, data in (
            (node << 5 | P.HEARTBEAT, b"\x01\x02\x03"),  # heartbeat, wrong length
            (node << 5 | P.GET_ENCODER_ESTIMATES, b"\x00\x00\xc0\x7f" * 2),  # NaN estimates
            (node << 5 | 0x1F, bytes(random.getrandbits(8) for _ in range(8))),  # unknown cmd
            (node << 5 | P.GET_ENCODER_ESTIMATES, b"\xff"),  # short
        ):
            self._send(can.Message(arbitration_id=arb, is_extended_id=False, data=data))

    # --- frames from the bridge ---
    def handle(self, msg: can.Message, now: float) -> None:
        try:
            frame = self.proto.decode(msg)
        except P.FrameError:
            return
        ax = self.axes.get(frame.node)
        if ax is None:
            return
        ax.frames_in += 1
        ax.last_feed = now  # any frame to the axis feeds its watchdog (ODrive CAN Simple)
        s = frame.signals
        if frame.cmd == P.SET_AXIS_STATE:
            want = int(s["Axis_Requested_State"])
            if want == P.AXIS_STATE_CLOSED_LOOP and ax.error == 0:
                ax.state = want
                ax.input_pos, ax.input_vel = ax.pos, 0.0  # hold where it is
            elif want == P.AXIS_STATE_IDLE:
                ax.state = want
        elif frame.cmd == P.SET_CONTROLLER_MODE:
            ax.control_mode = int(s["Control_Mode"])
        elif frame.cmd == P.SET_INPUT_VEL:
            ax.input_vel = float(s["Input_Vel"])
        elif frame.cmd == P.SET_INPUT_POS:
            ax.input_pos = float(s["Input_Pos"])
        elif frame.cmd == P.CLEAR_ERRORS:
            ax.error = 0
        elif frame.cmd == P.ESTOP:
            ax.error |= P.AXIS_ERROR_ESTOP_REQUESTED
            ax.state = P.AXIS_STATE_IDLE

    # --- time ---
    def step(self, now: float) -> None:
        """Advance motion and watchdogs to ``now`` and send the cyclic frames that are due."""
        self._apply_faults()
        dt = max(0.0, now - self._last_step)
        self._last_step = now
        k = 1.0 - math.exp(-dt / max(self.cfg.axis_time_constant_s, 1e-6))
        for ax in self.axes.values():
            # --- own watchdog ---
            if ax.state == P.AXIS_STATE_CLOSED_LOOP and now - ax.last_feed > self.cfg.axis_watchdog_s:
                ax.error |= P.AXIS_ERROR_WATCHDOG_EXPIRED
                ax.state = P.AXIS_STATE_IDLE
            # --- motion ---
            if ax.state == P.AXIS_STATE_CLOSED_LOOP and ax.control_mode == P.CONTROL_MODE_POSITION:
                new = ax.pos + (ax.input_pos - ax.pos) * k
                ax.vel = (new - ax.pos) / dt if dt > 0 else 0.0
                ax.pos = new
            else:
                target = ax.input_vel if ax.state == P.AXIS_STATE_CLOSED_LOOP else 0.0  # idle: coasts to rest
                ax.vel += (target - ax.vel) * k
                ax.pos += ax.vel * dt
            # --- cyclic frames ---
            if ax.silent:
                continue
            if now >= ax.next_heartbeat:
                ax.next_heartbeat = max(ax.next_heartbeat + self.cfg.heartbeat_period_s, now)
                self._send(
                    self.proto.encode(
                        ax.node,
                        "Heartbeat",
                        Axis_Error=ax.error,
                        Axis_State=ax.state,
                        Motor_Error_Flag=0,
                        Encoder_Error_Flag=0,
                        Controller_Error_Flag=0,
                        Trajectory_Done_Flag=1,
                    )
                )
            if now >= ax.next_encoder:
                ax.next_encoder = max(ax.next_encoder + self.cfg.encoder_period_s, now)
                self._send(
                    self.proto.encode(ax.node, "Get_Encoder_Estimates", Pos_Estimate=ax.pos, Vel_Estimate=ax.vel)
                )

    def _send(self, msg: can.Message) -> None:
        try:
            self.bus.send(msg, timeout=0.005)
            self.frames_sent += 1
        except can.CanError:
            self.send_errors += 1

    def report(self) -> dict:
        return {
            "nodes": {str(n): ax.to_dict() for n, ax in self.axes.items()},
            "frames_sent": self.frames_sent,
            "send_errors": self.send_errors,
        }

    def run(self, stop: threading.Event) -> None:
        """Receive and step until ``stop`` is set."""
        tick = min(self.cfg.encoder_period_s, self.cfg.heartbeat_period_s) / 2
        while not stop.is_set():
            now = self.clock()
            deadline = now + tick
            while True:
                msg = self.bus.recv(timeout=max(0.0, deadline - self.clock()))
                if msg is None:
                    break
                self.handle(msg, self.clock())
                if self.clock() >= deadline:
                    break
            self.step(self.clock())


def start_thread(
    bus: can.BusABC, nodes: Sequence[int], cfg: BridgeConfig
) -> tuple[Emulator, threading.Event, threading.Thread]:
    """An emulator running on its own thread (in-process tests, the bench)."""
    emu = Emulator(bus, nodes, cfg)
    stop = threading.Event()
    t = threading.Thread(target=emu.run, args=(stop,), name="can-sim", daemon=True)
    t.start()
    return emu, stop, t


# --- the can-sim process ---


def _stdin_commands(emu: Emulator, stop: threading.Event) -> None:
    for line in sys.stdin:
        parts = line.split()
        try:
            if not parts:
                continue
            if parts[0] == "report":
                print(json.dumps(emu.report()), flush=True)
            elif parts[0] == "fault" and len(parts) >= 2:
                emu.inject(parts[1], int(parts[2]) if len(parts) > 2 else None)
            elif parts[0] == "clear":
                emu.inject("clear", int(parts[1]) if len(parts) > 1 else None)
            elif parts[0] == "quit":
                stop.set()
                return
            else:
                print(json.dumps({"error": f"unknown command {line.strip()!r}"}), flush=True)
        except (ValueError, KeyError) as e:
            print(json.dumps({"error": str(e)}), flush=True)
    # end of stdin is not a stop request (a background run has /dev/null there)


def main(argv: Sequence[str]) -> int:
    from lookout.flags import parse_config, setup_logging

    def extra(p):  # type: ignore[no-untyped-def]
        p.add_argument(
            "--slcan-pty",
            action="store_true",
            help="be the adapter end of an slcan line on a new pty; prints 'pty <path>'",
        )
        p.add_argument("--no-stdin", action="store_true", help="do not read fault commands on stdin")

    args, cfg = parse_config("can-sim", argv, extra)
    setup_logging("can-sim")
    b = cfg.bridge
    if args.slcan_pty:
        bus: can.BusABC = __import__("lookout.bridge.slcan_device", fromlist=["PtySlcanDevice"]).PtySlcanDevice()
        print(f"pty {bus.path}", flush=True)  # type: ignore[attr-defined]
    else:
        bus = can.Bus(interface=b.can_interface, channel=b.can_channel)
        print(f"bus {b.can_interface} {b.can_channel}", flush=True)
    nodes = [b.node_left, b.node_right, b.node_pan, b.node_tilt]
    log.info("emulating CAN Simple axes %s on %s", nodes, bus.channel_info)
    emu = Emulator(bus, nodes, b)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    if not args.no_stdin:
        threading.Thread(target=_stdin_commands, args=(emu, stop), daemon=True).start()
    try:
        emu.run(stop)
    finally:
        bus.shutdown()
    return 0
