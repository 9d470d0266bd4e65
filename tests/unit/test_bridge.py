"""The bridge on real python-can virtual buses: DBC frames, round trips with the emulated axes,
limits, watchdogs, e-stop, lifecycle, faults."""

from __future__ import annotations

import math
import time

import can
import pytest

from lookout import codec, kinematics
from lookout.bridge import protocol as P
from lookout.bridge.core import Bridge, State
from lookout.bridge.emulator import Emulator
from lookout.bridge.testing import FakeClock, RecordingBus, Rig, active_bridge, healthy_frames
from lookout.config import Config
from lookout.messages import DriveCommand, PanTiltCommand

TAU = 2 * math.pi
pytestmark = pytest.mark.timeout(30)


@pytest.fixture
def rig():
    r = Rig()
    try:
        yield r
    finally:
        r.close()


INC = 1_000


def _cmd(cls, incarnation: int = INC, stamp: float | None = None, **kw) -> bytes:
    return codec.encode(cls(incarnation=incarnation, stamp=time.time() if stamp is None else stamp, **kw))


# --- the DBC ---


def test_dbc_frames_follow_can_simple_layout():
    p = P.CanSimple()
    m = p.encode(1, "Set_Input_Vel", Input_Vel=-2.5, Input_Torque_FF=0.25)
    assert m.arbitration_id == 0x02D and not m.is_extended_id  # 1 << 5 | 0x00D
    assert bytes(m.data) == bytes.fromhex("000020c00000803e")  # little-endian IEEE floats
    hb = p.decode(
        can.Message(arbitration_id=3 << 5 | 0x001, is_extended_id=False, data=bytes.fromhex("0100008008000000"))
    )
    assert (hb.node, hb.name, hb.signals["Axis_Error"], hb.signals["Axis_State"]) == (3, "Heartbeat", 0x80000001, 8)
    assert p.encode(2, "Clear_Errors").arbitration_id == 2 << 5 | 0x018
    # strict: out of the DBC range or non-finite is an error, never a wrapped value
    with pytest.raises(P.FrameError):
        p.encode(0, "Set_Input_Vel", Input_Vel=1e6, Input_Torque_FF=0.0)
    with pytest.raises(P.FrameError):
        p.encode(0, "Set_Input_Vel", Input_Vel=float("nan"), Input_Torque_FF=0.0)
    with pytest.raises(P.FrameError):
        p.encode(0, "Set_Axis_State", Axis_Requested_State=99)
    with pytest.raises(P.FrameError):  # wrong length
        p.decode(can.Message(arbitration_id=0x009, is_extended_id=False, data=b"\x00\x01"))


# --- round trip over the virtual bus ---


def test_round_trip_drive_and_pan_tilt_commands_to_frames_and_state(rig):
    rig.activate()
    t0 = time.time()
    for _ in range(60):  # 0.6 s: past the acceleration ramp
        rig.drive(0.4, 0.5)
        rig.pan_tilt(0.3, -0.2)
        time.sleep(0.01)
    r = rig.cfg.robot
    want_l = (0.4 - 0.5 * r.track_width_m / 2) / r.wheel_radius_m / TAU  # motor turns/s, left = +1
    want_r = -(0.4 + 0.5 * r.track_width_m / 2) / r.wheel_radius_m / TAU  # right motor mirrored
    left, right = rig.sent("left", "Set_Input_Vel", t0), rig.sent("right", "Set_Input_Vel", t0)
    assert left and right
    assert left[-1][1]["Input_Vel"] == pytest.approx(want_l, rel=1e-5)
    assert right[-1][1]["Input_Vel"] == pytest.approx(want_r, rel=1e-5)
    # ramped: consecutive setpoints differ by at most accel * period
    steps = [abs(b[1]["Input_Vel"] - a[1]["Input_Vel"]) * TAU for a, b in zip(left, left[1:])]
    assert max(steps) <= r.max_wheel_accel_rps2 * rig.cfg.bridge.control_period_s + 1e-4
    pan = rig.sent("pan", "Set_Input_Pos", t0)
    assert pan[-1][1]["Input_Pos"] == pytest.approx(0.3 / TAU, abs=1e-6)
    assert rig.sent("tilt", "Set_Input_Pos", t0)[-1][1]["Input_Pos"] == pytest.approx(-0.2 / TAU, abs=1e-6)
    # the emulator's encoder frames come back as state messages
    ds = rig.wait(lambda: (d := rig.latest.get("drive_state")) and abs(d.linear - 0.4) < 0.01 and d, what="drive state")
    assert ds.angular == pytest.approx(0.5, abs=0.02) and ds.x > 0.05
    pt = rig.latest["pan_tilt_state"]
    assert pt.pan == pytest.approx(0.3, abs=0.01) and pt.tilt == pytest.approx(-0.2, abs=0.01)
    rig.wait(lambda: rig.status().commands_accepted == 120, what="120 commands accepted")
    assert rig.status().commands_rejected == 0


