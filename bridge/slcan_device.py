"""The adapter end of an slcan serial line, on a pty: what a USB-CAN adapter's firmware does.

The host (the bridge, python-can's ``slcan`` interface) opens the pty's slave path as its serial
port. This end reads the host's ASCII lines (``O`` open, ``C`` close, ``S<n>`` bitrate, ``V``/``N``
version / serial, ``t``/``T``/``r``/``R`` frames to transmit) and answers ``\\r`` (ok) or ``\\a``
(error); frames "received from the bus" go to the host as ``t<id><dlc><data>\\r`` while the channel
is open. Writes never block: when the host stops reading, frames that do not fit are dropped and
counted, as an adapter's full FIFO would.
"""

from __future__ import annotations

import collections
import errno
import os
import select
import time
import tty
from typing import Any

import can

_MAX_PENDING = 64 * 1024  # bytes queued for the host before frames are dropped


class PtySlcanDevice(can.BusABC):
    """A python-can bus whose other end is an slcan host on a pty; ``channel_info`` is the path
    the host opens (``os.ttyname`` of the slave)."""

    def __init__(self, channel: Any = None, **kwargs: Any):
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo, no CR/LF translation before the host configures the port
        os.set_blocking(self._master, False)
        self.path = os.ttyname(self._slave)
        self.channel_info = f"slcan device on {self.path}"
        self._buf = bytearray()
        self._out = bytearray()
        self._rx: collections.deque[can.Message] = collections.deque()
        self.is_open = False
        self.bitrate_cmd = ""
        self.frames_dropped = 0
        super().__init__(channel=self.path, **kwargs)

    # --- host -> device ---
    def _handle_line(self, line: bytes) -> None:
        s = line.decode("ascii", "replace").strip()
        if not s:
            self._reply(b"\r")
            return
        c = s[0]
        try:
            if c in "tT":
                n = 3 if c == "t" else 8
                arb, dlc = int(s[1 : 1 + n], 16), int(s[1 + n])
                data = bytes.fromhex(s[2 + n : 2 + n + 2 * dlc])
                if len(data) != dlc:
                    raise ValueError("short frame")
                self._rx.append(
                    can.Message(arbitration_id=arb, is_extended_id=c == "T", data=data, timestamp=time.time())
                )
                self._reply(b"z\r" if c == "t" else b"Z\r")
            elif c in "rR":
                n = 3 if c == "r" else 8
                self._rx.append(
                    can.Message(
                        arbitration_id=int(s[1 : 1 + n], 16),
                        is_extended_id=c == "R",
                        is_remote_frame=True,
                        dlc=int(s[1 + n]),
                        timestamp=time.time(),
                    )
                )
                self._reply(b"z\r")
            elif c in "OL":
                self.is_open = True
                self._reply(b"\r")
            elif c == "C":
                self.is_open = False
                self._reply(b"\r")
            elif c in "SsY":
                self.bitrate_cmd = s
                self._reply(b"\r")
            elif c == "V":
                self._reply(b"V1013\r")
            elif c == "N":
                self._reply(b"NLKO1\r")
            elif c == "F":
                self._reply(b"F00\r")
            else:
                self._reply(b"\a")
        except ValueError:
            self._reply(b"\a")

    def _reply(self, data: bytes) -> None:
        if len(self._out) + len(data) > _MAX_PENDING:
            self.frames_dropped += 1
            return
        self._out += data
        self._flush()

    def _flush(self) -> None:
        while self._out:
            try:
                n = os.write(self._master, self._out)
            except BlockingIOError:
                return
            except OSError as e:
                if e.errno == errno.EIO:  # no host on the line
                    self._out.clear()
                    return
                raise can.CanOperationError(f"pty write failed: {e}") from None
            del self._out[:n]

    def _pump(self, timeout: float) -> None:
        readable, _, _ = select.select([self._master], [], [], max(0.0, timeout))
        if not readable:
            return
        try:
            chunk = os.read(self._master, 4096)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as e:
            if e.errno == errno.EIO:  # host closed its end; wait for it to come back
                time.sleep(min(timeout, 0.01))
                return
            raise can.CanOperationError(f"pty read failed: {e}") from None
        self._buf += chunk
        while True:
            i = min((k for k in (self._buf.find(b"\r"), self._buf.find(b"\n")) if k >= 0), default=-1)
            if i < 0:
                break
            line, self._buf = bytes(self._buf[:i]), self._buf[i + 1 :]
            self._handle_line(line)

    # --- BusABC ---
    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        deadline = time.monotonic() + (timeout if timeout is not None else 1e9)
        while True:
            self._flush()
            if self._rx:
                return self._rx.popleft(), False
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None, False
            self._pump(min(remaining, 0.05))

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Pass a frame to the host (dropped while the host has not opened the channel, and
        counted as dropped when the host does not read)."""
        if not self.is_open or msg.is_error_frame:
            return  # slcan has no error frames; a closed channel does not forward
        if msg.is_remote_frame:
            line = f"{'R' if msg.is_extended_id else 'r'}{msg.arbitration_id:{'08X' if msg.is_extended_id else '03X'}}{msg.dlc}"
        else:
            head = f"T{msg.arbitration_id:08X}" if msg.is_extended_id else f"t{msg.arbitration_id:03X}"
            line = f"{head}{len(msg.data)}{bytes(msg.data).hex().upper()}"
        self._reply(line.encode() + b"\r")

    def shutdown(self) -> None:
        super().shutdown()
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass
