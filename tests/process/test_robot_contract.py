"""The robot contract, one script for both robots: the sim twin (``lookout sim``) and the bridge with
emulated axes (``lookout bridge`` + ``lookout can-sim`` on an slcan pty line), each as real
processes behind a real Zenoh router. A scripted pilot sends the same commands to each (in order,
a pilot restart with a new incarnation and seq from 0, stale, future, oversized and malformed
messages) and both must make the same decisions, read from the counters of their
``robot/<id>/bridge/status``."""

from __future__ import annotations

import json
import struct
import time
from dataclasses import dataclass

import pytest

from lookout import codec, keys
from lookout.config import BridgeConfig
from lookout.gate import FUTURE_TOLERANCE_S, new_incarnation
from lookout.messages import (
    SCHEMA_VERSION,
    BridgeControl,
    BridgeStatus,
    DriveCommand,
    PanTiltCommand,
)
from lookout.transport import ZenohBus

from helpers import Recorder, lookout_cmd, wait_until

pytestmark = pytest.mark.timeout(150)
RID = "contract1"
LIMITS = BridgeConfig()


def _start_sim(procs, router: str) -> None:
    procs.start("sim", lookout_cmd("sim", "--robot-id", RID, "--router", router, "--set", "env.task=line_tracking"))


def _start_bridge(procs, router: str) -> None:
    procs.start("can-sim", lookout_cmd("can-sim", "--slcan-pty", "--no-stdin"))
    line = wait_until(
        lambda: next((ln for ln in procs.log("can-sim").splitlines() if ln.startswith("pty ")), None),
        30,
        lambda: "can-sim's pty: " + procs.log("can-sim")[-1000:],
    )
    procs.start(
        "bridge",
        lookout_cmd(
            "bridge",
            "--robot-id",
            RID,
            "--router",
            router,
            "--can-interface",
            "slcan",
            "--can-channel",
            line.split()[1],
        ),
    )


class Pilot:
    """A scripted command sender on its own Zenoh session: ``restart()`` is a new process (new
    session, new incarnation, seq from 0)."""

    def __init__(self, router: str):
        self.router = router
        self.bus: ZenohBus | None = None
        self.restart()

    def restart(self) -> None:
        if self.bus is not None:
            self.bus.close()
        self.bus = ZenohBus(self.router, timeout_s=20)
        self.pub = {
            "drive": self.bus.publisher(keys.robot_cmd_drive(RID)),
            "head": self.bus.publisher(keys.robot_cmd_pan_tilt(RID)),
        }
        self.incarnation = new_incarnation()
        self.seq = {"drive": 0, "head": 0}

    def drive(self, seq: int | None = None, incarnation: int | None = None, age_s: float = 0.0) -> bytes:
        """A zero-velocity drive command: the next seq of this incarnation unless given."""
        return codec.encode(
            DriveCommand(
                incarnation=self.incarnation if incarnation is None else incarnation,
                seq=self._next("drive") if seq is None else seq,
                stamp=time.time() - age_s,
                linear=0.0,
                angular=0.0,
            )
        )

    def head(self, seq: int | None = None) -> bytes:
        return codec.encode(
            PanTiltCommand(
                incarnation=self.incarnation,
                seq=self._next("head") if seq is None else seq,
                stamp=time.time(),
                pan=0.0,
                tilt=0.0,
            )
        )

    def _next(self, stream: str) -> int:
        self.seq[stream] += 1
        return self.seq[stream] - 1

    def send(self, stream: str, data: bytes) -> None:
        self.pub[stream].put(data)

    def close(self) -> None:
        if self.bus is not None:
            self.bus.close()


def raw_drive(**scalars) -> bytes:
    """The codec's framing around hand-written scalars (what a broken or hostile sender could send)."""
    header = json.dumps(
        {
            "kind": "drive_command",
            "arrays": {},
            "scalars": {"incarnation": 1, "seq": 0, "stamp": time.time(), "linear": 0.0, "angular": 0.0, **scalars},
        }
    ).encode()
    return struct.pack("<3sHI", b"LKO", SCHEMA_VERSION, len(header)) + header


@dataclass(frozen=True)
class Counts:
    accepted: int = 0
    stale: int = 0
    malformed: int = 0

    def __add__(self, o: Counts) -> Counts:
        return Counts(self.accepted + o.accepted, self.stale + o.stale, self.malformed + o.malformed)


