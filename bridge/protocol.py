"""ODrive "CAN Simple" frames, encoded and decoded with cantools from ``odrive_cansimple.dbc``.

The DBC describes node 0; a frame of node N has the 11-bit id ``N << 5 | cmd_id``. Encoding is
strict: a signal outside its DBC range, a missing signal or a non-finite float is a
:class:`FrameError`, never a wrapped value on the bus.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import cantools

DBC_PATH = Path(__file__).with_name("odrive_cansimple.dbc")

# cmd ids (ODrive CAN Simple, firmware 0.5.x)
HEARTBEAT = 0x001
ESTOP = 0x002
SET_AXIS_STATE = 0x007
GET_ENCODER_ESTIMATES = 0x009
SET_CONTROLLER_MODE = 0x00B
SET_INPUT_POS = 0x00C
SET_INPUT_VEL = 0x00D
CLEAR_ERRORS = 0x018
GET_CONTROLLER_ERROR = 0x01D

# axis states and modes
AXIS_STATE_IDLE = 1
AXIS_STATE_CLOSED_LOOP = 8
CONTROL_MODE_VELOCITY = 2
CONTROL_MODE_POSITION = 3
INPUT_MODE_PASSTHROUGH = 1

# axis error bits the emulator raises
AXIS_ERROR_WATCHDOG_EXPIRED = 0x800
AXIS_ERROR_ESTOP_REQUESTED = 0x4000
AXIS_ERROR_INJECTED = 0x1  # "invalid state", used for injected faults


class FrameError(ValueError):
    """A frame that cannot be encoded (out of range, non-finite) or decoded (unknown, wrong size)."""


@dataclass(frozen=True)
class Frame:
    """A decoded CAN Simple frame."""

    node: int
    cmd: int
    name: str
    signals: dict[str, Any]


class CanSimple:
    """The DBC-backed codec for every axis."""

    def __init__(self, dbc_path: str | Path = DBC_PATH):
        self.db = cantools.database.load_file(str(dbc_path), strict=True)
        self._by_cmd = {m.frame_id: m for m in self.db.messages}
        self._by_name = {m.name: m for m in self.db.messages}

    @staticmethod
    def arbitration_id(node: int, cmd: int) -> int:
        if not 0 <= node <= 0x3F or not 0 <= cmd <= 0x1F:
            raise FrameError(f"node {node} / cmd {cmd:#x} out of the 11-bit CAN Simple id space")
        return node << 5 | cmd

    def encode(self, node: int, name: str, **signals: float | int) -> can.Message:
        """A frame for ``node`` carrying DBC message ``name``. Raises FrameError."""
        spec = self._by_name.get(name)
        if spec is None:
            raise FrameError(f"no DBC message {name!r}")
        for k, v in signals.items():
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise FrameError(f"{name}.{k} = {v!r} is not a finite number")
        try:
            data = spec.encode(signals, strict=True) if spec.signals else b""
        except (cantools.database.EncodeError, KeyError, ValueError, TypeError) as e:
            raise FrameError(f"{name}: {e}") from None
        return can.Message(
            arbitration_id=self.arbitration_id(node, spec.frame_id), is_extended_id=False, data=data, dlc=spec.length
        )

    def decode(self, msg: can.Message) -> Frame:
        """Decode a received frame. Raises FrameError for error, remote, extended, unknown or
        wrong-length frames."""
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            raise FrameError("not a CAN Simple data frame")
        node, cmd = msg.arbitration_id >> 5, msg.arbitration_id & 0x1F
        spec = self._by_cmd.get(cmd)
        if spec is None:
            raise FrameError(f"unknown cmd id {cmd:#x} from node {node}")
        if len(msg.data) != spec.length:
            raise FrameError(f"{spec.name} from node {node}: {len(msg.data)} bytes, expected {spec.length}")
        try:
            signals = spec.decode(bytes(msg.data), decode_choices=False, scaling=True) if spec.signals else {}
        except cantools.database.DecodeError as e:
            raise FrameError(f"{spec.name}: {e}") from None
        for k, v in signals.items():
            if isinstance(v, float) and not math.isfinite(v):
                raise FrameError(f"{spec.name}.{k} from node {node} is not finite")
        return Frame(node, cmd, spec.name, dict(signals))
