"""lookout bench ingest, the pure parts: a recording replayed as a new incarnation (seq and frame ids
re-stamped) stays valid for the learner's replay over several passes, and the ceiling is chosen
from the rows the way the bench says."""

import numpy as np
import pytest

from lookout import codec, config
from lookout.actors.nstep import Transition
from lookout.actors.publisher import BatchPublisher
from lookout.codec import DecodeError
from lookout.experiments import bench_ingest as bi
from lookout.learner.replay import Replay
from lookout.messages import TransitionBatch

SHAPE = (1, 2, 3)


class _Wire:
    """A publisher that keeps what was put (always subscribed)."""

    def __init__(self):
        self.items: list[bytes] = []

    def put(self, data: bytes) -> None:
        self.items.append(data)

    def has_subscribers(self) -> bool:
        return True


def recorded(n_batches=6, envs=2, batch=4, n_step=2):
    """Wire bytes of a BatchPublisher fed like an actor's: per env a chain of frames, n-step
    transitions that share frames across batch boundaries."""
    wire = _Wire()
    out = BatchPublisher(wire, actor_id=0, incarnation=77, batch_size=batch, backlog_batches=100)
    next_id, cur = 0, []
    for _ in range(envs):
        cur.append(next_id)
        next_id += 1
    step = 0
    while len(wire.items) < n_batches:
        for j in range(envs):
            nid = next_id
            next_id += 1
            start = max(cur[j] - n_step + 1, 0) if step else cur[j]
            out.add(
                [
                    Transition(
                        observation=np.full(SHAPE, start % 251, np.uint8),
                        action=step % 3,
                        reward=1.0,
                        next_observation=np.full(SHAPE, nid % 251, np.uint8),
                        done=False,
                        terminated=False,
                        discount=0.9,
                        obs_id=start,
                        next_obs_id=nid,
                        priority=0.5,
                    )
                ]
            )
            cur[j] = nid
        step += 1
        while out.ready():
            out.publish(out.make_batch(0))
    return wire.items[:n_batches]


def learner_cfg(capacity=512):
    return config.load(None, [f"learner.replay_capacity={capacity}", "learner.batch_size=4"]).learner


def test_recording_round_trips_and_is_self_contained(tmp_path):
    blobs = recorded()
    path = tmp_path / "rec.bin"
    assert bi.write_recording(path, blobs) == len(blobs)
    assert bi.read_recording(path) == blobs
    batches = bi.decode_recording(blobs)
    # a later batch names a frame an earlier batch carried: what makes re-stamping necessary
    carried = set(batches[0].frame_ids.tolist())
    later_refs = set(batches[1].obs_id.tolist()) | set(batches[1].next_obs_id.tolist())
    assert later_refs & carried
    with pytest.raises(ValueError, match="before the recording began"):
        bi.decode_recording(blobs[1:])


def test_truncated_recording_is_an_error(tmp_path):
    path = tmp_path / "rec.bin"
    bi.write_recording(path, recorded(2))
    path.write_bytes(path.read_bytes()[:-5])
    with pytest.raises(ValueError, match="truncated"):
        bi.read_recording(path)


def test_restamped_passes_are_accepted_by_the_replay():
    batches = bi.decode_recording(recorded())
    replay = Replay(learner_cfg())
    stamper = bi.Stamper(batches, actor_id=9, incarnation=123)
    sent = [stamper.next(now=1000.0 + i) for i in range(3 * len(batches) + 2)]  # three passes and a bit
    for i, b in enumerate(sent):
        assert (b.actor_id, b.incarnation, b.seq, b.sent_at) == (9, 123, i, 1000.0 + i)
        # over the wire, as the learner decodes it
        b = codec.decode(codec.encode(b), TransitionBatch, max_bytes=1 << 20)
        replay.insert(b)  # raises DecodeError("frame") for a frame id it never got
    assert len(replay) == sum(len(b) for b in sent)
    # every pass's frame ids are fresh: none repeats within the incarnation
    ids = np.concatenate([b.frame_ids for b in sent])
    assert len(ids) == len(set(ids.tolist()))
    # the frames gathered back are the recorded ones
    td = replay.sample()
    assert td["observation"].shape[1:] == SHAPE


