"""learner.rate_limit=hold: the learner grants credit so inserts follow samples / samples_per_insert,
and actors step only while their next batch is granted."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lookout import codec, keys
from lookout.actors.loop import Actor
from lookout.config import ConfigError, load
from lookout.experiments.serial import run_serial
from lookout.learner.loop import ActorRecord, Learner
from lookout.messages import ActorStats, Credit
from lookout.transport import Inbox, LocalBus


def _cfg(tmp_path, *extra: str):
    return load(
        None,
        [
            "env.task=seek",
            f"run.run_dir={tmp_path / 'run'}",
            "run.rerun=false",
            "learner.rate_limit=hold",
            "learner.learning_starts=200",
            *extra,
        ],
        environ={},
    )


def test_rate_limit_is_checked(tmp_path):
    with pytest.raises(ConfigError, match="learner.rate_limit"):
        _cfg(tmp_path, "learner.rate_limit=sometimes")


def test_grants_follow_samples_over_ratio(tmp_path, monkeypatch):
    cfg = _cfg(tmp_path, "learner.samples_per_insert=4", "learner.rate_error_buffer=64", "actor.publish_batch=32")
    learner = Learner(cfg, LocalBus())
    a, b = ActorRecord(0, 11, next_seq=10), ActorRecord(1, 22, next_seq=3, batches=5)  # b: 2 batches in flight
    learner.actors = {(0, 11): a, (1, 22): b}
    monkeypatch.setattr(learner, "live", lambda: [a, b])
    # replay below learning_starts: room for what learning needs, plus the buffer
    assert learner.grants() == [(0, 11, 10 + (200 + 64) // 64), (1, 22, 5 + (200 + 64) // 64)]
    # past learning_starts: samples / ratio + buffer - accepted = 6400 / 4 + 64 - 1000 = 664 -> 10 batches each
    monkeypatch.setattr(type(learner.replay), "__len__", lambda self: 1000)
    learner.c.transitions_accepted, learner.c.samples = 1000, 6400
    assert learner.grants() == [(0, 11, 20), (1, 22, 15)]
    # ahead of the ratio: no room, each may send nothing beyond what it sent
    learner.c.samples = 3000
    assert learner.grants() == [(0, 11, 10), (1, 22, 5)]


def test_actor_steps_only_with_credit(tmp_path):
    cfg = _cfg(tmp_path, "actor.publish_batch=8")
    bus = LocalBus()
    stats = Inbox()
    bus.subscribe(keys.actor_stats(cfg.run.name), stats)
    actor = Actor(cfg, 0, bus)
    for _ in range(5):
        actor.step()
    assert actor.env_steps == 0 and actor.credit_wait_s > 0  # no learner, no credit: no env steps
    assert stats.drain()  # but it still reports
    credit = bus.publisher(keys.credit(cfg.run.name))
    grants = np.array([[0, actor.incarnation, 2], [1, 5, 100]], dtype=np.int64)
    credit.put(codec.encode(Credit(learner_incarnation=1, grants=grants)))
    for _ in range(100):
        actor.step()
    assert actor.out.seq == 2  # two batches granted, two sent, then it waits again
    steps = actor.env_steps
    actor.step()
    assert actor.env_steps == steps
    # a newer learner's credit without a row for this incarnation grants nothing more
    credit.put(codec.encode(Credit(learner_incarnation=2, grants=np.zeros((0, 3), np.int64))))
    actor.step()
    assert actor.env_steps == steps and actor.credit_seq == 2
    credit.put(b"not a credit message")
    actor.step()
    assert actor.credit_rejected == 1
    for env in actor.envs:
        env.close()


@pytest.mark.parametrize("ratio", [2.0])
def test_serial_run_holds_the_ratio(tmp_path, ratio):
    cfg = _cfg(
        tmp_path,
        f"learner.samples_per_insert={ratio}",
        "learner.max_updates=150",
        "learner.learning_starts=64",
        "learner.rate_error_buffer=64",
        "actor.num_actors=2",
    )
    run_serial(cfg, max_iterations=50_000)
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert s["updates"] == 150 and s["rate_limit"] == "hold"
    assert abs(s["samples_per_insert"] - ratio) <= 0.1 * ratio, s
    assert s["credit_wait_s"] > 0
    assert s["transitions_accepted"] == s["transitions_published"]


def test_actor_stats_carry_the_wait(tmp_path):
    s = ActorStats(
        actor_id=0,
        incarnation=1,
        pid=1,
        env_steps=0,
        episodes=0,
        transitions_published=0,
        batches_published=0,
        transitions_dropped=0,
        policy_version=-1,
        weights_rejected=0,
        steps_per_s=0.0,
        final=False,
        credit_wait_s=1.5,
        episode_returns=np.zeros(0, np.float32),
    )
    assert codec.decode(codec.encode(s), ActorStats, max_bytes=1 << 20).credit_wait_s == 1.5
    with pytest.raises(ValueError, match="credit_wait_s"):
        codec.encode(ActorStats(**{**s.__dict__, "credit_wait_s": -1.0}))
