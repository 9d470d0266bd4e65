"""The command gate (lookout.gate) on its own, with a fake wall clock; the process contract test
(tests/process/test_robot_contract.py) checks that the sim twin and the bridge decide alike."""

from __future__ import annotations

import json
import struct

import pytest

from lookout import codec
from lookout.config import BridgeConfig
from lookout.gate import FUTURE_TOLERANCE_S, CommandCounts, CommandGate, new_incarnation
from lookout.messages import SCHEMA_VERSION, DriveCommand, PanTiltCommand

T0 = 1_000_000.0


class Wall:
    def __init__(self) -> None:
        self.t = T0

    def __call__(self) -> float:
        return self.t


@pytest.fixture
def gate():
    return CommandGate(DriveCommand, BridgeConfig(), CommandCounts(), Wall())


def drive(inc: int, seq: int, stamp: float) -> bytes:
    return codec.encode(DriveCommand(incarnation=inc, seq=seq, stamp=stamp, linear=0.1, angular=0.0))


def raw(**scalars) -> bytes:
    """A drive command with the codec's framing but hand-written scalars."""
    header = json.dumps(
        {
            "kind": "drive_command",
            "arrays": {},
            "scalars": {"incarnation": 1, "seq": 0, "stamp": T0, "linear": 0.0, "angular": 0.0, **scalars},
        }
    ).encode()
    return struct.pack("<3sHI", b"LKO", SCHEMA_VERSION, len(header)) + header


def decisions(g: CommandGate, *msgs: bytes) -> list[str]:
    out = []
    for m in msgs:
        out.append("ok" if g.admit(m) is not None else g.counts.last_rejection)
    return out


def test_order_is_incarnation_then_seq(gate):
    assert decisions(
        gate,
        drive(5, 0, T0),
        drive(5, 1, T0),
        drive(5, 1, T0),
        drive(5, 0, T0),
        drive(6, 0, T0),
        drive(5, 9, T0),
        drive(6, 1, T0),
    ) == [
        "ok",
        "ok",
        "stale:seq",
        "stale:seq",  # duplicate, reordered
        "ok",  # a restarted sender: newer incarnation, seq from 0
        "stale:seq",  # the old incarnation is out, whatever its seq
        "ok",
    ]
    c = gate.counts
    assert (c.accepted, c.rejected, c.stale, c.malformed) == (4, 3, 3, 0)


def test_stamp_window_and_future_tolerance(gate):
    age = BridgeConfig().max_command_age_s
    assert decisions(
        gate,
        drive(1, 0, T0 - age - 0.01),
        drive(1, 1, T0 - age + 0.01),
        drive(1, 2, T0 + FUTURE_TOLERANCE_S + 0.01),
        drive(1, 3, T0 + FUTURE_TOLERANCE_S - 0.01),
    ) == ["stale:stamp", "ok", "future:stamp", "ok"]
    assert gate.counts.reasons == {"stale:stamp": 1, "future:stamp": 1} and gate.counts.stale == 2


def test_order_is_forgotten_once_the_last_command_is_too_old_to_replay(gate):
    age = BridgeConfig().max_command_age_s
    assert decisions(gate, drive(9, 5, T0)) == ["ok"]
    gate.wall.t = T0 + age / 2
    assert decisions(gate, drive(8, 0, T0 + age / 2), drive(9, 5, T0)) == ["stale:seq", "stale:seq"]
    gate.wall.t = T0 + age + 0.01  # the last accepted command is itself stale now
    assert decisions(gate, drive(9, 5, T0), drive(8, 0, gate.wall.t)) == ["stale:stamp", "ok"]


def test_malformed_oversize_and_out_of_range_are_rejected_unread(gate):
    oversize = raw(pad="x" * BridgeConfig().max_message_bytes)
    head = codec.encode(PanTiltCommand(incarnation=1, seq=0, stamp=T0, pan=0.0, tilt=0.0))
    assert decisions(
        gate, b"garbage", oversize, raw(seq=-1), raw(incarnation=2**63), raw(seq=1.5), head, raw(seq=int("9" * 3900))
    ) == [
        "malformed:magic",
        "malformed:size",
        "malformed:range",
        "malformed:range",
        "malformed:field",
        "malformed:kind",
        "malformed:range",
    ]
    assert gate.counts.malformed == 7 and gate.last is None
    assert decisions(gate, raw()) == ["ok"]  # the same framing, in range: accepted


def test_refusal_counts_as_given_and_keeps_the_order(gate):
    assert gate.admit(drive(1, 3, T0), refuse="not_active:INACTIVE") is None
    assert gate.counts.reasons == {"not_active:INACTIVE": 1} and gate.counts.stale == 0
    assert decisions(gate, drive(1, 3, T0), drive(1, 4, T0)) == ["stale:seq", "ok"]


def test_incarnations_increase_and_fit_63_bits():
    a = new_incarnation()
    b = new_incarnation()
    assert 0 < a <= b < 2**63
    with pytest.raises(ValueError):  # the codec bounds what it sends, too
        codec.encode(DriveCommand(incarnation=-1, seq=0, stamp=T0, linear=0.0, angular=0.0))