def script(p: Pilot):
    """(what, messages, expected counts, expected last rejection). Messages of one step go out back
    to back on one session (Zenoh keeps their order), so an order probe lands well within
    max_command_age_s of the command it is compared with."""
    yield (
        "in order; a duplicate and a reordered one",
        [("drive", p.drive()), ("drive", p.drive()), ("drive", p.drive(seq=1)), ("drive", p.drive(seq=0))],
        Counts(accepted=2, stale=2),
        "stale:seq",
    )
    yield (
        "stamped too long ago",
        [("drive", p.drive(age_s=LIMITS.max_command_age_s + 1.5))],
        Counts(stale=1),
        "stale:stamp",
    )
    yield "stamped in the future", [("drive", p.drive(age_s=-2.0))], Counts(stale=1), "future:stamp"
    yield (
        "within the future tolerance",
        [("drive", p.drive(age_s=-FUTURE_TOLERANCE_S / 2))],
        Counts(accepted=1),
        "future:stamp",
    )
    b = new_incarnation()
    yield (
        "a newer incarnation from seq 0 takes over; the older one is out",
        [
            ("drive", p.drive()),
            ("drive", p.drive(incarnation=b, seq=0)),
            ("drive", p.drive()),
            ("drive", p.drive(incarnation=b, seq=1)),
        ],
        Counts(accepted=3, stale=1),
        "stale:seq",
    )
    p.restart()  # a real restart: the old session is gone, the new pilot counts from 0 again
    assert p.incarnation > b
    yield (
        "the restarted pilot is heard",
        [("drive", p.drive()), ("drive", p.drive()), ("head", p.head())],
        Counts(accepted=3),
        "stale:seq",
    )
    yield (
        "the head stream keeps its own order",
        [("head", p.head()), ("head", p.head(seq=1))],
        Counts(accepted=1, stale=1),
        "stale:seq",
    )
    yield (
        "oversized: rejected unread",
        [("drive", raw_drive(pad="x" * LIMITS.max_message_bytes))],
        Counts(malformed=1),
        "malformed:size",
    )
    yield "not a message", [("drive", b"\x00garbage\xff")], Counts(malformed=1), "malformed:magic"
    yield "seq out of range", [("drive", raw_drive(seq=-1))], Counts(malformed=1), "malformed:range"
    yield (
        "non-finite speed",
        [("drive", raw_drive().replace(b'"linear": 0.0', b'"linear": NaN'))],
        Counts(malformed=1),
        "malformed:nonfinite",
    )
    yield "the wrong kind on the drive key", [("drive", p.head())], Counts(malformed=1), "malformed:kind"
    yield "still driving after all that", [("drive", p.drive())], Counts(accepted=1), "malformed:kind"


@pytest.mark.parametrize("robot", ["sim", "bridge"])
def test_sim_twin_and_bridge_decide_alike(procs, router, robot):
    (_start_sim if robot == "sim" else _start_bridge)(procs, router)
    rec = Recorder()
    status_key = keys.robot_bridge_status(RID)
    pilot = None
    with ZenohBus(router, timeout_s=20) as operator:
        operator.subscribe(status_key, rec.handler(BridgeStatus))

        def status() -> BridgeStatus | None:
            got = rec.get(status_key)
            return got[-1] if got else None

        def logs() -> str:
            return "\n".join(f"--- {n}\n{procs.log(n)[-1500:]}" for n in ("sim", "bridge", "can-sim") if procs.log(n))

        try:
            if robot == "bridge":
                wait_until(
                    lambda: (s := status()) is not None and s.state == "INACTIVE",
                    60,
                    f"the bridge INACTIVE (last {status()}):\n{logs()}",
                    interval=0.05,
                )
                operator.publisher(keys.robot_bridge_control(RID)).put(
                    codec.encode(BridgeControl(request="activate", stamp=time.time()))
                )
            wait_until(
                lambda: (s := status()) is not None and s.state == "ACTIVE",
                60,
                f"{robot} ACTIVE (last {status()}):\n{logs()}",
                interval=0.05,
            )

            pilot = Pilot(router)
            want = Counts()
            for what, messages, delta, last_rejection in script(pilot):
                for stream, data in messages:
                    pilot.send(stream, data)
                want = want + delta
                st = wait_until(
                    lambda want=want: (
                        (s := status()) is not None
                        and (s.commands_accepted, s.commands_stale, s.commands_malformed)
                        == (want.accepted, want.stale, want.malformed)
                        and s
                    ),
                    10,
                    f"{robot}: {what}: counts {want} (last status {status()}):\n{logs()}",
                    interval=0.02,
                )
                assert st.last_rejection == last_rejection, (robot, what, st)
                assert st.commands_rejected == want.stale + want.malformed, (robot, what, st)
                assert st.state == "ACTIVE", (robot, what, st)
            time.sleep(0.5)  # and nothing arrives late: the decisions stand
            assert (status().commands_accepted, status().commands_rejected) == (
                want.accepted,
                want.stale + want.malformed,
            )
        finally:
            if pilot is not None:
                pilot.close()
