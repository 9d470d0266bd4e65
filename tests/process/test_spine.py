"""The training spine as real processes on 127.0.0.1: `lookout train` (router, learner, actors),
a stray publisher, kill -9 of an actor, and a learner restarted with --resume."""

from __future__ import annotations

import collections
import json
import os
import signal
import struct

import numpy as np
import pytest

from lookout import codec, keys
from lookout.config import load
from lookout.envs.registry import env_spec
from lookout.messages import ActorStats, LearnerStats, TransitionBatch, WeightsUpdate
from lookout.procs import start_router
from lookout.transport import Inbox, Latest, ZenohBus

from helpers import ANY_ENDPOINT, Group, lookout_cmd, train_endpoint, wait_until

pytestmark = [pytest.mark.timeout(240), pytest.mark.slow]  # a 24 000-step run and four more

RUN = "spine"
MAX = 1 << 26
SEEK_OBS = env_spec(load(None, ["env.task=seek"], environ={}))[0]  # what the learner pins: (C, H, W)
MIN_UPDATES = 1500  # of the shared run: 75 weight broadcasts; the actors' throttle makes them >= 15 s


class Watch:
    """A Zenoh client that records every actor's and the learner's stats."""

    def __init__(self, ep: str, run: str = RUN):
        self.bus = ZenohBus(ep, 20)
        self.actor = Inbox()
        self.learner = Inbox()
        self.bus.subscribe(keys.actor_stats(run), self.actor)
        self.bus.subscribe(keys.learner_stats(run), self.learner)
        self.actor_stats: list[ActorStats] = []
        self.learner_stats: list[LearnerStats] = []

    def poll(self) -> None:
        self.actor_stats += [codec.decode(d, ActorStats, max_bytes=MAX) for _, d in self.actor.drain()]
        self.learner_stats += [codec.decode(d, LearnerStats, max_bytes=MAX) for _, d in self.learner.drain()]

    def last_learner(self) -> LearnerStats | None:
        self.poll()
        return self.learner_stats[-1] if self.learner_stats else None

    def close(self) -> None:
        self.bus.close()


def train_cmd(run_dir, env_steps, *extra):
    """``lookout train`` whose router listens on port 0 (its endpoint: helpers.train_endpoint)."""
    return lookout_cmd(
        "train",
        "--run-dir",
        str(run_dir),
        "--router",
        ANY_ENDPOINT,
        "--run-name",
        RUN,
        "--env-steps",
        str(env_steps),
        "--seed",
        "0",
        "--task",
        "seek",
        *extra,
    )  # the fast spine task


def hostile_messages() -> list[bytes]:
    """Random bytes, a wrong schema version, wrong shapes, NaN rewards, an out-of-range action,
    references to frames never sent."""
    rng = np.random.default_rng(1)
    b = 8
    c, h, w = SEEK_OBS

    def batch(**over):
        f = dict(
            actor_id=99,
            incarnation=1,
            seq=0,
            policy_version=0,
            sent_at=0.0,
            frames=np.zeros((b + 1, c, h, w), np.uint8),
            frame_ids=np.arange(b + 1),
            obs_id=np.arange(b),
            action=np.zeros(b, np.int64),
            next_obs_id=np.arange(1, b + 1),
            reward=np.zeros(b, np.float32),
            done=np.zeros(b, bool),
            terminated=np.zeros(b, bool),
            discount=np.ones(b, np.float32),
            priority=np.ones(b, np.float32),
        )
        f.update(over)
        return codec.encode(TransitionBatch(**f))

    good = batch()
    out = [rng.bytes(int(n)) for n in rng.integers(1, 5000, 5)]
    out += [codec.MAGIC + struct.pack("<H", 42) + good[5:] for _ in range(5)]
    out += [batch(seq=i, frames=np.zeros((b + 1, c, h - 4, w - 8), np.uint8)) for i in range(5)]
    out += [batch(seq=i, reward=np.full(b, np.nan, np.float32)) for i in range(5)]
    out += [batch(seq=i, action=np.full(b, 17, np.int64)) for i in range(5)]
    # well-formed, but naming frames the learner never received
    out += [
        batch(seq=i, incarnation=2, frames=np.zeros((0, c, h, w), np.uint8), frame_ids=np.zeros(0, np.int64))
        for i in range(5)
    ]
    return out


# --- one training run shared by conservation, weights, hostile input and learning ---


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("trained")
    procs = Group(tmp / "logs")
    run_dir = tmp / "run"
    watch = None
    try:
        # 2 actors, throttled so the learner gets CPU on a 2-core machine; the run ends at 24 000
        # env steps once the learner made MIN_UPDATES updates, however fast each side runs (the
        # weights, hostile-input and learning checks below need updates, not wall time)
        train = procs.start(
            "train",
            train_cmd(
                run_dir,
                24_000,
                "--actors",
                "2",
                "--set",
                "actor.max_steps_per_s=400",
                "--set",
                f"learner.min_updates={MIN_UPDATES}",
            ),
        )
        watch = Watch(train_endpoint(run_dir, train, 30))
        wait_until(lambda: (s := watch.last_learner()) is not None and s.updates > 0, 90, "the first update")
        stray = watch.bus.publisher(keys.transitions(RUN, 99))
        hostile = hostile_messages()
        for data in hostile:
            stray.put(data)
        updates_after_hostile = watch.last_learner().updates
        rc = train.wait(timeout=200)
        watch.poll()
        summary = json.loads((run_dir / "summary.json").read_text())
        yield {
            "rc": rc,
            "summary": summary,
            "watch": watch,
            "run_dir": run_dir,
            "hostile": len(hostile),
            "updates_after_hostile": updates_after_hostile,
            "log": procs.log("train"),
        }
    finally:
        if watch is not None:
            watch.close()
        procs.close()