def test_encoder_frames_become_wheel_velocities_and_odometry():
    br, _, _ = active_bridge()
    cfg, p = br.cfg, br.proto
    # both wheels turn forward by one wheel turn (the right motor counts backwards)
    for k in range(11):
        for node, sign in ((0, 1), (1, -1)):
            br.on_frame(p.encode(node, "Get_Encoder_Estimates", Pos_Estimate=sign * k / 10, Vel_Estimate=sign * 2.0))
    br.on_frame(p.encode(2, "Get_Encoder_Estimates", Pos_Estimate=0.25, Vel_Estimate=0.0))
    ds, pt = br.drive_state(), br.pan_tilt_state()
    assert ds.left_wheel == pytest.approx(2.0 * TAU) and ds.right_wheel == pytest.approx(2.0 * TAU)
    assert ds.linear == pytest.approx(2.0 * TAU * cfg.robot.wheel_radius_m) and ds.angular == pytest.approx(0.0)
    assert ds.x == pytest.approx(TAU * cfg.robot.wheel_radius_m, rel=1e-3)
    assert abs(ds.y) < 1e-3 and abs(ds.yaw) < 1e-2
    assert pt.pan == pytest.approx(math.pi / 2)


# --- limits ---


def test_speed_acceleration_range_and_slew_limits():
    br, bus, clock = active_bridge()
    r, period = br.r, br.b.control_period_s

    def run(n: int, command) -> None:
        for k in range(n):
            command(k)
            clock.advance(period)
            if k % 10 == 0:  # the axes stay alive
                for f in healthy_frames(br.proto, br.cfg, state=P.AXIS_STATE_CLOSED_LOOP):
                    br.on_frame(f)
            br.tick()
            assert br.state is State.ACTIVE, br.fault

    run(200, lambda k: br.on_drive(_cmd(DriveCommand, seq=k + 1, linear=50.0, angular=0.0)))  # over every limit
    vels = [abs(br.proto.decode(m).signals["Input_Vel"]) * TAU for m in bus.sent if m.arbitration_id == 0x00D]
    assert max(vels) == pytest.approx(min(r.max_linear_mps / r.wheel_radius_m, r.max_wheel_speed_rps), rel=1e-5)
    assert all(b - a <= r.max_wheel_accel_rps2 * period + 1e-5 for a, b in zip(vels, vels[1:]))
    assert vels[0] <= r.max_wheel_accel_rps2 * period + 1e-5
    # a turn that would exceed the wheel limit is scaled, keeping the curvature
    wl, wr = kinematics.wheel_speeds(r, 1.0, 2.0)
    assert max(abs(wl), abs(wr)) <= r.max_wheel_speed_rps + 1e-9
    # the head: range clamped, slew limited
    bus.sent.clear()
    run(400, lambda k: br.on_pan_tilt(_cmd(PanTiltCommand, seq=k + 1, pan=10.0, tilt=-10.0)))
    pans = [br.proto.decode(m).signals["Input_Pos"] * TAU for m in bus.sent if m.arbitration_id == 2 << 5 | 0x00C]
    tilts = [br.proto.decode(m).signals["Input_Pos"] * TAU for m in bus.sent if m.arbitration_id == 3 << 5 | 0x00C]
    assert pans[-1] == pytest.approx(r.pan_max_rad, abs=1e-5) and tilts[-1] == pytest.approx(r.tilt_min_rad, abs=1e-5)
    assert max(b - a for a, b in zip(pans, pans[1:])) <= r.pan_slew_rps * period + 1e-5


# --- stale commands and lifecycle gating ---


