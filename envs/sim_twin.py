"""``lookout sim --robot-id R``: one simulated robot in a task scene, serving the real robot's topics.

It consumes ``robot/<id>/cmd/drive`` and ``robot/<id>/cmd/pan_tilt`` and publishes
``robot/<id>/state/{drive,pan_tilt}`` (at ``robot.state_rate_hz``),
``robot/<id>/camera/{rgb,depth,thermal}`` (at ``robot.camera_rate_hz``) and
``robot/<id>/bridge/status`` (at ``bridge.status_rate_hz``: always ACTIVE, with the command
counters), in real time. Like the bridge, it admits commands through ``lookout.gate`` and zeroes
the drive (not ramped) when no drive command arrived for ``robot.watchdog_timeout_s``; anything on
``robot/<id>/estop`` stops it and latches (status ESTOP, commands refused) until a ``rearm`` on
``robot/<id>/bridge/control``. A pilot cannot tell it from the bridge and the real robot.

One loop, top to bottom: commands -> watchdog -> physics (catch up with the wall clock in fixed
steps) -> state -> cameras -> status and stats.
"""

from __future__ import annotations

import logging
import math
import signal
import threading
import time
from collections.abc import Sequence
from typing import Protocol

import numpy as np

from lookout import codec, keys
from lookout.flags import parse_config, setup_logging
from lookout.gate import CommandCounts, CommandGate, EstopLatch
from lookout.messages import BridgeStatus, CameraFrame, DriveCommand, DriveState, PanTiltCommand, PanTiltState
from lookout.transport import Inbox, ZenohBus

log = logging.getLogger("lookout.sim")

MAX_CATCH_UP_STEPS = 12  # physics steps per loop pass at most (a stalled loop does not spiral)


def status(counts: CommandCounts, watchdog_stops: int, latch: EstopLatch | None = None) -> BridgeStatus:
    """The twin's answer on the bridge's status key: no lifecycle (ACTIVE unless the e-stop is
    latched), no CAN."""
    latched = latch is not None and latch.latched
    return BridgeStatus(
        stamp=time.time(),
        state="ESTOP" if latched else "ACTIVE",
        fault=latch.reason if latch is not None and latched else "",
        refusal=latch.refusal if latch is not None else "",
        commands_accepted=counts.accepted,
        commands_rejected=counts.rejected,
        frames_sent=0,
        frames_received=0,
        watchdog_stops=watchdog_stops,
        commands_malformed=counts.malformed,
        commands_stale=counts.stale,
        last_rejection=counts.last_rejection,
    )


class TwinRobot(Protocol):
    """What :class:`TwinPorts` drives: a simulated base and head with the robot's limits."""

    def command_drive(self, linear: float, angular: float) -> object: ...
    def stop_drive(self) -> None: ...
    def command_head(self, pan: float, tilt: float) -> object: ...
    def hold_head(self) -> None: ...


