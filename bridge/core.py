"""The bridge's logic: lifecycle, limits, command watchdog, e-stop, faults, state estimation.

:class:`Bridge` owns one python-can bus and knows nothing of Zenoh or threads: the loop
(``lookout.bridge.loop``) hands it raw message bytes and received frames and asks it for the messages to
publish, so unit tests drive it directly.

Lifecycle (ros2_control style)::

    UNCONFIGURED --configure + heartbeats from every axis--> INACTIVE --activate--> ACTIVE
    ACTIVE --deactivate--> INACTIVE
    any --estop message--> ESTOP --rearm--> INACTIVE            (latched; commands never clear it)
    start, latch file present --> ESTOP                          (the latch survives a restart)
    INACTIVE/ACTIVE --heartbeat lost, axis error, send failure, bus error--> FAULT --activate--> ACTIVE

Motion commands pass the command gate (``lookout.gate``, the same as the sim twin's) and are acted
on only when ACTIVE; wheel speeds come from ``lookout.kinematics``, as in the simulator. Every
safety stop (watchdog, e-stop, fault) sends zero wheel velocity at once (not ramped); e-stop and
faults also put every axis to idle.
"""

from __future__ import annotations

import enum
import logging
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import can

from lookout import codec, kinematics
from lookout.bridge import protocol as P
from lookout.config import Config, ConfigError
from lookout.gate import CommandCounts, CommandGate
from lookout.messages import BridgeControl, BridgeStatus, DriveCommand, DriveState, Estop, PanTiltCommand, PanTiltState

log = logging.getLogger(__name__)
TAU = 2.0 * math.pi


class State(str, enum.Enum):
    UNCONFIGURED = "UNCONFIGURED"
    INACTIVE = "INACTIVE"
    ACTIVE = "ACTIVE"
    FAULT = "FAULT"
    ESTOP = "ESTOP"


AXES = ("left", "right", "pan", "tilt")
CAN_ERR_CRTL = 0x004  # controller problems (rx/tx overflow, error passive)
CAN_ERR_BUSOFF = 0x040


@dataclass
class AxisView:
    """What the bridge knows of one axis (motor turns, turns/s)."""

    name: str
    node: int
    last_heartbeat: float = -math.inf
    last_encoder: float = -math.inf
    state: int = 0
    error: int = 0
    pos: float | None = None
    vel: float = 0.0


@dataclass
class Counters:
    commands: CommandCounts = field(default_factory=CommandCounts)
    frames_sent: int = 0
    frames_received: int = 0
    frames_rejected: int = 0
    send_failures: int = 0
    send_retries: int = 0  # failed writes that a retry then got through (or that ended in a fault)
    bus_errors: int = 0
    watchdog_stops: int = 0


def check_config(cfg: Config) -> None:
    """Raise ConfigError for bridge settings that parse but cannot drive hardware safely."""
    b, r = cfg.bridge, cfg.robot
    nodes = (b.node_left, b.node_right, b.node_pan, b.node_tilt)
    checks = [
        (all(0 <= n <= 0x3F for n in nodes), "bridge.node_*: CAN Simple node ids are 0..63"),
        (len(set(nodes)) == 4, "bridge.node_*: the four axes need four different node ids"),
        (
            len(b.wheel_directions) == 2 and all(d in (1, -1) for d in b.wheel_directions),
            "bridge.wheel_directions must be two of 1 / -1",
        ),
        (min(b.wheel_gear_ratio, b.pan_gear_ratio, b.tilt_gear_ratio) > 0, "bridge.*_gear_ratio must be > 0"),
        (
            0 < b.control_period_s <= r.watchdog_timeout_s,
            "bridge.control_period_s must be in (0, robot.watchdog_timeout_s]",
        ),
        (b.control_period_s < b.axis_watchdog_s, "bridge.control_period_s must be below bridge.axis_watchdog_s"),
        (
            b.heartbeat_period_s > 0 and b.missed_heartbeats >= 1,
            "bridge heartbeat period / missed count must be positive",
        ),
        (b.status_rate_hz > 0 and r.state_rate_hz > 0, "status and state rates must be > 0"),
        (r.wheel_radius_m > 0 and r.track_width_m > 0, "robot.wheel_radius_m and track_width_m must be > 0"),
        (r.pan_min_rad < r.pan_max_rad and r.tilt_min_rad < r.tilt_max_rad, "robot pan/tilt limits are inverted"),
    ]
    for ok, msg in checks:
        if not ok:
            raise ConfigError(msg)


