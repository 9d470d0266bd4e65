"""Env ``active_objects``: where to move and point the depth camera, for ``active.episode_steps``
steps in one home, so the views collected fine-tune the detector best (paper §III).

- State: (grid node, yaw index). ``reset(seed)`` picks the home (``active.home``, or the split's
  training homes: ``seed % 2`` when a seed is given, the other one than last time otherwise) and a
  random start node and yaw (``options={"node": n, "yaw": j}`` fixes them, e.g. the same start for
  every policy of an eval); the start view is collected (the robot's camera sees it before the
  first action), unrewarded.
- Action: ``Discrete(72)``, ``a = a_p * 8 + a_a`` (views.joint_action): a_p < 8 moves to
  ``neighbors[node, a_p]``, a_p = 8 stays; an infeasible move (-1, a collision) stays instead and
  is counted in ``info["clamped"]``; the camera then looks along yaw a_a. With
  ``active.relative_yaw`` a_a is a turn instead: from the move's heading after a move, from the
  current yaw after stay or a blocked move (target_pose), so "look along the motion" is one angle
  action in every home and every direction, as eq. 2's sum of a position and an angle advantage
  can express it; absolute yaws let a policy learn which compass directions held furniture in its
  training homes. View ``v = node * 8 + yaw`` is collected and rewarded (rewards.py,
  ``active.reward``).
- Observation: uint8 (1, k, T), the tokens of the last k collected views, oldest first, newest
  last, laid out as :class:`lookout.networks.FactoredDuelingTransformer` reads them
  (``FactoredDuelingTransformer.cols``): features, pose x / y, yaw one-hot, slot valid, the 9
  feasibility bits of the view's node, and what had been collected once the view was: per
  position action the fraction of its target node's 8 views (an infeasible move's target is this
  node, where it stays), per yaw whether this node's view is (with relative_yaw: per turn from the
  view's own yaw, the view stay would collect). ``active.seen_bits=false`` leaves
  those 17 zero (the paper's state, which cannot tell a new view from a repeat). With
  ``active.frontier_bits``, 9 more bytes per token: per position action, the moves from its target
  to the nearest node with none of its views collected (frontier_distance), so a policy can head for
  new ground once every neighbour has been seen; off: zero. Slots before the first view of an
  episode are zero (invalid).
- Features are standardised per home (each dimension's mean and std over that home's views; the
  encoder is frozen and unsupervised statistics carry no labels) and quantised at the network's
  fixed step: ``q = round(z / FEATURE_STEP + FEATURE_ZERO)``, clipped to 0..255 (|z| > 4 saturates).
- Truncated after ``active.episode_steps`` steps, never terminated.

The per-view quantities come from ``pipeline.load_home_and_table`` (``lookout prepare --task
active_objects``); tests pass their own ``tables=[(HomeViews, ViewTable), ...]``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np

from lookout.config import Config
from lookout.envs.active_objects.rewards import make_reward
from lookout.envs.active_objects.views import (
    MOVES,
    NUM_ACTIONS,
    POSITION_ACTIONS,
    SPLITS,
    YAWS,
    HomeViews,
    ViewTable,
    bfs,
    joint_action,
    split_action,
)
from lookout.networks import FactoredDuelingTransformer as Net

STAY = MOVES


@dataclasses.dataclass
class EnvState:
    """What a heuristic policy sees (heuristics.py): the home and the robot's pose history."""

    home: HomeViews
    node: int
    yaw: int
    step: int  # steps taken in this episode
    start_node: int
    visited: set[int]  # nodes stood on this episode (the start included)
    views: list[int]  # views collected, in order (the start view first; repeats included)
    last_move: int  # the last move direction that changed the node, -1 before any
    ret: float = 0.0  # the episode's return so far (the start view earns none)
    relative_yaw: bool = False  # the env's active.relative_yaw: how a_a reads (target_pose, joint_for)


def moves(home: HomeViews, node: int, a_p: int) -> bool:
    """Whether position action ``a_p`` leaves ``node`` (a feasible move; stay and a blocked move do not)."""
    return a_p != STAY and bool(home.neighbors[node, a_p] >= 0)


