"""n-step transitions formed on the actor (Ape-X): R = sum_{i<k} gamma^i r_{t+i}, bootstrap
factor gamma^k, where k = n unless the episode ended sooner."""

from __future__ import annotations

import collections
from typing import NamedTuple

import numpy as np


class Transition(NamedTuple):
    observation: np.ndarray
    action: int
    reward: float
    next_observation: np.ndarray
    done: bool
    terminated: bool
    discount: float
    guide: np.ndarray | None = None  # planner targets at `observation` (guided Q-learning)
    q_sa: float = 0.0  # the acting network's Q(s_t, a_t), taken when it chose a_t
    obs_id: int = -1  # frame ids of observation / next_observation (each frame is sent once)
    next_obs_id: int = -1
    priority: float = 0.0  # |n-step TD error|, set by with_priority once max Q(s_{t+k}) is known

    def with_priority(self, bootstrap: float) -> Transition:
        """Ape-X initial priority |R + gamma^k (1 - terminated) max_a Q(s_{t+k}, a) - Q(s_t, a_t)|."""
        target = self.reward + self.discount * (0.0 if self.terminated else bootstrap)
        return self._replace(priority=abs(target - self.q_sa))


class NStep:
    """Per-environment sliding window of the last n steps."""

    def __init__(self, n: int, gamma: float):
        self.n, self.gamma = n, gamma
        self._buf: collections.deque[tuple] = collections.deque()

    def push(
        self,
        obs: np.ndarray,
        action: int,
        reward: float,
        next_obs: np.ndarray,
        terminated: bool,
        truncated: bool,
        guide: np.ndarray | None = None,
        q_sa: float = 0.0,
        obs_id: int = -1,
        next_obs_id: int = -1,
    ) -> list[Transition]:
        """Add one step; return the transitions it completes (one, or all pending at episode end)."""
        self._buf.append((obs, action, reward, guide, q_sa, obs_id))
        done = terminated or truncated
        out: list[Transition] = []
        while self._buf and (done or len(self._buf) == self.n):
            k = len(self._buf)
            ret = sum(self.gamma**i * step[2] for i, step in enumerate(self._buf))
            o, a, _, g, q, oid = self._buf.popleft()
            out.append(
                Transition(
                    o,
                    a,
                    float(ret),
                    next_obs,
                    done,
                    terminated,
                    float(self.gamma**k),
                    g,
                    q,
                    obs_id=oid,
                    next_obs_id=next_obs_id,
                )
            )
            if not done:
                break
        return out

    def clear(self) -> None:
        self._buf.clear()


def apex_epsilons(num_slots: int, eps: float, alpha: float) -> np.ndarray:
    """Ape-X exploration ladder: eps_i = eps ** (1 + alpha * i / (N - 1)), i = 0..N-1."""
    if num_slots <= 1:
        return np.full(max(num_slots, 1), eps)
    i = np.arange(num_slots)
    return eps ** (1.0 + alpha * i / (num_slots - 1))
