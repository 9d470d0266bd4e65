"""The sim twin as a real process over a real Zenoh router: a scripted client drives it, sees the
camera and state topics respond, and sees the drive stop within the watchdog timeout when it goes
silent. (Its command gate's decisions: tests/process/test_robot_contract.py.)"""

from __future__ import annotations

import time

import numpy as np
import pytest

from lookout import codec, keys
from lookout.config import RobotConfig
from lookout.gate import new_incarnation
from lookout.messages import BridgeStatus, CameraFrame, DriveCommand, DriveState, PanTiltCommand, PanTiltState
from lookout.transport import ZenohBus

from helpers import Recorder, lookout_cmd, wait_until

RID = "twin1"
MAX = 1 << 20


@pytest.mark.timeout(90)
def test_sim_twin_serves_robot_topics_and_watchdog_stops_drive(procs, router):
    rc = RobotConfig()
    procs.start("sim", lookout_cmd("sim", "--robot-id", RID, "--router", router, "--set", "env.task=line_tracking"))
    bus = ZenohBus(router, timeout_s=20)
    rec = Recorder()
    try:
        bus.subscribe(keys.robot_state_drive(RID), rec.handler(DriveState))
        bus.subscribe(keys.robot_state_pan_tilt(RID), rec.handler(PanTiltState))
        bus.subscribe(keys.robot_bridge_status(RID), rec.handler(BridgeStatus))
        for s in keys.CAMERA_STREAMS:
            bus.subscribe(keys.robot_camera(RID, s), rec.handler(CameraFrame))
        drive_pub = bus.publisher(keys.robot_cmd_drive(RID))
        head_pub = bus.publisher(keys.robot_cmd_pan_tilt(RID))
        sd, sh, ss = keys.robot_state_drive(RID), keys.robot_state_pan_tilt(RID), keys.robot_bridge_status(RID)
        inc = new_incarnation()
        cam = {s: keys.robot_camera(RID, s) for s in keys.CAMERA_STREAMS}

        # --- every topic comes up, at about its rate ---
        wait_until(
            lambda: all(len(rec.timed(k)) >= 3 for k in [sd, sh, ss, *cam.values()]),
            45,
            lambda: "state and camera topics: " + procs.log("sim")[-2000:],
        )
        # 2 s worth of each keeps coming (waited for: how soon depends on the machine), never faster
        # than its rate (+30 %) by the twin's own stamps
        for k, hz in ((sd, rc.state_rate_hz), (cam["rgb"], rc.camera_rate_hz)):
            since = time.time()
            msgs = wait_until(
                lambda k=k, since=since, hz=hz: (m := rec.get(k, since)) and len(m) >= 2 * hz and m, 30, f"2 s of {k}"
            )
            span = msgs[-1].stamp - msgs[0].stamp
            assert len(msgs) - 1 <= 1.3 * hz * span + 1, (k, len(msgs), span)
        rgb0 = rec.timed(cam["rgb"])[-1][1].rgb
        depth = rec.timed(cam["depth"])[-1][1].image
        thermal = rec.timed(cam["thermal"])[-1][1].image
        assert rgb0.dtype == np.uint8 and rgb0.ndim == 3 and rgb0.shape[2] == 3
        assert depth.shape[:2] == rgb0.shape[:2] and 0.05 < float(depth.min()) < float(depth.max()) <= 12.5
        assert 10.0 < float(np.median(thermal)) < 30.0  # an ambient scene
        assert abs(rec.timed(sd)[-1][1].linear) < 0.02  # nobody drives yet

        # --- a garbage command and a stale one are rejected, the twin carries on ---
        drive_pub.put(b"not a message")
        drive_pub.put(
            codec.encode(DriveCommand(incarnation=inc, seq=0, stamp=time.time() - 5.0, linear=0.5, angular=0.0))
        )

        # --- drive at 0.3 m/s with a heartbeat of commands, and pan the head ---
        head_pub.put(codec.encode(PanTiltCommand(incarnation=inc, seq=0, stamp=time.time(), pan=0.6, tilt=-0.2)))
        seq = 0
        t_end = time.time() + 2.0
        # 2 s of commands, longer (up to 10 s more) until the twin is at speed: how soon depends on the machine
        at_speed = lambda: (d := rec.timed(sd)[-1][1]) and abs(d.linear - 0.3) < 0.05 and d.x > 0.2  # noqa: E731
        while time.time() < t_end or (not at_speed() and time.time() < t_end + 10):
            drive_pub.put(
                codec.encode(DriveCommand(incarnation=inc, seq=seq, stamp=time.time(), linear=0.3, angular=0.0))
            )
            last_cmd = time.time()
            seq += 1
            time.sleep(0.05)
        moving = rec.timed(sd)[-1][1]
        assert abs(moving.linear - 0.3) < 0.05, moving
        assert moving.x > 0.2, moving  # odometry advanced
        head = rec.timed(sh)[-1][1]
        assert abs(head.pan - 0.6) < 0.05 and abs(head.tilt + 0.2) < 0.05, head
        rgb1 = rec.timed(cam["rgb"])[-1][1].rgb
        assert np.abs(rgb1.astype(int) - rgb0.astype(int)).mean() > 1.0  # the camera moved with the robot

        # --- silence: the drive stops within the watchdog timeout (+ braking, delivery, the 50 Hz
        # state period, on a shared 2-core machine) ---
        margin_s = 0.3
        stopped = wait_until(
            lambda: next((m for t, m in rec.timed(sd) if m.stamp > last_cmd and abs(m.linear) < 0.01), None),
            5,
            "the drive to stop",
        )
        took = stopped.stamp - last_cmd
        print(
            f"drive stopped {took * 1000:.0f} ms after the last command (watchdog {rc.watchdog_timeout_s * 1000:.0f} ms)"
        )
        assert took <= rc.watchdog_timeout_s + margin_s, took
        # and not before the watchdog fired: shortly after the last command it still drove
        early = [m for t, m in rec.timed(sd) if last_cmd < m.stamp < last_cmd + 0.5 * rc.watchdog_timeout_s]
        assert early and all(m.linear > 0.2 for m in early), early
        st = wait_until(lambda: (s := rec.get(ss)[-1]).watchdog_stops >= 1 and s, 30, "the watchdog stop in the status")
        assert st.state == "ACTIVE" and st.commands_malformed == 1 and st.commands_stale == 1, st
        assert st.commands_accepted == seq + 1 and st.commands_rejected == 2, st  # the drive heartbeat + the head
    finally:
        bus.close()
