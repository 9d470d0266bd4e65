"""In-process rigs for the bridge's tests and bench: real python-can virtual buses, the emulator on
its own thread, the real bridge loop on another, and a spy on the bus that records every frame."""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Callable
from typing import Any

import can

from lookout import codec, keys
from lookout.bridge import emulator, loop
from lookout.bridge import protocol as P
from lookout.bridge.core import Bridge
from lookout.config import Config
from lookout.gate import new_incarnation
from lookout.messages import (
    BridgeControl,
    BridgeStatus,
    DriveCommand,
    DriveState,
    Estop,
    Message,
    PanTiltCommand,
    PanTiltState,
)
from lookout.transport import Bus, LocalBus

ROBOT = "rt"


class RecordingBus(can.BusABC):
    """A bus that records what is sent (with the timeout asked for) and can be told to fail."""

    def __init__(self, **kwargs: Any):
        self.sent: list[can.Message] = []
        self.timeouts: list[float | None] = []
        self.fail_with: Exception | None = None
        super().__init__(channel="recording", **kwargs)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.timeouts.append(timeout)
        if self.fail_with is not None:
            raise self.fail_with
        self.sent.append(msg)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        time.sleep(min(timeout or 0.0, 0.01))
        return None, False

    def __del__(self) -> None:  # holds no resources: nothing to warn about at collection
        pass


class FakeClock:
    """A monotonic clock that moves only when told to."""

    def __init__(self, t: float = 100.0):
        self.t = t

    def __call__(self) -> float:
        return self.t

    def advance(self, dt: float) -> None:
        self.t += dt


def healthy_frames(
    proto: P.CanSimple, cfg: Config, state: int = P.AXIS_STATE_IDLE, error: int = 0, pos: float = 0.0, vel: float = 0.0
) -> list[can.Message]:
    """One heartbeat and one encoder estimate from each of the four axes."""
    out = []
    b = cfg.bridge
    for node in (b.node_left, b.node_right, b.node_pan, b.node_tilt):
        out.append(
            proto.encode(
                node,
                "Heartbeat",
                Axis_Error=error,
                Axis_State=state,
                Motor_Error_Flag=0,
                Encoder_Error_Flag=0,
                Controller_Error_Flag=0,
                Trajectory_Done_Flag=0,
            )
        )
        out.append(proto.encode(node, "Get_Encoder_Estimates", Pos_Estimate=pos, Vel_Estimate=vel))
    return out


def active_bridge(cfg: Config | None = None) -> tuple[Bridge, RecordingBus, FakeClock]:
    """A Bridge on a RecordingBus with a fake clock, fed healthy axes and activated."""
    cfg = cfg or Config()
    bus, clock = RecordingBus(), FakeClock()
    br = Bridge(cfg, bus, clock=clock)
    for f in healthy_frames(br.proto, cfg):
        br.on_frame(f)
    br.tick()
    assert br.activate(), br.refusal
    for f in healthy_frames(br.proto, cfg, state=P.AXIS_STATE_CLOSED_LOOP):
        br.on_frame(f)
    bus.sent.clear()
    return br, bus, clock


