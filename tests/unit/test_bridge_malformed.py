"""Property: malformed robot messages never reach the bus. Whatever arrives on cmd/drive,
cmd/pan_tilt or bridge/control (random bytes, wrong types, NaN/inf, oversized payloads), an ACTIVE
bridge sends no frame, counts one rejection, and stays ACTIVE."""

from __future__ import annotations

import json
import struct
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lookout import codec
from lookout.bridge.core import State
from lookout.bridge.testing import active_bridge
from lookout.messages import SCHEMA_VERSION, DriveCommand, PanTiltCommand

pytestmark = pytest.mark.timeout(60)

BRIDGE, BUS, _ = active_bridge()  # one bridge for every example: it must stay up through all of them


def _raw(kind: str, scalars: dict) -> bytes:
    """A message with the codec's framing but hand-written scalars (NaN allowed in the JSON)."""
    header = json.dumps({"kind": kind, "scalars": scalars, "arrays": {}}, allow_nan=True).encode()
    return struct.pack("<3sHI", b"LKO", SCHEMA_VERSION, len(header)) + header


bad_number = st.one_of(
    st.just(float("nan")),
    st.just(float("inf")),
    st.just(float("-inf")),
    st.text(max_size=5),
    st.booleans(),
    st.none(),
    st.lists(st.floats(), max_size=2),
    st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
)
bad_seq = st.one_of(
    st.floats(allow_nan=True),
    st.text(max_size=5),
    st.booleans(),
    st.none(),
    st.integers(max_value=-1),
    st.integers(min_value=2**63),
)  # outside the codec's bounds
good_number = st.floats(-5, 5, allow_nan=False)


@st.composite
def malformed_command(draw):
    kind, names = draw(
        st.sampled_from([("drive_command", ("linear", "angular")), ("pan_tilt_command", ("pan", "tilt"))])
    )
    scalars = {
        "incarnation": 7,
        "seq": 10**9 + draw(st.integers(0, 10**6)),
        "stamp": time.time(),
        names[0]: draw(good_number),
        names[1]: draw(good_number),
    }
    how = draw(st.sampled_from(["bad_value", "bad_seq", "missing", "extra", "bytes", "oversized", "truncated"]))
    if how == "bad_value":
        scalars[draw(st.sampled_from(names + ("stamp",)))] = draw(bad_number)
    elif how == "bad_seq":
        scalars[draw(st.sampled_from(("seq", "incarnation")))] = draw(bad_seq)
    elif how == "missing":
        del scalars[draw(st.sampled_from(sorted(scalars)))]
    elif how == "extra":
        scalars["extra_" + draw(st.text("abc", min_size=1, max_size=4))] = 1
    elif how == "bytes":
        return kind, draw(st.binary(max_size=300))
    data = _raw(kind, scalars)
    if how == "oversized":
        data = _raw(kind, {**scalars, "pad": "x" * 5000})
    elif how == "truncated":
        data = data[: int(draw(st.floats(0.0, 1.0, exclude_max=True)) * len(data))]
    return kind, data


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(malformed_command())
def test_malformed_commands_send_no_frame_count_and_keep_running(item):
    kind, data = item
    counts = BRIDGE.counters.commands
    before_sent, before, malformed_before = len(BUS.sent), counts.rejected, counts.malformed
    (BRIDGE.on_drive if kind == "drive_command" else BRIDGE.on_pan_tilt)(data)
    BRIDGE.on_control(data)  # the control key is guarded the same way
    assert len(BUS.sent) == before_sent
    assert counts.rejected == before + 2
    assert counts.malformed == malformed_before + 2
    assert BRIDGE.state is State.ACTIVE


def test_well_formed_counterpart_is_accepted():
    """The property above is not vacuous: the same framing with good values makes frames."""
    before = len(BUS.sent)
    BRIDGE.on_drive(
        codec.encode(DriveCommand(incarnation=7, seq=2 * 10**9, stamp=time.time(), linear=0.1, angular=0.0))
    )
    BRIDGE.on_pan_tilt(
        _raw("pan_tilt_command", {"incarnation": 7, "seq": 2 * 10**9, "stamp": time.time(), "pan": 0.1, "tilt": 0.0})
    )
    assert len(BUS.sent) == before + 4
    assert (
        codec.decode(
            codec.encode(PanTiltCommand(incarnation=7, seq=1, stamp=1.0, pan=0.0, tilt=0.0)),
            PanTiltCommand,
            max_bytes=4096,
        ).pan
        == 0.0
    )