def test_run_ends_cleanly_with_summary(trained):
    s = trained["summary"]
    assert trained["rc"] == 0, trained["log"][-3000:]
    for key in (
        "env_steps",
        "transitions_published",
        "transitions_accepted",
        "transitions_rejected",
        "updates",
        "policy_version",
        "actor_restarts",
        "wall_seconds",
        "final_return_mean",
    ):
        assert key in s, key
    assert s["env_steps"] >= 24_000 and s["updates"] >= MIN_UPDATES and s["actor_restarts"] == 0
    run_dir = trained["run_dir"]
    assert (run_dir / "config.yaml").exists() and (run_dir / "recording.rrd").stat().st_size > 0
    assert (run_dir / "checkpoints" / "LATEST").exists()
    rows = [json.loads(x) for x in (run_dir / "metrics.jsonl").read_text().splitlines()]
    assert len(rows) >= 5


def test_conservation_no_loss_no_gaps(trained):
    s = trained["summary"]
    assert s["transitions_published"] > 10_000
    assert s["transitions_accepted"] == s["transitions_published"]
    assert s["seq_gaps"] == 0
    for actor_id in ("0", "1"):
        a = s["actors"][actor_id]
        assert a["incarnations"] == 1 and a["published"] == a["accepted"] > 0


def test_weights_arrive_at_every_actor(trained):
    versions = collections.defaultdict(list)
    for st in trained["watch"].actor_stats:
        versions[st.actor_id].append(st.policy_version)
    assert set(versions) == {0, 1}
    for actor_id, vs in versions.items():
        assert max(vs) > min(vs) and max(vs) > 0, (actor_id, vs)
        assert vs == sorted(vs), "policy versions only move forward"
    assert all(st.weights_rejected == 0 for st in trained["watch"].actor_stats)


def test_hostile_input_is_rejected_and_counted(trained):
    s = trained["summary"]
    assert s["messages_rejected"] == trained["hostile"]
    assert s["transitions_rejected"] >= trained["hostile"]
    assert {"magic", "schema", "shape", "nonfinite", "range", "frame"} <= set(s["rejected_by_reason"])
    # nothing of it entered replay: what was accepted is exactly what the two actors published
    assert s["transitions_accepted"] == s["transitions_published"]
    assert "99" not in s["actors"]
    # and the learner kept training after it (the run ends at MIN_UPDATES at the earliest; the
    # actors' throttle holds the learner to <= 100 updates/s, so it cannot get there before this)
    assert trained["updates_after_hostile"] < MIN_UPDATES <= s["updates"]


def test_it_learns(trained):
    """The trained greedy policy beats a uniformly random one by at least 4 reward (of a max of
    24) over 30 held-out episodes. Measured, not timed."""
    from lookout.experiments.eval_policy import evaluate

    r = evaluate(trained["run_dir"], episodes=30)
    assert r["greedy_return_mean"] >= r["random_return_mean"] + 4.0, r


# --- crash: kill -9 of one actor mid-run ---


def test_actor_crash_is_restarted_with_current_weights(procs, tmp_path):
    train = procs.start(
        "train",
        train_cmd(
            tmp_path / "run",
            0,
            "--actors",
            "2",
            "--set",
            "actor.max_steps_per_s=300",
            "--set",
            "learner.checkpoint_interval_s=1000",
        ),
    )
    watch = Watch(train_endpoint(tmp_path / "run", train, 30))
    try:

        def actor0():
            watch.poll()
            return [st for st in watch.actor_stats if st.actor_id == 0]

        first = wait_until(lambda: [st for st in actor0() if st.policy_version > 0], 90, "actor 0 with weights")[-1]
        os.kill(first.pid, signal.SIGKILL)
        at_kill = watch.last_learner()
        assert at_kill is not None
        reborn = wait_until(
            lambda: [st for st in actor0() if st.incarnation != first.incarnation and st.policy_version >= 0],
            60,
            "a restarted actor 0 with weights",
        )
        # current weights: at least the version the learner had published when the actor died
        assert reborn[0].policy_version >= at_kill.policy_version
        assert reborn[0].pid != first.pid
        # the learner kept training through it and counts the restart
        wait_until(
            lambda: (s := watch.last_learner()) and s.updates > at_kill.updates and s.actor_restarts == 1,
            60,
            "learner progress after the crash",
        )
        assert train.poll() is None
        train.signal_group(signal.SIGINT)  # Ctrl-C
        assert train.wait(timeout=90) == 0
        s = json.loads((tmp_path / "run" / "summary.json").read_text())
        assert s["actor_restarts"] == 1 and s["actors"]["0"]["incarnations"] == 2
        assert s["seq_gaps"] == 0
    finally:
        watch.close()


