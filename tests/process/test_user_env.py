"""A user's own env trains through the real processes without touching the registry:
``lookout train --task user_corridor:make_env`` (router, learner and an actor on 127.0.0.1), the
env defined only here, in a module written into tmp_path and put on the children's PYTHONPATH."""

from __future__ import annotations

import json
import os
import textwrap

import pytest

from helpers import ANY_ENDPOINT, lookout_cmd

pytestmark = pytest.mark.timeout(240)

USER_ENV = textwrap.dedent('''
    """A 1-D corridor seen as an image: the agent is a bright pixel in a (1, 6, 10) frame; moving
    right pays 1, the episode ends at the right wall or after 20 steps."""

    import gymnasium as gym
    import numpy as np


    class Corridor(gym.Env):
        def __init__(self, length: int, max_steps: int):
            self.length, self.max_steps = length, max_steps
            self.observation_space = gym.spaces.Box(0, 255, (1, 6, length), np.uint8)
            self.action_space = gym.spaces.Discrete(2)  # 0 = left, 1 = right
            self.pos = self.t = 0

        def _obs(self):
            img = np.zeros((1, 6, self.length), np.uint8)
            img[0, :, self.pos] = 255
            return img

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            self.pos, self.t = int(self.np_random.integers(0, self.length // 2)), 0
            return self._obs(), {}

        def step(self, action):
            self.pos = min(max(self.pos + (1 if int(action) == 1 else -1), 0), self.length - 1)
            self.t += 1
            terminated = self.pos == self.length - 1
            return self._obs(), float(action == 1), terminated, self.t >= self.max_steps, {}


    def make_env(cfg):
        """The one factory signature: the whole config in, an env out."""
        return Corridor(length=10, max_steps=cfg.env.episode_steps or 20)
''')


def test_user_env_trains_through_the_real_processes(tmp_path, procs):
    (tmp_path / "user_corridor.py").write_text(USER_ENV)
    run_dir = tmp_path / "run"
    pythonpath = os.pathsep.join(p for p in (str(tmp_path), os.environ.get("PYTHONPATH", "")) if p)
    train = procs.start(
        "train",
        lookout_cmd(
            "train",
            "--task",
            "user_corridor:make_env",
            "--run-dir",
            str(run_dir),
            "--router",
            ANY_ENDPOINT,
            "--run-name",
            "user-env",
            "--env-steps",
            "1500",
            "--seed",
            "0",
            "--actors",
            "1",
            "--set",
            "actor.envs_per_actor=2",
            "--set",
            "actor.publish_batch=16",
            "--set",
            "actor.frame_interval_s=0",
            "--set",
            "learner.learning_starts=64",
            "--set",
            "learner.batch_size=32",
            "--set",
            "learner.min_updates=20",  # the run ends on the learner's progress, not on the actor's speed
            "--set",
            "run.rerun=false",
            "--set",
            "learner.checkpoint_interval_s=1000",
        ),
        env={"PYTHONPATH": pythonpath},
    )
    rc = train.wait(timeout=200)  # a condition (the run's own end: env steps and min_updates), bounded
    log = procs.log("train")
    assert rc == 0, f"lookout train ended with {rc}:\n{log[-4000:]}"
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["updates"] >= 20, summary
    assert summary["transitions_published"] > 0
    assert summary["transitions_accepted"] == summary["transitions_published"], summary
    assert summary["env_steps"] >= 1500
    saved = (run_dir / "config.yaml").read_text()
    assert "task: user_corridor:make_env" in saved and "algorithm: double_dqn" in saved


def test_bad_user_env_fails_before_the_actors_start(tmp_path, procs):
    (tmp_path / "user_bad.py").write_text(
        textwrap.dedent("""
        import gymnasium as gym
        import numpy as np


        def make_env(cfg):
            env = gym.make("CartPole-v1")  # a float vector observation: not an image
            return env
    """)
    )
    pythonpath = os.pathsep.join(p for p in (str(tmp_path), os.environ.get("PYTHONPATH", "")) if p)
    train = procs.start(
        "train",
        lookout_cmd(
            "train",
            "--task",
            "user_bad:make_env",
            "--run-dir",
            str(tmp_path / "run"),
            "--router",
            ANY_ENDPOINT,
            "--env-steps",
            "100",
            "--actors",
            "1",
            "--set",
            "run.rerun=false",
        ),
        env={"PYTHONPATH": pythonpath},
    )
    rc = train.wait(timeout=120)
    assert rc not in (0, None), procs.log("train")[-3000:]
    prep = tmp_path / "run" / "logs" / "prepare.log"
    text = procs.log("train") + (prep.read_text() if prep.exists() else "")
    assert "observation_space must be a Box of dtype uint8 and shape (C, H, W)" in text, text[-3000:]
