"""Tabular Q through the real processes: `lookout train --task vision_line --algorithm tabular_q`
(router, learner, 2 actors on 127.0.0.1) publishes the Q-table as weights and the actors apply them."""

from __future__ import annotations

import collections
import json

import numpy as np
import pytest
import torch

from lookout import checkpoint, codec, keys
from lookout.envs.vision_nav import Recognizer
from lookout.experiments.eval_vision_nav import train_settings
from lookout.messages import ActorStats, WeightsUpdate
from lookout.transport import Inbox, ZenohBus

from helpers import Group, lookout_cmd, train_endpoint

pytestmark = pytest.mark.timeout(150)

RUN = "vision-tabular"
MAX = 1 << 26
MIN_UPDATES = 100


def tiny_recognizer(path) -> None:
    """A fixed random 10-5 MLP on candidates (1, 5): any recognizer will do for the plumbing."""
    rng = np.random.default_rng(0)
    w = [
        rng.normal(0, 1, (20, 10)),
        np.zeros(10),
        rng.normal(0, 1, (10, 5)),
        np.zeros(5),
        rng.normal(0, 1, (5, 1)),
        np.zeros(1),
    ]
    Recognizer(
        (1, 5),
        np.zeros(20, np.float32),
        np.full(20, 0.05, np.float32),
        [a.astype(np.float32) for a in w],
        "vision_line",
    ).save(path)


def test_tabular_q_weights_reach_the_actors(tmp_path):
    torch.set_num_threads(1)
    rec = tmp_path / "rec.npz"
    tiny_recognizer(rec)
    procs = Group(tmp_path / "logs")
    run_dir = tmp_path / "run"
    bus = None
    try:
        sets = [
            x for s in train_settings("vision_line", str(rec), str(tmp_path / "episodes.jsonl")) for x in ("--set", s)
        ]
        sets += [
            "--set",
            "actor.num_actors=2",
            "--set",
            "run.stats_interval_s=0.5",
            "--set",
            "learner.checkpoint_interval_s=1",
            "--set",
            "learner.keep_checkpoints=1000",
        ]
        # not on speed: the throttle makes the run >= 4 s (checkpoints at 1, 2, 3 s and the final
        # one) and holds the learner to <= 75 updates/s (32-transition batches at 8 samples per
        # insert), so the first checkpoint has fewer than MIN_UPDATES, which the run waits for
        sets += ["--set", "actor.max_steps_per_s=150", "--set", f"learner.min_updates={MIN_UPDATES}"]
        train = procs.start(
            "train",
            lookout_cmd(
                "train",
                "--run-dir",
                str(run_dir),
                "--router",
                "tcp/127.0.0.1:0",
                "--run-name",
                RUN,
                "--env-steps",
                "1200",
                "--seed",
                "0",
                "--actors",
                "2",
                *sets,
            ),
        )
        bus = ZenohBus(train_endpoint(run_dir, train, 30), 20)
        weights_in, stats_in = Inbox(), Inbox()
        bus.subscribe(keys.weights(RUN), weights_in)
        bus.subscribe(keys.actor_stats(RUN), stats_in)
        rc = train.wait(timeout=110)
        assert rc == 0, procs.log("train")[-3000:]
        updates = [codec.decode(d, WeightsUpdate, max_bytes=MAX) for _, d in weights_in.drain()]
        stats = [codec.decode(d, ActorStats, max_bytes=MAX) for _, d in stats_in.drain()]
    finally:
        if bus is not None:
            bus.close()
        procs.close()

    # the learner published Q-tables: one (7 states x 5 actions) tensor, and it moved
    assert len(updates) > 5  # published every update (learner.publish_interval=1), >= MIN_UPDATES of them
    assert all(
        set(u.tensors) == {"q"} and u.tensors["q"].shape == (7, 5) and u.algorithm == "tabular_q" for u in updates
    )
    assert np.abs(updates[-1].tensors["q"]).sum() > 0
    # every actor applied them (strict load_state_dict into its TabularQ; no rejection)
    versions = collections.defaultdict(list)
    for st in stats:
        versions[st.actor_id].append(st.policy_version)
    assert set(versions) == {0, 1}, versions
    for vs in versions.values():
        assert max(vs) > 0 and vs == sorted(vs)
    assert all(st.weights_rejected == 0 for st in stats)
    # the final checkpoint's table is the last table published
    summary = json.loads((run_dir / "summary.json").read_text())
    q = checkpoint.load_state(checkpoint.latest(run_dir))["policy"]["q"].numpy()
    last = max(updates, key=lambda u: u.version)
    if last.version == summary["policy_version"]:
        np.testing.assert_allclose(q, last.tensors["q"])
    assert (tmp_path / "episodes.jsonl").exists()
    # every checkpoint was kept (the candidates `lookout eval vision-nav` validates), oldest first
    kept = checkpoint.complete(run_dir)
    assert len(kept) >= 2 and kept[-1] == checkpoint.latest(run_dir)
    counts = [checkpoint.load_state(c)["counters"]["updates"] for c in kept]
    assert counts == sorted(counts) and counts[0] < MIN_UPDATES <= counts[-1]
