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
    limit = cfg.bridge.inbox_limit  # bounded, as the bridge's: a flood drops its own oldest
    drive_in, head_in, estop_in, control_in = Inbox(limit), Inbox(limit), Inbox(limit), Inbox(limit)
    bus.subscribe(keys.robot_cmd_drive(robot_id), drive_in)
    bus.subscribe(keys.robot_cmd_pan_tilt(robot_id), head_in)
    bus.subscribe(keys.robot_estop(robot_id), estop_in)
    bus.subscribe(keys.robot_bridge_control(robot_id), control_in)
    pub_drive = bus.publisher(keys.robot_state_drive(robot_id))
    pub_head = bus.publisher(keys.robot_state_pan_tilt(robot_id))
    pub_cam = {s: bus.publisher(keys.robot_camera(robot_id, s)) for s in keys.CAMERA_STREAMS}
    pub_status = bus.publisher(keys.robot_bridge_status(robot_id))

    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())

    counts = CommandCounts()
    drive_gate = CommandGate(DriveCommand, cfg.bridge, counts)
    head_gate = CommandGate(PanTiltCommand, cfg.bridge, counts)
    latch = EstopLatch(cfg.bridge, counts)
    watchdog_stops = overruns = 0
    t0 = time.monotonic()
    last_drive = -math.inf  # monotonic time of the last accepted drive command
    driving = False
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

            # --- e-stop and rearm first, then commands (refused while the e-stop is latched) ---
            for box in (estop_in, control_in, drive_in, head_in):
                for _ in range(box.take_dropped()):
                    counts.reject("dropped:inbox")
            for _, data in estop_in.drain():
                was = latch.latched
                latch.on_estop(data)
                if not was:
                    sim.stop_drive()
                    h = sim.head()
                    sim.command_pan_tilt(h.pan, h.tilt)  # the head holds where it is
                    driving = False
                    log.warning("%s: latched until a rearm", latch.reason)
            for _, data in control_in.drain():
                latch.on_control(data)
            for _, data in drive_in.drain():
                if (cmd := drive_gate.admit(data, refuse=latch.refuse)) is not None:
                    sim.command_drive(cmd.linear, cmd.angular)  # limits applied inside
                    last_drive, driving = now, True
            for _, data in head_in.drain():
                if (hcmd := head_gate.admit(data, refuse=latch.refuse)) is not None:
                    sim.command_pan_tilt(hcmd.pan, hcmd.tilt)

            # --- watchdog: silence -> zero drive at once (the head holds its target) ---
            if driving and now - last_drive > rc.watchdog_timeout_s:
                sim.stop_drive()
                driving = False
                watchdog_stops += 1
                log.info("watchdog: no drive command for %.2f s, drive stopped", now - last_drive)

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
                pub_drive.put(
                    codec.encode(
                        DriveState(
                            stamp=stamp,
                            left_wheel=d.left_wheel,
                            right_wheel=d.right_wheel,
                            linear=d.linear,
                            angular=d.angular,
                            x=odom[0],
                            y=odom[1],
                            yaw=odom[2],
                        )
                    )
                )
                pub_head.put(
                    codec.encode(
                        PanTiltState(
                            stamp=stamp,
                            pan=h.pan,
                            tilt=h.tilt,
                            pan_velocity=h.pan_velocity,
                            tilt_velocity=h.tilt_velocity,
                        )
                    )
                )

            # --- cameras ---
            if now >= next_camera:
                next_camera = max(next_camera + camera_period, now)
                stamp = time.time()
                frame = sim.render()
                thermal, _ = sim.render_thermal(noise_rng, cfg.env.thermal_noise_c)
                pub_cam["rgb"].put(
                    codec.encode(
                        CameraFrame(stream="rgb", seq=frame_seq, stamp=stamp, rgb=np.ascontiguousarray(frame.rgb))
                    )
                )
                pub_cam["depth"].put(
                    codec.encode(CameraFrame(stream="depth", seq=frame_seq, stamp=stamp, image=frame.depth[:, :, None]))
                )
                pub_cam["thermal"].put(
                    codec.encode(CameraFrame(stream="thermal", seq=frame_seq, stamp=stamp, image=thermal[:, :, None]))
                )
                frame_seq += 1

            # --- status and stats ---
            if now >= next_status:
                next_status = max(next_status + status_period, now)
                pub_status.put(codec.encode(status(counts, watchdog_stops, latch)))
            if now >= next_stats:
                next_stats = now + 5.0
                log.info(
                    "sim t=%.1f s frames=%d watchdog_stops=%d overruns=%d commands %s",
                    sim_elapsed,
                    frame_seq,
                    watchdog_stops,
                    overruns,
                    counts,
                )

            time.sleep(max(0.0, t0 + sim_elapsed + sim.dt - time.monotonic()))
    finally:
        log.info("sim twin stopping: watchdog_stops=%d overruns=%d commands %s", watchdog_stops, overruns, counts)
        bus.close()
        env.close()
    return 0
