"""learner.rate_limit=hold as real processes: actors that wait for credit are not deadlocked by a
learner that dies; the next learner releases them."""

from __future__ import annotations

import signal

import pytest

from lookout import codec, keys
from lookout.messages import ActorStats
from lookout.transport import Inbox, ZenohBus

from helpers import lookout_cmd, wait_until

pytestmark = pytest.mark.timeout(180)

RUN = "held"
MAX = 1 << 26
# a ratio no learner can keep up with on this data: once learning starts, the actors run out of credit
HOLD = [
    "--set",
    "learner.rate_limit=hold",
    "--set",
    "learner.samples_per_insert=100000",
    "--set",
    "learner.learning_starts=256",
    "--set",
    "learner.rate_error_buffer=64",
    "--set",
    "run.stats_interval_s=0.2",
]


class ActorWatch:
    def __init__(self, ep: str):
        self.bus = ZenohBus(ep, 20)
        self.inbox = Inbox()
        self.bus.subscribe(keys.actor_stats(RUN), self.inbox)
        self.last: dict[int, ActorStats] = {}

    def poll(self) -> dict[int, ActorStats]:
        for _, d in self.inbox.drain():
            s = codec.decode(d, ActorStats, max_bytes=MAX)
            self.last[s.actor_id] = s
        return self.last


def _learner(procs, router, run_dir, name):
    cmd = lookout_cmd("learner", "--router", router, "--run-name", RUN, "--run-dir", str(run_dir), "--task", "seek")
    return procs.start(name, cmd + HOLD)


def test_actors_waiting_for_credit_survive_a_learner_kill(procs, router, tmp_path):
    watch = ActorWatch(router)
    try:
        learner = _learner(procs, router, tmp_path / "run1", "learner1")
        actors = [
            procs.start(
                f"actor{k}",
                lookout_cmd(
                    "actor", "--id", str(k), "--router", router, "--run-name", RUN, "--task", "seek", "--actors", "2"
                )
                + HOLD,
            )
            for k in range(2)
        ]

        def waiting() -> dict[int, ActorStats] | None:
            last = watch.poll()
            ok = len(last) == 2 and all(s.credit_wait_s > 1.0 and s.policy_version >= 0 for s in last.values())
            return dict(last) if ok else None

        # both actors used their credit and now wait (they keep reporting while they wait)
        before = wait_until(waiting, 90, lambda: f"both actors waiting for credit: {watch.poll()}")
        learner.send_signal(signal.SIGKILL)
        assert learner.wait(timeout=30) == -signal.SIGKILL

        # with no learner the actors stay alive, keep reporting, and take no env steps beyond their grant
        wait_until(
            lambda: all(watch.poll()[k].credit_wait_s > before[k].credit_wait_s + 1.0 for k in range(2)),
            60,
            "actors reporting while the learner is gone",
        )
        held = {k: s.env_steps for k, s in watch.poll().items()}
        assert all(a.poll() is None for a in actors), "an actor exited without its learner"

        # a new learner hears their stats and grants them room again: they step on
        _learner(procs, router, tmp_path / "run2", "learner2")
        wait_until(
            lambda: all(watch.poll()[k].env_steps > held[k] for k in range(2)),
            90,
            lambda: f"the actors released by the new learner: {watch.poll()} (held at {held})",
        )
        for a in actors:
            a.send_signal(signal.SIGINT)
        for a in actors:
            assert a.wait(timeout=30) == 0, procs.log(a.name)[-2000:]
    finally:
        watch.bus.close()