class Rig:
    """Emulator + bridge loop + spy on one virtual CAN bus; the bridge's Zenoh side is ``zbus``
    (a LocalBus unless a ZenohBus is given)."""

    def __init__(
        self,
        overrides: dict[str, Any] | None = None,
        zbus: Bus | None = None,
        client: Bus | None = None,
        robot_id: str = ROBOT,
    ):
        self.channel = f"rig-{uuid.uuid4().hex[:8]}"
        self.cfg = Config().replace(
            **{"bridge.can_interface": "virtual", "bridge.can_channel": self.channel, **(overrides or {})}
        )
        self.rid = robot_id
        self.proto = P.CanSimple()
        b = self.cfg.bridge
        self.nodes = {"left": b.node_left, "right": b.node_right, "pan": b.node_pan, "tilt": b.node_tilt}
        # --- the spy records every frame on the bus (python-can stamps them at send) ---
        self.frames: list[can.Message] = []
        self._spy = can.Bus(interface="virtual", channel=self.channel)
        self._spy_notifier = can.Notifier(self._spy, [self.frames.append], timeout=0.01)
        # --- the emulated axes ---
        self._emu_bus = can.Bus(interface="virtual", channel=self.channel)
        self.emu, self._emu_stop, self._emu_thread = emulator.start_thread(self._emu_bus, list(self.nodes.values()), b)
        # --- the bridge loop ---
        self.zbus = zbus or LocalBus()
        self.client = client or self.zbus
        self.latest: dict[str, Message] = {}
        self.statuses: list[BridgeStatus] = []
        for key, cls in (
            (keys.robot_bridge_status(self.rid), BridgeStatus),
            (keys.robot_state_drive(self.rid), DriveState),
            (keys.robot_state_pan_tilt(self.rid), PanTiltState),
        ):
            self.client.subscribe(key, self._collector(cls))
        self._bridge_bus = loop.open_can(b)
        self.bridge = Bridge(self.cfg, self._bridge_bus)
        self._stop = threading.Event()
        self._thread = threading.Thread(
            target=loop.run,
            name="bridge-loop",
            args=(self.cfg, self._bridge_bus, self.zbus, self._stop, self.rid, self.bridge),
            daemon=True,
        )
        self._thread.start()
        self.incarnation = new_incarnation()  # the commands' sender: this rig
        self._seq = {"drive": 0, "pan_tilt": 0}
        self._pubs: dict[str, Any] = {}

    def _collector(self, cls: type[Message]) -> Callable[[str, bytes], None]:
        def on(key: str, data: bytes) -> None:
            msg = codec.decode(data, cls, max_bytes=1 << 16)
            self.latest[cls.KIND] = msg
            if isinstance(msg, BridgeStatus):
                self.statuses.append(msg)

        return on

    # --- sending ---
    def put(self, key: str, data: bytes) -> None:
        if key not in self._pubs:
            self._pubs[key] = self.client.publisher(key)
        self._pubs[key].put(data)

    def control(self, request: str) -> None:
        self.put(keys.robot_bridge_control(self.rid), codec.encode(BridgeControl(request=request, stamp=time.time())))

    def drive(self, linear: float, angular: float = 0.0, seq: int | None = None, stamp: float | None = None) -> None:
        self._seq["drive"] += 1
        msg = DriveCommand(
            incarnation=self.incarnation,
            seq=self._seq["drive"] if seq is None else seq,
            stamp=time.time() if stamp is None else stamp,
            linear=linear,
            angular=angular,
        )
        self.put(keys.robot_cmd_drive(self.rid), codec.encode(msg))

    def pan_tilt(self, pan: float, tilt: float) -> None:
        self._seq["pan_tilt"] += 1
        msg = PanTiltCommand(
            incarnation=self.incarnation, seq=self._seq["pan_tilt"], stamp=time.time(), pan=pan, tilt=tilt
        )
        self.put(keys.robot_cmd_pan_tilt(self.rid), codec.encode(msg))

    def estop(self, reason: str = "test") -> None:
        self.put(keys.robot_estop(self.rid), codec.encode(Estop(stamp=time.time(), reason=reason)))

    # --- observing ---
    def status(self) -> BridgeStatus | None:
        return self.latest.get(BridgeStatus.KIND)  # type: ignore[return-value]

    def wait_state(self, state: str, timeout: float = 30.0) -> BridgeStatus:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            st = self.status()
            if st is not None and st.state == state:
                return st
            time.sleep(0.005)
        raise AssertionError(f"bridge did not reach {state} in {timeout} s; last status {self.status()}")

    def wait(self, pred: Callable[[], Any], timeout: float = 30.0, what: str = "condition") -> Any:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            v = pred()
            if v:
                return v
            time.sleep(0.005)
        raise AssertionError(f"timed out waiting for {what}; last status {self.status()}")

    def sent(self, axis: str, name: str, since: float = 0.0) -> list[tuple[float, dict]]:
        """(timestamp, signals) of frames named ``name`` to ``axis`` on the bus after ``since`` (wall time)."""
        spec = self.proto.db.get_message_by_name(name)
        arb = self.nodes[axis] << 5 | spec.frame_id
        out = []
        for m in list(self.frames):
            if m.arbitration_id == arb and not m.is_error_frame and m.timestamp > since:
                out.append((m.timestamp, self.proto.decode(m).signals))
        return out

    def activate(self) -> BridgeStatus:
        self.wait_state("INACTIVE")
        self.control("activate")
        return self.wait_state("ACTIVE")

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self._emu_stop.set()
        self._emu_thread.join(5)
        self._spy_notifier.stop()
        for bus in (self._spy, self._emu_bus, self._bridge_bus):
            bus.shutdown()
