"""The robot tasks: spaces, determinism per seed, clear errors on bad actions, rewards, eval
layouts, TorchRL's GymWrapper, and the scripted line-tracking expert."""

from __future__ import annotations

import numpy as np
import pytest

from lookout.config import Config, ConfigError, VisionConfig, load
from lookout.envs import spaces as S
from lookout.envs.expert import run_corridor_episode, run_episode
from lookout.envs.layouts import corridor_layout, line_layout
from lookout.envs.registry import TASKS, env_spec, make_env

ROBOT_TASKS = ("line_tracking", "obstacle_avoidance")


def _cfg(task: str, **nav) -> Config:
    """The default config on ``task``, ``nav`` fields (layout, obs_channels, ...) replaced."""
    return Config().replace(**{"env.task": task, **{f"nav.{k}": v for k, v in nav.items()}})


def _env(task: str, **nav):
    return make_env(_cfg(task, **nav))


@pytest.fixture(params=ROBOT_TASKS)
def env(request):
    e = _env(request.param)
    yield e
    e.close()


def test_registered_with_declared_spaces(env):
    assert env.unwrapped.task in TASKS
    obs, info = env.reset(seed=3)
    assert env.observation_space.dtype == np.uint8 and obs.dtype == np.uint8
    assert obs.shape == env.unwrapped.obs_layout.shape == env.observation_space.shape
    assert env.observation_space.contains(obs)
    n = {"line_tracking": len(S.LINE_ACTIONS_DEG_S), "obstacle_avoidance": len(S.OBSTACLE_ACTIONS)}
    assert env.action_space.n == n[env.unwrapped.task]
    assert env_spec(_cfg(env.unwrapped.task)) == (obs.shape, env.action_space.n)
    obs2, r, term, trunc, info = env.step(env.action_space.n // 2)
    assert env.observation_space.contains(obs2) and isinstance(r, float) and "progress" in info


def _rollout(env, seed: int, actions: list[int]):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for a in actions:
        obs, r, term, trunc, _ = env.step(a)
        out.append((obs, r, term, trunc))
        if term or trunc:
            break
    return out


def _same(a, b) -> bool:
    if len(a) != len(b):
        return False
    for x, y in zip(a, b):
        if isinstance(x, tuple):
            if not (np.array_equal(x[0], y[0]) and x[1:] == y[1:]):
                return False
        elif not np.array_equal(x, y):
            return False
    return True


def test_same_seed_same_episode(env):
    task = env.unwrapped.task
    actions = list(np.random.default_rng(0).integers(env.action_space.n, size=12))
    first = _rollout(env, 5, actions)
    _rollout(env, 9, actions)  # another episode in between
    again = _rollout(env, 5, actions)  # the same env, same seed
    other = _env(task)
    try:
        fresh = _rollout(other, 5, actions)  # a fresh env, same seed
    finally:
        other.close()
    assert _same(first, again) and _same(first, fresh)
    assert not _same(first, _rollout(env, 6, actions))


@pytest.mark.parametrize(
    "bad, why",
    [
        (99, "out of range"),
        (-1, "out of range"),
        (np.array([1, 2]), "shape"),
        (float("nan"), "not finite"),
        (1.5, "dtype"),
        (np.float32(2.0), "dtype"),
        ("left", "dtype"),
    ],
)
def test_bad_actions_raise_clear_errors(env, bad, why):
    env.reset(seed=0)
    with pytest.raises(ValueError, match=why):
        env.step(bad)
    env.step(np.int64(0))  # still usable; numpy ints and shape-(1,) arrays are fine
    env.step(np.array([0]))


def test_line_tracking_reward_and_termination():
    env = _env("line_tracking")
    try:
        _, info = env.reset(seed=2)
        assert info["edge_pixels"] >= S.LINE_MIN_EDGE_PIXELS  # starts with the line in the reward area
        _, r, term, _, _ = env.step(2)  # straight on
        assert r == S.LINE_REWARD_STAY and not term
        rewards, info = [], {}
        for _ in range(30):  # turn hard right until the line is lost
            _, r, term, trunc, info = env.step(0)
            rewards.append(r)
            if term or trunc:
                break
        assert term and info["lost"] and not info["success"]
        assert rewards.count(S.LINE_REWARD_LEAVE) == 1 and set(rewards) <= {
            0.0,
            S.LINE_REWARD_STAY,
            S.LINE_REWARD_LEAVE,
        }
    finally:
        env.close()


def test_obstacle_reward_formula_and_collision():
    env = _env("obstacle_avoidance")
    try:
        _, info = env.reset(seed=4)
        cols = S.OBSTACLE_REWARD_AREA.slices(env.unwrapped.cfg.height, env.unwrapped.cfg.width)[1]
        width = cols.stop - cols.start
        n_prev = info["edge_pixels"] / width
        for t in range(200):
            a = 3 * 2 + 2 if t < 3 else 3 * 2 + 1  # turn left (+20 deg/s), speed up, then hold: into a wall
            _, r, term, trunc, info = env.step(a)
            n = info["edge_pixels"] / width
            want = (n_prev - n) + (info["speed"] - 0.5) - 0.02 * 20.0
            if info["collision"]:
                want += S.OBSTACLE_COLLISION_PENALTY
            assert r == pytest.approx(want)
            n_prev = n
            if term or trunc:
                break
        assert term and info["collision"] and not info["success"]
    finally:
        env.close()


def test_eval_layouts_are_unseen_and_harder():
    def max_curvature(pts):
        d = np.diff(pts, axis=0)
        h = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
        return np.abs(np.diff(h)).max() / 0.02

    for seed in range(5):
        train, ev = line_layout(seed, "train"), line_layout(seed, "eval")
        assert train.points.shape != ev.points.shape or not np.allclose(train.points, ev.points)  # unseen
        tr, ev = corridor_layout(seed, "train"), corridor_layout(seed, "eval")
        assert len(tr.obstacles) == 6 and len(ev.obstacles) == 6  # two per segment
        assert not np.allclose(tr.corners[1:], ev.corners[1:])  # unseen

        def turns(c):
            d = np.diff(c, axis=0)
            return np.degrees(np.abs(np.diff(np.unwrap(np.arctan2(d[:, 1], d[:, 0])))))

        assert np.isclose(turns(ev.corners), 90.0).sum() == 1  # one right-angle corner
        assert turns(tr.corners).max() <= 90.0 + 1e-6
        h = np.degrees(np.arctan2(*np.diff(ev.corners, axis=0)[:, ::-1].T))
        assert np.abs(h).max() <= 90.0 + 1e-6  # never folds back
    curv_train = max(max_curvature(line_layout(s, "train").points) for s in range(20))
    curv_eval = min(max_curvature(line_layout(s, "eval").points) for s in range(20))
    assert curv_eval > 1 / 1.55 and curv_train < 1 / 1.55  # eval radii 1.2-1.5 m, train 1.6-3 m


def test_training_corners_have_a_floor():
    def turns(c):
        d = np.diff(c, axis=0)
        return np.degrees(np.abs(np.diff(np.unwrap(np.arctan2(d[:, 1], d[:, 0])))))

    sharp = np.concatenate([turns(corridor_layout(seed, "train", 50.0).corners) for seed in range(20)])
    assert sharp.min() >= 50.0 - 1e-6 and sharp.max() <= 90.0 + 1e-6
    assert np.concatenate([turns(corridor_layout(seed, "train").corners) for seed in range(20)]).min() < 50.0
    assert np.allclose(corridor_layout(3, "eval", 50.0).corners, corridor_layout(3, "eval").corners)  # eval unchanged
    with pytest.raises(ValueError, match="min_corner_deg"):
        corridor_layout(0, "train", 95.0)
    with pytest.raises(ConfigError, match="corridor_min_corner_deg"):
        load(None, ["nav.corridor_min_corner_deg=-5"])
    env = _env("obstacle_avoidance", corridor_min_corner_deg=50.0)
    try:
        env.reset(seed=4)
        assert np.allclose(env.corridor.corners, corridor_layout(4, "train", 50.0).corners)
    finally:
        env.close()


def test_thermal_and_depth_channels_in_the_observation():
    env = _env("obstacle_avoidance", obs_channels="gray,depth,thermal")
    try:
        obs, _ = env.reset(seed=1)
        assert obs.shape == (3, 24, 48) and env.observation_space.contains(obs)
        u = env.unwrapped
        assert np.array_equal(obs, u.obs_layout.build(u.frame.rgb, u.frame.depth, u.thermal_c))  # what a pilot builds
    finally:
        env.close()
    with pytest.raises(ValueError, match="channels"):
        _env("line_tracking", obs_channels="gray,sonar")
    with pytest.raises(ValueError, match="layout"):
        _env("line_tracking", layout="test")


def test_torchrl_gym_wrapper_rollout():
    torch = pytest.importorskip("torch")
    torch.set_num_threads(1)
    from torchrl.envs.libs.gym import GymWrapper

    env = GymWrapper(_env("line_tracking"))
    try:
        env.set_seed(0)
        td = env.rollout(5)
        assert td["observation"].dtype == torch.uint8 and td["observation"].shape[-3:] == (1, 24, 48)
        assert td["next", "reward"].shape[0] == td.batch_size[0] <= 5
    finally:
        env.close()


def test_expert_completes_line_tracking_on_most_seeds():
    done = {}
    for layout in ("train", "eval"):
        env = _env("line_tracking", layout=layout)
        try:
            done[layout] = sum(run_episode(env, seed)[0] for seed in range(100, 108))
        finally:
            env.close()
    assert done["train"] >= 7 and done["eval"] >= 6, done


def test_corridors_are_passable_by_the_privileged_planner():
    env = _env("obstacle_avoidance")
    try:
        done = sum(run_corridor_episode(env, seed)[0] for seed in range(200, 206))
    finally:
        env.close()
    assert done >= 5, done


def test_visual_teleop_steers_by_the_camera_and_finishes_corridors():
    from lookout.envs.expert import VisualTeleop
    from lookout.envs.vision_nav import make_base_env

    # the vision task's wide-angle camera: the teleoperator steers by the current frame only
    env = make_base_env("vision_obstacle", _cfg("obstacle_avoidance"))
    try:
        env.reset(seed=0)
        assert env.unwrapped.cfg.fov_deg == VisionConfig().obstacle_fov_deg
        tp = VisualTeleop()
        y, free, spin = tp.command(env)
        assert -1.0 <= y <= 1.0 and free.shape == tp.headings.shape and not spin
        # floor contacts are back-projected from the image: all in front of the robot
        pts = VisualTeleop.floor_contacts(env)
        assert pts.ndim == 2 and pts.shape[1] == 2 and (pts[:, 0] > 0).all()
        runs = [run_episode(env, seed, VisualTeleop()) for seed in range(1, 4)]
        assert all(ok and steps < env.unwrapped.max_steps for ok, _, steps in runs), runs
    finally:
        env.close()
