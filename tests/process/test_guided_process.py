"""A short real-process guided run of the default task: `lookout train` with no task or algorithm
named runs victim search with guided Q, the actors following the planner (router, learner, one
actor as subprocesses on 127.0.0.1); a Zenoh client subscribes to the actors' transitions and
checks the published planner targets."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lookout import codec, keys
from lookout.config import load
from lookout.messages import TransitionBatch
from lookout.transport import Inbox, ZenohBus

from helpers import ANY_ENDPOINT, Group, lookout_cmd, train_endpoint, wait_until

pytestmark = pytest.mark.timeout(150)
RUN = "guided"


def test_guided_run_publishes_finite_relative_targets(tmp_path):
    procs = Group(tmp_path / "logs")
    run_dir = tmp_path / "run"
    bus = None
    try:
        # ends at 240 env steps once the learner made 5 updates (however fast the actor is next to it)
        train = procs.start(
            "train",
            lookout_cmd(
                "train",
                "--run-dir",
                str(run_dir),
                "--router",
                ANY_ENDPOINT,
                "--run-name",
                RUN,
                "--env-steps",
                "240",
                "--seed",
                "0",
                "--actors",
                "1",
                "--set",
                "learner.min_updates=5",
                "--set",
                "actor.envs_per_actor=1",
                "--set",
                "actor.publish_batch=16",
                "--set",
                "victim.gain_mode=ground_truth",
                "--set",
                "victim.scene_pool=4",
                "--set",
                "learner.learning_starts=32",
                "--set",
                "learner.batch_size=16",
                "--set",
                "learner.replay_capacity=1000",
                "--set",
                "run.rerun=false",
            ),
            env={"LOOKOUT_ENV__TASK": None, "LOOKOUT_LEARNER__ALGORITHM": None},
        )  # the real defaults
        bus = ZenohBus(train_endpoint(run_dir, train, 30), 20)
        # subscribe to transitions only once the learner has (it reports after subscribing): a
        # subscriber of ours alone would let the actor start publishing before the learner listens
        learner_in = Inbox()
        bus.subscribe(keys.learner_stats(RUN), learner_in)
        wait_until(lambda: learner_in.drain(), 60, "the learner's first stats")
        inbox = Inbox()
        bus.subscribe(keys.transitions(RUN), inbox)
        batches: list[TransitionBatch] = []

        def got_some():
            batches.extend(codec.decode(d, TransitionBatch, max_bytes=1 << 26) for _, d in inbox.drain())
            return sum(len(b) for b in batches) >= 64

        wait_until(got_some, 100, "64 published transitions")
        rc = train.wait(timeout=60)
        assert rc == 0, procs.log("train")[-3000:]
    finally:
        if bus is not None:
            bus.close()
        procs.close()
    guide = np.concatenate([b.guide for b in batches])
    has = np.concatenate([b.has_guide for b in batches])
    assert guide.shape[1] == 13 and has.all()
    assert np.isfinite(guide).all() and guide.min() >= 0.0 and guide.max() <= 1.0
    assert np.allclose(guide.max(axis=1), 1.0)  # q* is attained by the planner's own action
    frames = np.concatenate([b.frames for b in batches])
    assert frames.shape[1:] == (6, 6, 13)
    cfg = load(run_dir / "config.yaml", environ={})
    assert (cfg.env.task, cfg.learner.algorithm, cfg.actor.follow_expert_start) == ("victim_search", "guided_q", 1.0)
    assert cfg.actor.follow_expert_steps == int(0.8 * 240)  # decays over 80% of the one actor's run
    assert "nothing to prepare" in (run_dir / "logs" / "prepare.log").read_text()  # ground-truth gains
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["updates"] >= 5 and summary["transitions_rejected"] == 0, summary
