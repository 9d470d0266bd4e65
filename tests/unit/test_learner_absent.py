"""actor.learner_absent_s: an actor that hears nothing from the learner (no stats, no weights) for
that long stops stepping, still sending its stats, and steps again once the learner is back."""

from __future__ import annotations

import time

from lookout import codec, keys
from lookout.actors.loop import Actor
from lookout.config import load
from lookout.messages import ActorStats
from lookout.transport import Inbox, LocalBus

ABSENT_S = 0.2


def _actor(tmp_path, absent_s: float = ABSENT_S) -> tuple[Actor, LocalBus, Inbox]:
    cfg = load(
        None,
        [
            "env.task=seek",
            f"run.run_dir={tmp_path / 'run'}",
            "run.rerun=false",
            f"actor.learner_absent_s={absent_s}",
            "learner.rate_limit=none",  # no learner grants credit here; absence is what is tested
        ],
        environ={},
    )
    bus = LocalBus()
    stats = Inbox()
    bus.subscribe(keys.actor_stats(cfg.run.name, 0), stats)
    return Actor(cfg, 0, bus), bus, stats


def _learner_says_hello(actor: Actor, bus: LocalBus) -> None:
    bus.publisher(keys.learner_stats(actor.cfg.run.name)).put(b"stats")


def test_actor_stops_stepping_without_its_learner_and_resumes(tmp_path):
    actor, bus, stats = _actor(tmp_path)
    try:
        for _ in range(3):  # the learner is there: every step steps every env
            _learner_says_hello(actor, bus)
            before = actor.env_steps
            actor.step()
            assert actor.env_steps == before + len(actor.envs)
        time.sleep(ABSENT_S * 2)  # nothing from the learner for longer than actor.learner_absent_s
        before = actor.env_steps
        actor.step()
        actor.step()
        assert actor.env_steps == before and actor.learner_gone
        assert actor.learner_wait_s > 0
        # it still reports while it waits (the stats interval is due at the first serve)
        assert any(codec.decode(d, ActorStats, max_bytes=1 << 20).actor_id == 0 for _, d in stats.drain())
        _learner_says_hello(actor, bus)  # back
        actor.step()
        assert actor.env_steps == before + len(actor.envs) and not actor.learner_gone
    finally:
        for env in actor.envs:
            env.close()


def test_zero_never_stops(tmp_path):
    actor, _, _ = _actor(tmp_path, absent_s=0)
    try:
        time.sleep(ABSENT_S * 2)
        before = actor.env_steps
        actor.step()
        assert actor.env_steps == before + len(actor.envs)
    finally:
        for env in actor.envs:
            env.close()


def test_a_stop_after_a_clean_stop_is_ignored():
    """StopFlag.stopped_cleanly: a SIGTERM that arrives while the process closes its sessions and
    exits cannot turn the clean exit into death by signal (Compose's --exit-code-from saw 143)."""
    import os
    import signal

    from lookout.lifecycle import StopFlag

    before = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)
    try:
        stop = StopFlag()
        stop.stopped_cleanly()
        assert signal.getsignal(signal.SIGTERM) is signal.SIG_IGN
        os.kill(os.getpid(), signal.SIGTERM)  # ignored: the test process lives on
    finally:
        signal.signal(signal.SIGTERM, before[0])
        signal.signal(signal.SIGINT, before[1])
