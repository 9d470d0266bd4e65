"""Robot-side state that survives: the e-stop latch across a bridge restart, a CAN write retried
within the watchdog budget before the bridge faults, a bounded inbox."""

import can

from lookout import codec
from lookout.bridge import protocol as P
from lookout.bridge.core import Bridge, State, estop_latch_path
from lookout.bridge.testing import FakeClock, RecordingBus, active_bridge, healthy_frames
from lookout.config import Config
from lookout.messages import DriveCommand, Estop
from lookout.transport import Inbox


def _healthy(br: Bridge, state: int = P.AXIS_STATE_IDLE) -> None:
    for f in healthy_frames(br.proto, br.cfg, state=state):
        br.on_frame(f)


def test_estop_latch_survives_a_restart(tmp_path):
    cfg = Config().replace(**{"bridge.state_dir": str(tmp_path)})
    latch = estop_latch_path(cfg)
    assert latch.parent == tmp_path and cfg.robot.robot_id in latch.name
    br = Bridge(cfg, RecordingBus(), clock=FakeClock(), latch_file=latch)
    _healthy(br)
    br.tick()
    assert br.state is State.INACTIVE
    br.on_estop(codec.encode(Estop(stamp=0.0, reason="operator")))
    assert br.state is State.ESTOP and latch.exists()

    # a restarted bridge comes up latched: activate is refused until a rearm
    again = Bridge(cfg, RecordingBus(), clock=FakeClock(), latch_file=latch)
    assert again.state is State.ESTOP and "operator" in again.fault
    _healthy(again)
    again.tick()
    assert again.state is State.ESTOP
    assert not again.activate() and "rearm" in again.refusal
    assert again.rearm() and again.state is State.INACTIVE and not latch.exists()
    assert again.activate() and again.state is State.ACTIVE

    # once rearmed, the next start is not latched
    third = Bridge(cfg, RecordingBus(), clock=FakeClock(), latch_file=latch)
    assert third.state is State.UNCONFIGURED


class FlakyBus(RecordingBus):
    """Fails the next ``failures`` sends, then works."""

    def __init__(self) -> None:
        super().__init__()
        self.failures = 0

    def send(self, msg, timeout=None):
        if self.failures > 0:
            self.failures -= 1
            raise can.CanOperationError("Could not write to serial device")
        super().send(msg, timeout)


def test_a_failed_write_is_retried_before_faulting():
    br, _, _ = active_bridge()
    flaky = FlakyBus()
    br.bus, br._sleep = flaky, lambda s: None
    flaky.failures = br.b.can_write_retries  # every retry but the last fails: the frame gets through
    br.on_drive(codec.encode(DriveCommand(incarnation=1, seq=1, stamp=br.wall(), linear=0.2, angular=0.0)))
    assert br.state is State.ACTIVE
    assert br.counters.send_retries == br.b.can_write_retries and br.counters.send_failures == 0
    flaky.failures = 10**6  # a dead line: retries run out, the bridge faults
    br.on_drive(codec.encode(DriveCommand(incarnation=1, seq=2, stamp=br.wall(), linear=0.2, angular=0.0)))
    assert br.state is State.FAULT and "send failed after" in br.fault


def test_bounded_inbox_drops_the_oldest_and_counts():
    box = Inbox(maxlen=3)
    for i in range(10):
        box("k", bytes([i]))
    assert box.take_dropped() == 7 and box.take_dropped() == 0
    assert [d for _, d in box.drain()] == [bytes([7]), bytes([8]), bytes([9])]