class TwinPorts:
    """The robot side of the robot contract for a simulated robot, the same for every twin scene:
    bounded inboxes on ``cmd/drive``, ``cmd/pan_tilt``, ``estop`` and ``bridge/control``; the one
    :class:`lookout.gate.CommandGate` per stream and the e-stop latch, as on the bridge; the drive
    watchdog (silence -> zero at once, the head holds); the state, camera and status publishers."""

    def __init__(self, cfg, bus: ZenohBus, robot: TwinRobot):
        rid, limit = cfg.robot.robot_id, cfg.bridge.inbox_limit  # bounded like the bridge's
        self.robot, self.watchdog_timeout_s = robot, cfg.robot.watchdog_timeout_s
        self.drive_in, self.head_in, self.estop_in, self.control_in = (Inbox(limit) for _ in range(4))
        bus.subscribe(keys.robot_cmd_drive(rid), self.drive_in)
        bus.subscribe(keys.robot_cmd_pan_tilt(rid), self.head_in)
        bus.subscribe(keys.robot_estop(rid), self.estop_in)
        bus.subscribe(keys.robot_bridge_control(rid), self.control_in)
        # as on the robot: state and status like the bridge's (reliable, BLOCK), frames like the
        # camera process's (DROP under congestion, so a slow viewer never stalls the loop)
        self.pub_drive = bus.publisher(keys.robot_state_drive(rid))
        self.pub_head = bus.publisher(keys.robot_state_pan_tilt(rid))
        self.pub_cam = {s: bus.publisher(keys.robot_camera(rid, s), block=False) for s in keys.CAMERA_STREAMS}
        self.pub_status = bus.publisher(keys.robot_bridge_status(rid))
        self.counts = CommandCounts()
        self.drive_gate = CommandGate(DriveCommand, cfg.bridge, self.counts)
        self.head_gate = CommandGate(PanTiltCommand, cfg.bridge, self.counts)
        self.latch = EstopLatch(cfg.bridge, self.counts)
        self.last_drive, self.driving, self.watchdog_stops = -math.inf, False, 0

    def take_commands(self, now: float) -> None:
        """E-stop and rearm first, then commands (refused while the e-stop is latched), then the
        watchdog; ``now`` is the loop's monotonic time."""
        for box in (self.estop_in, self.control_in, self.drive_in, self.head_in):
            for _ in range(box.take_dropped()):
                self.counts.reject("dropped:inbox")
        for _, data in self.estop_in.drain():
            was = self.latch.latched
            self.latch.on_estop(data)
            if not was:
                self.robot.stop_drive()
                self.robot.hold_head()
                self.driving = False
                log.warning("%s: latched until a rearm", self.latch.reason)
        for _, data in self.control_in.drain():
            self.latch.on_control(data)
        for _, data in self.drive_in.drain():
            if (cmd := self.drive_gate.admit(data, refuse=self.latch.refuse)) is not None:
                self.robot.command_drive(cmd.linear, cmd.angular)  # limits applied inside
                self.last_drive, self.driving = now, True
        for _, data in self.head_in.drain():
            if (hcmd := self.head_gate.admit(data, refuse=self.latch.refuse)) is not None:
                self.robot.command_head(hcmd.pan, hcmd.tilt)
        if self.driving and now - self.last_drive > self.watchdog_timeout_s:
            self.robot.stop_drive()
            self.driving = False
            self.watchdog_stops += 1
            log.info("watchdog: no drive command for %.2f s, drive stopped", now - self.last_drive)

    def publish_state(self, drive: DriveState, head: PanTiltState) -> None:
        self.pub_drive.put(codec.encode(drive))
        self.pub_head.put(codec.encode(head))

    def publish_frames(self, seq: int, stamp: float, rgb: np.ndarray, depth: np.ndarray, thermal: np.ndarray) -> None:
        """One frame on each camera stream; ``depth`` and ``thermal`` as (H, W, 1) float images."""
        self.pub_cam["rgb"].put(codec.encode(CameraFrame(stream="rgb", seq=seq, stamp=stamp, rgb=rgb)))
        self.pub_cam["depth"].put(codec.encode(CameraFrame(stream="depth", seq=seq, stamp=stamp, image=depth)))
        self.pub_cam["thermal"].put(codec.encode(CameraFrame(stream="thermal", seq=seq, stamp=stamp, image=thermal)))

    def publish_status(self) -> None:
        self.pub_status.put(codec.encode(status(self.counts, self.watchdog_stops, self.latch)))


class _TaskRobot:
    """The tasks' :class:`lookout.envs.robot.RobotSim` as a :class:`TwinRobot`."""

    def __init__(self, sim):
        self.sim = sim

    def command_drive(self, linear: float, angular: float) -> object:
        return self.sim.command_drive(linear, angular)

    def stop_drive(self) -> None:
        self.sim.stop_drive()

    def command_head(self, pan: float, tilt: float) -> object:
        return self.sim.command_pan_tilt(pan, tilt)

    def hold_head(self) -> None:
        h = self.sim.head()
        self.sim.command_pan_tilt(h.pan, h.tilt)


def _args(p) -> None:
    p.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (0 = run until signalled)")