def test_stale_out_of_order_and_inactive_commands_send_nothing():
    br, bus, clock = active_bridge()
    counts = br.counters.commands
    br.on_drive(_cmd(DriveCommand, seq=5, linear=0.2, angular=0.0))
    assert len(bus.sent) == 2 and counts.accepted == 1
    bus.sent.clear()
    br.on_drive(_cmd(DriveCommand, seq=5, linear=0.9, angular=0.0))  # repeated
    br.on_drive(_cmd(DriveCommand, seq=3, linear=0.9, angular=0.0))  # out of order
    br.on_drive(_cmd(DriveCommand, seq=9, stamp=time.time() - 5.0, linear=0.9, angular=0.0))  # replayed late
    br.on_drive(_cmd(DriveCommand, seq=10, stamp=time.time() + 5.0, linear=0.9, angular=0.0))  # clock ahead
    assert bus.sent == [] and counts.stale == 4
    assert counts.reasons == {"stale:seq": 2, "stale:stamp": 1, "future:stamp": 1}
    br.on_drive(_cmd(DriveCommand, incarnation=INC + 1, seq=0, linear=0.2, angular=0.0))  # a restarted pilot
    assert len(bus.sent) == 2 and counts.accepted == 2
    br.deactivate()
    bus.sent.clear()
    br.on_drive(_cmd(DriveCommand, incarnation=INC + 1, seq=1, linear=0.2, angular=0.0))
    br.on_pan_tilt(_cmd(PanTiltCommand, seq=1, pan=0.2, tilt=0.0))
    assert bus.sent == [] and counts.rejected == 6 and counts.reasons["not_active:INACTIVE"] == 2
    # re-activation leaves the gate alone: the order it saw while inactive still holds
    for f in healthy_frames(br.proto, br.cfg):
        br.on_frame(f)
    assert br.activate()
    br.on_drive(_cmd(DriveCommand, incarnation=INC + 1, seq=1, linear=0.2, angular=0.0))
    assert counts.last_rejection == "stale:seq" and br.status().last_rejection == "stale:seq"
    br.on_drive(_cmd(DriveCommand, incarnation=INC + 1, seq=2, linear=0.2, angular=0.0))
    assert counts.accepted == 3


# --- watchdogs ---


def test_watchdog_zero_velocity_frame_within_timeout_plus_one_period(rig):
    rig.activate()
    for _ in range(30):
        rig.pan_tilt(0.4, 0.0)
        rig.drive(0.5)
        t_last = time.time()  # LocalBus delivers synchronously: the bridge has it queued now
        time.sleep(0.01)
    timeout, period = rig.cfg.robot.watchdog_timeout_s, rig.cfg.bridge.control_period_s
    zeros = rig.wait(
        lambda: [t for t, s in rig.sent("left", "Set_Input_Vel", t_last) if s["Input_Vel"] == 0.0],
        timeout=timeout + 5,
        what="a zero-velocity frame after the last command",
    )
    stop = zeros[0] - t_last
    assert timeout - 0.005 <= stop <= timeout + period + 0.02, stop  # 20 ms scheduling allowance (shared cores)
    assert rig.wait(lambda: rig.status().watchdog_stops == 1, what="watchdog stop counted")
    assert rig.status().state == "ACTIVE"  # a watchdog stop is not a fault
    # the head holds its position: after the stop its setpoints no longer change
    rig.wait(lambda: rig.sent("pan", "Set_Input_Pos", zeros[0] + 0.3), what="0.3 s of head setpoints after the stop")
    heads = [s["Input_Pos"] for t, s in rig.sent("pan", "Set_Input_Pos", zeros[0] + 0.02)]
    assert heads and max(heads) - min(heads) < 1e-9


def test_emulated_axis_stops_by_its_own_watchdog():
    cfg = Config()
    clock = FakeClock()
    bus = RecordingBus()
    emu = Emulator(bus, [0], cfg.bridge, clock=clock)
    p = P.CanSimple()
    emu.handle(p.encode(0, "Set_Axis_State", Axis_Requested_State=P.AXIS_STATE_CLOSED_LOOP), clock())
    for _ in range(20):  # fed every 10 ms: runs
        emu.handle(p.encode(0, "Set_Input_Vel", Input_Vel=2.0, Input_Torque_FF=0.0), clock())
        clock.advance(0.01)
        emu.step(clock())
    ax = emu.axes[0]
    assert ax.state == P.AXIS_STATE_CLOSED_LOOP and ax.vel > 1.5
    for _ in range(100):  # no frame for 1 s
        clock.advance(0.01)
        emu.step(clock())
    assert ax.state == P.AXIS_STATE_IDLE and ax.error & P.AXIS_ERROR_WATCHDOG_EXPIRED
    assert abs(ax.vel) < 0.01
    emu.handle(p.encode(0, "Set_Axis_State", Axis_Requested_State=P.AXIS_STATE_CLOSED_LOOP), clock())
    assert ax.state == P.AXIS_STATE_IDLE  # refuses closed loop while in error
    emu.handle(p.encode(0, "Clear_Errors"), clock())
    emu.handle(p.encode(0, "Set_Axis_State", Axis_Requested_State=P.AXIS_STATE_CLOSED_LOOP), clock())
    assert ax.state == P.AXIS_STATE_CLOSED_LOOP and ax.error == 0


