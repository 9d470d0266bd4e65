"""envs.registry: one factory signature for every task, a user's ``module:callable``, ``gym:<id>``,
and the env contract's clear errors."""

from __future__ import annotations

import inspect
import textwrap

import gymnasium as gym
import numpy as np
import pytest

from lookout.config import Config
from lookout.envs.registry import TASKS, EnvContractError, env_spec, make_env

TOY = textwrap.dedent("""
    import gymnasium as gym
    import numpy as np


    class Toy(gym.Env):
        def __init__(self, shape=(2, 5, 7), dtype=np.uint8, obs_dtype=None, n=3, info=None):
            self.observation_space = gym.spaces.Box(0, 255, shape, dtype)
            self.action_space = gym.spaces.Discrete(n)
            self.obs_dtype, self.info = obs_dtype or dtype, {} if info is None else info

        def reset(self, *, seed=None, options=None):
            return np.zeros(self.observation_space.shape, self.obs_dtype), self.info

        def step(self, action):
            return np.zeros(self.observation_space.shape, self.obs_dtype), 1, False, True, self.info


    def make_env(cfg):
        return Toy(n=cfg.env.width // 16)

    def vector(cfg):
        return Toy(shape=(4,), dtype=np.float32)

    def channels_last(cfg):
        return Toy(shape=(5, 7, 3))

    def lies(cfg):
        return Toy(obs_dtype=np.float32)

    def bad_info(cfg):
        return Toy(info=[1])

    def not_an_env(cfg):
        return 42

    not_callable = 7
""")


def _cfg(task: str, **over) -> Config:
    return Config().replace(**{"env.task": task, **over})


@pytest.fixture
def toy(tmp_path, monkeypatch):
    (tmp_path / "toy_envs.py").write_text(TOY)
    monkeypatch.syspath_prepend(str(tmp_path))
    return "toy_envs"


def test_every_builtin_factory_takes_the_config_alone():
    for name, factory in TASKS.items():
        params = list(inspect.signature(factory).parameters)
        assert len(params) == 1, (name, params)


def test_module_callable_task(toy):
    cfg = _cfg(f"{toy}:make_env", **{"env.width": 64})
    assert env_spec(cfg) == ((2, 5, 7), 4)
    env = make_env(cfg)
    obs, info = env.reset(seed=0)
    assert obs.shape == (2, 5, 7) and obs.dtype == np.uint8 and info == {}
    obs, r, term, trunc, _ = env.step(1)
    assert isinstance(r, float) and trunc is True and term is False


@pytest.mark.parametrize(
    "name, message",
    [
        ("vector", "observation_space must be a Box of dtype uint8 and shape (C, H, W)"),
        ("channels_last", None),  # (5, 7, 3) is a valid (C, H, W) shape for the contract: the user's choice
        ("not_an_env", "must return a Gymnasium-style env"),
        ("not_callable", "has no callable 'not_callable'"),
        ("missing", "has no callable 'missing'"),
    ],
)
def test_bad_user_factories_are_clear_errors(toy, name, message):
    if message is None:
        assert env_spec(_cfg(f"{toy}:{name}")) == ((5, 7, 3), 3)
        return
    with pytest.raises(EnvContractError, match=message.replace("(", r"\(").replace(")", r"\)")):
        make_env(_cfg(f"{toy}:{name}"))


def test_observations_and_info_are_checked(toy):
    with pytest.raises(EnvContractError, match=r"reset\(\) returned an observation ndarray float32"):
        make_env(_cfg(f"{toy}:lies")).reset(seed=0)
    with pytest.raises(EnvContractError, match="info must be a dict"):
        make_env(_cfg(f"{toy}:bad_info")).reset(seed=0)


def test_unimportable_module_and_unknown_name():
    with pytest.raises(EnvContractError, match="cannot import module 'no_such_module_here'.*PYTHONPATH"):
        make_env(_cfg("no_such_module_here:make_env"))
    with pytest.raises(EnvContractError, match="unknown task 'nope'.*module:callable.*gym:<id>"):
        make_env(_cfg("nope"))


class _Pixels(gym.Env):
    """A registered Gymnasium env with a channels-last RGB image."""

    def __init__(self):
        self.observation_space = gym.spaces.Box(0, 255, (12, 16, 3), np.uint8)
        self.action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        img = np.zeros((12, 16, 3), np.uint8)
        img[..., 0] = 200
        return img, {}

    def step(self, action):
        return self.reset()[0], 0.0, False, False, {}


def test_gym_ids(monkeypatch):
    if "LookoutPixels-v0" not in gym.registry:
        gym.register("LookoutPixels-v0", entry_point=_Pixels, max_episode_steps=5)
    env = make_env(_cfg("gym:LookoutPixels-v0"))
    obs, _ = env.reset(seed=1)
    assert env.observation_space.shape == obs.shape == (3, 12, 16) and (obs[0] == 200).all() and not obs[1:].any()
    with pytest.raises(EnvContractError, match="observation_space must be a Box of dtype uint8"):
        make_env(_cfg("gym:CartPole-v1"))
    with pytest.raises(EnvContractError, match="gymnasium.make"):
        make_env(_cfg("gym:NoSuchEnv-v9"))
