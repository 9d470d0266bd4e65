"""``env.task`` -> env. Every process builds its envs through :func:`make_env`, and every factory
has the one signature ``factory(cfg: Config) -> env``: it reads ``cfg.env`` (what every task
shares), its own section (``config.TASK_SECTIONS``: seek, nav, vision, victim) and ``cfg.robot``.

``env.task`` is one of

- a built-in task name, a key of :data:`TASKS`;
- ``module:callable``: your own factory, imported (``module`` must be importable in every process:
  installed, or on ``PYTHONPATH``) and called as ``callable(cfg)``; nothing here needs editing;
- ``gym:<id>``: a registered Gymnasium id, made with ``gymnasium.make(id)`` (its module imported
  first when written ``gym:module:Id``); a channels-last (H, W, C) or gray (H, W) uint8 image
  observation is turned channels-first.

The env contract (:func:`check_env`, applied to every env :func:`make_env` returns; a user's env
is also checked observation by observation): the Gymnasium API (``reset(seed=...) -> (obs, info)``,
``step(action) -> (obs, reward, terminated, truncated, info)``, ``close()``), an
``observation_space`` that is a ``Box`` of dtype uint8 and shape (C, H, W): an image, channels
first (the Q-network's conv torso scales it by 1/255), an ``action_space`` that is a
``Discrete(n)`` starting at 0, and observations of exactly that shape and dtype. ``info`` is a
dict; ``info["expert_action"]`` and ``info["guide"]`` are optional (guided Q).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from lookout.config import TASK_SECTIONS, Config

EnvFactory = Callable[[Config], gym.Env]


def _seek(cfg: Config) -> gym.Env:
    from lookout.envs.seek import SeekEnv

    e = cfg.env
    return SeekEnv(
        width=e.width,
        height=e.height,
        fov_deg=e.fov_deg,
        episode_steps=e.episode_steps or 24,
        pan_step_deg=cfg.seek.pan_step_deg,
        distractors=cfg.seek.distractors,
        last_action=cfg.seek.last_action,
    )


def _line_tracking(cfg: Config) -> gym.Env:
    from lookout.envs.tasks import LineTrackingEnv

    return LineTrackingEnv(cfg)


def _obstacle_avoidance(cfg: Config) -> gym.Env:
    from lookout.envs.tasks import ObstacleAvoidanceEnv

    return ObstacleAvoidanceEnv(cfg)


def _victim_search(cfg: Config) -> gym.Env:
    """Victim search with a pan-tilt thermal camera (envs/victim); its settings are cfg.victim."""
    from lookout.envs.victim.env import VictimSearchEnv

    return VictimSearchEnv(cfg.victim)


def _vision(task: str) -> EnvFactory:
    def factory(cfg: Config) -> gym.Env:
        from lookout.envs.vision_nav import VisionNavEnv  # Choi, Lee and Won 2011: recognizer state -> tabular Q

        return VisionNavEnv(task, cfg)

    return factory


def _routes(cfg: Config) -> gym.Env:
    """Route pairs for view-sequence navigation (envs/routes.py); its settings are cfg.routes and cfg.sdm."""
    from lookout.envs.routes import RoutesEnv

    return RoutesEnv(cfg)


def _active_objects(cfg: Config) -> gym.Env:
    """Active object exploration (envs/active_objects); its settings are cfg.active. Needs
    ``lookout prepare --task active_objects`` (homes, detectors, view tables) first."""
    from lookout.envs.active_objects.env import ActiveObjectsEnv

    return ActiveObjectsEnv(cfg)


TASKS: dict[str, EnvFactory] = {
    "seek": _seek,
    "line_tracking": _line_tracking,
    "obstacle_avoidance": _obstacle_avoidance,
    "victim_search": _victim_search,
    "vision_line": _vision("vision_line"),
    "vision_obstacle": _vision("vision_obstacle"),
    "routes": _routes,
    "active_objects": _active_objects,
}
#: the tasks on the simulated robot (nav or routes section): the sim twin serves one of them
ROBOT_TASKS = tuple(t for t, sections in TASK_SECTIONS.items() if "nav" in sections or "routes" in sections)


# --- the env contract ---


class EnvContractError(ValueError):
    """An env (or the factory of ``env.task``) that does not fit what actors and learner need."""


def check_spaces(env: Any, task: str) -> None:
    """Raise EnvContractError unless ``env`` has a uint8 (C, H, W) Box observation space and a
    Discrete action space starting at 0."""
    for attr in ("reset", "step", "close", "observation_space", "action_space"):
        if not hasattr(env, attr):
            raise EnvContractError(
                f"env.task {task!r}: the factory returned {type(env).__name__}, which has no "
                f"{attr!r}; it must return a Gymnasium-style env"
            )
    obs, act = env.observation_space, env.action_space
    if not isinstance(obs, gym.spaces.Box) or obs.dtype != np.uint8 or len(obs.shape) != 3:
        raise EnvContractError(
            f"env.task {task!r}: observation_space must be a Box of dtype uint8 and shape (C, H, W), an image "
            f"channels first (the Q-network is a conv torso over pixels / 255), got {obs!r}"
        )
    if not isinstance(act, gym.spaces.Discrete) or int(act.start) != 0 or int(act.n) < 1:
        raise EnvContractError(f"env.task {task!r}: action_space must be Discrete(n) starting at 0, got {act!r}")


def check_observation(obs: Any, space: gym.Space, task: str, where: str) -> np.ndarray:
    if not isinstance(obs, np.ndarray) or obs.dtype != np.uint8 or obs.shape != space.shape:
        got = f"{type(obs).__name__} {getattr(obs, 'dtype', '')} {getattr(obs, 'shape', '')}".strip()
        raise EnvContractError(
            f"env.task {task!r}: {where} returned an observation {got}, "
            f"expected a uint8 array of shape {space.shape} (observation_space)"
        )
    return obs


class CheckedEnv(gym.Wrapper):
    """A user's env, each observation checked against the contract (a bad one fails loudly in the
    actor, not as an undecodable batch in the learner)."""

    def __init__(self, env: Any, task: str):
        super().__init__(env)
        self.task = task

    def reset(self, **kwargs: Any):
        obs, info = self.env.reset(**kwargs)
        return check_observation(obs, self.observation_space, self.task, "reset()"), self._info(info)

    def step(self, action: Any):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return (
            check_observation(obs, self.observation_space, self.task, "step()"),
            float(reward),
            bool(terminated),
            bool(truncated),
            self._info(info),
        )

    def _info(self, info: Any) -> dict:
        if not isinstance(info, dict):
            raise EnvContractError(f"env.task {self.task!r}: info must be a dict, got {type(info).__name__}")
        return info


class ChannelsFirst(gym.ObservationWrapper):
    """(H, W, C) or (H, W) uint8 image observations -> (C, H, W)."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        box = env.observation_space
        assert isinstance(box, gym.spaces.Box)
        self._gray = len(box.shape) == 2
        low, high = (
            (box.low[None], box.high[None]) if self._gray else (box.low.transpose(2, 0, 1), box.high.transpose(2, 0, 1))
        )
        self.observation_space = gym.spaces.Box(low, high, dtype=np.uint8)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(observation[None] if self._gray else observation.transpose(2, 0, 1))


