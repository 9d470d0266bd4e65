"""The sim twin's victim-search scene (``lookout sim`` with ``env.task=victim_search``).

The twin serves one victim-search scene (``run.seed`` -> exactly the scene the in-process env
builds for that seed: people, heated decoys, dolls, rubble, walls, the straight path along +x) on
the real robot's topics, like the other tasks' twin:

- in: ``cmd/drive`` and ``cmd/pan_tilt`` through the same ``lookout.gate.CommandGate`` as the
  bridge; ``estop`` (stops every axis and holds the head, latched until a ``rearm`` on
  ``bridge/control``);
- out: ``state/drive`` (odometry from the start of the path, which is the scene's origin) and
  ``state/pan_tilt`` at ``robot.state_rate_hz``; ``bridge/status`` (always ACTIVE);
  ``camera/rgb`` and ``camera/depth`` at ``robot.camera_rate_hz``: the panoramic RGB-D frame, the
  ``RGBD_YAWS_DEG`` views side by side, from where the robot stands; ``camera/thermal``: the narrow
  thermal camera (``online.THERMAL``) at the head's pan and tilt.

The robot side of the contract (inboxes, command gates, e-stop latch, watchdog, state, frame and
status publishers) is the tasks' twin's :class:`lookout.envs.sim_twin.TwinPorts`.

The base is kinematic (no PyBullet body: the scene has nothing to collide with on the path):
wheel speeds from ``lookout.kinematics`` with the wheel acceleration limit, zeroed at once by the
command watchdog; the head slews at the configured rates within its joint limits.
"""

from __future__ import annotations

import logging
import math
import threading
import time

import numpy as np

from lookout import kinematics
from lookout.messages import DriveState, PanTiltState
from lookout.transport import ZenohBus

log = logging.getLogger("lookout.sim")

PHYSICS_DT = 0.01


def _towards(x: float, target: float, step: float) -> float:
    return target if abs(target - x) <= step else x + math.copysign(step, target - x)


class VictimRobot:
    """Kinematic base + pan-tilt head with the robot's limits (no wall clock: ``step(dt)``)."""

    def __init__(self, rc):
        self.rc = rc
        self.x = self.y = self.yaw = 0.0
        self.wheels = [0.0, 0.0]
        self.wheel_target = (0.0, 0.0)
        self.pan = self.tilt = 0.0
        self.pan_v = self.tilt_v = 0.0
        self.head_target = (0.0, 0.0)

    def command_drive(self, linear: float, angular: float) -> None:
        self.wheel_target = kinematics.wheel_speeds(self.rc, linear, angular)

    def stop_drive(self) -> None:
        """Zero at once (the watchdog and the e-stop), not ramped."""
        self.wheel_target = (0.0, 0.0)
        self.wheels = [0.0, 0.0]

    def command_head(self, pan: float, tilt: float) -> None:
        self.head_target = kinematics.clip_head(self.rc, pan, tilt)

    def hold_head(self) -> None:
        self.head_target = (self.pan, self.tilt)

    def step(self, dt: float) -> None:
        acc = self.rc.max_wheel_accel_rps2 * dt
        self.wheels = [_towards(w, t, acc) for w, t in zip(self.wheels, self.wheel_target)]
        v, w = kinematics.body_velocity(self.rc, *self.wheels)
        self.yaw += w * dt
        self.x += v * math.cos(self.yaw) * dt
        self.y += v * math.sin(self.yaw) * dt
        pan, tilt = self.pan, self.tilt
        self.pan = _towards(pan, self.head_target[0], self.rc.pan_slew_rps * dt)
        self.tilt = _towards(tilt, self.head_target[1], self.rc.tilt_slew_rps * dt)
        self.pan_v, self.tilt_v = (self.pan - pan) / dt, (self.tilt - tilt) / dt

    def velocity(self) -> tuple[float, float]:
        return kinematics.body_velocity(self.rc, *self.wheels)


