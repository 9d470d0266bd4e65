"""active_objects env on a synthetic 4 x 4 home: the env contract, joint actions and clamping,
the observation round trip, eqs. 3-6 and the two baseline rewards on hand view sets, the
heuristic baselines."""

from __future__ import annotations

import itertools
import math
import sys
import types

import numpy as np
import pytest
import torch

from lookout.config import Config
from lookout.envs.active_objects import env as active_env
from lookout.envs.active_objects import heuristics as H
from lookout.envs.active_objects import rewards as R
from lookout.envs.active_objects.views import (
    CLASSES,
    MOVES,
    NUM_ACTIONS,
    NUM_CLASSES,
    YAWS,
    HomeViews,
    ViewTable,
    joint_action,
    split_action,
)
from lookout.envs.registry import check_spaces
from lookout.networks import FactoredDuelingTransformer, build_policy

torch.set_num_threads(1)
SIDE = 4
F_DIM = 6
DIRS = [(round(math.cos(d * math.pi / 4)), round(math.sin(d * math.pi / 4))) for d in range(MOVES)]


def _node(ix: int, iy: int) -> int:
    return iy * SIDE + ix


def synthetic_home(home: int = 5, seed: int = 0, side: int = SIDE) -> tuple[HomeViews, ViewTable]:
    """A side x side grid of nodes 0.5 m apart (node = iy * side + ix), 5 objects, random per-view
    quantities: small enough for unit and process tests, valid for HomeViews / ViewTable."""
    rng = np.random.default_rng(seed * 10 + home)
    g = side * side
    nodes = np.array([(0.5 * (n % side), 0.5 * (n // side)) for n in range(g)], np.float32)
    neighbors = np.full((g, MOVES), -1, np.int32)
    for n in range(g):
        ix, iy = n % side, n // side
        for d, (dx, dy) in enumerate(DIRS):
            jx, jy = ix + dx, iy + dy
            if 0 <= jx < side and 0 <= jy < side:
                neighbors[n, d] = jy * side + jx
    m, v, npts = 5, g * YAWS, 8
    boxes = np.concatenate([rng.uniform(0, 2, (m, 3)), rng.uniform(0.3, 1, (m, 3))], axis=1).astype(np.float32)
    classes = np.array([0, 2, 2, 5, 9], np.int64)
    visible = rng.integers(0, 90, (v, m)).astype(np.int32)
    hv = HomeViews(
        seed=seed,
        home=home,
        grid_step=0.5,
        nodes=nodes,
        neighbors=neighbors,
        boxes=boxes,
        classes=classes,
        points=rng.normal(size=(v, npts, 3)).astype(np.float32),
        inst=rng.integers(-1, m, (v, npts)).astype(np.int16),
        visible=visible,
    ).validate()
    counts = np.zeros((v, NUM_CLASSES), np.int32)
    for i in range(v):
        for j in hv.detectable(i):
            counts[i, classes[j]] += 1

    def dets():
        per = rng.integers(0, 4, v)
        off = np.concatenate([[0], np.cumsum(per)]).astype(np.int64)
        t = int(off[-1])
        b = np.concatenate([rng.uniform(0, 2, (t, 3)), rng.uniform(0.3, 1, (t, 3))], axis=1).astype(np.float32)
        return b, rng.choice(classes, t).astype(np.int64), rng.uniform(0, 1, t).astype(np.float32), off

    b1, c1, s1, o1 = dets()
    b2, c2, s2, o2 = dets()
    probs = rng.dirichlet(np.ones(NUM_CLASSES), (v, m)).astype(np.float32)
    probs[visible < 20] = 0.0
    table = ViewTable(
        features=rng.normal(0, 3, (v, F_DIM)).astype(np.float32),
        class_counts=counts,
        det1_boxes=b1,
        det1_classes=c1,
        det1_scores=s1,
        det1_offsets=o1,
        det2_boxes=b2,
        det2_classes=c2,
        det2_scores=s2,
        det2_offsets=o2,
        object_probs=probs,
    ).validate()
    return hv, table


def _cfg(**active) -> Config:
    cfg = Config()
    cfg.env.task = "active_objects"
    cfg.active.window, cfg.active.episode_steps = 3, 10
    cfg.active.d_model, cfg.active.heads, cfg.active.layers = 16, 2, 1
    for k, v in active.items():
        setattr(cfg.active, k, v)
    return cfg


def _env(**active) -> active_env.ActiveObjectsEnv:
    return active_env.ActiveObjectsEnv(_cfg(**active), tables=[synthetic_home(5), synthetic_home(6)])


# --- contract, actions, clamping ---


def test_env_contract():
    env = _env()
    check_spaces(env, "active_objects")
    t = F_DIM + FactoredDuelingTransformer.EXTRA_COLS
    assert env.observation_space.shape == (1, 3, t) and env.action_space.n == NUM_ACTIONS == 72
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.uint8 and env.observation_space.contains(obs)
    for key in ("view", "node", "yaw", "collected", "clamped", "home"):
        assert key in info
    steps = 0
    while True:
        obs, r, term, trunc, info = env.step(int(env.action_space.sample()))
        steps += 1
        assert env.observation_space.contains(obs) and isinstance(r, float) and not term
        for key in ("view", "node", "yaw", "collected", "clamped", "reward", "r_k", "r_e", "r_p", "n_t", "repeat"):
            assert key in info
        assert info["view"] == info["node"] * YAWS + info["yaw"]
        if trunc:
            break
    assert steps == 10
    with pytest.raises(ValueError):
        env.step(72)


def test_joint_index_round_trip():
    seen = set()
    for a in range(NUM_ACTIONS):
        a_p, a_a = split_action(a)
        assert joint_action(a_p, a_a) == a and 0 <= a_p <= MOVES and 0 <= a_a < YAWS
        seen.add((a_p, a_a))
    assert len(seen) == 72
    for bad in (-1, 72):
        with pytest.raises(ValueError):
            split_action(bad)
    with pytest.raises(ValueError):
        joint_action(9, 0)


def test_infeasible_moves_are_clamped_to_stay():
    env = _env(relative_yaw=False)  # a_a the absolute yaw (the relative reading: next tests)
    corner = _node(0, 0)
    env.reset(seed=0, options={"node": corner, "yaw": 0})
    west, south, east, stay = 4, 6, 0, MOVES  # d * 45 degrees: 4 = -x, 6 = -y
    _, _, _, _, info = env.step(joint_action(west, 3))
    assert (info["node"], info["yaw"], info["clamped"]) == (corner, 3, 1)
    _, _, _, _, info = env.step(joint_action(south, 5))
    assert (info["node"], info["yaw"], info["clamped"]) == (corner, 5, 2)
    _, _, _, _, info = env.step(joint_action(east, 1))
    assert (info["node"], info["yaw"], info["clamped"]) == (_node(1, 0), 1, 2)
    _, _, _, _, info = env.step(joint_action(stay, 7))
    assert (info["node"], info["yaw"], info["clamped"]) == (_node(1, 0), 7, 2)
    _, _, _, _, info = env.step(joint_action(1, 0))  # north-east diagonal
    assert info["node"] == _node(2, 1)
    with pytest.raises(ValueError, match="reset options"):
        env.reset(options={"nod": 1})
    with pytest.raises(ValueError, match="out of range"):
        env.reset(options={"node": SIDE * SIDE})


def test_home_choice_by_seed_and_loading(monkeypatch):
    env = _env()
    assert env.reset(seed=4)[1]["home"] == 5 and env.reset(seed=7)[1]["home"] == 6
    assert env.reset()[1]["home"] == 5  # no seed: the other home than last time
    calls = []

    def load_home_and_table(active_cfg, split, home):
        calls.append((split, home))
        return synthetic_home(home)

    fake = types.SimpleNamespace(load_home_and_table=load_home_and_table)
    monkeypatch.setitem(sys.modules, "lookout.envs.active_objects.pipeline", fake)
    import lookout.envs.active_objects as pkg

    monkeypatch.setattr(pkg, "pipeline", fake, raising=False)
    active_env.ActiveObjectsEnv(_cfg(split=2))
    assert calls == [(2, 6), (2, 7)]  # split 2's training homes (Table I)
    calls.clear()
    e = active_env.ActiveObjectsEnv(_cfg(split=3, home=2))
    assert calls == [(3, 2)] and e.reset(seed=1)[1]["home"] == 2
    with pytest.raises(ValueError, match="split"):
        active_env.ActiveObjectsEnv(_cfg(split=5))
    # the registry's path, which every process takes: make_env / env_spec on the task name
    from lookout.envs.registry import env_spec

    assert env_spec(_cfg(split=1)) == ((1, 3, F_DIM + FactoredDuelingTransformer.EXTRA_COLS), 72)


# --- the observation ---


def test_quantise_round_trip():
    z = np.linspace(-3.99, 3.96, 101)
    back = active_env.dequantise_features(active_env.quantise_features(z))
    assert np.abs(back - z).max() <= FactoredDuelingTransformer.FEATURE_STEP / 2 + 1e-12
    assert active_env.quantise_features(np.array([-50.0, 50.0])).tolist() == [0, 255]  # saturates at +-4


def test_observation_round_trip_through_the_network_decode():
    env = _env()
    hv, table = synthetic_home(5)
    net = build_policy(_cfg(), env.observation_space.shape, 72)
    obs, info = env.reset(seed=0, options={"node": _node(3, 0), "yaw": 2})
    feats, pose, valid, feasible = net.decode(torch.from_numpy(obs[None]))
    assert valid[0].tolist() == [False, False, True]  # only the start view so far
    assert not obs[0, :2].any()
    z = active_env.standardise(table.features)
    v = info["view"]
    np.testing.assert_allclose(feats[0, -1].numpy(), z[v], atol=FactoredDuelingTransformer.FEATURE_STEP / 2 + 1e-6)
    x, y = pose[0, -1, 0].item(), pose[0, -1, 1].item()
    assert (x, y) == (1.0, 0.0)  # node (3, 0): the far x edge, the near y edge of the home's extent
    assert pose[0, -1, 2 : 2 + YAWS].argmax().item() == 2 and pose[0, -1, 2 : 2 + YAWS].sum().item() == 1.0
    want = (hv.neighbors[_node(3, 0)] >= 0).tolist() + [True]
    assert feasible[0].tolist() == want
    views = [v]
    for a in (joint_action(6, 1), joint_action(2, 4), joint_action(MOVES, 7)):  # south clamped, north, stay
        obs, _, _, _, info = env.step(a)
        views.append(info["view"])
    feats, pose, valid, feasible = net.decode(torch.from_numpy(obs[None]))
    assert valid[0].all()
    for slot, v in enumerate(views[-3:]):  # oldest first, newest last
        np.testing.assert_allclose(
            feats[0, slot].numpy(), z[v], atol=FactoredDuelingTransformer.FEATURE_STEP / 2 + 1e-6
        )
        assert pose[0, slot, 2 + v % YAWS].item() == 1.0


def test_relative_yaw_turns_from_the_heading_and_blocked_moves_stay():
    """active.relative_yaw: a_a turns the camera from the move's heading; stay and a blocked move
    (executed as stay) turn from the current yaw, so a blocked move's Q can alias stay's."""
    env = _env(relative_yaw=True)
    corner, east, stay = _node(0, 0), _node(1, 0), MOVES
    env.reset(seed=0, options={"node": corner, "yaw": 2})
    _, _, _, _, info = env.step(joint_action(4, 3))  # west is blocked: stay, yaw 2 + 3
    assert (info["node"], info["yaw"], info["clamped"]) == (corner, 5, 1)
    _, _, _, _, info = env.step(joint_action(stay, 7))  # 5 + 7 = 4 (mod 8)
    assert (info["node"], info["yaw"]) == (corner, 4)
    _, _, _, _, info = env.step(joint_action(0, 0))  # east, camera along the motion
    assert (info["node"], info["yaw"]) == (east, 0)
    _, _, _, _, info = env.step(joint_action(1, 6))  # north-east (heading 1), 6 to its right: 7
    assert (info["node"], info["yaw"]) == (_node(2, 1), 7)
    home = env.state().home
    for node, yaw, a in itertools.product(range(home.num_nodes), range(YAWS), range(NUM_ACTIONS)):
        a_p, a_a = split_action(a)
        target = int(active_env.position_targets(home, node)[a_p])
        assert active_env.target_pose(home, node, yaw, a, False) == (target, a_a)
        if a_p != stay and home.neighbors[node, a_p] < 0:  # blocked: the pose stay would give
            assert active_env.target_pose(home, node, yaw, a, True) == active_env.target_pose(
                home, node, yaw, joint_action(stay, a_a), True
            )


def test_joint_for_inverts_target_pose_and_heuristics_ignore_the_reading():
    """The heuristics say what they mean (a move and an absolute yaw); joint_for turns it into the
    env's action, so they collect the same views whichever way a_a reads."""
    env = _env(relative_yaw=True)
    env.reset(seed=0)
    home = env.state().home
    for node, yaw, rel in itertools.product(range(home.num_nodes), range(YAWS), (False, True)):
        st = active_env.EnvState(home, node, yaw, 0, node, {node}, [], -1, relative_yaw=rel)
        for a_p, want in itertools.product(range(MOVES + 1), range(YAWS)):
            a = active_env.joint_for(st, a_p, want)
            target = int(active_env.position_targets(home, node)[a_p])
            assert active_env.target_pose(home, node, yaw, a, rel) == (target, want)
    for make in (lambda: H.random_policy, lambda: H.unidirectional, H.MaxDistance):
        start = {"node": _node(1, 2), "yaw": 3}
        views = [
            _run(_env(episode_steps=20, relative_yaw=rel), make(), seed=4, options=start)[0] for rel in (False, True)
        ]
        assert views[0] == views[1]


def test_relative_yaw_bits_are_taken_from_the_token_s_own_yaw():
    env = _env(relative_yaw=True)
    obs, _ = env.reset(seed=0, options={"node": _node(0, 0), "yaw": 2})
    assert _seen(obs)[1] == [255] + [0] * 7  # the view at turn 0 from yaw 2 is the start view
    obs, *_ = env.step(joint_action(MOVES, 3))  # stay, yaw 5: views 2 and 5 collected
    assert _seen(obs)[1] == [255, 0, 0, 0, 0, 255, 0, 0]  # turn 0 is yaw 5, turn 5 is yaw 2


def _seen(obs: np.ndarray, slot: int = -1) -> tuple[list[int], list[int]]:
    c = FactoredDuelingTransformer.cols(F_DIM)
    row = obs[0, slot, c["seen"] : c["frontier"]]
    return row[:9].tolist(), row[9:].tolist()


def test_tokens_say_what_was_collected():
    """Per position action: the share of its target node's 8 views collected (an infeasible move
    targets this node); per yaw: whether this node's view was. The reward pays for new views only,
    so the state must tell them from repeats."""
    env = _env(relative_yaw=False)
    corner, east = _node(0, 0), _node(1, 0)
    obs, _ = env.reset(seed=0, options={"node": corner, "yaw": 0})
    pos, yaw = _seen(obs)
    # only the start view: the corner's own share is 1/8 for stay and for every infeasible move
    one = round(255 / 8)
    for d in range(MOVES):
        assert pos[d] == (0 if env.state().home.neighbors[corner, d] >= 0 else one)
    assert pos[MOVES] == one and yaw == [255] + [0] * 7
    obs, *_ = env.step(joint_action(MOVES, 3))  # stay, look along yaw 3
    pos, yaw = _seen(obs)
    assert pos[MOVES] == round(2 * 255 / 8) and yaw == [255, 0, 0, 255, 0, 0, 0, 0]
    obs, _, _, _, info = env.step(joint_action(0, 5))  # east
    assert info["node"] == east
    pos, yaw = _seen(obs)
    assert yaw == [0, 0, 0, 0, 0, 255, 0, 0]  # the new node's own views
    assert pos[4] == round(2 * 255 / 8)  # west leads back to the corner
    assert pos[MOVES] == one
    assert _seen(obs, slot=-2)[1] == [255, 0, 0, 255, 0, 0, 0, 0]  # older tokens keep their own
    obs, *_ = env.step(joint_action(4, 3))  # back west onto a collected view: a repeat
    assert _seen(obs)[1] == [255, 0, 0, 255, 0, 0, 0, 0]
    # the paper's state: the bytes stay zero
    off = _env(seen_bits=False)
    obs, _ = off.reset(seed=0, options={"node": corner, "yaw": 0})
    obs, *_ = off.step(joint_action(MOVES, 3))
    assert not any(_seen(obs)[0]) and not any(_seen(obs)[1])


def test_frontier_distance_on_a_hand_graph():
    # a line 0 - 1 - 2 - 3 - 4 (move 0 = +1, move 4 = -1), node 4 the only fresh one; node 5 cut off
    nb = np.full((6, 8), -1)
    for n in range(4):
        nb[n, 0], nb[n + 1, 4] = n + 1, n
    fresh = np.array([False, False, False, False, True, False])
    assert active_env.frontier_distance(nb, fresh).tolist() == [4, 3, 2, 1, 0, active_env.FRONTIER_MOVES]
    assert (active_env.frontier_distance(nb, np.zeros(6, bool)) == active_env.FRONTIER_MOVES).all()


def test_tokens_say_how_far_new_ground_is():
    """active.frontier_bits: per position action, FRONTIER_STEP x the moves from its target to the
    nearest node none of whose views was collected; off: zero."""
    step = active_env.FRONTIER_STEP
    c = FactoredDuelingTransformer.cols(F_DIM)
    env = _env(frontier_bits=True)
    corner = _node(0, 0)
    obs, _ = env.reset(seed=0, options={"node": corner, "yaw": 0})
    row = obs[0, -1, c["frontier"] : c["width"]].tolist()
    nbrs = env.state().home.neighbors[corner]
    # every feasible move leads to a fresh node; stay and the infeasible moves stay on the corner, one move from one
    assert row == [0 if nbrs[d] >= 0 else step for d in range(MOVES)] + [step]
    for node in (_node(1, 0), _node(2, 0), _node(3, 0)):  # walk the bottom row to its end
        obs, _, _, _, info = env.step(joint_action(0, 0))
        assert info["node"] == node
    obs, *_ = env.step(joint_action(4, 0))  # back west onto (2, 0): its neighbours above are still fresh
    row = obs[0, -1, c["frontier"] : c["width"]].tolist()
    assert row[4] == step  # west, (1, 0): collected, but (1, 1) above it is fresh
    assert row[2] == 0  # north, (2, 1): fresh
    assert row[MOVES] == step  # stay on (2, 0)
    obs, _ = _env(frontier_bits=False).reset(seed=0, options={"node": corner, "yaw": 0})
    assert not obs[0, -1, c["frontier"] : c["width"]].any()


def test_epsilon_greedy():
    env = _env()
    torch.manual_seed(0)
    net = build_policy(_cfg(), env.observation_space.shape, 72).eval()
    obs, _ = env.reset(seed=1)
    g = active_env.greedy(net)(obs, env.state())
    rng = np.random.default_rng(0)
    assert all(active_env.epsilon_greedy(net, 0.0, rng)(obs, env.state()) == g for _ in range(5))
    drawn = {active_env.epsilon_greedy(net, 1.0, rng)(obs, env.state()) for _ in range(200)}
    assert len(drawn) > 50 and drawn <= set(range(NUM_ACTIONS))
    for bad in (-0.1, 1.5):
        with pytest.raises(ValueError, match="epsilon"):
            active_env.epsilon_greedy(net, bad, rng)


def test_run_episode_with_the_greedy_network_never_clamps():
    env = _env()
    torch.manual_seed(0)
    net = build_policy(_cfg(), env.observation_space.shape, 72).eval()
    views = env.run_episode(active_env.greedy(net), seed=3)
    assert len(views) == 11 and all(0 <= v < SIDE * SIDE * YAWS for v in views)
    assert env.clamped == 0


# --- rewards ---


def _hand_table(class_counts, dets1=(), dets2=(), probs=None) -> ViewTable:
    """A view table from per-view lists of (box, class, score) per detector."""
    v = len(class_counts)

    def flat(dets):
        dets = list(dets) + [[] for _ in range(v - len(dets))]
        off = np.concatenate([[0], np.cumsum([len(d) for d in dets])]).astype(np.int64)
        rows = [d for per in dets for d in per]
        b = np.array([r[0] for r in rows], np.float32).reshape(-1, 6)
        return b, np.array([r[1] for r in rows], np.int64), np.array([r[2] for r in rows], np.float32), off

    b1, c1, s1, o1 = flat(dets1)
    b2, c2, s2, o2 = flat(dets2)
    counts = np.zeros((v, NUM_CLASSES), np.int32)
    for i, row in enumerate(class_counts):
        counts[i, : len(row)] = row
    return ViewTable(
        features=np.zeros((v, 2), np.float32),
        class_counts=counts,
        det1_boxes=b1,
        det1_classes=c1,
        det1_scores=s1,
        det1_offsets=o1,
        det2_boxes=b2,
        det2_classes=c2,
        det2_scores=s2,
        det2_offsets=o2,
        object_probs=np.zeros((v, 1, NUM_CLASSES), np.float32) if probs is None else np.asarray(probs, np.float32),
    ).validate()


def test_entropy_on_a_hand_sequence():
    assert R.entropy([0, 0, 0]) == 0.0
    assert R.entropy([3, 0, 0]) == 0.0
    assert R.entropy([2, 0, 2]) == pytest.approx(math.log(2))
    assert R.entropy([1, 1, 1, 1]) == pytest.approx(math.log(4))
    assert R.entropy([1, 3]) == pytest.approx(-(0.25 * math.log(0.25) + 0.75 * math.log(0.75)))
    with pytest.raises(ValueError):
        R.entropy([1, -1])
    # views of class counts [1,0], [0,1], [0,1], [2,0], [3,0]: totals [1,0], [1,1], [1,2], [3,2], [6,2]
    table = _hand_table([[1, 0], [0, 1], [0, 1], [2, 0], [3, 0]])
    rew = R.ProposedReward(0.0, 1.0, 0.0, 0.5)
    rew.reset(table)

    def h2(p):
        return -(p * math.log(p) + (1 - p) * math.log(1 - p))

    h = [0.0, 0.0, math.log(2), h2(1 / 3), h2(3 / 5), h2(6 / 8)]
    for t in range(5):
        r, terms = rew.step(t)
        assert terms["entropy"] == pytest.approx(h[t + 1])
        assert r == pytest.approx(h[t + 1] - h[t]) and terms["r_e"] == pytest.approx(h[t + 1] - h[t])
    assert h[5] < h[4]  # a step that makes the class mix less even is penalised


def _brute_force(boxes1, classes1, boxes2, classes2) -> float:
    from lookout.envs.active_objects.map_eval import iou_matrix

    total = 0.0
    for c in set(classes1) & set(classes2):
        a = [b for b, k in zip(boxes1, classes1) if k == c]
        b = [b for b, k in zip(boxes2, classes2) if k == c]
        iou = iou_matrix(np.array(a), np.array(b))
        small, big = (a, b) if len(a) <= len(b) else (b, a)
        best = 0.0
        for perm in itertools.permutations(range(len(big)), len(small)):
            pairs = [(i, j) for i, j in enumerate(perm)] if len(a) <= len(b) else [(j, i) for i, j in enumerate(perm)]
            best = max(best, sum(iou[i, j] for i, j in pairs))
        total += best
    return total


def test_matching_term_against_brute_force():
    rng = np.random.default_rng(1)
    for _ in range(5):
        n1, n2 = int(rng.integers(1, 5)), int(rng.integers(1, 5))
        b1 = np.concatenate([rng.uniform(0, 1.5, (n1, 3)), rng.uniform(0.4, 1.2, (n1, 3))], axis=1)
        b2 = np.concatenate([rng.uniform(0, 1.5, (n2, 3)), rng.uniform(0.4, 1.2, (n2, 3))], axis=1)
        c1, c2 = rng.integers(0, 2, n1), rng.integers(0, 2, n2)
        got = R.matched_iou(b1, c1, b2, c2)
        assert got == pytest.approx(_brute_force(list(b1), list(c1), list(b2), list(c2)), abs=1e-9)
    # a case where greedy (best pair first) is not optimal: 0.6 + 0 < 0.5 + 0.5
    unit = [0, 0, 0, 1, 1, 1]
    a = np.array([unit, [0.3, 0, 0, 1, 1, 1]], float)
    b = np.array([[0.15, 0, 0, 1, 1, 1], [-0.3, 0, 0, 1, 1, 1]], float)
    assert R.matched_iou(a, [0, 0], b, [0, 0]) == pytest.approx(_brute_force(list(a), [0, 0], list(b), [0, 0]))
    assert R.matched_iou(a, [0, 0], b, [1, 1]) == 0.0  # classes never match across


def test_proposed_reward_on_a_hand_view_set():
    u = [0, 0, 0, 1, 1, 1]  # unit cube at the origin
    half = [0.5, 0, 0, 1, 1, 1]  # shifted half a side: IoU 1/3
    table = _hand_table(
        [[2, 1], [0, 0], [1, 0]],
        dets1=[[(u, 0, 0.9), (half, 1, 0.9), (u, 1, 0.2)], [(u, 0, 0.9)], [(u, 0, 0.9)]],
        dets2=[[(u, 0, 0.8), (u, 1, 0.9)], [(u, 0, 0.9)], [(u, 1, 0.9)]],
    )
    lk, le, lp = 0.1, 2.0, 3.0
    rew = R.ProposedReward(lk, le, lp, score_threshold=0.5)
    rew.reset(table)
    # view 0: n = 3; agreement = IoU(u, u) for class 0 + IoU(half, u) for class 1 (the 0.2 box is dropped)
    assert R.agreement(table, 0, 0.5) == pytest.approx(1.0 + 1 / 3)
    assert R.agreement(table, 0, 0.1) == pytest.approx(2.0)  # the low box now matches class 1 exactly
    peeked = [rew.peek(v) for v in range(3)]
    r, t = rew.step(0)
    assert r == peeked[0]
    assert rew.peek(1) == peeked[1] and rew.peek(0) == 0.0  # view 0 is collected now
    h0 = -(2 / 3 * math.log(2 / 3) + 1 / 3 * math.log(1 / 3))
    assert (t["n_t"], t["r_k"]) == (3.0, pytest.approx(0.3))
    assert t["r_e"] == pytest.approx(le * h0)
    assert t["r_p"] == pytest.approx(-lp * (4 / 3) / 3)
    assert r == pytest.approx(0.3 + le * h0 - lp * 4 / 9)
    # view 1: no ground-truth objects, so r_p = 0 even though the detectors agree
    r, t = rew.step(1)
    assert (r, t["n_t"], t["r_p"], t["agreement"]) == (0.0, 0.0, 0.0, 0.0)
    # view 2: class 0 once more; the detectors disagree on the class: no agreement
    r, t = rew.step(2)
    h1 = R.entropy([3, 1])
    assert t["r_p"] == 0.0 and r == pytest.approx(lk * 1 + le * (h1 - h0))
    # a repeat earns nothing and leaves H unchanged
    r, t = rew.step(0)
    assert r == 0.0 and t["repeat"] == 1.0 and t["r_k"] == 0.0
    assert R.entropy(rew.counts) == pytest.approx(h1)
    with pytest.raises(ValueError):
        rew.step(3)
    with pytest.raises(ValueError):
        rew.peek(3)


def test_semantic_curiosity_on_hand_probs():
    p = np.zeros((5, 2, NUM_CLASSES), np.float32)
    p[0, 0, 1] = 1.0  # object 0 seen as class 1
    p[1, 0, 1] = 1.0
    p[2, 0, 3] = 1.0  # ... as class 3 against a majority of 1: inconsistent
    p[2, 1, 4] = 1.0  # object 1's first sighting: 0
    p[3, 0, 3] = 1.0  # history 1, 1, 3: majority 1 -> inconsistent again
    p[3, 1, 4] = 1.0  # consistent
    p[4, 0, [3, 1]] = [0.6, 0.4]  # history 1, 1, 3, 3: tie -> lowest class (1); argmax 3 -> inconsistent
    table = _hand_table([[0]] * 5, probs=p)
    rew = R.SemanticCuriosityReward()
    rew.reset(table)
    got = []
    for v in range(5):
        ahead = [rew.peek(u) for u in range(5)]  # what each view would pay now: changes nothing
        got.append(rew.step(v)[0])
        assert ahead[v] == got[-1]
    assert got == [0.0, 0.0, 1.0, 1.0, 1.0]
    assert rew.peek(2) == rew.step(2)[0] == 0.0  # a repeat


def test_divergency_3d_on_hand_probs():
    c = NUM_CLASSES
    a = np.full(c, 1.0 / c)
    b = np.zeros(c)
    b[0], b[1:] = 0.5, 0.5 / (c - 1)
    p = np.zeros((3, 1, c), np.float32)
    p[0, 0], p[1, 0], p[2, 0] = a, b, a
    table = _hand_table([[0]] * 3, probs=p)
    rew = R.Divergency3DReward()
    rew.reset(table)

    def skl(x, y):
        return float(np.sum(x * np.log(x / y)) + np.sum(y * np.log(y / x)))

    assert rew.step(0)[0] == 0.0  # first sighting
    want = skl(b.astype(np.float32), a.astype(np.float32))
    assert rew.peek(1) == pytest.approx(want, rel=1e-5)
    assert rew.peek(1) == rew.step(1)[0]  # the peek changed nothing, and is what the step pays
    assert rew.peek(1) == 0.0  # a repeat now
    mean = (a.astype(np.float32) + b.astype(np.float32)) / 2
    assert rew.step(2)[0] == pytest.approx(skl(a.astype(np.float32), mean), rel=1e-5)
    assert R.symmetric_kl(a, a) == pytest.approx(0.0, abs=1e-12)


def test_env_reward_choice_and_terms():
    env = _env(reward="semantic_curiosity")
    env.reset(seed=0)
    _, _, _, _, info = env.step(0)
    assert "inconsistent" in info
    with pytest.raises(ValueError, match="active.reward"):
        _env(reward="curious")
    env = _env(lambda_k=1.0, lambda_e=0.0, lambda_p=0.0)
    _, info = env.reset(seed=0, options={"node": 0, "yaw": 0})
    _, r, _, _, info = env.step(joint_action(MOVES, 0))  # the start view again: a repeat
    assert r == 0.0 and info["repeat"] == 1.0 and info["collected"] == 1
    _, r, _, _, info = env.step(joint_action(MOVES, 1))
    hv, table = synthetic_home(5)
    assert r == pytest.approx(float(table.class_counts[1].sum())) and info["collected"] == 2
    assert len(CLASSES) == NUM_CLASSES


# --- heuristics ---


def _run(env, policy, seed=0, options=None):
    rng = np.random.default_rng(seed)
    views = env.run_episode(H.bind(policy, rng), seed=0, options=options)
    return views, env.state()


def test_random_heuristic_is_uniform_over_joint_actions():
    env = _env(episode_steps=30)
    st = env.reset(seed=0)[1]
    rng = np.random.default_rng(0)
    acts = [H.random_policy(env.state(), rng) for _ in range(2000)]
    assert st is not None and min(acts) == 0 and max(acts) == 71 and len(set(acts)) == 72
    views, _ = _run(env, H.random_policy)
    assert len(views) == 31


def test_unidirectional_keeps_its_direction_until_an_obstacle():
    env = _env(episode_steps=12)
    views, st = _run(env, H.unidirectional, options={"node": _node(0, 0), "yaw": 0})
    nodes, yaws = [v // YAWS for v in views], [v % YAWS for v in views]
    assert env.clamped == 0  # it only ever chooses feasible moves
    moves = [(nodes[i], nodes[i + 1]) for i in range(len(nodes) - 1)]
    dirs = [int(np.flatnonzero(st.home.neighbors[a] == b)[0]) for a, b in moves]
    assert all(yaws[i + 1] == dirs[i] for i in range(len(dirs)))  # camera along the motion
    for i in range(1, len(dirs)):
        if dirs[i] != dirs[i - 1]:  # it turned: only because the old direction was blocked
            assert st.home.neighbors[nodes[i], dirs[i - 1]] < 0
    assert len(set(dirs)) >= 2  # a 4 x 4 grid forces turns within 12 steps


def test_max_distance_covers_the_grid():
    env = _env(episode_steps=25)
    start = {"node": _node(0, 0), "yaw": 0}
    cover = {}
    for name in H.HEURISTICS:
        cover[name] = []
        for seed in range(5):
            _, st = _run(env, H.make_heuristic(name), seed=seed, options=start)
            cover[name].append(len(st.visited))
            if name != "random":
                assert env.clamped == 0  # only feasible moves
    assert cover["max_distance"] == [16] * 5  # all of a 4 x 4 grid in 25 steps, every seed
    assert max(cover["random"]) < 16 and np.mean(cover["random"]) < np.mean(cover["unidirectional"])
    assert H.bfs(env.state().home.neighbors, [_node(0, 0)])[_node(3, 3)] == 3  # diagonals: 3 hops corner to corner


def test_make_heuristic():
    assert [callable(H.make_heuristic(n)) for n in H.HEURISTICS] == [True] * 3
    with pytest.raises(ValueError, match="unknown heuristic"):
        H.make_heuristic("spiral")


def test_reward_oracle_takes_the_best_next_view_and_changes_nothing():
    import copy

    env = _env()
    env.reset(seed=0, options={"node": _node(1, 1), "yaw": 0})
    oracle = H.RewardOracle(env.reward_fn)
    rng = np.random.default_rng(0)
    for _ in range(6):
        seen_before = set(env.reward_fn.seen)
        best = max(copy.deepcopy(env).step(a)[1] for a in range(NUM_ACTIONS))
        a = oracle(env.state(), rng)
        assert env.reward_fn.seen == seen_before  # read, not changed
        _, r, *_ = env.step(a)
        assert r == pytest.approx(best)
