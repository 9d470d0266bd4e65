"""The bridge as real processes: a Zenoh router, ``lookout can-sim`` as the adapter end of an slcan
line on a pty, ``lookout bridge`` on the other end (python-can's slcan interface), and a Zenoh
client (this test) acting as pilot and operator."""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import time

import pytest

from lookout import codec, keys
from lookout.gate import new_incarnation
from lookout.messages import BridgeControl, BridgeStatus, DriveCommand, DriveState, Estop, PanTiltCommand, PanTiltState
from lookout.transport import ZenohBus

from helpers import lookout_cmd, wait_until

pytestmark = pytest.mark.timeout(90)
RID = "rp"


class CanSim:
    """``lookout can-sim --slcan-pty`` with pipes: fault commands in, reports out."""

    def __init__(self, procs):
        # in the test's group: killed with the others at teardown
        self.p = procs.start(
            "can-sim", lookout_cmd("can-sim", "--slcan-pty"), stdin=subprocess.PIPE, stdout=subprocess.PIPE
        ).proc
        first = self._line(20)
        assert first.startswith("pty "), first
        self.pty = first.split()[1]

    def _line(self, timeout: float) -> str:
        ready, _, _ = select.select([self.p.stdout], [], [], timeout)
        assert ready, "can-sim said nothing"
        return self.p.stdout.readline().decode().strip()

    def cmd(self, line: str) -> None:
        self.p.stdin.write((line + "\n").encode())
        self.p.stdin.flush()

    def report(self) -> dict:
        self.cmd("report")
        return json.loads(self._line(5))


def test_bridge_and_emulator_over_slcan_pty_with_zenoh(procs, router, tmp_path):
    sim = CanSim(procs)
    bridge = procs.start(
        "bridge",
        lookout_cmd(
            "bridge", "--robot-id", RID, "--router", router, "--can-interface", "slcan", "--can-channel", sim.pty
        ),
    )
    client = ZenohBus(router, timeout_s=20)
    latest: dict[str, object] = {}

    def keep(cls):
        return lambda key, data: latest.__setitem__(cls.KIND, codec.decode(data, cls, max_bytes=1 << 16))

    client.subscribe(keys.robot_bridge_status(RID), keep(BridgeStatus))
    client.subscribe(keys.robot_state_drive(RID), keep(DriveState))
    client.subscribe(keys.robot_state_pan_tilt(RID), keep(PanTiltState))
    pub_drive = client.publisher(keys.robot_cmd_drive(RID))
    pub_head = client.publisher(keys.robot_cmd_pan_tilt(RID))
    pub_control = client.publisher(keys.robot_bridge_control(RID))
    pub_estop = client.publisher(keys.robot_estop(RID))
    seq = iter(range(1, 10**6))
    inc = new_incarnation()

    def status() -> BridgeStatus | None:
        return latest.get("bridge_status")  # type: ignore[return-value]

    def wait_state(state: str, timeout: float = 10) -> BridgeStatus:
        return wait_until(
            lambda: (s := status()) is not None and s.state == state and s,
            timeout,
            lambda: f"bridge state {state} (last {status()}; bridge log: {procs.log('bridge')[-2000:]})",
            interval=0.02,
        )

    def control(request: str) -> None:
        pub_control.put(codec.encode(BridgeControl(request=request, stamp=time.time())))

    def drive_for(seconds: float, linear: float, pan: float = 0.0) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            n = next(seq)
            pub_drive.put(
                codec.encode(DriveCommand(incarnation=inc, seq=n, stamp=time.time(), linear=linear, angular=0.0))
            )
            pub_head.put(codec.encode(PanTiltCommand(incarnation=inc, seq=n, stamp=time.time(), pan=pan, tilt=0.1)))
            time.sleep(0.02)

    try:
        # --- lifecycle: heartbeats over the serial line -> INACTIVE; explicit activation ---
        wait_state("INACTIVE", 30)
        drive_for(0.1, 0.3)  # not ACTIVE: rejected, nothing moves
        wait_until(lambda: status().commands_rejected >= 4, 30, "rejections while inactive")
        control("activate")
        wait_state("ACTIVE")

        # --- round trip: commands -> slcan frames -> emulated axes -> encoder frames -> state ---
        drive_for(1.0, 0.3, pan=0.5)
        ds = wait_until(
            lambda: (d := latest.get("drive_state")) and abs(d.linear - 0.3) < 0.02 and d,
            30,
            f"drive state near 0.3 m/s (last {latest.get('drive_state')})",
        )
        assert ds.x > 0.1
        pt = wait_until(
            lambda: (p := latest.get("pan_tilt_state")) and abs(p.pan - 0.5) < 0.02 and p,
            30,
            f"pan near 0.5 rad (last {latest.get('pan_tilt_state')})",
        )
        assert pt.tilt == pytest.approx(0.1, abs=0.02)
        rep = sim.report()["nodes"]
        assert rep["0"]["state"] == 8 and rep["0"]["vel"] > 0.5 and rep["1"]["vel"] < -0.5  # mirrored right motor

        # --- e-stop over Zenoh latches; commands cannot clear it ---
        pub_estop.put(codec.encode(Estop(stamp=time.time(), reason="process test")))
        assert "process test" in wait_state("ESTOP").fault
        wait_until(lambda: all(n["state"] == 1 for n in sim.report()["nodes"].values()), 30, "axes idle after e-stop")
        drive_for(0.2, 0.3)
        assert status().state == "ESTOP"
        assert all(n["state"] == 1 for n in sim.report()["nodes"].values())
        control("rearm")
        wait_state("INACTIVE")
        control("activate")
        wait_state("ACTIVE")

        # --- a frozen bridge process: the axes stop by their own watchdog ---
        drive_for(0.5, 0.3)
        assert sim.report()["nodes"]["0"]["vel"] > 0.5
        os.kill(bridge.pid, signal.SIGSTOP)
        try:
            # the axes' own watchdog (axis_watchdog_s) idles them with a watchdog error
            nodes = wait_until(
                lambda: (
                    (ns := sim.report()["nodes"])
                    and all(n["state"] == 1 and n["error"] & 0x800 for n in ns.values())
                    and ns
                ),
                30,
                "the axes' watchdog",
            )
            wait_until(
                lambda: abs((ns := sim.report()["nodes"])["0"]["vel"]) < 0.05 and abs(ns["1"]["vel"]) < 0.05,
                30,
                "the wheels to stop: " + str(nodes),
            )
        finally:
            os.kill(bridge.pid, signal.SIGCONT)
        # back awake, the bridge finds stale heartbeats, the axes' watchdog errors or, the line
        # having backed up while it slept, a write that fails: which comes first depends on how
        # long the freeze lasted; any of them latches a fault, recovered only by rearm (clear the
        # axes' errors) + activate
        fault = wait_state("FAULT").fault
        assert any(why in fault for why in ("heartbeat lost", "axis error", "send failed")), fault
        time.sleep(0.3)
        control("activate")
        wait_until(lambda: "in error" in status().refusal, 30, "activation refused while the axes are in error")
        control("rearm")
        time.sleep(0.3)
        control("activate")
        wait_state("ACTIVE")

        # --- fault injected through the emulator: a silent axis ---
        sim.cmd("fault silence 2")
        assert "pan (node 2)" in wait_state("FAULT", 30).fault
        assert bridge.poll() is None
    finally:
        client.close()
