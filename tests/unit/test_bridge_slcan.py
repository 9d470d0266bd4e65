"""The slcan serial line on a pty: python-can's slcan interface (the bridge's end) against
bridge.slcan_device (the adapter's end), frames both ways."""

from __future__ import annotations

import time

import can
import pytest

from lookout import codec
from lookout.bridge.core import State
from lookout.bridge.protocol import CanSimple
from lookout.bridge.slcan_device import PtySlcanDevice
from lookout.bridge.testing import active_bridge
from lookout.messages import DriveCommand

pytestmark = pytest.mark.timeout(20)


def _recv(bus: can.BusABC, timeout: float = 2.0) -> can.Message | None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        msg = bus.recv(0.05)
        if msg is not None:
            return msg
    return None


def test_frames_cross_the_pty_both_ways():
    device = PtySlcanDevice()
    host = can.Bus(interface="slcan", channel=device.path, bitrate=500_000, sleep_after_open=0)
    p = CanSimple()
    try:
        # the host's set-up lines (close, bitrate, open) reach the adapter
        assert _recv(device, 0.3) is None
        assert device.is_open and device.bitrate_cmd == "S6"
        out = p.encode(1, "Set_Input_Vel", Input_Vel=-2.5, Input_Torque_FF=0.25)
        host.send(out, timeout=0.01)
        got = _recv(device)
        assert got is not None and got.arbitration_id == out.arbitration_id and bytes(got.data) == bytes(out.data)
        back = p.encode(
            3,
            "Heartbeat",
            Axis_Error=0,
            Axis_State=8,
            Motor_Error_Flag=0,
            Encoder_Error_Flag=0,
            Controller_Error_Flag=0,
            Trajectory_Done_Flag=1,
        )
        device.send(back)
        got = _recv(host)
        assert got is not None and p.decode(got).signals["Axis_State"] == 8 and p.decode(got).node == 3
    finally:
        host.shutdown()
        device.shutdown()


def test_device_never_blocks_when_the_host_stops_reading():
    device = PtySlcanDevice()
    host = can.Bus(interface="slcan", channel=device.path, bitrate=500_000, sleep_after_open=0)
    try:
        _recv(device, 0.2)
        frame = can.Message(arbitration_id=0x009, is_extended_id=False, data=bytes(8))
        t0 = time.monotonic()
        for _ in range(10_000):  # ~220 kB into a line nobody reads
            device.send(frame)
        assert time.monotonic() - t0 < 2.0
        assert device.frames_dropped > 0
    finally:
        host.shutdown()
        device.shutdown()


def test_bridge_send_on_a_stalled_serial_line_is_bounded_and_faults():
    """The adapter stops reading: python-can's slcan send times out after one control period,
    the bridge latches a fault instead of hanging."""
    device = PtySlcanDevice()
    host = can.Bus(interface="slcan", channel=device.path, bitrate=500_000, sleep_after_open=0)
    br, _, _ = active_bridge()
    br.bus = host
    period = br.b.control_period_s
    try:
        worst, seq = 0.0, 0
        while br.state is State.ACTIVE and seq < 20_000:
            seq += 1
            t = time.monotonic()
            br.on_drive(codec.encode(DriveCommand(incarnation=1, seq=seq, stamp=time.time(), linear=0.2, angular=0.0)))
            worst = max(worst, time.monotonic() - t)
        assert br.state is State.FAULT and "send failed" in br.fault
        # one command: its failing frame (retried within the retry budget, each try one period at
        # most), then the first failing stop frame (not retried: the line is dead)
        assert worst < br.retry_budget_s() + 2 * period + 0.03, worst
    finally:
        try:
            host.shutdown()
        except can.CanError:
            pass  # its close command cannot be written either
        device.shutdown()
