"""The heuristic baselines of §IV-B as policies ``(state, rng) -> joint action`` over the env's
:class:`~lookout.envs.active_objects.env.EnvState`:

- ``random``: uniform over the 72 joint actions (the env executes an infeasible move as stay).
- ``unidirectional``: keep the current move direction until the next node along it is blocked,
  then turn to a feasible direction other than the blocked one (uniformly among them, straight
  back only when nothing else is open); the camera looks along the motion (direction d and yaw d
  share the 45-degree convention).
- ``max_distance``: head for the node farthest (in grid hops, BFS) from every node visited so far,
  along a shortest path; a new target once it is reached or visited; with everything visited, the
  node farthest from the current one. Camera along the motion.

Not a baseline of the paper: ``reward_oracle`` (:class:`RewardOracle`) takes, at every step, the
action whose next view earns the most of the env's own reward (eq. 6 for ``proposed``), from
ground truth no robot has. It bounds what a one-step-greedy policy on that reward collects, and
so tests whether the reward tracks the detector's gain at all (docs/active-objects.md).

A robot with no feasible move at all stays and turns its camera one step, so it still collects.
Use :func:`bind` to run one with :meth:`ActiveObjectsEnv.run_episode`.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from lookout.envs.active_objects.env import STAY, EnvState, joint_for, target_pose
from lookout.envs.active_objects.views import MOVES, NUM_ACTIONS, YAWS, bfs

Heuristic = Callable[[EnvState, np.random.Generator], int]


def feasible_moves(state: EnvState) -> np.ndarray:
    return np.flatnonzero(state.home.neighbors[state.node] >= 0)


def _turn_in_place(state: EnvState) -> int:
    return joint_for(state, STAY, (state.yaw + 1) % YAWS)


def _move(state: EnvState, d: int) -> int:
    return joint_for(state, int(d), int(d))  # camera along the motion


def random_policy(state: EnvState, rng: np.random.Generator) -> int:
    # a uniform (position, absolute yaw): the same draws give the same views in either a_a reading
    a_p, yaw = divmod(int(rng.integers(NUM_ACTIONS)), YAWS)
    return joint_for(state, a_p, yaw)


def unidirectional(state: EnvState, rng: np.random.Generator) -> int:
    moves = feasible_moves(state)
    if len(moves) == 0:
        return _turn_in_place(state)
    d = state.last_move
    if d >= 0 and state.home.neighbors[state.node, d] >= 0:
        return _move(state, d)
    if d < 0:
        return _move(state, int(rng.choice(moves)))
    # a new direction: not the blocked one, and not straight back while another is open (turning
    # back at once would pace one corridor to and fro over the same views)
    for pool in (moves[(moves != d) & (moves != (d + 4) % MOVES)], moves[moves != d], moves):
        if len(pool):
            return _move(state, int(rng.choice(pool)))
    raise AssertionError("unreachable: moves is not empty")


class MaxDistance:
    """``max_distance``: keeps its target between calls; a new episode (step 0) forgets it."""

    def __init__(self) -> None:
        self.target = -1

    def __call__(self, state: EnvState, rng: np.random.Generator) -> int:
        nb = state.home.neighbors
        if state.step == 0 or self.target in state.visited or self.target >= nb.shape[0]:
            self.target = self._new_target(state, rng)
        if self.target < 0 or self.target == state.node:
            return _turn_in_place(state)
        to_target = bfs(nb, [self.target])
        here = to_target[state.node]
        steps = [d for d in range(MOVES) if nb[state.node, d] >= 0 and to_target[nb[state.node, d]] == here - 1]
        if not steps:  # unreachable target (another component of the graph)
            self.target = -1
            return _turn_in_place(state)
        return _move(state, int(rng.choice(steps)))

    @staticmethod
    def _new_target(state: EnvState, rng: np.random.Generator) -> int:
        nb = state.home.neighbors
        reach = bfs(nb, [state.node])
        dist = bfs(nb, state.visited)
        dist[reach < 0] = -1
        if dist.max() <= 0:  # everything reachable visited: go as far as possible from here
            dist = reach
        if dist.max() <= 0:
            return -1
        return int(rng.choice(np.flatnonzero(dist == dist.max())))


class RewardOracle:
    """``reward_oracle``: the joint action whose view earns the most of ``reward_fn`` now (ties
    broken by the rng); ``reward_fn`` is the env's own, read, never changed."""

    def __init__(self, reward_fn) -> None:
        self.reward_fn = reward_fn

    def __call__(self, state: EnvState, rng: np.random.Generator) -> int:
        reward: dict[int, float] = {}  # per view: a clamped move sees what stay sees
        best, actions = -np.inf, []
        for a in range(NUM_ACTIONS):
            v = state.home.view(*target_pose(state.home, state.node, state.yaw, a, state.relative_yaw))
            if v not in reward:
                reward[v] = self.reward_fn.peek(v)
            r = reward[v]
            if r > best + 1e-12:
                best, actions = r, [a]
            elif r >= best - 1e-12:
                actions.append(a)
        return int(rng.choice(actions))


def make_heuristic(name: str) -> Heuristic:
    """A fresh heuristic policy by name (``HEURISTICS``)."""
    if name == "random":
        return random_policy
    if name == "unidirectional":
        return unidirectional
    if name == "max_distance":
        return MaxDistance()
    raise ValueError(f"unknown heuristic {name!r}; known: {', '.join(HEURISTICS)}")


HEURISTICS = ("random", "unidirectional", "max_distance")


def bind(policy: Heuristic, rng: np.random.Generator) -> Callable[[np.ndarray, EnvState], int]:
    """``act(obs, state)`` for :meth:`ActiveObjectsEnv.run_episode` from a heuristic and its rng."""
    return lambda obs, state: policy(state, rng)