def _gym_factory(task: str) -> EnvFactory:
    gym_id = task[len("gym:") :]
    if not gym_id:
        raise EnvContractError(f"env.task {task!r}: name the Gymnasium id after 'gym:', e.g. gym:MyEnv-v0")

    def factory(cfg: Config) -> gym.Env:
        try:
            env = gym.make(gym_id)
        except (gym.error.Error, ModuleNotFoundError) as e:
            raise EnvContractError(f"env.task {task!r}: gymnasium.make({gym_id!r}) failed: {e}") from None
        box = env.observation_space
        if (
            isinstance(box, gym.spaces.Box)
            and box.dtype == np.uint8
            and (len(box.shape) == 2 or (len(box.shape) == 3 and box.shape[-1] <= 4 < box.shape[0]))
        ):
            env = ChannelsFirst(env)
        return env

    return factory


def _import_factory(task: str) -> EnvFactory:
    module, _, name = task.partition(":")
    try:
        mod = importlib.import_module(module)
    except ImportError as e:
        raise EnvContractError(
            f"env.task {task!r}: cannot import module {module!r} ({e}); it must be importable "
            "in every process (installed, or on PYTHONPATH)"
        ) from None
    factory = getattr(mod, name, None)
    if not callable(factory):
        raise EnvContractError(f"env.task {task!r}: module {module!r} has no callable {name!r}")
    return factory


def factory_of(task: str) -> EnvFactory:
    """The factory of ``env.task``: a built-in task, ``gym:<id>`` or ``module:callable``."""
    if task in TASKS:
        return TASKS[task]
    if task.startswith("gym:"):
        return _gym_factory(task)
    if ":" in task:
        return _import_factory(task)
    raise EnvContractError(
        f"unknown task {task!r}; known: {', '.join(sorted(TASKS))}, or 'module:callable' "
        "(your make_env(cfg)) or 'gym:<id>' (a registered Gymnasium id)"
    )


