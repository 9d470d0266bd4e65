"""The single messages that crashed or ended a run (issue 21), sent to a live `lookout train` on
loopback: a deeply nested TransitionBatch header, ActorStats with policy_version 2^64 and with
env_steps 1e12, a nested Control, a nested LearnerStats (the supervisor's), and a forged
Control(stop). The run survives them, the actors stopped by the forged stop are restarted, the
run ends on its own terms with a summary, and the rejections are counted by reason."""

from __future__ import annotations

import json
import struct

import numpy as np
import pytest

from lookout import codec, keys
from lookout.messages import SCHEMA_VERSION, ActorStats, Control, LearnerStats
from lookout.transport import Latest, ZenohBus

from helpers import ANY_ENDPOINT, lookout_cmd, train_endpoint, wait_until

RUN = "hostile"


def _raw(header: bytes) -> bytes:
    return codec.MAGIC + struct.pack("<HI", SCHEMA_VERSION, len(header)) + header


def _nested(kind: str, depth: int = 1500) -> bytes:
    return _raw(b'{"kind":"' + kind.encode() + b'","scalars":{"x":' + b"[" * depth + b"]" * depth + b'},"arrays":{}}')


def _stats(**over) -> bytes:
    f = dict(
        actor_id=0,
        incarnation=12345,
        pid=1,
        env_steps=10,
        episodes=0,
        transitions_published=0,
        batches_published=0,
        transitions_dropped=0,
        policy_version=0,
        weights_rejected=0,
        steps_per_s=1.0,
        return_mean=None,
        final=False,
        episode_returns=np.zeros(0, np.float32),
    )
    f.update(over)
    return codec.encode(ActorStats(**f))


@pytest.mark.timeout(420)
def test_train_survives_the_messages_that_crashed_it(procs, tmp_path):
    run_dir = tmp_path / "run"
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
            "6000",
            "--task",
            "seek",
            "--actors",
            "2",
            "--set",
            "actor.max_steps_per_s=300",
            "--set",
            "learner.min_updates=200",
        ),
    )
    ep = train_endpoint(run_dir, train, 60)
    bus = ZenohBus(ep, timeout_s=20)
    stats = Latest()
    try:
        bus.subscribe(keys.learner_stats(RUN), stats)

        def learner() -> LearnerStats | None:
            item = stats.take()
            return codec.decode(item[1], LearnerStats, max_bytes=1 << 22) if item else None

        wait_until(lambda: (s := learner()) is not None and s.updates > 0, 150, "the first update")
        bus.publisher(keys.transitions(RUN, 0)).put(_nested("transition_batch"))
        pub_stats = bus.publisher(keys.actor_stats(RUN, 0))
        pub_stats.put(_raw(b'{"kind":"actor_stats","scalars":{"policy_version":18446744073709551616},"arrays":{}}'))
        pub_stats.put(_stats(env_steps=10**12))
        pub_stats.put(_stats(policy_version=2**62))
        bus.publisher(keys.control(RUN)).put(_nested("control"))
        bus.publisher(keys.learner_stats(RUN)).put(_nested("learner_stats"))
        bus.publisher(keys.control(RUN)).put(codec.encode(Control(command="stop", reason="forged")))
        rc = train.wait(timeout=360)
    finally:
        bus.close()
    log = procs.log("train")
    assert rc == 0, log[-3000:]
    assert "restarting" in log  # the actors the forged stop ended were started again
    s = json.loads((run_dir / "summary.json").read_text())
    assert s["stop_reason"].startswith("env_steps")  # the run ended on its own terms
    assert s["env_steps"] < 10**9 and s["actor_restarts"] >= 1
    assert s["rejected_by_reason"].get("header", 0) >= 1  # the nested batch
    assert {"range", "env_steps_jump", "version_jump"} <= set(s["stats_rejected_by_reason"])
    assert s["handler_errors"] == 0  # each was a rejection, not an exception caught by the backstop
    assert s["transitions_accepted"] <= s["transitions_published"]