def target_pose(home: HomeViews, node: int, yaw: int, a: int, relative_yaw: bool) -> tuple[int, int]:
    """The (node, yaw) joint action ``a`` leads to from (node, yaw): the env's one action rule.
    a_p moves as :func:`position_targets`; a_a is the absolute yaw, or with ``relative_yaw`` the
    turn from the move's heading (a feasible move) or from ``yaw`` (stay, and a blocked move, which
    is executed as stay)."""
    a_p, a_a = split_action(a)
    target = int(position_targets(home, node)[a_p])
    if not relative_yaw:
        return target, a_a
    return target, (a_a + (a_p if moves(home, node, a_p) else yaw)) % YAWS


def joint_for(state: EnvState, a_p: int, yaw: int) -> int:
    """The joint action that takes position action ``a_p`` and leaves the camera at absolute
    ``yaw`` (what the heuristics mean), in the env's reading of a_a (target_pose's inverse)."""
    if not state.relative_yaw:
        return joint_action(a_p, yaw)
    return joint_action(a_p, (yaw - (a_p if moves(state.home, state.node, a_p) else state.yaw)) % YAWS)


def position_targets(home: HomeViews, node: int) -> np.ndarray:
    """The node each of the 9 position actions leads to from ``node`` (the env's one motion rule):
    a move's neighbour; ``node`` itself for stay and for an infeasible move, executed as stay."""
    t = np.append(home.neighbors[node], node)
    return np.where(t >= 0, t, node)


#: frontier bytes: FRONTIER_STEP per move, so FRONTIER_MOVES or more moves saturate at 255
FRONTIER_MOVES = 16
FRONTIER_STEP = 256 // FRONTIER_MOVES


def frontier_distance(neighbors: np.ndarray, fresh: np.ndarray) -> np.ndarray:
    """Moves from every node to the nearest ``fresh`` node over the ``neighbors`` graph ((G, 8), -1 =
    no move), capped at FRONTIER_MOVES (also where no fresh node is reachable)."""
    d = bfs(neighbors, np.flatnonzero(fresh))
    return np.where((d < 0) | (d > FRONTIER_MOVES), FRONTIER_MOVES, d)


class HomeTokens:
    """One home's per-view token rows (everything but the slot-valid byte), precomputed once."""

    def __init__(self, home: HomeViews, table: ViewTable):
        if len(table.features) != home.num_views:
            raise ValueError(
                f"home {home.home}: the view table has {len(table.features)} views, the home {home.num_views}"
            )
        self.home, self.table = home, table
        f = table.features.shape[1]
        self.cols = Net.cols(f)
        self.rows = np.zeros((home.num_views, self.cols["width"]), np.uint8)
        self.rows[:, :f] = quantise_features(standardise(table.features))
        xy = home.nodes.astype(np.float64)
        lo, span = xy.min(axis=0), np.maximum(np.ptp(xy, axis=0), 1e-9)
        q = np.rint((xy - lo) / span * 255.0).astype(np.uint8)  # (G, 2)
        feas = np.concatenate([home.neighbors >= 0, np.ones((home.num_nodes, 1), bool)], axis=1)  # (G, 9)
        node = np.arange(home.num_views) // YAWS
        yaw = np.arange(home.num_views) % YAWS
        c = self.cols
        self.rows[:, c["x"] : c["x"] + 2] = q[node]
        self.rows[np.arange(home.num_views), c["yaw"] + yaw] = 255
        self.rows[:, c["valid"]] = 255
        self.rows[:, c["feasible"] : c["feasible"] + POSITION_ACTIONS] = feas[node].astype(np.uint8) * 255


def standardise(features: np.ndarray) -> np.ndarray:
    """Per-dimension z-scores over the rows (a constant dimension becomes 0)."""
    f = np.asarray(features, np.float64)
    std = f.std(axis=0)
    return (f - f.mean(axis=0)) / np.where(std > 1e-9, std, 1.0)


def quantise_features(z: np.ndarray) -> np.ndarray:
    """z-scores -> uint8 at the network's fixed step (the inverse of its ``decode``, within half a step)."""
    q = np.rint(np.asarray(z, np.float64) / Net.FEATURE_STEP + Net.FEATURE_ZERO)
    return np.clip(q, 0, 255).astype(np.uint8)