def make_env(cfg: Config) -> gym.Env:
    """The env of ``cfg.env.task``, checked against the env contract."""
    task = cfg.env.task
    env = factory_of(task)(cfg)
    check_spaces(env, task)
    return env if task in TASKS else CheckedEnv(env, task)


def env_spec(cfg: Config) -> tuple[tuple[int, ...], int]:
    """(observation shape, number of actions) of the configured task."""
    env = make_env(cfg)
    try:
        obs, act = env.observation_space, env.action_space
        assert isinstance(obs, gym.spaces.Box) and isinstance(act, gym.spaces.Discrete)  # check_spaces
        return tuple(obs.shape), int(act.n)
    finally:
        env.close()


# --- one-off preparation before a run's actors start (``lookout prepare``, run by ``lookout train``) ---


def _prepare_victim(cfg: Config) -> str:
    if cfg.victim.gain_mode != "models":
        return "victim_search: ground-truth gains, nothing to prepare"
    from lookout.envs.victim.segmentation import default_path, load_or_train

    path = cfg.victim.seg_model_path or str(default_path(cfg.victim.layout))
    load_or_train(path, cfg.victim.layout)
    return f"victim_search: segmentation models ready ({path})"


def _prepare_tunnels(cfg: Config) -> str:
    """The interestingness pipeline's long-term stage, the conv autoencoder trained on frames of the
    other scenes, and the robot's short-term memory with its calibrated flag threshold; both cached
    (envs/tunnels.py; lookout interest and lookout eval interestingness load them)."""
    from lookout.envs.tunnels import load_or_calibrate_memory, load_or_train_encoder

    ic = cfg.interest
    ae, path, report = load_or_train_encoder(ic.encoder_path, frames=ic.ae_frames, steps=ic.ae_steps, seed=cfg.run.seed)
    lines = [f"tunnels: interest autoencoder ready ({path}{'; trained: ' + str(report) if report else ''})"]
    if ic.memory_path != "empty":
        cal, mpath, fresh = load_or_calibrate_memory(ic, cfg.run.seed, ae, path, ic.memory_path)
        r = cal.report
        lines.append(
            f"tunnels: interest memory {'calibrated' if fresh else 'ready'} ({mpath}): threshold {cal.threshold:.4f}"
            f" on the smoothed level; validation tunnel F1 {r['val_f1']['f1']:.3f}"
            f" (P {r['val_f1']['precision']:.3f}, R {r['val_f1']['recall']:.3f}),"
            f" {100 * r['val_flagged_fraction']:.1f} % of its frames flagged"
        )
    return "\n".join(lines)


def _prepare_active_objects(cfg: Config) -> str:
    """The 7 homes' views, detectors V_1 / V_2 and frozen PointNet++ features per split, and the
    view tables the env reads (envs/active_objects/pipeline.py), cached under active.cache_dir."""
    from lookout.envs.active_objects.pipeline import prepare

    return prepare(cfg)


#: task -> what it needs built once per machine before actors start ("tunnels" is not a trainable
#: task: the tunnel sequences of the interestingness eval, envs/tunnels.py)
PREPARE: dict[str, Callable[[Config], str]] = {
    "victim_search": _prepare_victim,
    "active_objects": _prepare_active_objects,
    "tunnels": _prepare_tunnels,
}


def prepare_main(argv) -> int:
    """``lookout prepare``: build what the configured task needs (victim_search: train and cache the
    segmentation models on first use, a few minutes on 2 cores) so that actors do not wait for it.
    A ``module:callable`` or ``gym:`` task is built once here, so a bad one fails before actors start."""
    from lookout.flags import parse_config, setup_logging

    _, cfg = parse_config("prepare", argv)
    setup_logging("prepare")
    step = PREPARE.get(cfg.env.task)
    if step:
        print(step(cfg), flush=True)
    elif cfg.env.task not in TASKS:
        try:
            shape, n = env_spec(cfg)
        except EnvContractError as e:
            print(f"lookout prepare: {e}", flush=True)
            return 2
        print(f"{cfg.env.task}: observation {shape} uint8, {n} actions: fits the env contract", flush=True)
    else:
        print(f"{cfg.env.task}: nothing to prepare", flush=True)
    return 0
