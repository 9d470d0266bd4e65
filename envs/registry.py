"""Task name -> env factory. Every process builds its envs through :func:`make_env`."""

from __future__ import annotations

from typing import Callable

import gymnasium as gym

from lookout.config import EnvConfig, RobotConfig


def _seek(cfg: EnvConfig) -> gym.Env:
    from lookout.envs.seek import SeekEnv

    return SeekEnv(width=cfg.width, height=cfg.height, fov_deg=cfg.fov_deg, episode_steps=cfg.episode_steps,
                   pan_step_deg=cfg.pan_step_deg, distractors=cfg.distractors)


TASKS: dict[str, Callable[[EnvConfig], gym.Env]] = {"seek": _seek}


# --- the simulated robot's tasks (envs.tasks); they also take the robot's constants ---

def _line_tracking(cfg: EnvConfig, robot: RobotConfig | None = None) -> gym.Env:
    from lookout.envs.tasks import LineTrackingEnv

    return LineTrackingEnv(cfg, robot)


def _obstacle_avoidance(cfg: EnvConfig, robot: RobotConfig | None = None) -> gym.Env:
    from lookout.envs.tasks import ObstacleAvoidanceEnv

    return ObstacleAvoidanceEnv(cfg, robot)


TASKS["line_tracking"] = _line_tracking
TASKS["obstacle_avoidance"] = _obstacle_avoidance


def _victim_search(cfg: EnvConfig) -> gym.Env:
    """Victim search with a pan-tilt thermal camera (envs/victim); settings from cfg.victim,
    which Config links onto its EnvConfig (make_env sees only the env section)."""
    from lookout.envs.victim.env import VictimSearchEnv
    from lookout.config import VictimConfig

    return VictimSearchEnv(getattr(cfg, "victim", None) or VictimConfig())


TASKS["victim_search"] = _victim_search


def _vision(task: str) -> Callable[..., gym.Env]:
    def factory(cfg: EnvConfig, robot: RobotConfig | None = None) -> gym.Env:
        from lookout.envs.vision_nav import VisionNavEnv  # Choi, Lee and Won 2011: recognizer state -> tabular Q

        return VisionNavEnv(task, cfg, robot)

    return factory


TASKS["vision_line"] = _vision("vision_line")
TASKS["vision_obstacle"] = _vision("vision_obstacle")
#: tasks whose factory also takes a RobotConfig (make_env(cfg.env, cfg.robot))
ROBOT_TASKS = ("line_tracking", "obstacle_avoidance", "vision_line", "vision_obstacle")


def make_env(cfg: EnvConfig, robot: RobotConfig | None = None) -> gym.Env:
    """The env of ``cfg.task``; robot tasks use ``robot`` (cfg.robot) for the robot's constants."""
    try:
        factory = TASKS[cfg.task]
    except KeyError:
        raise ValueError(f"unknown task {cfg.task!r}; known: {', '.join(sorted(TASKS))}") from None
    if robot is not None and cfg.task in ROBOT_TASKS:
        return factory(cfg, robot)  # type: ignore[call-arg]
    return factory(cfg)


def env_spec(cfg: EnvConfig) -> tuple[tuple[int, ...], int]:
    """(observation shape, number of actions) of the configured task."""
    env = make_env(cfg)
    try:
        return tuple(env.observation_space.shape), int(env.action_space.n)
    finally:
        env.close()


# --- one-off preparation before a run's actors start (``lookout prepare``, run by ``lookout train``) ---

def _prepare_victim(cfg) -> str:
    if cfg.victim.gain_mode != "models":
        return "victim_search: ground-truth gains, nothing to prepare"
    from lookout.envs.victim.segmentation import default_path, load_or_train

    path = cfg.victim.seg_model_path or str(default_path())
    load_or_train(path)
    return f"victim_search: segmentation models ready ({path})"


#: task -> what it needs built once per machine before actors start
PREPARE: dict[str, Callable[..., str]] = {"victim_search": _prepare_victim}


def prepare_main(argv) -> int:
    """``lookout prepare``: build what the configured task needs (victim_search: train and cache the
    segmentation models on first use, a few minutes on 2 cores) so that actors do not wait for it."""
    from lookout.flags import parse_config, setup_logging

    _, cfg = parse_config("prepare", argv)
    setup_logging("prepare")
    step = PREPARE.get(cfg.env.task)
    print(step(cfg) if step else f"{cfg.env.task}: nothing to prepare", flush=True)
    return 0
