"""The pilot as a real process over a real Zenoh router: it commands from fresh frames at its
rates, holds (stops commanding, says why) on stale or missing frames, resumes, notifies systemd,
and sends a zero drive command when stopped."""

from __future__ import annotations

import math
import signal
import socket
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from lookout import codec, keys
from lookout.config import Config
from lookout.deploy.export import export_bundle, task_layout
from lookout.deploy.pilot import load_policy
from lookout.messages import CameraFrame, DriveCommand, PanTiltCommand, PilotStatus
from lookout.networks import build_policy
from lookout.transport import ZenohBus

from helpers import Recorder, lookout_cmd, wait_until

RID = "pilot1"
MAX = 1 << 20


class FrameFeed(threading.Thread):
    """Publishes one rgb image at 10 Hz; ``age_s`` back-dates the stamps; ``paused`` stops it."""

    def __init__(self, bus: ZenohBus, rgb: np.ndarray):
        super().__init__(daemon=True)
        self.pub = bus.publisher(keys.robot_camera(RID, "rgb"))
        self.rgb, self.age_s, self.paused, self.done = rgb, 0.0, True, threading.Event()
        self.last_stamp = 0.0

    def run(self) -> None:
        seq = 0
        while not self.done.wait(0.1):
            if not self.paused:
                self.last_stamp = time.time() - self.age_s
                self.pub.put(codec.encode(CameraFrame(stream="rgb", seq=seq, stamp=self.last_stamp, rgb=self.rgb)))
                seq += 1


@pytest.mark.timeout(60)
def test_pilot_commands_holds_on_stale_frames_and_stops(procs, router, tmp_path):
    torch.set_num_threads(1)
    cfg = Config()
    cfg.env.task = "line_tracking"
    layout, action = task_layout(cfg)
    torch.manual_seed(0)
    bundle = tmp_path / "bundle"
    manifest = export_bundle(cfg, build_policy(cfg, layout.shape, action["num_actions"]), 3, bundle, {"test": True})
    rgb = np.random.default_rng(1).integers(0, 256, (layout.height, layout.width, 3), dtype=np.uint8)
    _, model = load_policy(bundle)
    z = torch.zeros((1, 1, 1))
    expected = int(model(torch.from_numpy(rgb), z, z).argmax())
    want_linear, want_angular = manifest["action"]["table"][expected]

    sock_dir = tempfile.mkdtemp(prefix="lk-", dir="/tmp")  # AF_UNIX paths must be short
    notify_path = str(Path(sock_dir) / "n.sock")
    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify.bind(notify_path)
    notify.settimeout(0.1)

    bus = ZenohBus(router, timeout_s=20)
    rec = Recorder()
    kd, kh, ks = keys.robot_cmd_drive(RID), keys.robot_cmd_pan_tilt(RID), keys.robot_pilot_status(RID)
    bus.subscribe(kd, rec.handler(DriveCommand))
    bus.subscribe(kh, rec.handler(PanTiltCommand))
    bus.subscribe(ks, rec.handler(PilotStatus))
    feed = FrameFeed(bus, rgb)
    feed.start()
    pilot = procs.start(
        "pilot",
        lookout_cmd("pilot", "--bundle", str(bundle), "--robot-id", RID, "--router", router),
        env={"NOTIFY_SOCKET": notify_path, "WATCHDOG_USEC": "1000000"},
    )
    try:
        # --- no frames: holding, nothing commanded ---
        st = wait_until(lambda: rec.get(ks), 40, lambda: "pilot status: " + procs.log("pilot")[-2000:])[-1]
        assert st.state == "HOLDING" and st.reason == "no rgb frame yet", st
        # --- frames that are old when they arrive: still holding, with the reason ---
        feed.age_s, feed.paused = 2.0, False
        wait_until(lambda: any("stale" in s.reason for s in rec.get(ks)), 30, "a stale-frame status")
        assert not rec.get(kd)

        # --- fresh frames: commands at about deploy.command_rate_hz, the policy's action ---
        feed.age_s = 0.0
        wait_until(lambda: rec.get(kd), 30, lambda: "drive commands: " + procs.log("pilot")[-2000:])
        # commands keep coming (waited for: how soon depends on the machine) and never faster than
        # command_rate_hz (+30 %: a new decision sends at once), however they are scheduled
        t0 = time.time()
        n_want = int(2.0 * cfg.deploy.command_rate_hz)
        cmds = wait_until(
            lambda: (c := rec.get(kd, since=t0)) and len(c) >= n_want and c, 20, f"{n_want} drive commands"
        )
        span = cmds[-1].stamp - cmds[0].stamp
        assert len(cmds) - 1 <= 1.3 * cfg.deploy.command_rate_hz * span + 1, (len(cmds), span)
        seqs = [c.seq for c in rec.get(kd)]
        assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
        assert all(abs(c.linear - want_linear) < 1e-9 and abs(c.angular - want_angular) < 1e-9 for c in cmds)
        assert all(abs(time.time() - c.stamp) < 5 for c in cmds)
        head = rec.get(kh)[-1]
        assert head.pan == 0.0 and head.tilt == pytest.approx(math.radians(-45))
        st = wait_until(lambda: (s := rec.get(ks)[-1]).decisions >= 3 and s, 30, "3 decisions (2 Hz)")
        assert st.state == "COMMANDING" and st.action == expected

        # --- frames stop: commanding stops within max_frame_age_s, the status says why ---
        feed.paused = True
        time.sleep(0.05)
        last_frame = feed.last_stamp
        wait_until(lambda: any(s.state == "HOLDING" for s in rec.get(ks, since=last_frame)), 30, "holding status")
        time.sleep(0.5)
        late = [c for c in rec.get(kd) if c.stamp > last_frame + cfg.deploy.max_frame_age_s + 0.25]
        assert not late, late
        held = [s for s in rec.get(ks, since=last_frame) if s.state == "HOLDING"][-1]
        assert held.reason.startswith("rgb frame stale"), held
        assert "holding" in procs.log("pilot")

        # --- frames again: commanding again ---
        n = len(rec.get(kd))
        feed.paused = False
        wait_until(lambda: len(rec.get(kd)) > n + 3, 30, lambda: "commands to resume: " + procs.log("pilot")[-3000:])

        # --- systemd: READY=1 then WATCHDOG=1 ---
        got = []
        while True:
            try:
                got.append(notify.recv(256).decode())
            except TimeoutError:
                break
        assert got and got[0].startswith("READY=1"), got
        assert "WATCHDOG=1" in got and any(g.startswith("STATUS=") for g in got), got

        # --- stop: one zero drive command and a final status ---
        pilot.send_signal(signal.SIGINT)
        assert pilot.wait(15) == 0
        wait_until(lambda: rec.get(kd)[-1].linear == 0.0, 30, "a zero drive command at stop")
        assert rec.get(kd)[-1].angular == 0.0
        wait_until(lambda: rec.get(ks)[-1].reason.startswith("pilot stopped"), 30, "the final status")
    finally:
        feed.done.set()
        notify.close()
        bus.close()