# --- e-stop ---


def test_estop_latches_ignores_commands_until_rearmed(rig):
    rig.activate()
    for _ in range(20):
        rig.drive(0.5)
        time.sleep(0.01)
    t_stop = time.time()
    rig.estop("operator")
    st = rig.wait_state("ESTOP")
    assert "operator" in st.fault
    for axis in ("left", "right", "pan", "tilt"):
        rig.wait(
            lambda axis=axis: any(
                s["Axis_Requested_State"] == P.AXIS_STATE_IDLE for _, s in rig.sent(axis, "Set_Axis_State", t_stop)
            ),
            what=f"{axis} idle frame",
        )  # noqa: B023
    rig.wait(lambda: all(a.state == P.AXIS_STATE_IDLE for a in rig.emu.axes.values()), what="axes idle")
    # the command stream cannot clear it
    before = rig.status().commands_rejected
    for _ in range(10):
        rig.drive(0.5)
        time.sleep(0.01)
    time.sleep(0.05)
    assert [s for _, s in rig.sent("left", "Set_Input_Vel", t_stop + 0.001) if s["Input_Vel"] != 0.0] == []
    rig.wait(lambda: rig.status().commands_rejected >= before + 10, what="commands rejected")
    assert rig.status().state == "ESTOP"
    rig.control("activate")
    assert rig.wait(lambda: "rearm" in rig.status().refusal, what="activation refused")
    assert rig.status().state == "ESTOP"
    rig.control("rearm")
    rig.wait_state("INACTIVE")
    rig.control("activate")
    rig.wait_state("ACTIVE")


def test_undecodable_estop_message_still_stops():
    br, bus, _ = active_bridge()
    br.on_estop(b"\x00garbage")
    assert br.state is State.ESTOP and "undecodable" in br.fault
    idles = [m for m in bus.sent if m.arbitration_id & 0x1F == P.SET_AXIS_STATE]
    assert len(idles) == 4


# --- activation refused while an axis is silent or in error ---


def test_activation_refused_while_axis_silent_or_in_error(rig):
    rig.wait_state("INACTIVE")
    rig.emu.inject("silence", rig.nodes["pan"])
    rig.wait(lambda: any("silent" in u for u in rig.bridge.unhealthy()), what="the bridge to miss the pan heartbeats")
    rig.control("activate")
    rig.wait(lambda: "pan (node 2) silent" in rig.status().refusal, what="refusal for the silent axis")
    assert rig.status().state == "INACTIVE"
    rig.emu.inject("clear", rig.nodes["pan"])
    rig.emu.inject("error", rig.nodes["tilt"])
    rig.wait(lambda: rig.bridge.axes["tilt"].error, what="the bridge to see the tilt error")  # not a sleep
    rig.control("activate")
    rig.wait(lambda: "tilt (node 3) in error" in rig.status().refusal, what="refusal for the axis in error")
    assert rig.status().state == "INACTIVE"
    rig.control("rearm")  # clears the axes' errors
    rig.wait(lambda: not rig.bridge.unhealthy(), what="healthy axes after rearm")
    rig.control("activate")
    rig.wait_state("ACTIVE")


# --- faults injected through the emulator ---


