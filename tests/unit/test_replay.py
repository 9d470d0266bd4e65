"""The replay's frame ring: frames stored once, gathered back exactly, stale frames detected."""

import numpy as np
import pytest
import torch

from lookout import config
from lookout.codec import DecodeError
from lookout.learner.replay import FRAME_SLACK, Replay
from lookout.messages import TransitionBatch


def cfg(capacity=64, batch=8, factor=1.1):
    return config.load(
        None,
        [
            f"learner.replay_capacity={capacity}",
            f"learner.batch_size={batch}",
            f"learner.frame_capacity_factor={factor}",
        ],
    ).learner


def frame(i):
    return np.full((1, 2, 3), i % 251, np.uint8)


def batch(first_frame, obs_ids, next_ids, actor=0, inc=1, seq=0, new=None):
    if new is None:
        new = [i for i in sorted(set(obs_ids) | set(next_ids)) if i >= first_frame]
    b = len(obs_ids)
    return TransitionBatch(
        actor_id=actor,
        incarnation=inc,
        seq=seq,
        policy_version=0,
        sent_at=0.0,
        frames=np.stack([frame(i) for i in new]) if new else np.zeros((0, 1, 2, 3), np.uint8),
        frame_ids=np.array(new, np.int64),
        obs_id=np.array(obs_ids, np.int64),
        action=np.zeros(b, np.int64),
        next_obs_id=np.array(next_ids, np.int64),
        reward=np.arange(b, dtype=np.float32),
        done=np.zeros(b, bool),
        terminated=np.zeros(b, bool),
        discount=np.ones(b, np.float32),
        priority=np.ones(b, np.float32),
    )


def test_frames_are_stored_once_and_gathered_exactly():
    r = Replay(cfg())
    r.insert(batch(0, [0, 1, 2, 3], [1, 2, 3, 4]))  # frames 0..4
    r.insert(batch(5, [4, 5, 6, 7], [5, 6, 7, 8], seq=1))  # frame 4 comes from the first batch
    assert len(r) == 8 and r.frames_written == 9
    s = r.sample()
    reward = s["next", "reward"].long()  # reward i of batch k encodes which transition it is
    obs = s["observation"][:, 0, 0, 0].long()
    nxt = s["next", "observation"][:, 0, 0, 0].long()
    assert torch.equal(nxt, obs + 1) and bool(s["_valid"].all())
    assert set(obs.tolist()) <= set(range(8)) and torch.all(s["_weight"] > 0)
    assert reward.shape == obs.shape


def test_unknown_frame_is_rejected_and_nothing_is_inserted():
    r = Replay(cfg())
    r.insert(batch(0, [0, 1], [1, 2]))
    with pytest.raises(DecodeError) as e:
        r.insert(batch(10, [3, 4], [4, 5], seq=1))  # frame 3 was never sent
    assert e.value.reason == "frame" and len(r) == 2 and r.frames_written == 3
    with pytest.raises(DecodeError):  # another incarnation cannot use this one's frames
        r.insert(batch(3, [1, 2], [3, 4], inc=2))


def test_overwritten_frames_are_detected_and_weighted_zero():
    # a frame ring of FRAME_SLACK slots only; no prefetch: a draw in flight on the worker thread
    # would count its stale samples at a time of its own (the test raced it and failed on CI)
    r = Replay(cfg(capacity=4096, factor=0.0), prefetch=False)
    # one transition whose frames will be overwritten, then 8 new frames per transition
    r.insert(batch(0, [0], [1]))
    for k in range(2, FRAME_SLACK + 200, 8):
        r.insert(batch(k, [k], [k + 7], seq=k, new=list(range(k, k + 8))))
    assert len(r) < 4096  # the transitions are all still live: only the frame ring wrapped
    stale = 0
    for _ in range(50):
        s = r.sample()
        bad = ~s["_valid"]
        stale += int(bad.sum())
        assert torch.all(s["_weight"][bad] == 0)
        r.update_priority(s, torch.ones(len(s)))
    assert stale > 0 and r.stale_samples == stale


def test_save_and_load_keep_frames_ids_and_priorities(tmp_path):
    r = Replay(cfg())
    r.insert(batch(0, [0, 1, 2], [1, 2, 3]))
    r.save(tmp_path / "replay")
    r2 = Replay(cfg())
    r2.load(tmp_path / "replay")
    assert len(r2) == 3 and r2.frames_written == 4
    assert torch.equal(r2.frames[:4], r.frames[:4]) and torch.allclose(r2.priorities(), r.priorities())
    r2.insert(batch(4, [3], [4], seq=1))  # frame 3 is still known after the restore
    assert len(r2) == 4


def test_memory_per_transition_is_about_one_frame():
    c = cfg(capacity=4096)
    r = Replay(c)
    r.insert(batch(0, [0, 1], [1, 2]))
    obs_bytes = 6
    fields = r.storage_bytes() - r.frames.numel() - r.frame_written.numel() * 8
    frames_per_transition = r.frames.numel() / obs_bytes / 4096
    assert frames_per_transition <= 1.1 + FRAME_SLACK / 4096 and fields > 0


def test_prefetched_batches_see_priorities_one_update_old():
    from tensordict import TensorDict

    r = Replay(cfg(capacity=256, batch=8), prefetch=True)
    r.insert(batch(0, list(range(40)), list(range(1, 41))))
    r.sample()  # the next batch is being drawn now, under uniform priorities
    assert r._next is not None
    r._next.result(timeout=30)  # wait until it is drawn: the write-back below comes after, whatever the timing
    prio = torch.full((40,), 1e-6)
    prio[5] = 100.0
    r.update_priority(TensorDict({"index": torch.arange(40)}, batch_size=[40]), prio)
    before, after = r.sample()["index"], r.sample()["index"]
    r.close()
    assert not bool((before == 5).all())  # drawn before the write-back (uniform: (1/40)^8)
    assert bool((after == 5).all())  # drawn after it
    assert bool((r.sample()["index"] == 5).all())  # closed: draws on the caller's thread


def test_prefetch_under_concurrent_inserts_never_gathers_a_half_written_batch():
    """The learner's thread inserts and writes priorities while the worker draws; every gathered
    frame must be the one its transition names (frame i holds i % 251, s' = s + 1)."""
    import threading

    r = Replay(cfg(capacity=512, batch=16, factor=1.1), prefetch=True)
    r.insert(batch(0, list(range(32)), list(range(1, 33))))
    done = threading.Event()

    def inserter():
        k, seq = 33, 1
        while not done.is_set():
            r.insert(batch(k, list(range(k - 1, k + 15)), list(range(k, k + 16)), seq=seq))
            k, seq = k + 16, seq + 1

    t = threading.Thread(target=inserter)
    t.start()
    try:
        for _ in range(300):
            s = r.sample()
            ok = s["_valid"]
            obs = s["observation"][:, 0, 0, 0].long()
            nxt = s["next", "observation"][:, 0, 0, 0].long()
            assert torch.equal(nxt[ok], (obs[ok] + 1) % 251)
            r.update_priority(s, torch.rand(len(s)) + 0.1)
    finally:
        done.set()
        t.join(timeout=30)
        r.close()
    assert not t.is_alive() and len(r) == 512
