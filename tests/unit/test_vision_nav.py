"""Vision navigation: state discretization boundaries, the 385-subset search, the recognizer
(numpy forward == training forward, save/load), the vision_line env's tiny state observation,
and the learning-curve saturation rule."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from lookout.envs.vision_nav import Recognizer, discretize, speed_state, state_edges
from lookout.experiments import recognizer_training as R
from lookout.experiments.eval_vision_nav import main as vision_nav_eval_main
from lookout.experiments.eval_vision_nav import pick, saturation


def test_line_state_boundaries():
    edges = state_edges(7)
    np.testing.assert_allclose(edges, [-1 + 2 * k / 7 for k in range(1, 7)])
    assert discretize(-1.0, 7) == 0 and discretize(1.0, 7) == 6 and discretize(0.0, 7) == 3
    # a value on a boundary goes to the upper bin; just below stays in the lower one
    for k, b in enumerate(edges, start=1):
        assert discretize(b, 7) == k
        assert discretize(np.nextafter(b, -2), 7) == k - 1
    assert discretize(-5.0, 7) == 0 and discretize(5.0, 7) == 6
    np.testing.assert_array_equal(discretize(np.array([-0.9, -0.5, 0.2, 0.9]), 5), [0, 1, 2, 4])


def test_velocity_states():
    assert [speed_state(v, 6) for v in (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)] == [0, 1, 2, 3, 4, 5]
    assert speed_state(0.4 + 1e-9, 6) == 2 and speed_state(0.2 * 3, 6) == 3  # float steps land on their state
    assert speed_state(1.4, 6) == 5 and speed_state(-0.1, 6) == 0


def test_subsets_are_exactly_the_385():
    subs = R.subsets()
    assert len(subs) == 385 == 10 + 45 + 120 + 210
    assert len(set(subs)) == 385
    assert all(1 <= len(s) <= 4 and list(s) == sorted(set(s)) and 1 <= s[0] and s[-1] <= 10 for s in subs)
    expected = {c for k in range(1, 5) for c in itertools.combinations(range(1, 11), k)}
    assert set(subs) == expected
    # the search scores every one of them (a tiny problem, two Adam steps: only the bookkeeping)
    rng = np.random.default_rng(2)
    err = R.cv_errors(
        rng.uniform(0, 1, (20, 10, 10)).astype(np.float32),
        rng.uniform(-1, 1, 20).astype(np.float32),
        subs,
        folds=5,
        iters=2,
    )
    assert err.shape == (385,) and np.isfinite(err).all()
    rank = R.ranking(subs, err)
    assert len(rank) == 385 and {tuple(r["subset"]) for r in rank} == expected


def test_selection_finds_the_informative_candidate():
    rng = np.random.default_rng(0)
    n = 120
    cands = rng.uniform(0, 1, (n, 10, 10)).astype(np.float32)
    y = np.tanh(3 * (cands[:, 3, :5].mean(1) - cands[:, 3, 5:].mean(1))).astype(np.float32)  # only candidate 4
    subs = [(1,), (4,), (2, 3), (1, 4), (5, 6, 7, 8)]
    err = R.cv_errors(cands, y, subs, folds=3, iters=150)
    assert err.shape == (5,) and np.isfinite(err).all()
    best_without = min(err[i] for i, s in enumerate(subs) if 4 not in s)
    assert err[1] < 0.5 * best_without and err[3] < 0.5 * best_without
    rank = R.ranking(subs, err)
    assert 4 in rank[0]["subset"] and rank[0]["cv_mse"] <= rank[-1]["cv_mse"]


def test_recognizer_numpy_forward_and_roundtrip(tmp_path):
    rng = np.random.default_rng(1)
    cands = rng.uniform(0, 1, (50, 10, 10)).astype(np.float32)
    y = np.tanh(cands[:, 1].sum(1) - 5).astype(np.float32)
    rec, mse = R.train_recognizer(cands, y, (2, 7), "vision_line", iters=100, restarts=1)
    assert [w.shape for w in rec.weights] == [(20, 10), (10,), (10, 5), (5,), (5, 1), (1,)]
    out = rec(cands)
    assert out.shape == (50,) and np.all(np.abs(out) <= 1)
    assert np.mean((out - y) ** 2) == pytest.approx(mse, rel=1e-3, abs=1e-6)
    # the numpy forward is the batched training forward
    x = torch.from_numpy(((cands[:, [1, 6]].reshape(50, -1) - rec.mean) / rec.std).astype(np.float32))[None]
    params = [
        torch.from_numpy(w if i % 2 == 0 else w[None]).view(1, 1, *(w.shape if i % 2 == 0 else (1, -1)))
        for i, w in enumerate(rec.weights)
    ]
    np.testing.assert_allclose(R.forward_batched(x, params)[0, 0].numpy(), out, atol=1e-5)
    rec.save(tmp_path / "r.npz", meta={"a": 1})
    back = Recognizer.load(tmp_path / "r.npz")
    assert back.subset == (2, 7) and back.task == "vision_line"
    assert Recognizer.load_meta(tmp_path / "r.npz") == {"a": 1}
    np.testing.assert_allclose(back(cands), out, atol=1e-6)


def line_config(tmp_path, episode_steps: int):
    """A vision_line config on a fixed random recognizer (candidate 1) saved in tmp_path, logging
    episodes to tmp_path / ep.jsonl."""
    from lookout.config import load

    rng = np.random.default_rng(0)
    Recognizer(
        (1,),
        np.zeros(10, np.float32),
        np.full(10, 0.05, np.float32),
        [rng.normal(0, 1, s).astype(np.float32) for s in ((10, 10), (10,), (10, 5), (5,), (5, 1), (1,))],
        "vision_line",
    ).save(tmp_path / "r.npz")
    return load(
        None,
        [
            "env.task=vision_line",
            f"vision.recognizer={tmp_path / 'r.npz'}",
            f"vision.episode_log={tmp_path / 'ep.jsonl'}",
            f"env.episode_steps={episode_steps}",
        ],
    )


def test_vision_line_env_observes_a_state(tmp_path):
    from lookout.envs.registry import env_spec, make_env

    cfg = line_config(tmp_path, episode_steps=3)
    assert env_spec(cfg) == ((1, 1, 1), 5)
    env = make_env(cfg)
    try:
        obs, info = env.reset(seed=0)
        assert obs.shape == (1, 1, 1) and obs.dtype == np.uint8 and 0 <= obs[0, 0, 0] < 7
        assert int(discretize(info["recognizer"], 7)) == obs[0, 0, 0]
        for _ in range(3):
            obs, r, term, trunc, info = env.step(2)
            if term or trunc:
                break
        assert term or trunc
        assert (tmp_path / "ep.jsonl").read_text().count("\n") == 1
    finally:
        env.close()


def test_unseen_rollouts_report_the_last_table_beside_the_chosen(tmp_path):
    from lookout.experiments.eval_vision_nav import evaluate_unseen, validation_success

    cfg = line_config(tmp_path, episode_steps=4)
    straight, left = np.zeros((7, 5)), np.zeros((7, 5))
    straight[:, 2], left[:, 0] = 1.0, 1.0
    out = evaluate_unseen(cfg, "vision_line", straight, episodes=2, seed=0, final_q=left)
    assert set(out) == {"q_table", "expert", "random", "q_table_final"}
    assert out["q_table"] != out["q_table_final"]  # two different tables, each rolled out on its own
    assert set(evaluate_unseen(cfg, "vision_line", straight, episodes=1, seed=0)) == {"q_table", "expert", "random"}
    assert len(validation_success(cfg, "vision_line", [straight, left], episodes=1)) == 2
    assert not (tmp_path / "ep.jsonl").exists()  # rollouts are not training episodes


def test_obstacle_teleop_data_is_mirrored_per_episode():
    """Corridor teleop samples come as each episode's frames, then the same frames flipped
    left-right with the negated label; taken through the wide-angle vision camera."""
    from lookout.config import load

    cfg = load(None, ["env.task=vision_obstacle"])
    X, y, info = R.collect_teleop(cfg, "vision_obstacle", 24, seed=0, max_steps_per_episode=6)
    assert X.shape == (24, 10, 10) and y.shape == (24,) and info["mirrored"] and info["episodes"] == 2
    for ep in range(2):
        orig, flip = slice(12 * ep, 12 * ep + 6), slice(12 * ep + 6, 12 * ep + 12)
        np.testing.assert_array_equal(y[flip], -y[orig])
        # Sobel (symmetric, centred): column bins reverse, row bins stay
        np.testing.assert_array_equal(X[flip, 0], X[orig, 0, ::-1])
        np.testing.assert_array_equal(X[flip, 1], X[orig, 1])
    assert np.abs(np.diff(X[:6, 0], axis=0)).sum() > 0  # the robot moves: the frames differ


def test_vision_obstacle_camera_and_speed_floor():
    import math

    from lookout.config import Config
    from lookout.envs.spaces import OBSTACLE_ACTIONS
    from lookout.envs.vision_nav import make_base_env

    cfg = Config().replace(**{"env.task": "vision_obstacle"})
    env = make_base_env("vision_obstacle", cfg)
    try:
        env.reset(seed=0)
        assert env.cfg.fov_deg == cfg.vision.obstacle_fov_deg and env.frame.rgb.shape == (40, 80, 3)
        assert math.isclose(env.camera_tilt_rad, math.radians(cfg.vision.obstacle_tilt_deg))
        slower = OBSTACLE_ACTIONS.index((0.0, -0.2))
        speeds = [env.step(slower)[4]["speed"] for _ in range(4)]
        assert speeds == pytest.approx([0.2, 0.2, 0.2, 0.2])  # start 0.4 -> 0.2, never below the floor
    finally:
        env.close()
    with pytest.raises(ValueError, match="vision.obstacle_min_speed_mps"):
        make_base_env("vision_obstacle", cfg.replace(**{"vision.obstacle_min_speed_mps": -1.0}))


def test_missing_recognizer_is_a_clear_error(tmp_path):
    from lookout.config import load
    from lookout.envs.registry import make_env

    cfg = load(None, ["env.task=vision_line", f"vision.recognizer={tmp_path / 'none.npz'}"])
    env = make_env(cfg)
    try:
        with pytest.raises(FileNotFoundError, match="eval vision-nav"):
            env.reset(seed=0)
    finally:
        env.close()


def test_checkpoint_pick_prefers_the_best_then_the_later():
    assert pick([0.2, 0.9, 0.5, 0.9, 0.1]) == 3
    assert pick([0.0]) == 0
    with pytest.raises(ValueError, match="no checkpoint"):
        pick([])


def test_reuse_without_a_saved_recognizer_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="--reuse-recognizers: no recognizer"):
        vision_nav_eval_main(["--out", str(tmp_path), "--tasks", "line_tracking", "--reuse-recognizers"])
    assert not (tmp_path / "run_vision_line").exists()  # nothing trained


def test_saturation_rule():
    r = [0.0] * 5 + [0.5, 0.8, 1.0] + [1.0] * 12
    # start 0, plateau 1: saturated at the last episode of the first 5-window whose mean >= 0.9
    sat = saturation(r)
    trail = np.convolve(r, np.ones(5) / 5, mode="valid")
    assert sat == int(np.nonzero(trail >= 0.9)[0][0]) + 5
    assert saturation([1.0] * 20) is None and saturation([0.0, 1.0]) is None
