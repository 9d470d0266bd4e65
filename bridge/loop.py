"""The bridge process (``lookout bridge --robot-id R``): one loop, top to bottom.

Reads ``robot/<id>/cmd/drive``, ``cmd/pan_tilt``, ``estop`` and ``bridge/control`` from Zenoh and
frames from the CAN bus; writes CAN frames, ``robot/<id>/state/drive``, ``state/pan_tilt`` and
``bridge/status``. Zenoh callbacks and python-can's Notifier only queue bytes / frames and wake the
loop, so a command is turned into a frame as soon as it arrives, and all decisions are made on
this one thread by :class:`lookout.bridge.core.Bridge`.
"""

from __future__ import annotations

import argparse
import collections
import logging
import signal
import sys
import threading
import time
from collections.abc import Sequence

import can

from lookout import codec, keys
from lookout.bridge.core import Bridge, check_config, estop_latch_path
from lookout.config import BridgeConfig, Config, ConfigError
from lookout.transport import Bus, Inbox

log = logging.getLogger(__name__)


def open_can(b: BridgeConfig) -> can.BusABC:
    """Open the configured python-can bus (socketcan on the robot, slcan on a serial line, virtual)."""
    if b.can_interface == "slcan":
        return can.Bus(interface="slcan", channel=b.can_channel, bitrate=b.can_bitrate, sleep_after_open=0)
    if b.can_interface == "virtual":
        return can.Bus(interface="virtual", channel=b.can_channel, receive_own_messages=False)
    return can.Bus(interface=b.can_interface, channel=b.can_channel)


class _FrameInbox(can.Listener):
    """python-can listener: queues frames (and a reader failure) for the loop and wakes it."""

    def __init__(self, wake: threading.Event):
        self.frames: collections.deque[can.Message] = collections.deque()
        self.error: Exception | None = None
        self._wake = wake

    def on_message_received(self, msg: can.Message) -> None:
        self.frames.append(msg)
        self._wake.set()

    def on_error(self, exc: Exception) -> None:
        self.error = exc
        self._wake.set()

    def drain(self) -> list[can.Message]:
        out = []
        while self.frames:
            out.append(self.frames.popleft())
        return out


def run(
    cfg: Config,
    can_bus: can.BusABC,
    zbus: Bus,
    stop: threading.Event,
    robot_id: str | None = None,
    bridge: Bridge | None = None,
) -> Bridge:
    """Run the bridge until ``stop`` is set; returns the Bridge (for tests and the bench)."""
    rid = robot_id or cfg.robot.robot_id
    bridge = bridge or Bridge(cfg, can_bus, latch_file=estop_latch_path(cfg))
    period = cfg.bridge.control_period_s
    state_period = 1.0 / cfg.robot.state_rate_hz
    status_period = 1.0 / cfg.bridge.status_rate_hz
    wake = threading.Event()

    # --- wiring: the keys this loop reads and writes ---
    handlers = {  # in this order: e-stop first, then lifecycle, then motion
        keys.robot_estop(rid): bridge.on_estop,
        keys.robot_bridge_control(rid): bridge.on_control,
        keys.robot_cmd_drive(rid): bridge.on_drive,
        keys.robot_cmd_pan_tilt(rid): bridge.on_pan_tilt,
    }
    # one bounded inbox per key: a flood on one key drops its own oldest messages (counted as
    # rejections "dropped:inbox"), never an e-stop queued behind it
    inboxes = {key: Inbox(maxlen=cfg.bridge.inbox_limit) for key in handlers}
    handler_errors = 0

    def subscriber(inbox: Inbox):
        def on_sample(key: str, data: bytes) -> None:
            inbox(key, data)
            wake.set()

        return on_sample

    for key in handlers:
        zbus.subscribe(key, subscriber(inboxes[key]))
    pub_drive = zbus.publisher(keys.robot_state_drive(rid))
    pub_head = zbus.publisher(keys.robot_state_pan_tilt(rid))
    pub_status = zbus.publisher(keys.robot_bridge_status(rid))
    frames = _FrameInbox(wake)
    notifier = can.Notifier(can_bus, [frames], timeout=period)
    log.info(
        "bridge for robot %s on %s %s (%s)", rid, cfg.bridge.can_interface, cfg.bridge.can_channel, can_bus.channel_info
    )

    now = time.monotonic()
    next_tick, next_state, next_status = now, now, now
    try:
        while not stop.is_set():
            wake.wait(max(0.0, min(next_tick, next_state, next_status) - time.monotonic()))
            wake.clear()
            now = time.monotonic()

            # --- receive: CAN frames (heartbeats, encoder estimates, error frames) ---
            for msg in frames.drain():
                bridge.on_frame(msg)
            if frames.error is not None:
                bridge.fail(f"bus failure: {frames.error}")
                frames.error = None

            # --- receive: Zenoh (e-stop first, then lifecycle requests, then commands) ---
            for key, handler in handlers.items():
                inbox = inboxes[key]
                for _ in range(inbox.take_dropped()):
                    bridge.counters.commands.reject("dropped:inbox")
                for _, data in inbox.drain():
                    try:
                        handler(data)
                    except Exception:  # the backstop: one message never takes the bridge down
                        handler_errors += 1
                        bridge.counters.commands.reject("malformed:internal")
                        if handler_errors <= 10 or handler_errors % 100 == 0:
                            log.exception("dropped a message on %s whose handling failed", key)
                        if key == keys.robot_estop(rid):
                            bridge.estop("estop: unreadable message")  # anything on the e-stop key stops

            # --- control tick: health, command watchdog, setpoints (feeding the axes' watchdogs) ---
            if now >= next_tick:
                bridge.tick()
                next_tick = max(next_tick + period, now)  # late: skip, never burst

            # --- publish: state and status ---
            if now >= next_state:
                pub_drive.put(codec.encode(bridge.drive_state()))
                pub_head.put(codec.encode(bridge.pan_tilt_state()))
                next_state = max(next_state + state_period, now)
            if now >= next_status or bridge.changed:
                pub_status.put(codec.encode(bridge.status()))
                next_status = max(next_status + status_period, now)
    finally:
        notifier.stop()
        bridge.shutdown()
        pub_status.put(codec.encode(bridge.status()))
    return bridge


def main(argv: Sequence[str]) -> int:
    from lookout.flags import add_shortcut, parse_config, setup_logging
    from lookout.transport import ZenohBus

    def extra(p: argparse.ArgumentParser) -> None:
        add_shortcut(p, "--can-interface", "bridge.can_interface", "(socketcan | slcan | virtual)")
        add_shortcut(p, "--can-channel", "bridge.can_channel", "(can0, /dev/ttyACM0, a pty path)")

    _, cfg = parse_config("bridge", argv, extra)
    try:
        check_config(cfg)
    except ConfigError as e:
        print(f"lookout bridge: {e}", file=sys.stderr)
        return 2
    setup_logging("bridge")
    logging.getLogger(__name__).info("config:\n%s", cfg.to_yaml())
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    can_bus = open_can(cfg.bridge)
    zbus = ZenohBus(cfg.transport.router_endpoint, cfg.transport.connect_timeout_s)
    try:
        run(cfg, can_bus, zbus, stop, cfg.robot.robot_id)
    finally:
        zbus.close()
        try:
            can_bus.shutdown()
        except can.CanError as e:  # e.g. slcan's close command on a dead line
            log.warning("closing the CAN bus: %s", e)
    return 0