def test_without_the_shift_a_second_pass_repeats_frame_ids():
    """Why each pass is shifted: frame ids are per incarnation and sent once."""
    batches = bi.decode_recording(recorded())
    again = [
        bi.restamp(b, actor_id=1, incarnation=2, seq=i, frame_offset=0, sent_at=0.0) for i, b in enumerate(batches * 2)
    ]
    ids = np.concatenate([b.frame_ids for b in again]).tolist()
    assert len(ids) > len(set(ids))


def test_a_fresh_replay_rejects_a_mid_recording_batch():
    """The replay's frame check is what the recording must satisfy from its first batch on."""
    batches = bi.decode_recording(recorded())
    replay = Replay(learner_cfg())
    b = bi.restamp(batches[1], actor_id=1, incarnation=5, seq=0, frame_offset=0, sent_at=0.0)
    with pytest.raises(DecodeError) as e:
        replay.insert(b)
    assert e.value.reason == "frame"


def test_restamp_rejects_a_negative_offset():
    b = bi.decode_recording(recorded(1))[0]
    with pytest.raises(ValueError, match="frame_offset"):
        bi.restamp(b, actor_id=0, incarnation=0, seq=0, frame_offset=-1, sent_at=0.0)


def test_frame_span_is_one_past_the_largest_id():
    batches = bi.decode_recording(recorded())
    top = max(int(max(b.frame_ids.max(), b.obs_id.max(), b.next_obs_id.max())) for b in batches)
    assert bi.frame_span(batches) == top + 1


# --- pacing ---


def test_pacer_spaces_batches_and_forgives_a_stall():
    p = bi.Pacer(max_behind_s=0.25)
    assert p.wait_s(0.0) is None  # rate 0: nothing due
    p.set_rate(100.0, now=10.0)  # 100 transitions/s, batches of 10: one every 0.1 s
    assert p.wait_s(10.0) == 0.0
    p.sent(10)
    assert p.wait_s(10.0) == pytest.approx(0.1)
    p.sent(10)
    assert p.wait_s(10.05) == pytest.approx(0.15)
    # a stall of 1 s: the missed batches are not sent in a burst
    assert p.wait_s(11.2) == 0.0
    p.sent(10)
    assert p.wait_s(11.2) == pytest.approx(0.1)
    with pytest.raises(ValueError, match="rate"):
        p.set_rate(-1.0, now=0.0)


# --- judging and the ceiling ---


def row(rate, kept_up):
    return {"target_per_s": rate, "kept_up": kept_up}


def test_ceiling_is_the_highest_level_before_the_first_failure():
    assert bi.ceiling([row(2000, True), row(4000, True), row(8000, False)]) == 4000
    # order of the rows does not matter
    assert bi.ceiling([row(8000, False), row(2000, True), row(4000, True)]) == 4000
    # a level that passes after a failure does not count (it ran on the failure's backlog)
    assert bi.ceiling([row(2000, True), row(4000, False), row(8000, True)]) == 2000
    assert bi.ceiling([row(2000, False)]) is None
    assert bi.ceiling([row(2000, True), row(32000, True)]) == 32000
    assert bi.ceiling([]) is None


def test_bisection_probes_between_the_last_pass_and_the_first_failure():
    ladder = [row(2000, True), row(4000, True), row(8000, True), row(16000, False)]
    assert bi.next_probe(ladder) == 12000
    assert bi.next_probe(ladder + [row(12000, False)]) == 10000
    assert bi.next_probe(ladder + [row(12000, True)]) == 14000
    assert bi.ceiling(ladder + [row(12000, False), row(10000, True)]) == 10000
    assert bi.next_probe([row(2000, True), row(4000, True)]) is None  # nothing failed: a lower bound
    assert bi.next_probe([row(2000, False)]) is None  # nothing kept up: nothing to bisect


