"""Victim-search scenes, voxel map, gain and the env (ground-truth-gain mode: no model training)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lookout.config import load
from lookout.envs.victim import gain as G
from lookout.envs.victim.scene import PERSON, Scene, reachable, viewpoint_angles
from lookout.envs.victim.voxels import Grid, raycast_first_hits

pytestmark = pytest.mark.timeout(60)


# --- gain and KL on hand-made probabilities ---


def test_cross_entropy_gain_and_kl_by_hand():
    # a person voxel: RGB-D says 0.5, thermal says 0.9 -> dH = ln 2 - ln(1/0.9)
    assert G.gain_dh(np.array([1.0]), np.array([0.5]), np.array([0.9]))[0] == pytest.approx(math.log(2) + math.log(0.9))
    # a doll voxel (label 0): 0.5 -> 0.1 gains ln 2 - ln(1/0.9) too
    assert G.gain_dh(np.array([0.0]), np.array([0.5]), np.array([0.1]))[0] == pytest.approx(math.log(2) + math.log(0.9))
    # thermal fooled by a heated decoy: 0.2 -> 0.6 on label 0 is a loss
    assert G.gain_dh(np.array([0.0]), np.array([0.2]), np.array([0.6]))[0] == pytest.approx(
        math.log(0.4) - math.log(0.8)
    )
    # KL(Bern(0.9) || Bern(0.5)) = 0.9 ln 1.8 + 0.1 ln 0.2
    assert G.gain_kl(np.array([0.9]), np.array([0.5]))[0] == pytest.approx(0.9 * math.log(1.8) + 0.1 * math.log(0.2))
    assert G.gain_kl(np.array([0.3]), np.array([0.3]))[0] == pytest.approx(0.0, abs=1e-12)
    assert G.entropy(np.array([0.5]))[0] == pytest.approx(math.log(2))
    assert np.isfinite(G.gain_dh(np.array([1.0, 0.0]), np.array([0.0, 1.0]), np.array([1.0, 0.0]))).all()


def test_average_precision_by_hand():
    # ranking: pos, neg, pos -> (1/1 + 2/3) / 2
    assert G.average_precision(np.array([0.9, 0.8, 0.7]), np.array([1, 0, 1])) == pytest.approx((1 + 2 / 3) / 2)
    assert G.average_precision(np.array([0.1, 0.9]), np.array([1, 0])) == pytest.approx(0.5)


# --- geometry ---


def test_motion_constraint_and_viewpoints():
    a = viewpoint_angles(13, 180.0)
    assert a[0] == pytest.approx(-math.pi / 2) and a[-1] == pytest.approx(math.pi / 2)
    r = reachable(a, 30.0)
    assert r[6].sum() == 5 and r[0].sum() == 3 and not r[0, 3]
    a24 = viewpoint_angles(24, 360.0)
    r24 = reachable(a24, 30.0)
    assert r24[0, 23] and r24[0, 1] and r24.sum(axis=1).tolist() == [5] * 24  # wraps around


def test_raycast_stops_at_the_first_occupied_voxel():
    grid = Grid(np.zeros(3), (20, 5, 5), 0.1)
    occ = np.zeros(grid.count, bool)
    wall = np.ravel_multi_index((12, 2, 2), grid.shape)
    behind = np.ravel_multi_index((15, 2, 2), grid.shape)
    occ[[wall, behind]] = True
    o = np.array([[0.05, 0.25, 0.25]])
    hits = raycast_first_hits(grid, occ, o, np.array([[[1.0, 0, 0], [0, 1.0, 0]]]), max_range=1.9)
    assert hits[0, 0] == wall and hits[0, 1] == -1


# --- scenes and maps ---


def test_scene_generation_is_deterministic_per_seed():
    a, b, c = Scene(5, 4), Scene(5, 4), Scene(6, 4)
    try:
        assert a.spec.boxes == b.spec.boxes and a.spec.objects == b.spec.objects
        assert a.spec.objects != c.spec.objects
        assert {o[0] for o in a.spec.objects} >= {PERSON}
        ra, rb = a.render_rgbd(1, 0.5), b.render_rgbd(1, 0.5)
        assert all(np.array_equal(x, y) for x, y in zip(ra, rb))
    finally:
        for s in (a, b, c):
            s.close()


@pytest.fixture(scope="module")
def env():
    from lookout.envs.registry import make_env

    cfg = load(
        None, ["env.task=victim_search", "victim.gain_mode=ground_truth", "victim.positions=6", "victim.horizon=3"]
    )
    e = make_env(cfg)
    yield e
    e.close()


def test_scene_map_is_deterministic_and_gains_are_finite(env):
    from lookout.envs.victim.world import scene_map_from_config

    m1 = scene_map_from_config(3, env.vc)
    m2 = scene_map_from_config(3, env.vc)
    assert np.array_equal(m1.vis, m2.vis) and np.array_equal(m1.dh, m2.dh)
    assert m1.vis.shape[:2] == (6, 13) and m1.vis.any()
    assert np.isfinite(m1.dh).all() and (m1.kl >= -1e-12).all()
    assert m1.y.sum() > 0  # some person voxels are thermally visible


def test_env_guide_expert_and_clamping(env):
    obs, info = env.reset(seed=0, options={"scene_seed": 3})
    assert obs.shape == env.observation_space.shape and obs.dtype == np.uint8
    total = 0.0
    for t in range(env.K):
        g = info["guide"]
        assert g.shape == (13,) and np.isfinite(g).all() and g.min() >= 0 and g.max() <= 1
        assert g[info["expert_action"]] == pytest.approx(1.0)
        if env.prev is not None:
            assert (g[~env.map.reach[env.prev]] == 0).all()
        action = 0 if t % 2 else 12  # alternate far sides: mostly forbidden
        prev = env.prev
        obs, r, term, trunc, info2 = env.step(action)
        assert prev is None or env.map.reach[prev, info2["viewpoint"]]
        total += r
        info = info2
    assert term and env.total_gain * env.vc.reward_scale == pytest.approx(total)


def test_guide_prob_leaves_some_states_without_a_target():
    from lookout.envs.victim.env import VictimSearchEnv
    from lookout.envs.victim.world import scene_map_from_config

    cfg = load(
        None, ["victim.gain_mode=ground_truth", "victim.positions=6", "victim.horizon=3", "victim.guide_prob=0.5"]
    )
    env = VictimSearchEnv(cfg.victim)
    env.reset(seed=0, options={"scene_seed": 3})
    m = scene_map_from_config(3, cfg.victim)
    has = []
    for _ in range(8):
        _, info = env.reset(options={"scene_seed": 3}) if not has else (None, env.load_map(m)[1])
        assert "guide" in info  # the first state always has one
        for _ in range(env.K - 1):
            _, _, _, _, info = env.step(env.start)
            has.append("guide" in info)
    assert 0 < sum(has) < len(has)


def test_state_planes_on_a_hand_made_map():
    """Plane 0 sums the mapped, uncovered gain each (position, viewpoint) sees; covering a voxel
    removes it; voxels mapped later appear when the robot gets there."""
    from types import SimpleNamespace

    from lookout.envs.victim.env import ENT_SCALE, VictimSearchEnv
    from lookout.envs.victim.scene import angular_distance

    K, N = 3, 3
    vis = np.zeros((K, N, 3), bool)
    vis[0, 0, 0] = True  # voxel 0: only position 0 sees it
    vis[0, 1, 1] = vis[1, 1, 1] = True  # voxel 1: positions 0 and 1
    vis[1, 2, 2] = True  # voxel 2: only position 1, mapped only from position 1 on
    angles = viewpoint_angles(N, 180.0)
    m = SimpleNamespace(
        K=K,
        N=N,
        vis=vis,
        reach=reachable(angles, 90.0),
        dist=angular_distance(angles),
        first_seen=np.array([0, 0, 1]),
        p_theta=np.full(3, 0.5),
        gain=lambda target, floor: np.array([3.0, 6.0, 9.0]),
    )
    cfg = load(
        None,
        [
            "env.task=victim_search",
            "victim.positions=3",
            "victim.viewpoints=3",
            "victim.horizon=2",
            "victim.guide=false",
            "victim.features=dH+D+dH_cog",
            "victim.map_lag=0",
        ],
    )
    env = VictimSearchEnv(cfg.victim)
    obs, _ = env.load_map(m)
    scale = 255.0 / ENT_SCALE
    assert obs[0, 0].tolist() == [round(3 * scale), round(6 * scale), 0]
    assert obs[0, 1].tolist() == [0, round(6 * scale), 0]  # voxel 2 is not mapped yet at k = 0
    obs, r, *_ = env.step(1)  # cover voxel 1 from position 0
    assert r == pytest.approx(cfg.victim.reward_scale * 6.0)
    assert obs[0, 0].tolist() == [0, 0, round(9 * scale)]  # position 1 now: voxel 2 is mapped
    assert obs[4, 0].tolist() == [round(255 * d / math.pi) for d in m.dist[1]]  # D from viewpoint 1

    # the paper's timing (victim.map_lag=1): position 1's viewpoint is chosen on the map of
    # position 0, so voxel 2 (first seen from position 1) is not in its state
    lagged = VictimSearchEnv(cfg.victim.__class__(**{**vars(cfg.victim), "map_lag": 1}))
    lagged.load_map(m)
    obs, *_ = lagged.step(1)
    assert obs[0, 0].tolist() == [0, 0, 0]
    assert lagged.cell_gains()[0].tolist() == [0.0, 0.0, 0.0]


def test_map_lag_is_validated():
    from lookout.envs.victim.env import VictimSearchEnv

    cfg = load(None, ["victim.map_lag=2"])
    with pytest.raises(ValueError, match="map_lag"):
        VictimSearchEnv(cfg.victim)


def test_maze_rooms_are_seen_through_their_doors():
    """The maze layout: a corridor along the path, rooms beside it. Most objects stand in rooms,
    so from the path they are seen from fewer positions than in the open strip."""
    from lookout.envs.victim.scene import LAYOUTS

    assert set(LAYOUTS) == {"maze", "strip"}
    with pytest.raises(ValueError, match="layout"):
        Scene(1, 4, "city")
    for seed in range(3):
        a, b = Scene(seed, 14, "maze"), Scene(seed, 14, "maze")
        try:
            assert a.spec.boxes == b.spec.boxes and a.spec.objects == b.spec.objects
            in_rooms = [abs(y) > 0.9 for _, _, _, y in a.spec.objects]
            assert sum(in_rooms) > len(in_rooms) / 2
        finally:
            a.close()
            b.close()
