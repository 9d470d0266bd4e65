import json
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lookout import codec
from lookout.messages import ActorStats, Control, LearnerStats, TransitionBatch, WeightsUpdate

DIMS = {"C": 3, "H": 4, "W": 5, "NUM_ACTIONS": 3}
MAX = 1 << 20


def batch(b: int = 4, **over) -> TransitionBatch:
    rng = np.random.default_rng(0)
    fields = dict(
        actor_id=1,
        incarnation=7,
        seq=3,
        policy_version=10,
        sent_at=1.0,
        frames=rng.integers(0, 255, (b + 1, 3, 4, 5), dtype=np.uint8),
        frame_ids=np.arange(b + 1),
        obs_id=np.arange(b),
        action=rng.integers(0, 3, b).astype(np.int64),
        next_obs_id=np.arange(1, b + 1),
        reward=rng.normal(size=b).astype(np.float32),
        done=np.array([False, True] * (b // 2)),
        terminated=np.zeros(b, bool),
        discount=np.full(b, 0.9, np.float32),
        priority=np.ones(b, np.float32),
    )
    fields.update(over)
    return TransitionBatch(**fields)


def test_roundtrip_transition_batch():
    b = batch()
    out = codec.decode(codec.encode(b), TransitionBatch, max_bytes=MAX, dims=DIMS)
    for name in (
        "frames",
        "frame_ids",
        "obs_id",
        "action",
        "next_obs_id",
        "reward",
        "done",
        "terminated",
        "discount",
        "priority",
    ):
        np.testing.assert_array_equal(getattr(out, name), getattr(b, name))
        assert getattr(out, name).dtype == getattr(b, name).dtype
    assert (out.actor_id, out.incarnation, out.seq, out.policy_version) == (1, 7, 3, 10)


def test_roundtrip_weights_and_stats():
    w = WeightsUpdate(
        version=5,
        algorithm="double_dqn",
        tensors={"a.weight": np.ones((2, 3), np.float32), "a.bias": np.zeros(2, np.float32)},
    )
    out = codec.decode(codec.encode(w), WeightsUpdate, max_bytes=MAX)
    assert out.version == 5 and set(out.tensors) == {"a.weight", "a.bias"}
    np.testing.assert_array_equal(out.tensors["a.weight"], w.tensors["a.weight"])
    s = ActorStats(
        actor_id=0,
        incarnation=1,
        pid=2,
        env_steps=3,
        episodes=0,
        transitions_published=4,
        batches_published=1,
        transitions_dropped=0,
        policy_version=-1,
        weights_rejected=0,
        steps_per_s=1.5,
        return_mean=None,
        final=False,
        episode_returns=np.zeros(0, np.float32),
    )
    out = codec.decode(codec.encode(s), ActorStats, max_bytes=MAX)
    assert out.return_mean is None and out.frame is None and out.episode_returns.shape == (0,)
    ls = codec.decode(
        codec.encode(
            LearnerStats(
                updates=1,
                policy_version=1,
                transitions_accepted=2,
                transitions_rejected=0,
                messages_rejected=0,
                seq_gaps=0,
                replay_size=2,
                priority_sum=1.0,
                env_steps=3,
                transitions_published=2,
                actor_restarts=0,
                bytes_received=0,
                latency_ms_p50=None,
                latency_ms_p99=None,
                updates_per_s=1.0,
                env_steps_per_s=2.0,
                loss=None,
                return_mean=1.0,
                final=True,
                actor_versions=np.zeros((0, 2), np.int64),
            )
        ),
        LearnerStats,
        max_bytes=MAX,
    )
    assert ls.final and ls.actor_versions.shape == (0, 2)


def reason(data: bytes, cls=TransitionBatch, dims=DIMS, max_bytes=MAX) -> str:
    with pytest.raises(codec.DecodeError) as e:
        codec.decode(data, cls, max_bytes=max_bytes, dims=dims)
    return e.value.reason


def test_rejects_with_reasons():
    good = codec.encode(batch())
    assert reason(b"\x00" * 3) == "magic"
    assert reason(b"random bytes that are not a message") == "magic"
    assert reason(good[:-16]) == "shape"
    assert reason(good, max_bytes=100) == "size"
    wrong_schema = codec.MAGIC + struct.pack("<H", 99) + good[5:]
    assert reason(wrong_schema) == "schema"
    assert reason(codec.encode(batch(reward=np.array([0, np.nan, 0, 0], np.float32)))) == "nonfinite"
    assert reason(codec.encode(batch(action=np.array([0, 1, 2, 3])))) == "range"
    assert reason(codec.encode(batch(discount=np.full(4, 1.5, np.float32)))) == "range"
    assert reason(codec.encode(batch(priority=np.full(4, -1.0, np.float32)))) == "range"
    # frame shape disagrees with the receiver's pinned dims; frame ids disagree with the frames
    assert reason(codec.encode(batch(frames=np.zeros((5, 3, 4, 6), np.uint8)))) == "shape"
    assert reason(codec.encode(batch(frame_ids=np.arange(4))), dims={}) == "shape"
    assert reason(codec.encode(batch(obs_id=np.array([0, -1, 2, 3])))) == "range"
    # batch dim mismatch across fields
    assert reason(codec.encode(batch(reward=np.zeros(3, np.float32)))) == "shape"
    # a different message kind on the transitions key
    assert reason(codec.encode(Control(command="stop", reason="x"))) == "kind"
    # an int longer than Python parses (4300 digits): a rejection, not a ValueError out of json
    _, _, hlen = struct.unpack_from("<3sHI", good)
    header = good[9 : 9 + hlen].replace(b'"seq":3', b'"seq":' + b"9" * 5000)
    assert reason(good[:5] + struct.pack("<I", len(header)) + header + good[9 + hlen :]) == "header"


def test_rejects_wrong_dtype_in_header():
    data = codec.encode(batch())
    _, _, hlen = struct.unpack_from("<3sHI", data)
    header = json.loads(data[9 : 9 + hlen])
    header["arrays"]["frames"][0] = "<f4"
    new = json.dumps(header, separators=(",", ":")).encode()
    forged = data[:5] + struct.pack("<I", len(new)) + new + data[9 + hlen :]
    assert reason(forged) == "dtype"


def test_rejects_overlapping_and_unknown_fields():
    data = codec.encode(batch())
    _, _, hlen = struct.unpack_from("<3sHI", data)
    header = json.loads(data[9 : 9 + hlen])
    payload = data[9 + hlen :]

    def forge(h):
        new = json.dumps(h, separators=(",", ":")).encode()
        return data[:5] + struct.pack("<I", len(new)) + new + payload

    h = json.loads(json.dumps(header))
    h["arrays"]["next_obs_id"][2] = h["arrays"]["obs_id"][2]
    assert reason(forge(h)) == "header"
    h = json.loads(json.dumps(header))
    h["scalars"]["__class__"] = "os.system"
    assert reason(forge(h)) == "field"


def test_encode_refuses_bad_messages():
    with pytest.raises(TypeError):
        codec.encode(Control(command=3, reason="x"))  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        codec.encode(
            LearnerStats(
                updates=1,
                policy_version=1,
                transitions_accepted=2,
                transitions_rejected=0,
                messages_rejected=0,
                seq_gaps=0,
                replay_size=2,
                priority_sum=1.0,
                env_steps=3,
                transitions_published=2,
                actor_restarts=0,
                bytes_received=0,
                latency_ms_p50=None,
                latency_ms_p99=None,
                updates_per_s=float("nan"),
                env_steps_per_s=2.0,
                loss=None,
                return_mean=None,
                final=True,
                actor_versions=np.zeros((0, 2), np.int64),
            )
        )


def test_peek_batch_size():
    assert codec.peek_batch_size(codec.encode(batch(6))) == 6
    assert codec.peek_batch_size(b"garbage") == 1


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=2048))
def test_random_bytes_only_ever_raise_decode_error(data):
    for cls in (TransitionBatch, WeightsUpdate, ActorStats):
        with pytest.raises(codec.DecodeError):
            codec.decode(data, cls, max_bytes=MAX)


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 10_000), st.integers(0, 255))
def test_flipped_byte_never_escapes_as_another_error(pos, value):
    data = bytearray(codec.encode(batch()))
    data[pos % len(data)] = value
    try:
        codec.decode(bytes(data), TransitionBatch, max_bytes=MAX, dims=DIMS)
    except codec.DecodeError:
        pass