def test_judge_needs_the_rate_and_a_steady_latency():
    steady = [5.0, 6.0, 5.0, 7.0, 6.0, 5.0]
    assert bi.judge(1000, 960, steady)
    assert not bi.judge(1000, 940, steady)  # under 95 % of the target
    growing = [5.0, 6.0, 40.0, 80.0, 150.0, 300.0]
    assert bi.latency_growing(growing)
    assert not bi.judge(1000, 1000, growing)
    assert not bi.latency_growing([5.0, 6.0, 12.0, 14.0, 11.0, 13.0])  # jitter, not a queue
    assert not bi.latency_growing([None, 5.0])  # too few samples to say
    with pytest.raises(ValueError, match="target"):
        bi.judge(0, 0, steady)


# --- attributing py-spy samples ---

RAW = """\
thread (11): MainThread;<module> (cli.py:5);main (loop.py:520);Learner.run (loop.py:480);Learner.step (loop.py:400);Learner.receive (loop.py:210);Learner.backstop (loop.py:220);Learner.receive_transitions (loop.py:150);decode (codec.py:300) 30
thread (11): MainThread;Learner.run (loop.py:480);Learner.step (loop.py:400);Learner.receive (loop.py:210);Learner.backstop (loop.py:220);Learner.receive_transitions (loop.py:152);Replay.insert (learner/replay.py:100);Replay._extend (learner/replay.py:77);TensorDictPrioritizedReplayBuffer.extend (replay_buffers.py:10) 15
thread (11): MainThread;Learner.run (loop.py:480);Learner.step (loop.py:400);Learner.receive (loop.py:210);Learner.backstop (loop.py:220);Learner.receive_transitions (learner/loop.py:152);Replay.insert (learner/replay.py:100);Replay._write_frames (learner/replay.py:69) 5
thread (11): MainThread;Learner.run (loop.py:480);Learner.step (loop.py:402);Learner.learn (loop.py:240);DoubleDQN.update (dqn.py:50) 40
thread (11): MainThread;Learner.run (loop.py:480);Learner.step (loop.py:410);sleep (<built-in>) 5
thread (12): Dummy-1;ZenohBus.subscribe.<locals>.cb (lookout/transport.py:130);Inbox.__call__ (lookout/transport.py:240) 3
thread (13): Thread-1 (pyo3-closure);Thread._bootstrap (threading.py:1002);Thread.run (threading.py:982) 2
"""


def test_attribute_sorts_stacks_into_phases():
    out = bi.attribute(RAW)
    assert out["samples"] == 100
    fr = out["fractions"]
    assert fr["decode"] == pytest.approx(0.30)
    assert fr["replay insert: TorchRL extend"] == pytest.approx(0.15)
    assert fr["replay insert: frame ring"] == pytest.approx(0.05)
    assert fr["learn (sample + update + priorities)"] == pytest.approx(0.40)
    assert fr["zenoh receive (callback thread)"] == pytest.approx(0.05)
    assert fr["idle (sleep)"] == pytest.approx(0.05)
    assert sum(fr.values()) == pytest.approx(1.0)


def test_synthetic_actor_stats_encode_and_pass_the_learners_checks():
    from lookout.messages import ActorStats

    s = bi.actor_stats(
        actor_id=3,
        incarnation=11,
        pid=1,
        env_steps=640,
        transitions_published=640,
        batches_published=20,
        policy_version=-1,
        final=False,
        episode_returns=np.zeros(0, np.float32),
    )
    back = codec.decode(codec.encode(s), ActorStats, max_bytes=1 << 20)
    assert (back.transitions_published, back.batches_published, back.episodes, back.final) == (640, 20, 0, False)