def main(argv: Sequence[str]) -> int:
    from lookout.envs.registry import ROBOT_TASKS, make_env

    args, cfg = parse_config("sim", argv, _args)
    setup_logging("sim")
    rc = cfg.robot
    robot_id = rc.robot_id  # --robot-id: the shared shortcut for robot.robot_id
    if cfg.env.task == "victim_search":  # its own scene and sensors (envs/victim/twin.py)
        from lookout.envs.victim import twin

        victim_stop = threading.Event()
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: victim_stop.set())
        return twin.run(args, cfg, victim_stop)
    task = cfg.env.task if cfg.env.task in ROBOT_TASKS else "line_tracking"
    log.info("sim twin robot %s, task %s seed %d, config:\n%s", robot_id, task, cfg.run.seed, cfg.to_yaml())

    # --- scene: the task's world at its start pose; the twin then drives the RobotSim directly ---
    env = make_env(cfg.replace(**{"env.task": task}))
    env.reset(seed=cfg.run.seed)
    sim = env.unwrapped.sim
    noise_rng = np.random.default_rng([cfg.run.seed, 11])

    # --- wiring: the robot keys this process reads and writes ---
    bus = ZenohBus(cfg.transport.router_endpoint, cfg.transport.connect_timeout_s)
    ports = TwinPorts(cfg, bus, _TaskRobot(sim))

    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())

    overruns = 0
    t0 = time.monotonic()
    odom = [0.0, 0.0, 0.0]  # x, y, yaw integrated from the wheels, like the real robot's odometry
    state_period, camera_period = 1.0 / rc.state_rate_hz, 1.0 / rc.camera_rate_hz
    status_period = 1.0 / cfg.bridge.status_rate_hz
    next_state = next_camera = next_status = next_stats = t0
    frame_seq = 0
    sim_elapsed = 0.0
    try:
        while not stop.is_set():
            now = time.monotonic()
            if args.duration and now - t0 >= args.duration:
                break
            ports.take_commands(now)

            # --- physics: fixed steps until simulated time catches up with the wall clock ---
            steps = 0
            while sim_elapsed + sim.dt <= now - t0 and steps < MAX_CATCH_UP_STEPS:
                sim.step(sim.dt)
                d = sim.drive()
                odom[2] += d.angular * sim.dt
                odom[0] += d.linear * math.cos(odom[2]) * sim.dt
                odom[1] += d.linear * math.sin(odom[2]) * sim.dt
                sim_elapsed += sim.dt
                steps += 1
            if steps == MAX_CATCH_UP_STEPS:
                sim_elapsed = max(sim_elapsed, now - t0 - sim.dt)  # fell behind: drop the backlog
                overruns += 1

            # --- state ---
            if now >= next_state:
                next_state = max(next_state + state_period, now)
                stamp = time.time()
                d, h = sim.drive(), sim.head()
                ports.publish_state(
                    DriveState(
                        stamp=stamp,
                        left_wheel=d.left_wheel,
                        right_wheel=d.right_wheel,
                        linear=d.linear,
                        angular=d.angular,
                        x=odom[0],
                        y=odom[1],
                        yaw=odom[2],
                    ),
                    PanTiltState(
                        stamp=stamp, pan=h.pan, tilt=h.tilt, pan_velocity=h.pan_velocity, tilt_velocity=h.tilt_velocity
                    ),
                )

            # --- cameras ---
            if now >= next_camera:
                next_camera = max(next_camera + camera_period, now)
                stamp = time.time()
                frame = sim.render()
                thermal, _ = sim.render_thermal(noise_rng, cfg.env.thermal_noise_c)
                ports.publish_frames(
                    frame_seq, stamp, np.ascontiguousarray(frame.rgb), frame.depth[:, :, None], thermal[:, :, None]
                )
                frame_seq += 1

            # --- status and stats ---
            if now >= next_status:
                next_status = max(next_status + status_period, now)
                ports.publish_status()
            if now >= next_stats:
                next_stats = now + 5.0
                log.info(
                    "sim t=%.1f s frames=%d watchdog_stops=%d overruns=%d commands %s",
                    sim_elapsed,
                    frame_seq,
                    ports.watchdog_stops,
                    overruns,
                    ports.counts,
                )

            time.sleep(max(0.0, t0 + sim_elapsed + sim.dt - time.monotonic()))
    finally:
        log.info(
            "sim twin stopping: watchdog_stops=%d overruns=%d commands %s", ports.watchdog_stops, overruns, ports.counts
        )
        bus.close()
        env.close()
    return 0
