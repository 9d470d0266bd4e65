"""Hostile messages (lookout.experiments.bench_codec's corpus, driven by hypothesis): decoding any of
them as any kind raises nothing but DecodeError, and peek_batch_size never raises."""

import random
import struct

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lookout import codec
from lookout.experiments.bench_codec import CATEGORIES, MAX_BYTES, hostile, retime, try_decode
from lookout.messages import REGISTRY


@settings(max_examples=2500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 2**32 - 1), st.sampled_from(CATEGORIES))
def test_only_decode_error_escapes(seed, category):
    _, data, dims = hostile(random.Random(seed), category)
    _, _, errors, _ = try_decode(data, dims)
    assert errors == []


@pytest.mark.parametrize("category", CATEGORIES)
def test_each_category_rejects_fast(category):
    """The cost of a rejection, best of 5 (the machine's noise left out): well under 10 ms."""
    r = random.Random(category)
    for _ in range(20):
        _, data, dims = hostile(r, category)
        for cls in [*REGISTRY.values(), None]:
            assert retime(data, cls, dims) < 0.010


def _with_header(raw: bytes) -> bytes:
    return codec.MAGIC + struct.pack("<HI", 2, len(raw)) + raw


@pytest.mark.parametrize(
    "raw",
    [
        b'{"kind":"control","scalars":{"command":"stop","reason":' + b"[" * 5000 + b"]" * 5000 + b'},"arrays":{}}',
        b'{"kind":"actor_stats","scalars":{"policy_version":18446744073709551616},"arrays":{}}',
        b'{"kind":"drive_command","scalars":{"stamp":' + b"9" * 401 + b'},"arrays":{}}',
        b'{"kind":"transition_batch","scalars":{},"arrays":{"action":["<i8",[' + b",".join([b"1"] * 65) + b"],0,8]}}",
        b'{"kind":"transition_batch","scalars":{},"arrays":{"action":["<i8",[0,1000000000000000000000000000000],0,0]}}',
        b'{"kind":"transition_batch","scalars":{},"arrays":{"action":["<i8",['
        + b",".join([b"9" * 100] * 100)
        + b"],0,8]}}",
        b'{"kind":"control","scalars":{"command":NaN,"reason":"x"},"arrays":{}}',
        b'{"kind":"control","scalars":{"command":"\\ud800","reason":"x"},"arrays":{}}',
    ],
)
def test_the_reported_crashes_are_rejections(raw):
    data = _with_header(raw)
    for cls in REGISTRY.values():
        with pytest.raises(codec.DecodeError):
            codec.decode(data, cls, max_bytes=MAX_BYTES)
    assert codec.peek_batch_size(data) == 1


def test_peek_never_trusts_a_claimed_size():
    """A header that claims 15,782 transitions without their bytes counts as 1."""
    raw = b'{"kind":"transition_batch","scalars":{},"arrays":{"action":["<i8",[15782],0,126256]}}'
    assert codec.peek_batch_size(_with_header(raw)) == 1
    assert codec.peek_batch_size(_with_header(raw) + b"\0" * 126256) == 15782


def test_header_over_the_kind_limit_is_rejected_unparsed():
    pad = b" " * (codec.HEADER_LIMIT + 1)
    data = _with_header(b'{"kind":"control","scalars":{"command":"stop","reason":"x"},"arrays":{}}' + pad)
    with pytest.raises(codec.DecodeError) as e:
        codec.decode(data, REGISTRY["control"], max_bytes=MAX_BYTES)
    assert e.value.reason == "header"