def test_learner_crash_is_restarted_from_its_checkpoint_and_actors_carry_on(procs, tmp_path):
    import psutil

    train = procs.start(
        "train",
        train_cmd(
            tmp_path / "run",
            0,
            "--actors",
            "2",
            "--set",
            "actor.max_steps_per_s=300",
            "--set",
            "learner.checkpoint_interval_s=2",
        ),
    )
    watch = Watch(train_endpoint(tmp_path / "run", train, 30))
    try:
        wait_until(
            lambda: (
                (s := watch.last_learner()) is not None
                and s.updates > 20
                and (tmp_path / "run" / "checkpoints" / "LATEST").exists()
            ),
            90,
            "training and a checkpoint",
        )
        before = watch.last_learner()
        actors_before = {st.actor_id: st.incarnation for st in watch.actor_stats}
        learner = [p for p in psutil.Process(train.pid).children() if p.cmdline()[3:4] == ["learner"]]
        assert len(learner) == 1
        learner[0].kill()
        # a new learner resumes from the checkpoint and trains on; the actors were never restarted
        wait_until(
            lambda: (s := watch.last_learner()) is not None and s.updates > before.updates + 10,
            90,
            "the restarted learner to train",
        )
        assert "learner exited with -9; restarting" in procs.log("train")
        watch.poll()
        assert {st.actor_id: st.incarnation for st in watch.actor_stats[-4:]}.items() <= actors_before.items()
        assert watch.last_learner().actor_restarts == 0
        train.signal_group(signal.SIGINT)
        assert train.wait(timeout=90) == 0
        log = (tmp_path / "run" / "logs" / "learner.log").read_text()
        assert "resumed from ckpt-" in log
    finally:
        watch.close()


# --- resume ---


def test_learner_resume_restores_replay_counters_priorities_version(procs, tmp_path):
    run_dir = tmp_path / "run"
    first = procs.start("first", train_cmd(run_dir, 3000, "--actors", "1", "--set", "learner.min_updates=50"))
    assert first.wait(timeout=150) == 0, procs.log("first")[-3000:]
    s = json.loads((run_dir / "summary.json").read_text())
    assert s["replay_size"] > 0 and s["updates"] >= 50

    _, ep2 = start_router(procs, timeout_s=20)
    watch = Watch(ep2)
    try:
        # learning_starts out of reach: this learner only restores and reports, it does not train on
        learner = procs.start(
            "learner",
            lookout_cmd(
                "learner",
                "--config",
                str(run_dir / "config.yaml"),
                "--router",
                ep2,
                "--resume",
                "--set",
                "learner.learning_starts=100000000",
            ),
        )
        st = wait_until(watch.last_learner, 60, "stats from the resumed learner")
        assert st.replay_size == s["replay_size"]
        assert st.updates == s["updates"] and st.policy_version == s["policy_version"]
        assert st.transitions_accepted == s["transitions_accepted"]
        assert st.priority_sum == pytest.approx(s["replay_priority_sum"], rel=1e-5)
        # a new actor asking for weights gets the restored version
        got = Latest()
        watch.bus.request(keys.weights_latest(RUN), got)
        item = wait_until(got.take, 30, "a weights reply")
        assert codec.decode(item[1], WeightsUpdate, max_bytes=MAX).version == s["policy_version"]
        learner.send_signal(signal.SIGINT)
        assert learner.wait(timeout=30) == 0
    finally:
        watch.close()


# --- a pluggable loss through the same processes ---


@pytest.mark.parametrize("algorithm", ["trimmed"])
def test_other_loss_trains_without_nans_and_publishes_weights(procs, tmp_path, algorithm):
    run_dir = tmp_path / "run"
    # ends at 4000 env steps once it made 100 updates (5 weight broadcasts), however fast each side is
    train = procs.start(
        "train", train_cmd(run_dir, 4000, "--actors", "1", "--algorithm", algorithm, "--set", "learner.min_updates=100")
    )
    watch = Watch(train_endpoint(run_dir, train, 30))
    try:
        assert train.wait(timeout=150) == 0, procs.log("train")[-3000:]
        watch.poll()
    finally:
        watch.close()
    s = json.loads((run_dir / "summary.json").read_text())
    assert s["updates"] >= 100 and s["policy_version"] == s["updates"]
    rows = [json.loads(x) for x in (run_dir / "metrics.jsonl").read_text().splitlines()]
    # metrics.jsonl writes a non-finite loss as null: every interval with updates must have a real one
    trained = [r for r in rows if r["charts/updates_per_s"] > 0]
    assert trained and all(r["losses/loss"] is not None for r in trained)
    assert max(st.policy_version for st in watch.actor_stats) > 0