def render_frames(scene, robot: VictimRobot, rng: np.random.Generator, noise_c: float):
    """(panoramic rgb (H, V*W, 3), depth (H, V*W, 1), thermal (h, w, 1)) from where the robot stands."""
    from lookout.envs.victim.online import THERMAL
    from lookout.envs.victim.scene import RGBD, RGBD_YAWS_DEG, camera_pose_at

    rgbs, depths = [], []
    for yd in RGBD_YAWS_DEG:
        o, f, _, u = camera_pose_at(robot.x, robot.y, robot.yaw + math.radians(yd))
        rgb, depth, _, _ = scene.render_view(o, f, u, RGBD, rng, noise_c)
        rgbs.append(rgb)
        depths.append(depth)
    o, f, _, u = camera_pose_at(robot.x, robot.y, robot.yaw + robot.pan, robot.tilt)
    _, _, _, thermal = scene.render_view(o, f, u, THERMAL, rng, noise_c)
    return (
        np.ascontiguousarray(np.concatenate(rgbs, axis=1)),
        np.concatenate(depths, axis=1)[:, :, None].astype(np.float32),
        thermal[:, :, None].astype(np.float32),
    )


def run(args, cfg, stop: threading.Event) -> int:
    from lookout.envs.sim_twin import TwinPorts
    from lookout.envs.victim.scene import Scene

    rc, robot_id = cfg.robot, cfg.robot.robot_id
    seed = cfg.run.seed
    log.info("sim twin robot %s, task victim_search, scene seed %d, %d positions", robot_id, seed, cfg.victim.positions)
    scene = Scene(seed, cfg.victim.positions, cfg.victim.layout)
    robot = VictimRobot(rc)
    rng = np.random.default_rng([seed, 11])

    bus = ZenohBus(cfg.transport.router_endpoint, cfg.transport.connect_timeout_s)
    ports = TwinPorts(cfg, bus, robot)
    t0 = time.monotonic()
    sim_t = 0.0
    frame_seq = 0
    next_state = next_camera = next_status = next_log = t0
    try:
        while not stop.is_set():
            now = time.monotonic()
            if args.duration and now - t0 >= args.duration:
                break
            ports.take_commands(now)

            steps = 0
            while sim_t + PHYSICS_DT <= now - t0 and steps < 20:
                robot.step(PHYSICS_DT)
                sim_t += PHYSICS_DT
                steps += 1
            if steps == 20:
                sim_t = max(sim_t, now - t0 - PHYSICS_DT)

            if now >= next_state:
                next_state = max(next_state + 1.0 / rc.state_rate_hz, now)
                stamp = time.time()
                v, w = robot.velocity()
                ports.publish_state(
                    DriveState(
                        stamp=stamp,
                        left_wheel=robot.wheels[0],
                        right_wheel=robot.wheels[1],
                        linear=v,
                        angular=w,
                        x=robot.x,
                        y=robot.y,
                        yaw=robot.yaw,
                    ),
                    PanTiltState(
                        stamp=stamp,
                        pan=robot.pan,
                        tilt=robot.tilt,
                        pan_velocity=robot.pan_v,
                        tilt_velocity=robot.tilt_v,
                    ),
                )
            if now >= next_camera:
                next_camera = max(next_camera + 1.0 / rc.camera_rate_hz, now)
                stamp = time.time()  # the pose the frames were rendered from is the pose at this stamp
                rgb, depth, thermal = render_frames(scene, robot, rng, cfg.env.thermal_noise_c)
                ports.publish_frames(frame_seq, stamp, rgb, depth, thermal)
                frame_seq += 1
            if now >= next_status:
                next_status = max(next_status + 1.0 / cfg.bridge.status_rate_hz, now)
                ports.publish_status()
            if now >= next_log:
                next_log = now + 5.0
                log.info(
                    "sim t=%.1f s x=%.2f y=%.2f pan=%.2f frames=%d watchdog_stops=%d commands %s",
                    sim_t,
                    robot.x,
                    robot.y,
                    robot.pan,
                    frame_seq,
                    ports.watchdog_stops,
                    ports.counts,
                )
            time.sleep(max(0.0, t0 + sim_t + PHYSICS_DT - time.monotonic()))
    finally:
        log.info("sim twin stopping: watchdog_stops=%d commands %s", ports.watchdog_stops, ports.counts)
        bus.close()
        scene.close()
    return 0