def dequantise_features(q: np.ndarray) -> np.ndarray:
    return (np.asarray(q, np.float64) - Net.FEATURE_ZERO) * Net.FEATURE_STEP


def _load(cfg: Config) -> list[tuple[HomeViews, ViewTable]]:
    from lookout.envs.active_objects import pipeline

    a = cfg.active
    if a.split not in SPLITS:
        raise ValueError(f"active.split {a.split} is not one of {sorted(SPLITS)}")
    homes = (a.home,) if a.home else SPLITS[a.split][1]
    return [pipeline.load_home_and_table(a, a.split, h) for h in homes]


class ActiveObjectsEnv(gym.Env):
    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, cfg: Config, tables: Sequence[tuple[HomeViews, ViewTable]] | None = None):
        a = cfg.active
        if a.window < 1:
            raise ValueError(f"active.window must be >= 1, got {a.window}")
        if a.episode_steps < 1:
            raise ValueError(f"active.episode_steps must be >= 1, got {a.episode_steps}")
        pairs = list(tables) if tables is not None else _load(cfg)
        if not pairs:
            raise ValueError("no homes to run in")
        self.homes = [HomeTokens(h, t) for h, t in pairs]
        widths = {h.rows.shape[1] for h in self.homes}
        if len(widths) != 1:
            raise ValueError(f"the homes' view tables have different feature sizes: token widths {sorted(widths)}")
        self.window, self.episode_steps = int(a.window), int(a.episode_steps)
        self.token_width = widths.pop()
        self.observation_space = gym.spaces.Box(0, 255, (1, self.window, self.token_width), np.uint8)
        self.action_space = gym.spaces.Discrete(NUM_ACTIONS)
        self.reward_fn = make_reward(a)
        self.seen_bits, self.frontier_bits = bool(a.seen_bits), bool(a.frontier_bits)
        self.relative_yaw = bool(a.relative_yaw)
        self.home_index = -1
        self.cur: HomeTokens = self.homes[0]
        self.frame = np.zeros(self.observation_space.shape, np.uint8)
        self.st: EnvState | None = None
        self.clamped = 0

    # --- gymnasium API ---
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        n = len(self.homes)
        self.home_index = seed % n if seed is not None else (self.home_index + 1) % n
        self.cur = self.homes[self.home_index]
        home = self.cur.home
        node = int(self.np_random.integers(home.num_nodes))
        yaw = int(self.np_random.integers(YAWS))
        opts = dict(options or {})
        node, yaw = int(opts.pop("node", node)), int(opts.pop("yaw", yaw))
        if opts:
            raise ValueError(f"unknown reset options {sorted(opts)} (known: node, yaw)")
        if not (0 <= node < home.num_nodes and 0 <= yaw < YAWS):
            raise ValueError(f"start node {node} / yaw {yaw} out of range (home {home.home}: {home.num_nodes} nodes)")
        self.reward_fn.reset(self.cur.table)
        self.frame[:] = 0
        self.clamped = 0
        v = home.view(node, yaw)
        self.st = EnvState(home, node, yaw, 0, node, {node}, [v], -1, relative_yaw=self.relative_yaw)
        self._collect(v)
        return self.frame.copy(), self._info(v, {})

    def step(self, action):
        if self.st is None:
            raise ValueError("reset() before step()")
        try:
            a = int(action)
        except (TypeError, ValueError):
            raise ValueError(f"action must be an integer 0..{NUM_ACTIONS - 1}, got {action!r}") from None
        a_p, _ = split_action(a)
        st = self.st
        if moves(st.home, st.node, a_p):
            st.last_move = a_p
        elif a_p != STAY:
            self.clamped += 1  # a collision: the move is executed as stay
        node, yaw = target_pose(st.home, st.node, st.yaw, a, self.relative_yaw)
        st.node, st.yaw, st.step = node, yaw, st.step + 1
        st.visited.add(node)
        v = st.home.view(node, yaw)
        st.views.append(v)
        reward, terms = self._collect(v)
        st.ret += float(reward)
        truncated = st.step >= self.episode_steps
        return self.frame.copy(), float(reward), False, truncated, self._info(v, terms)

    def close(self) -> None:
        pass

    # --- helpers ---
    def _collect(self, v: int) -> tuple[float, dict[str, float]]:
        out = self.reward_fn.step(v)
        self.frame[0, :-1] = self.frame[0, 1:]
        self.frame[0, -1] = self.cur.rows[v]
        c = self.cur.cols
        if self.seen_bits or self.frontier_bits:
            seen = self._collected()
            if self.seen_bits:
                self.frame[0, -1, c["seen"] : c["frontier"]] = self._seen_bytes(v // YAWS, v % YAWS, seen)
            if self.frontier_bits:
                self.frame[0, -1, c["frontier"] : c["width"]] = self._frontier_bytes(v // YAWS, seen)
        return out

    def _collected(self) -> np.ndarray:
        """(G, 8) bool: which views of this home the reward's record holds as collected."""
        home = self.cur.home
        seen = np.zeros(home.num_views, bool)
        seen[list(self.reward_fn.seen)] = True
        return seen.reshape(home.num_nodes, YAWS)

    def _seen_bytes(self, node: int, yaw: int, seen: np.ndarray) -> np.ndarray:
        """The 17 collected bytes of the token of view (node, yaw) (Net.cols: 9 position actions, 8
        yaws; with relative_yaw, yaw bit j is the view stay + a_a = j would collect)."""
        home = self.cur.home
        frac = seen[position_targets(home, node)].mean(axis=1)
        bits = np.roll(seen[node], -yaw) if self.relative_yaw else seen[node]
        return np.concatenate([np.rint(frac * 255.0), bits * 255.0]).astype(np.uint8)

    def _frontier_bytes(self, node: int, seen: np.ndarray) -> np.ndarray:
        """Per position action, the moves from its target to the nearest node with none of its views
        collected, at FRONTIER_STEP per move (255: FRONTIER_MOVES or more, or no such node left)."""
        home = self.cur.home
        dist = frontier_distance(home.neighbors, ~seen.any(axis=1))
        d = dist[position_targets(home, node)]
        return np.minimum(d * FRONTIER_STEP, 255).astype(np.uint8)

    def _info(self, v: int, terms: dict[str, float]) -> dict[str, Any]:
        st = self.st
        assert st is not None
        return {
            "home": st.home.home,
            "view": v,
            "node": st.node,
            "yaw": st.yaw,
            "collected": len(self.reward_fn.seen),  # distinct views so far, the start view included
            "clamped": self.clamped,
            **terms,
        }

    def state(self) -> EnvState:
        if self.st is None:
            raise ValueError("reset() first")
        return self.st

    def run_episode(
        self, act: Callable[[np.ndarray, EnvState], int], seed: int | None = None, options: dict | None = None
    ) -> list[int]:
        """One whole episode with ``act(obs, state) -> joint action``; the views collected, in order
        (the start view first, then one per step; repeats included)."""
        obs, _ = self.reset(seed=seed, options=options)
        done = False
        while not done:
            obs, _, terminated, truncated, _ = self.step(act(obs, self.state()))
            done = terminated or truncated
        return list(self.state().views)


def greedy(policy) -> Callable[[np.ndarray, EnvState], int]:
    """``act`` for :meth:`ActiveObjectsEnv.run_episode` from a Q-network (obs -> Q-values): its argmax."""
    import torch

    def act(obs: np.ndarray, state: EnvState) -> int:
        with torch.no_grad():
            return int(policy(torch.from_numpy(obs[None])).argmax(dim=1)[0])

    return act


def epsilon_greedy(policy, epsilon: float, rng: np.random.Generator) -> Callable[[np.ndarray, EnvState], int]:
    """:func:`greedy`, but a uniform joint action with probability ``epsilon`` (drawn from ``rng``)."""
    if not 0.0 <= epsilon <= 1.0:
        raise ValueError(f"epsilon must be in [0, 1], got {epsilon}")
    g = greedy(policy)
    return lambda obs, state: int(rng.integers(NUM_ACTIONS)) if rng.random() < epsilon else g(obs, state)
