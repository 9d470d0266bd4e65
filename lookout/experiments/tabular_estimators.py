"""Vectorized tabular Q-learning, Double Q, Clipped Double Q and trimmed Q (AC-CDQ).

Every array carries a leading run axis R, so many independent learners step at once in numpy.
The bootstrap estimators take the next state's action values of the R runs, shape (R, A):

- Q-learning:          v = max_a Q(s', a)
- Double Q:            v = Q^U(s', a*),                     a* = argmax_a Q^P(s', a)
- Clipped double Q:    v = min(Q^U(s', a*), Q^P(s', a*)),   a* = argmax_a Q^P(s', a)
- Trimmed (AC-CDQ):    v = min(Q^U(s', a*_C), max_a Q^P(s', a)),
                       a*_C = argmax_{a in N^C} Q^P(s', a),  N^C = top-C actions of Q^U(s', .)

(Jiang, Xie and Yang, AAAI 2021; the "trimmed Q-learning" of Ali et al. 2023). With C = |A|,
a*_C = a* and max_a Q^P(s', a) = Q^P(s', a*), so trimmed is clipped double Q exactly; with
C = 1 it is min(max Q^U, max Q^P). Q^P is the estimator being updated, chosen at random per
update; Q^U is the other one. The update is
``Q^P(s, a) += alpha * (r + gamma * (1 - terminal) * v - Q^P(s, a))``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

METHODS = ("q", "double_q", "clipped_double_q", "trimmed")


def _take(q: np.ndarray, a: np.ndarray) -> np.ndarray:
    """q[r, a[r]] for each run r."""
    return np.take_along_axis(q, a[:, None], axis=1)[:, 0]


def q_value(q: np.ndarray) -> np.ndarray:
    """Q-learning bootstrap: max_a Q(s', a). q: (R, A) -> (R,)."""
    return q.max(axis=1)


def double_q_value(qp: np.ndarray, qu: np.ndarray) -> np.ndarray:
    """Double Q bootstrap: Q^U(s', argmax_a Q^P(s', a))."""
    return _take(qu, qp.argmax(axis=1))


def clipped_double_q_value(qp: np.ndarray, qu: np.ndarray) -> np.ndarray:
    """Clipped double Q bootstrap: min(Q^U(s', a*), Q^P(s', a*)), a* = argmax_a Q^P(s', a)."""
    a_star = qp.argmax(axis=1)
    return np.minimum(_take(qu, a_star), _take(qp, a_star))


def candidate_mask(qu: np.ndarray, c: int) -> np.ndarray:
    """Boolean (R, A): the top-c actions of qu per run (ties broken towards the lower index)."""
    order = np.argsort(-qu, axis=1, kind="stable")[:, :c]
    mask = np.zeros(qu.shape, dtype=bool)
    np.put_along_axis(mask, order, True, axis=1)
    return mask


def trimmed_value(qp: np.ndarray, qu: np.ndarray, c: int) -> np.ndarray:
    """Trimmed (AC-CDQ) bootstrap: min(Q^U(s', a*_C), max_a Q^P(s', a)), a*_C the best of
    the top-c actions of Q^U under Q^P."""
    if not 1 <= c <= qp.shape[1]:
        raise ValueError(f"candidates must be in [1, {qp.shape[1]}], got {c}")
    a_c = np.where(candidate_mask(qu, c), qp, -np.inf).argmax(axis=1)
    return np.minimum(_take(qu, a_c), qp.max(axis=1))


@dataclass
class TabularLearner:
    """R independent tabular learners of one method over S states and A actions.

    ``q`` has shape (R, S, A, E) with E = 1 estimator for Q-learning and 2 otherwise. The
    learning rate of an entry is 1 / n^lr_exp, n counting that estimator's updates of (s, a);
    the behaviour policy is epsilon-greedy on the mean of the estimators with
    epsilon = 1 / sqrt(n(s)), n(s) the visits to s including the current one.
    """

    method: str
    runs: int
    states: int
    actions: int
    gamma: float = 0.95
    lr_exp: float = 0.8
    candidates: int = 2

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"unknown method {self.method!r}; known: {', '.join(METHODS)}")
        e = 1 if self.method == "q" else 2
        self.q = np.zeros((self.runs, self.states, self.actions, e))
        self.n_sa = np.zeros((self.runs, self.states, self.actions, e))
        self.n_s = np.zeros((self.runs, self.states))
        self._r = np.arange(self.runs)

    def values(self, s: np.ndarray) -> np.ndarray:
        """Mean of the estimators at states s (one per run): (R, A)."""
        return self.q[self._r, s].mean(axis=2)

    def act(self, s: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        self.n_s[self._r, s] += 1
        eps = 1.0 / np.sqrt(self.n_s[self._r, s])
        greedy = self.values(s).argmax(axis=1)
        explore = rng.random(self.runs) < eps
        return np.where(explore, rng.integers(0, self.actions, self.runs), greedy)

    def bootstrap(self, s2: np.ndarray, p: np.ndarray) -> np.ndarray:
        """The method's estimate of max_a Q(s2, a) for each run; p (R,) picks Q^P."""
        q2 = self.q[self._r, s2]  # (R, A, E)
        if self.method == "q":
            return q_value(q2[:, :, 0])
        qp = np.take_along_axis(q2, p[:, None, None], axis=2)[:, :, 0]
        qu = np.take_along_axis(q2, (1 - p)[:, None, None], axis=2)[:, :, 0]
        if self.method == "double_q":
            return double_q_value(qp, qu)
        if self.method == "clipped_double_q":
            return clipped_double_q_value(qp, qu)
        return trimmed_value(qp, qu, self.candidates)

    def update(self, s, a, r, s2, terminal, p=None) -> None:
        """One update per run of estimator p (R,) at (s, a) towards r + gamma (1 - terminal) v(s2)."""
        p = np.zeros(self.runs, dtype=np.int64) if p is None or self.method == "q" else p
        y = r + self.gamma * (1.0 - terminal) * self.bootstrap(s2, p)
        idx = (self._r, s, a, p)
        self.n_sa[idx] += 1
        self.q[idx] += (y - self.q[idx]) / self.n_sa[idx] ** self.lr_exp