def state_dir(cfg: Config) -> Path:
    """Where the bridge keeps what must survive a restart: bridge.state_dir, else
    $XDG_STATE_HOME/lookout, else ~/.local/state/lookout."""
    if cfg.bridge.state_dir:
        return Path(cfg.bridge.state_dir)
    base = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(base) / "lookout"


def estop_latch_path(cfg: Config) -> Path:
    """The file that holds a latched e-stop of robot ``cfg.robot.robot_id`` (its reason)."""
    return state_dir(cfg) / f"estop-{cfg.robot.robot_id}"


def _clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


class Bridge:
    """Zenoh robot messages in, CAN Simple frames out (and back). Not thread-safe: one loop calls it."""

    def __init__(
        self,
        cfg: Config,
        bus: can.BusABC,
        *,
        clock: Callable[[], float] = time.monotonic,
        wall_clock: Callable[[], float] = time.time,
        latch_file: Path | None = None,
        sleep: Callable[[float], None] = time.sleep,
    ):
        """``latch_file``: where a latched e-stop is kept across restarts (:func:`estop_latch_path`;
        None keeps it in memory only, as unit tests do)."""
        self.cfg, self.r, self.b = cfg, cfg.robot, cfg.bridge
        self.bus = bus
        self.clock, self.wall = clock, wall_clock
        self.proto = P.CanSimple()
        check_config(cfg)
        self.axes = {
            name: AxisView(name, node)
            for name, node in zip(AXES, (self.b.node_left, self.b.node_right, self.b.node_pan, self.b.node_tilt))
        }
        self._by_node = {a.node: a for a in self.axes.values()}
        self.state = State.UNCONFIGURED
        self.fault = ""
        self.refusal = ""
        self.counters = Counters()
        self.configured = False
        self.changed = True  # status worth publishing now
        self._in_safety_stop = False
        # --- commands and setpoints (rad/s at the wheels, rad at the joints) ---
        self._drive_gate = CommandGate(DriveCommand, self.b, self.counters.commands, wall_clock)
        self._head_gate = CommandGate(PanTiltCommand, self.b, self.counters.commands, wall_clock)
        self._wheel_target = [0.0, 0.0]
        self._wheel_set = [0.0, 0.0]
        self._last_wheel_send = -math.inf
        self._head_target = [0.0, 0.0]
        self._head_set = [0.0, 0.0]
        self._last_head_send = -math.inf
        self._last_drive = -math.inf
        self._watchdog_tripped = True
        self._activated_at = -math.inf
        self._last_idle_resend = -math.inf
        # --- odometry ---
        self._wheel_angle: list[float | None] = [None, None]
        self._arc, self._arc_seen = [0.0, 0.0], [False, False]
        self.odom = [0.0, 0.0, 0.0]  # x, y, yaw
        if self.b.auto_configure:
            self.configured = True
        self.latch_file, self._sleep = latch_file, sleep
        if latch_file is not None and latch_file.exists():
            try:
                reason = latch_file.read_text(errors="replace").strip()[:200]
            except OSError as e:
                reason = f"unreadable latch file ({e})"
            self._set_state(State.ESTOP, f"{reason} (latched before a restart; rearm first)")
            log.warning("e-stop latched before this start (%s): rearm required", latch_file)

    # ------------------------------------------------------------------ inputs: Zenoh

    def _not_active(self) -> str:
        return "" if self.state is State.ACTIVE else f"not_active:{self.state.value}"

    def on_drive(self, data: bytes) -> None:
        """A DriveCommand: body velocities -> clamped, ramped wheel velocity setpoints."""
        cmd = self._drive_gate.admit(data, refuse=self._not_active())
        if cmd is None:
            return
        self._wheel_target = list(kinematics.wheel_speeds(self.r, cmd.linear, cmd.angular))
        self._last_drive = self.clock()
        self._watchdog_tripped = False
        self._send_wheels()

    def on_pan_tilt(self, data: bytes) -> None:
        """A PanTiltCommand: target angles clamped to the joint ranges; the head slews toward them."""
        cmd = self._head_gate.admit(data, refuse=self._not_active())
        if cmd is None:
            return
        self._head_target = list(kinematics.clip_head(self.r, cmd.pan, cmd.tilt))
        self._send_head()

    def on_estop(self, data: bytes) -> None:
        """Anything on the e-stop key stops the robot, even bytes that do not decode."""
        try:
            reason = codec.decode(data, Estop, max_bytes=self.b.max_message_bytes).reason
        except codec.DecodeError as e:
            reason = f"undecodable estop message ({e.reason})"
        self.estop(f"estop: {reason}")

    def on_control(self, data: bytes) -> None:
        """A lifecycle request: configure | activate | deactivate | rearm."""
        try:
            req = codec.decode(data, BridgeControl, max_bytes=self.b.max_message_bytes)
        except codec.DecodeError as e:
            self.counters.commands.reject(f"malformed:{e.reason}")
            return
        handler = {
            "configure": self.configure,
            "activate": self.activate,
            "deactivate": self.deactivate,
            "rearm": self.rearm,
        }.get(req.request)
        if handler is None:
            self._refuse(f"unknown request {req.request!r}")
            return
        handler()

    # ------------------------------------------------------------------ lifecycle

    def _refuse(self, why: str) -> bool:
        self.refusal = why
        self.changed = True
        return False

    def _set_state(self, state: State, fault: str | None = None) -> None:
        if state is not self.state or (fault is not None and fault != self.fault):
            self.changed = True
        self.state = state
        if fault is not None:
            self.fault = fault

    def configure(self) -> bool:
        if self.state is not State.UNCONFIGURED:
            return self._refuse(f"configure: already {self.state.value}")
        self.configured = True
        self.refusal = ""
        return True

    def unhealthy(self) -> list[str]:
        """Why activation would be refused now (silent axes, axis errors); empty when healthy."""
        now = self.clock()
        limit = self.b.missed_heartbeats * self.b.heartbeat_period_s
        out = []
        for a in self.axes.values():
            if now - a.last_heartbeat > limit or now - a.last_encoder > limit:
                out.append(f"{a.name} (node {a.node}) silent")
            elif a.error:
                out.append(f"{a.name} (node {a.node}) in error {a.error:#x}")
        return out

    def activate(self) -> bool:
        """INACTIVE or FAULT -> ACTIVE: axes to closed loop, head holding where it is."""
        if self.state not in (State.INACTIVE, State.FAULT):
            why = "e-stop latched, rearm first" if self.state is State.ESTOP else f"state is {self.state.value}"
            return self._refuse(f"activate: {why}")
        bad = self.unhealthy()
        if bad:
            return self._refuse("activate: " + ", ".join(bad))
        failures = self.counters.send_failures
        for name in ("left", "right"):
            self._send(
                self.axes[name].node,
                "Set_Controller_Mode",
                Control_Mode=P.CONTROL_MODE_VELOCITY,
                Input_Mode=P.INPUT_MODE_PASSTHROUGH,
            )
        for name in ("pan", "tilt"):
            self._send(
                self.axes[name].node,
                "Set_Controller_Mode",
                Control_Mode=P.CONTROL_MODE_POSITION,
                Input_Mode=P.INPUT_MODE_PASSTHROUGH,
            )
        for a in self.axes.values():
            self._send(a.node, "Set_Axis_State", Axis_Requested_State=P.AXIS_STATE_CLOSED_LOOP)
        if self.counters.send_failures != failures:
            return False  # the activation frames themselves failed: faulted
        now = self.clock()
        self._wheel_target, self._wheel_set = [0.0, 0.0], [0.0, 0.0]
        self._head_set = [self.joint_angle("pan"), self.joint_angle("tilt")]
        self._head_target = list(self._head_set)
        self._last_drive, self._watchdog_tripped, self._activated_at = now, True, now
        self.refusal = ""
        self._set_state(State.ACTIVE, "")
        return True

    def deactivate(self) -> bool:
        if self.state is not State.ACTIVE:
            return self._refuse(f"deactivate: state is {self.state.value}")
        self._stop_motion(idle=True)
        self.refusal = ""
        self._set_state(State.INACTIVE)
        return True

    def rearm(self) -> bool:
        """Clear a latched e-stop (-> INACTIVE) and the axes' errors. Never activates."""
        if self.state is State.ACTIVE:
            return self._refuse("rearm: state is ACTIVE")
        for a in self.axes.values():
            self._send(a.node, "Clear_Errors")
        if self.state is State.ESTOP:
            self._set_state(State.INACTIVE if self.configured else State.UNCONFIGURED, "")
            if self.latch_file is not None:
                self.latch_file.unlink(missing_ok=True)
        self.refusal = ""
        return True

    def estop(self, reason: str) -> None:
        """Latch the e-stop: zero velocity, every axis idle; only ``rearm`` clears it. The latch is
        written to ``latch_file`` (after the stop frames: stopping comes first), so a restarted
        bridge comes up latched."""
        self._set_state(State.ESTOP, reason)
        self._stop_motion(idle=True, odrive_estop=self.b.estop_odrive_frame)
        if self.latch_file is not None:
            try:
                self.latch_file.parent.mkdir(parents=True, exist_ok=True)
                tmp = self.latch_file.with_name(self.latch_file.name + ".tmp")
                tmp.write_text(reason + "\n")
                os.replace(tmp, self.latch_file)
            except OSError as e:
                log.error("cannot persist the e-stop latch in %s: %s", self.latch_file, e)

    def fail(self, reason: str) -> None:
        """Latch a fault: zero velocity, every axis idle; recovery only by activation."""
        if self.state is State.ESTOP:
            return  # the e-stop stays the latched state; the fault shows in the log
        self._set_state(State.FAULT, reason)
        self._stop_motion(idle=True)

    def _stop_motion(self, *, idle: bool, odrive_estop: bool = False) -> None:
        """Zero the wheels (at once, not ramped), hold the head, optionally idle every axis. Stops at
        the first failed send: on a dead line each further try would only cost another period."""
        if self._in_safety_stop:
            return
        self._in_safety_stop = True
        try:
            self._wheel_target, self._wheel_set = [0.0, 0.0], [0.0, 0.0]
            self._head_target = list(self._head_set)
            self._last_idle_resend = self.clock()
            frames: list[tuple[int, str, dict[str, float]]] = [
                (self.axes[n].node, "Set_Input_Vel", {"Input_Vel": 0.0, "Input_Torque_FF": 0.0})
                for n in ("left", "right")
            ]
            if odrive_estop:
                frames += [(a.node, "Estop", {}) for a in self.axes.values()]
            if idle:
                frames += [
                    (a.node, "Set_Axis_State", {"Axis_Requested_State": P.AXIS_STATE_IDLE}) for a in self.axes.values()
                ]
            for node, name, signals in frames:
                if not self._send(node, name, **signals):
                    break
        finally:
            self._in_safety_stop = False

    # ------------------------------------------------------------------ inputs: CAN

    def on_frame(self, msg: can.Message) -> None:
        """A frame from the bus: heartbeats, encoder estimates, error frames."""
        c = self.counters
        c.frames_received += 1
        if msg.is_error_frame:
            c.frames_rejected += 1
            c.bus_errors += 1
            # SocketCAN error classes: bus-off and controller problems stop us; transient ones
            # (lost arbitration, a missing ACK, protocol violations) are counted only
            if msg.arbitration_id & (CAN_ERR_BUSOFF | CAN_ERR_CRTL) and self.state in (State.INACTIVE, State.ACTIVE):
                self.fail(f"bus error (error frame class {msg.arbitration_id:#x})")
            return
        try:
            frame = self.proto.decode(msg)
        except P.FrameError:
            c.frames_rejected += 1
            return
        a = self._by_node.get(frame.node)
        if a is None:
            return  # another device on the bus
        now = self.clock()
        if frame.cmd == P.HEARTBEAT:
            a.last_heartbeat, a.state, a.error = now, int(frame.signals["Axis_State"]), int(frame.signals["Axis_Error"])
            if a.error and self.state is State.ACTIVE:
                self.fail(f"axis error: {a.name} (node {a.node}) error {a.error:#x}")
        elif frame.cmd == P.GET_ENCODER_ESTIMATES:
            a.last_encoder = now
            a.pos, a.vel = float(frame.signals["Pos_Estimate"]), float(frame.signals["Vel_Estimate"])
            if a.name in ("left", "right"):
                self._integrate_odometry(0 if a.name == "left" else 1, a.pos)

    # ------------------------------------------------------------------ control tick

    def tick(self) -> None:
        """Once per control period: health checks, the command watchdog, setpoints (which also
        feed the axes' own watchdogs)."""
        now = self.clock()
        # --- health ---
        if self.state is State.UNCONFIGURED and self.configured and not self.unhealthy():
            self._set_state(State.INACTIVE)
        if self.state is State.ACTIVE:
            bad = [b for b in self.unhealthy() if "silent" in b]
            if bad:
                self.fail("heartbeat lost: " + ", ".join(bad))
            elif now - self._activated_at > self.b.missed_heartbeats * self.b.heartbeat_period_s:
                idle = [a for a in self.axes.values() if a.state != P.AXIS_STATE_CLOSED_LOOP]
                if idle:
                    self.fail("not in closed loop: " + ", ".join(f"{a.name} (node {a.node})" for a in idle))
        # --- command watchdog ---
        if (
            self.state is State.ACTIVE
            and not self._watchdog_tripped
            and now - self._last_drive > self.r.watchdog_timeout_s
        ):
            self._watchdog_tripped = True
            self.counters.watchdog_stops += 1
            self._wheel_target, self._wheel_set = [0.0, 0.0], [0.0, 0.0]
            self._head_target = list(self._head_set)  # the head holds its position
            self._last_wheel_send = now
            for name in ("left", "right"):
                self._send(self.axes[name].node, "Set_Input_Vel", Input_Vel=0.0, Input_Torque_FF=0.0)
            self.changed = True
        # --- setpoints ---
        if self.state is State.ACTIVE:
            self._send_wheels()
            self._send_head()
        elif self.state in (State.ESTOP, State.FAULT) and now - self._last_idle_resend > self.b.heartbeat_period_s:
            # keep stopped axes stopped: repeat idle to any axis that still reports closed loop
            self._last_idle_resend = now
            for a in self.axes.values():
                if a.state == P.AXIS_STATE_CLOSED_LOOP:
                    self._send(a.node, "Set_Axis_State", Axis_Requested_State=P.AXIS_STATE_IDLE)

    # ------------------------------------------------------------------ setpoints (ramped, slew limited)

    def _send_wheels(self) -> None:
        now = self.clock()
        dt = _clip(now - self._last_wheel_send, 0.0, self.b.control_period_s)
        self._last_wheel_send = now
        step = self.r.max_wheel_accel_rps2 * dt
        for i, name in enumerate(("left", "right")):
            self._wheel_set[i] += _clip(self._wheel_target[i] - self._wheel_set[i], -step, step)
            turns = self._wheel_set[i] * self.b.wheel_gear_ratio * self.b.wheel_directions[i] / TAU
            self._send(self.axes[name].node, "Set_Input_Vel", Input_Vel=turns, Input_Torque_FF=0.0)

    def _send_head(self) -> None:
        now = self.clock()
        dt = _clip(now - self._last_head_send, 0.0, self.b.control_period_s)
        self._last_head_send = now
        for i, (name, slew, gear) in enumerate(
            (
                ("pan", self.r.pan_slew_rps, self.b.pan_gear_ratio),
                ("tilt", self.r.tilt_slew_rps, self.b.tilt_gear_ratio),
            )
        ):
            self._head_set[i] += _clip(self._head_target[i] - self._head_set[i], -slew * dt, slew * dt)
            self._send(
                self.axes[name].node,
                "Set_Input_Pos",
                Input_Pos=self._head_set[i] * gear / TAU,
                Vel_FF=0.0,
                Torque_FF=0.0,
            )

    def retry_budget_s(self) -> float:
        """How long one frame's write may be retried before the bridge faults."""
        return 0.5 * (self.b.axis_watchdog_s - self.b.control_period_s)

    def _send(self, node: int, name: str, **signals: float) -> bool:
        """Encode (strict) and send one frame; never blocks longer than one control period. A send
        failure latches a fault."""
        try:
            msg = self.proto.encode(node, name, **signals)
        except P.FrameError as e:
            self.counters.commands.reject(f"frame:{name}")
            log.warning("frame not sent: %s", e)
            return False
        # a failed write is retried while the axes' own watchdog can still be fed in time (within
        # half of what bridge.axis_watchdog_s leaves beyond one control period); the stop frames
        # sent after a write failed for good are not retried: that line is dead
        deadline = self.clock() + self.retry_budget_s()
        backoff = 0.002
        retries = 0 if self.state is State.FAULT and self._in_safety_stop else max(0, self.b.can_write_retries)
        for attempt in range(1 + retries):
            try:
                self.bus.send(msg, timeout=self.b.control_period_s)
                break
            except can.CanError as e:
                if attempt >= retries or self.clock() + backoff > deadline:
                    self.counters.send_failures += 1
                    if self.state is not State.FAULT:
                        self.fail(f"send failed after {attempt + 1} tries: {e}")
                    return False
                self.counters.send_retries += 1
                self._sleep(backoff)
                backoff *= 2
        self.counters.frames_sent += 1
        return True

    # ------------------------------------------------------------------ state estimation

    def joint_angle(self, name: str) -> float:
        a = self.axes[name]
        gear = self.b.pan_gear_ratio if name == "pan" else self.b.tilt_gear_ratio
        return (a.pos or 0.0) * TAU / gear

    def _wheel_rate(self, i: int) -> float:
        a = self.axes["left" if i == 0 else "right"]
        return a.vel * TAU * self.b.wheel_directions[i] / self.b.wheel_gear_ratio

    def _integrate_odometry(self, i: int, pos_turns: float) -> None:
        """Accumulate this wheel's arc; integrate once both wheels have reported (the left and
        right estimates come in separate frames)."""
        angle = pos_turns * TAU * self.b.wheel_directions[i] / self.b.wheel_gear_ratio
        prev, self._wheel_angle[i] = self._wheel_angle[i], angle
        if prev is None:
            return
        self._arc[i] += (angle - prev) * self.r.wheel_radius_m
        self._arc_seen[i] = True
        if not all(self._arc_seen):
            return
        dl, dr = self._arc
        self._arc, self._arc_seen = [0.0, 0.0], [False, False]
        ds, dyaw = (dl + dr) / 2.0, (dr - dl) / self.r.track_width_m
        mid = self.odom[2] + dyaw / 2.0
        self.odom[0] += ds * math.cos(mid)
        self.odom[1] += ds * math.sin(mid)
        self.odom[2] = math.atan2(math.sin(self.odom[2] + dyaw), math.cos(self.odom[2] + dyaw))

    # ------------------------------------------------------------------ outputs

    def drive_state(self) -> DriveState:
        wl, wr = self._wheel_rate(0), self._wheel_rate(1)
        linear, angular = kinematics.body_velocity(self.r, wl, wr)
        return DriveState(
            stamp=self.wall(),
            left_wheel=wl,
            right_wheel=wr,
            linear=linear,
            angular=angular,
            x=self.odom[0],
            y=self.odom[1],
            yaw=self.odom[2],
        )

    def pan_tilt_state(self) -> PanTiltState:
        return PanTiltState(
            stamp=self.wall(),
            pan=self.joint_angle("pan"),
            tilt=self.joint_angle("tilt"),
            pan_velocity=self.axes["pan"].vel * TAU / self.b.pan_gear_ratio,
            tilt_velocity=self.axes["tilt"].vel * TAU / self.b.tilt_gear_ratio,
        )

    def status(self) -> BridgeStatus:
        c, k = self.counters, self.counters.commands
        self.changed = False
        return BridgeStatus(
            stamp=self.wall(),
            state=self.state.value,
            fault=self.fault,
            commands_accepted=k.accepted,
            commands_rejected=k.rejected,
            frames_sent=c.frames_sent,
            frames_received=c.frames_received,
            watchdog_stops=c.watchdog_stops,
            commands_malformed=k.malformed,
            commands_stale=k.stale,
            frames_rejected=c.frames_rejected,
            refusal=self.refusal,
            last_rejection=k.last_rejection,
        )

    def shutdown(self) -> None:
        """At exit: stop the wheels and idle every axis (best effort)."""
        if self.state is State.ACTIVE:
            self._stop_motion(idle=True)
