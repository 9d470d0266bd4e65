"""The pilot's logic (lookout.deploy.pilot.Pilot) on a fake clock: holding on missing, stale and
future frames, deciding at the manifest's rate, re-sending at deploy.command_rate_hz, status
reports, the clean stop. (The process: tests/process/test_pilot.py.)"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lookout import codec
from lookout.config import DeployConfig
from lookout.deploy.pilot import STATUS_PERIOD_S, Pilot
from lookout.messages import CameraFrame, DriveCommand, PanTiltCommand, PilotStatus

MANIFEST = {
    "control_rate_hz": 2.0,
    "policy_version": 3,
    "observation": {"streams": ["rgb"]},
    "action": {"mode": "absolute", "table": [[0.3, 0.0], [0.0, 1.0]], "head": {"pan": 0.1, "tilt": -0.5}},
}
RGB = np.zeros((4, 6, 3), np.uint8)
DT = 0.01  # the fake loop's period


class Clock:
    """Monotonic and wall time that move together, only when told to."""

    def __init__(self) -> None:
        self.mono, self.offset = 50.0, 1.7e9

    def wall(self) -> float:
        return self.mono + self.offset


class Sent:
    """A publisher that keeps what was put, decoded."""

    def __init__(self) -> None:
        self.msgs: list = []

    def put(self, data: bytes) -> None:
        self.msgs.append(codec.decode_any(data, max_bytes=1 << 16))

    def has_subscribers(self) -> bool:
        return True


class Rig:
    def __init__(self, dc: DeployConfig | None = None) -> None:
        self.clock = Clock()
        self.drive, self.head, self.status, self.notes = Sent(), Sent(), Sent(), []
        self.calls = 0

        def model(rgb: torch.Tensor, depth: torch.Tensor, thermal: torch.Tensor) -> torch.Tensor:
            self.calls += 1
            assert tuple(rgb.shape) == RGB.shape and depth.shape == thermal.shape == (1, 1, 1)
            return torch.tensor([[0.0, 1.0]])  # action 1: turn left

        self.dc = dc or DeployConfig()
        self.pilot = Pilot(
            MANIFEST,
            model,
            self.dc,
            self.drive,
            self.head,
            self.status,
            wall_clock=self.clock.wall,
            notify=self.notes.append,
        )

    def frame(self, age_s: float = 0.0) -> None:
        self.pilot.on_frame(
            "rgb", codec.encode(CameraFrame(stream="rgb", seq=0, stamp=self.clock.wall() - age_s, rgb=RGB))
        )

    def run(self, seconds: float, frames_every_s: float | None = None) -> None:
        """Step the loop every DT for ``seconds``, feeding a fresh frame every ``frames_every_s``."""
        next_frame = self.clock.mono
        for _ in range(round(seconds / DT)):
            if frames_every_s is not None and self.clock.mono >= next_frame - 1e-9:
                self.frame()
                next_frame += frames_every_s
            self.pilot.step(self.clock.mono)
            self.clock.mono += DT

    def commands(self, since_wall: float = 0.0) -> list[DriveCommand]:
        return [m for m in self.drive.msgs if m.stamp >= since_wall]


def test_holds_without_frames_and_on_old_or_future_frames():
    r = Rig()
    r.run(0.5)
    assert r.drive.msgs == [] and r.head.msgs == [] and r.calls == 0
    st = r.status.msgs[-1]
    assert isinstance(st, PilotStatus) and st.state == "HOLDING" and st.reason == "no rgb frame yet"
    r.frame(age_s=2.0)
    r.run(STATUS_PERIOD_S + DT)
    assert r.status.msgs[-1].reason.startswith("rgb frame stale: 2.") and r.drive.msgs == []
    r.frame(age_s=-2.0)
    r.run(0.3)
    assert "in the future" in r.status.msgs[-1].reason and r.drive.msgs == [] and r.calls == 0
    r.pilot.on_frame("rgb", b"garbage")
    r.run(0.3)
    assert r.status.msgs[-1].frames_rejected == 1


def test_decides_at_the_manifest_rate_and_resends_at_command_rate():
    r = Rig()
    r.run(2.0, frames_every_s=0.1)
    cmds = r.commands()
    # the first decision comes with the first fresh frame; then 2 Hz decisions, 10 Hz commands
    assert r.calls == len(r.head.msgs) == 4
    assert len(cmds) == pytest.approx(2.0 * r.dc.command_rate_hz, abs=1)
    gaps = np.diff([c.stamp for c in cmds])
    assert gaps.max() <= 1.0 / r.dc.command_rate_hz + DT + 1e-9
    assert all((c.linear, c.angular) == (0.0, 1.0) for c in cmds)
    # one incarnation, seq from 0 without gaps, for both command streams
    assert {c.incarnation for c in cmds} == {m.incarnation for m in r.head.msgs} == {r.pilot.incarnation}
    assert [c.seq for c in cmds] == list(range(len(cmds)))
    assert [m.seq for m in r.head.msgs] == [0, 1, 2, 3]
    assert all(isinstance(m, PanTiltCommand) and (m.pan, m.tilt) == (0.1, -0.5) for m in r.head.msgs)
    st = r.status.msgs[-1]
    assert (st.state, st.reason, st.action, st.decisions) == ("COMMANDING", "", 1, 4)
    assert st.commands_sent == len([c for c in cmds if c.stamp <= st.stamp])
    assert len(r.status.msgs) == pytest.approx(2.0 / STATUS_PERIOD_S, abs=1)
    assert r.notes == ["STATUS=commanding"]  # fresh frames from the first pass


def test_stale_frame_stops_commanding_then_fresh_frames_resume_at_once():
    r = Rig()
    r.run(1.0, frames_every_s=0.1)
    last_frame = r.clock.wall() - DT  # the loop fed one at its last pass at the latest
    r.run(1.0)  # frames stop
    late = r.commands(since_wall=last_frame + r.dc.max_frame_age_s + DT)
    assert late == [] and r.pilot.command is None
    held = r.status.msgs[-1]
    assert held.state == "HOLDING" and held.reason.startswith("rgb frame stale")
    assert r.notes[-1].startswith("STATUS=holding: rgb frame stale")
    calls, t = r.calls, r.clock.wall()
    r.run(DT, frames_every_s=0.1)
    assert r.calls == calls + 1 and len(r.commands(since_wall=t)) == 1  # a new decision, not the old one resent


def test_stop_sends_one_zero_command_and_a_final_status():
    r = Rig()
    r.pilot.stop("SIGTERM")
    assert r.drive.msgs == []  # never commanded: nothing to cancel
    r.run(0.5, frames_every_s=0.1)
    n = len(r.drive.msgs)
    r.pilot.stop("SIGTERM")
    last = r.drive.msgs[-1]
    assert len(r.drive.msgs) == n + 1 and (last.linear, last.angular, last.seq) == (0.0, 0.0, n)
    assert r.status.msgs[-1].state == "HOLDING" and r.status.msgs[-1].reason == "pilot stopped: SIGTERM"
