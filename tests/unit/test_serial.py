"""The actor and learner loops in one process over the in-process bus (serial mode), with the
real env, real TorchRL replay and real checkpoint files."""

import json

import pytest
import torch

from lookout import checkpoint, config
from lookout.experiments.serial import run_serial
from lookout.learner.loop import Learner
from lookout.transport import LocalBus


def small_cfg(tmp_path, **over):
    sets = {
        "env.task": "seek",
        "run.run_dir": str(tmp_path / "run"),
        "run.env_steps": 600,
        "actor.num_actors": 2,
        "actor.envs_per_actor": 2,
        "actor.publish_batch": 8,
        "learner.learning_starts": 32,
        "learner.batch_size": 16,
        "learner.publish_interval": 5,
        "learner.checkpoint_interval_s": 1000,
        "run.stats_interval_s": 0.05,
        "actor.frame_interval_s": 0.05,
        "learner.samples_per_insert": 2.0,
    }
    sets.update(over)
    return config.load(None, [f"{k}={v}" for k, v in sets.items()])


@pytest.mark.timeout(120)
def test_serial_run_conserves_trains_and_records(tmp_path):
    cfg = small_cfg(tmp_path)
    learner = run_serial(cfg)
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert s["env_steps"] >= 600
    assert s["transitions_published"] == s["transitions_accepted"] == len(learner.replay) > 0
    assert s["seq_gaps"] == 0 and s["transitions_rejected"] == 0
    assert s["updates"] > 0 and s["policy_version"] > 0
    # the sample-to-insert bound holds
    assert learner.c.samples <= cfg.learner.samples_per_insert * learner.c.transitions_accepted
    # metrics rows with the documented fields
    rows = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert rows and {"charts/env_steps", "losses/loss", "transport/transitions_accepted", "replay/size"} <= set(
        rows[-1]
    )
    # the rerun recording reads back with scalars and camera frames
    from rerun.chunk import RrdReader

    summary = str(RrdReader(str(tmp_path / "run" / "recording.rrd")).store().summary())
    assert "/charts/return_mean" in summary or "/replay/size" in summary
    assert "/camera/actor0" in summary


@pytest.mark.timeout(120)
def test_checkpoint_resume_restores_replay_counters_priorities(tmp_path):
    cfg = small_cfg(tmp_path)
    first = run_serial(cfg)
    prios = first.replay.priorities()
    assert prios.numel() == len(first.replay) and not torch.allclose(prios, prios[0].expand_as(prios))
    path = checkpoint.latest(cfg.run.run_dir)
    assert path is not None and (path / "replay").is_dir()

    resumed = Learner(cfg.replace(**{"run.resume": True}), LocalBus())
    assert resumed.resumed_from == path
    assert len(resumed.replay) == len(first.replay)
    assert resumed.c.updates == first.c.updates and resumed.c.policy_version == first.c.policy_version
    assert resumed.c.transitions_accepted == first.c.transitions_accepted
    assert torch.allclose(resumed.replay.priorities(), prios)
    for a, b in zip(resumed.algo.policy.state_dict().values(), first.algo.policy.state_dict().values()):
        assert torch.equal(a, b)
    # sequence tracking survives: a replayed old batch is stale, not a new insert
    assert {(r.actor_id, r.next_seq) for r in resumed.actors.values()} == {
        (r.actor_id, r.next_seq) for r in first.actors.values()
    }
    resumed.metrics.close()
    resumed.recording.close()


def test_checkpoint_is_atomic_when_a_write_fails(tmp_path):
    run = tmp_path / "run"
    checkpoint.save(run, "ckpt-1", {"x": torch.ones(1)}, lambda p: p.mkdir())

    def broken(_p):
        raise OSError("disk full")

    with pytest.raises(OSError):
        checkpoint.save(run, "ckpt-2", {"x": torch.zeros(1)}, broken)
    latest = checkpoint.latest(run)
    assert latest is not None and latest.name == "ckpt-1"
    assert torch.equal(checkpoint.load_state(latest)["x"], torch.ones(1))


@pytest.mark.timeout(60)
def test_actor_priorities_equal_the_n_step_td_error_of_its_network(tmp_path):
    """Initial priorities come from the acting forward passes; with fixed weights they must equal
    |R + gamma^k (1 - terminated) max Q(s') - Q(s, a)| recomputed from the published batch."""
    import numpy as np

    from lookout import codec, keys
    from lookout.actors.loop import Actor
    from lookout.messages import TransitionBatch

    # no learner on this bus grants credit: the actor runs free (rate_limit=none)
    cfg = small_cfg(tmp_path, **{"actor.num_actors": 1, "learner.rate_limit": "none"})
    bus, got = LocalBus(), []
    bus.subscribe(
        keys.transitions(cfg.run.name, 0), lambda k, d: got.append(codec.decode(d, TransitionBatch, max_bytes=1 << 24))
    )
    actor = Actor(cfg, 0, bus)
    for _ in range(60):  # 24-step episodes: includes truncations
        actor.step()
    actor.close()
    assert got and any(b.done.any() for b in got)
    frames = {}
    for b in got:
        frames.update(zip(b.frame_ids.tolist(), b.frames))
        obs = np.stack([frames[i] for i in b.obs_id.tolist()])
        next_obs = np.stack([frames[i] for i in b.next_obs_id.tolist()])
        with torch.no_grad():
            q = actor.policy(torch.from_numpy(obs)).numpy()
            q_next = actor.policy(torch.from_numpy(next_obs)).numpy().max(axis=1)
        target = b.reward + b.discount * (1 - b.terminated) * q_next
        np.testing.assert_allclose(b.priority, np.abs(target - q[np.arange(len(b)), b.action]), rtol=1e-4, atol=1e-5)
    # every frame went on the wire once: no more frames than observations the actor saw
    # (one per step, one per reset, one initial per env), not two per transition
    n_frames = sum(len(b.frame_ids) for b in got)
    assert len(frames) == n_frames
    assert sum(len(b) for b in got) <= n_frames <= actor.env_steps + actor.episodes + cfg.actor.envs_per_actor


@pytest.mark.timeout(180)
def test_serial_runs_with_one_config_give_one_policy(tmp_path, monkeypatch):
    """What lookout eval trains must not depend on the machine's speed or on what else drew from
    numpy's global RNG (TorchRL's prioritized sampler draws from it): the run ends at the same
    env step, after the same updates, with the same weights. The second run draws its batches
    slowly, as a loaded machine would: with the replay's prefetch thread that changed which
    inserts and priorities a draw saw."""
    import time

    import numpy as np

    from lookout.learner.replay import Replay

    draw = Replay._draw
    runs = []
    for k in range(2):
        cfg = small_cfg(tmp_path / str(k), **{"run.env_steps": 300, "run.stats_interval_s": 10.0})
        np.random.random(k + 1)  # someone else used the global RNG in between
        if k == 1:
            monkeypatch.setattr(Replay, "_draw", lambda self: (time.sleep(0.002), draw(self))[1])
        torch.manual_seed(0)
        learner = run_serial(cfg)
        weights = {n: p.detach().clone() for n, p in learner.algo.policy.state_dict().items()}
        runs.append((learner.env_steps(), learner.c.updates, weights))
    (steps0, updates0, w0), (steps1, updates1, w1) = runs
    assert steps0 == steps1 and updates0 == updates1 and updates0 > 0
    assert w0.keys() == w1.keys() and all(torch.equal(w0[n], w1[n]) for n in w0)