def test_fault_silent_axis_while_active_stops_motion(rig):
    rig.activate()
    rig.drive(0.3)
    t = time.time()
    rig.emu.inject("silence", rig.nodes["right"])
    st = rig.wait_state("FAULT", timeout=2)
    assert "heartbeat lost" in st.fault and "right (node 1)" in st.fault
    hb_limit = rig.cfg.bridge.missed_heartbeats * rig.cfg.bridge.heartbeat_period_s
    idle = rig.wait(
        lambda: [
            ts for ts, s in rig.sent("left", "Set_Axis_State", t) if s["Axis_Requested_State"] == P.AXIS_STATE_IDLE
        ],
        what="idle frames",
    )
    assert idle[0] - t <= hb_limit + rig.cfg.bridge.heartbeat_period_s + 0.05
    rig.drive(0.3)
    time.sleep(0.05)
    assert rig.status().state == "FAULT"  # commands do not recover it
    rig.emu.inject("clear", rig.nodes["right"])
    rig.wait(lambda: not rig.bridge.unhealthy(), what="the right axis heard again")
    rig.control("activate")  # recovery only by re-activation
    rig.wait_state("ACTIVE")


def test_fault_axis_error_while_active(rig):
    rig.activate()
    rig.emu.inject("error", rig.nodes["left"])
    st = rig.wait_state("FAULT")
    assert "axis error: left (node 0)" in st.fault
    rig.wait(lambda: all(a.state == P.AXIS_STATE_IDLE for a in rig.emu.axes.values()), what="all axes idle")
    rig.control("activate")
    rig.wait(lambda: "left (node 0) in error" in rig.status().refusal, what="refused while in error")
    rig.control("rearm")
    rig.wait(lambda: not rig.bridge.unhealthy(), what="healthy axes after rearm")
    rig.control("activate")
    rig.wait_state("ACTIVE")


def test_garbage_frames_are_counted_and_the_bridge_stays_up(rig):
    rig.activate()
    for node in rig.nodes.values():
        rig.emu.inject("garbage", node)
    rig.wait(lambda: rig.status().frames_rejected >= 12, what="garbage frames counted")
    for _ in range(10):
        rig.drive(0.2)
        time.sleep(0.01)
    assert rig.status().state == "ACTIVE" and rig.status().fault == ""
    rig.wait(lambda: (d := rig.latest.get("drive_state")) is not None and d.linear > 0.0, what="the robot moving")


def test_bus_off_error_frame_faults_transient_errors_are_counted():
    br, bus, _ = active_bridge()
    br.on_frame(can.Message(arbitration_id=0x002, is_error_frame=True, data=bytes(8)))  # lost arbitration
    assert br.state is State.ACTIVE and br.counters.bus_errors == 1
    br.on_frame(can.Message(arbitration_id=0x040, is_error_frame=True, data=bytes(8)))  # bus-off
    assert br.state is State.FAULT and "bus error" in br.fault
    assert any(m.arbitration_id & 0x1F == P.SET_AXIS_STATE for m in bus.sent)


def test_bus_error_injected_by_the_emulator_faults(rig):
    rig.activate()
    rig.emu.inject("bus_error")
    st = rig.wait_state("FAULT")
    assert "bus error" in st.fault


def test_send_failure_faults_and_send_is_bounded_by_one_period():
    br, bus, _ = active_bridge()
    br.on_drive(_cmd(DriveCommand, seq=1, linear=0.2, angular=0.0))
    assert bus.timeouts and all(t is not None and t <= br.b.control_period_s for t in bus.timeouts)
    bus.fail_with = can.CanOperationError("Transmit buffer full")
    br.on_drive(_cmd(DriveCommand, seq=2, linear=0.2, angular=0.0))
    assert br.state is State.FAULT and "send failed" in br.fault
    assert not br.activate()  # still failing: stays faulted
    bus.fail_with = None
    for f in healthy_frames(br.proto, br.cfg):
        br.on_frame(f)
    assert br.activate() and br.state is State.ACTIVE


def test_lifecycle_starts_unconfigured_without_auto_configure():
    cfg = Config().replace(**{"bridge.auto_configure": False})
    clock = FakeClock()
    br = Bridge(cfg, RecordingBus(), clock=clock)
    for f in healthy_frames(br.proto, cfg):
        br.on_frame(f)
    br.tick()
    assert br.state is State.UNCONFIGURED
    assert not br.activate() and "UNCONFIGURED" in br.refusal
    assert br.configure()
    br.tick()
    assert br.state is State.INACTIVE


@pytest.mark.parametrize(
    "override",
    [
        {"bridge.node_pan": 0},
        {"bridge.node_tilt": 64},
        {"bridge.wheel_directions": (1, 2)},
        {"bridge.control_period_s": 0.0},
    ],
)
def test_unsafe_bridge_config_is_refused(override):
    from lookout.config import ConfigError

    with pytest.raises(ConfigError):
        Bridge(Config().replace(**override), RecordingBus())
