"""Rewards of the active-objects env (paper §III-C, eqs. 3-6) and of the two learned baselines,
as pure functions of :class:`~lookout.envs.active_objects.views.ViewTable` rows plus a small
per-episode state.

Proposed (eq. 6): ``r_t = lambda_k n_t + lambda_e (H_t - H_{t-1}) - lambda_p (1/n_t) sum_c IoU(V_1, V_2)``

- n_t (eq. 3): ground-truth detectable objects in the view collected at t (``class_counts`` row sum).
- H_t (eq. 4): Shannon entropy (nats) of the class frequencies summed over every view collected so
  far; H_0 = 0.
- the agreement term (eq. 5): per class, V_1's and V_2's detections above ``score_threshold``, the
  IoU matrix between them, a maximum-IoU bipartite matching
  (``scipy.optimize.linear_sum_assignment``); the matched IoUs summed over classes, divided by
  n_t. 0 when n_t = 0 (a view without ground-truth objects carries no agreement to penalise, and
  the paper's 1/n_t is undefined there).

A view collected again (the paper is silent): the collected data is a *set* of views (the fine-
tuning set gains nothing from a duplicate), so a repeat earns 0 in every term and leaves H,
and the baselines' histories, unchanged. Objects already seen from other views still count in
n_t of a new view: a new viewpoint of a known object is new training data for the detector.

Baselines (the env's ``active.reward``), same repeat rule:

- ``semantic_curiosity`` (Chaplot et al. 2020): the number of objects visible in this view whose
  V_1 class (argmax of ``object_probs``) differs from their majority class over the earlier
  collected views (ties: the lowest class index); an object's first sighting counts 0.
- ``divergency_3d`` (a stand-in: R3ED's formula is not in the paper): the sum over visible objects
  of the symmetric KL divergence between V_1's class distribution in this view and its running
  mean over the earlier views that saw the object; first sightings count 0.

"Visible" for the baselines: a non-zero ``object_probs`` row (the table's convention for objects
V_1 saw in that view).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from lookout.envs.active_objects.map_eval import iou_matrix
from lookout.envs.active_objects.views import NUM_CLASSES, ViewTable

REWARDS = ("proposed", "semantic_curiosity", "divergency_3d")
#: probabilities are floored at this before the KL (a class V_1 gave exactly 0 would make it infinite)
KL_FLOOR = 1e-6


# --- eqs. 3-5 as functions ---


def entropy(counts: np.ndarray) -> float:
    """Shannon entropy (nats) of the class frequencies ``counts`` (any non-negative numbers); 0 when empty."""
    c = np.asarray(counts, np.float64)
    if (c < 0).any():
        raise ValueError("class counts must be non-negative")
    total = c.sum()
    if total <= 0:
        return 0.0
    p = c[c > 0] / total
    return float(-(p * np.log(p)).sum())


def matched_iou(boxes1, classes1, boxes2, classes2) -> float:
    """Sum over classes of the IoUs of a maximum-IoU bipartite matching between two detection sets
    (already filtered by score)."""
    boxes1, boxes2 = np.asarray(boxes1, np.float64).reshape(-1, 6), np.asarray(boxes2, np.float64).reshape(-1, 6)
    classes1, classes2 = np.asarray(classes1).reshape(-1), np.asarray(classes2).reshape(-1)
    if len(classes1) != len(boxes1) or len(classes2) != len(boxes2):
        raise ValueError("one class per box")
    total = 0.0
    for c in np.intersect1d(classes1, classes2):
        iou = iou_matrix(boxes1[classes1 == c], boxes2[classes2 == c])
        rows, cols = linear_sum_assignment(iou, maximize=True)
        total += float(iou[rows, cols].sum())
    return total


def agreement(table: ViewTable, v: int, score_threshold: float) -> float:
    """sum_c IoU(V_1, V_2) of eq. 5 in view v: both detectors' detections above the threshold, matched per class."""
    b1, c1, s1 = table.detections(1, v)
    b2, c2, s2 = table.detections(2, v)
    k1, k2 = s1 > score_threshold, s2 > score_threshold
    return matched_iou(b1[k1], c1[k1], b2[k2], c2[k2])


def proposed_terms(
    table: ViewTable, v: int, counts_before: np.ndarray, lambdas: tuple[float, float, float], score_threshold: float
) -> dict[str, float]:
    """The terms of eq. 6 for collecting the *new* view v after views whose class counts sum to
    ``counts_before``: n_t, H_{t-1}, H_t, the agreement sum, and r_k, r_e, r_p, reward."""
    lk, le, lp = lambdas
    row = table.class_counts[v]
    n = int(row.sum())
    h0, h1 = entropy(counts_before), entropy(np.asarray(counts_before) + row)
    agree = agreement(table, v, score_threshold) if n > 0 else 0.0
    r_k, r_e, r_p = lk * n, le * (h1 - h0), (-lp * agree / n if n > 0 else 0.0)
    return {
        "n_t": float(n),
        "entropy": h1,
        "agreement": agree,
        "r_k": r_k,
        "r_e": r_e,
        "r_p": r_p,
        "reward": r_k + r_e + r_p,
    }


def visible_objects(table: ViewTable, v: int) -> np.ndarray:
    """Objects with a class distribution from V_1 in view v."""
    return np.flatnonzero(table.object_probs[v].sum(axis=1) > 0)


def symmetric_kl(p: np.ndarray, q: np.ndarray) -> float:
    p = np.maximum(np.asarray(p, np.float64), KL_FLOOR)
    q = np.maximum(np.asarray(q, np.float64), KL_FLOOR)
    p, q = p / p.sum(), q / q.sum()
    return float(((p - q) * (np.log(p) - np.log(q))).sum())  # KL(p||q) + KL(q||p)


# --- per-episode rewards ---


class EpisodeReward:
    """One episode's reward: ``reset(table)`` at the episode start, ``step(v)`` per collected view
    -> (reward, terms), ``peek(v)`` what ``step(v)`` would pay, changing nothing. Subclasses
    implement :meth:`terms` (a new view's terms, from the state so far, pure) and :meth:`absorb`
    (add the view to that state); repeats earn 0 here."""

    name = ""
    term_names: tuple[str, ...] = ("reward",)

    def __init__(self) -> None:
        self.table: ViewTable | None = None
        self.seen: set[int] = set()

    def reset(self, table: ViewTable) -> None:
        self.table = table
        self.seen = set()

    def step(self, v: int) -> tuple[float, dict[str, float]]:
        """Collect view v: (reward, its terms, with ``repeat`` 1.0 for a view collected before)."""
        if self.table is None:
            raise ValueError("reset(table) before step(v)")
        if not 0 <= v < len(self.table.features):
            raise ValueError(f"view {v} out of range 0..{len(self.table.features) - 1}")
        if v in self.seen:
            terms = dict.fromkeys(self.term_names, 0.0)
            terms["repeat"] = 1.0
            return 0.0, terms
        terms = self.terms(v)
        self.seen.add(v)
        self.absorb(v)
        terms["repeat"] = 0.0
        return terms["reward"], terms

    def peek(self, v: int) -> float:
        """The reward ``step(v)`` would pay now; nothing changes."""
        if self.table is None:
            raise ValueError("reset(table) before peek(v)")
        if not 0 <= v < len(self.table.features):
            raise ValueError(f"view {v} out of range 0..{len(self.table.features) - 1}")
        return 0.0 if v in self.seen else self.terms(v)["reward"]

    def terms(self, v: int) -> dict[str, float]:
        raise NotImplementedError

    def absorb(self, v: int) -> None:
        raise NotImplementedError


class ProposedReward(EpisodeReward):
    name = "proposed"
    term_names = ("n_t", "entropy", "agreement", "r_k", "r_e", "r_p", "reward")

    def __init__(self, lambda_k: float, lambda_e: float, lambda_p: float, score_threshold: float):
        super().__init__()
        self.lambdas = (float(lambda_k), float(lambda_e), float(lambda_p))
        self.score_threshold = float(score_threshold)
        self.counts = np.zeros(NUM_CLASSES, np.int64)

    def reset(self, table: ViewTable) -> None:
        super().reset(table)
        self.counts = np.zeros(table.class_counts.shape[1], np.int64)

    def terms(self, v: int) -> dict[str, float]:
        assert self.table is not None
        return proposed_terms(self.table, v, self.counts, self.lambdas, self.score_threshold)

    def absorb(self, v: int) -> None:
        assert self.table is not None
        self.counts = self.counts + self.table.class_counts[v]


class SemanticCuriosityReward(EpisodeReward):
    name = "semantic_curiosity"
    term_names = ("inconsistent", "reward")

    def reset(self, table: ViewTable) -> None:
        super().reset(table)
        # per object, how often each class was V_1's argmax in the earlier collected views
        self.votes = np.zeros(table.object_probs.shape[1:], np.int64)

    def _predictions(self, v: int) -> tuple[np.ndarray, np.ndarray]:
        assert self.table is not None
        objs = visible_objects(self.table, v)
        return objs, self.table.object_probs[v, objs].argmax(axis=1)

    def terms(self, v: int) -> dict[str, float]:
        objs, pred = self._predictions(v)
        earlier = self.votes[objs]
        seen = earlier.sum(axis=1) > 0
        inconsistent = int((seen & (pred != earlier.argmax(axis=1))).sum())
        return {"inconsistent": float(inconsistent), "reward": float(inconsistent)}

    def absorb(self, v: int) -> None:
        objs, pred = self._predictions(v)
        self.votes[objs, pred] += 1


class Divergency3DReward(EpisodeReward):
    name = "divergency_3d"
    term_names = ("divergence", "reward")

    def reset(self, table: ViewTable) -> None:
        super().reset(table)
        m, c = table.object_probs.shape[1:]
        self.prob_sum = np.zeros((m, c), np.float64)
        self.views = np.zeros(m, np.int64)

    def terms(self, v: int) -> dict[str, float]:
        assert self.table is not None
        total = 0.0
        for m in visible_objects(self.table, v):
            if self.views[m] > 0:
                total += symmetric_kl(self.table.object_probs[v, m], self.prob_sum[m] / self.views[m])
        return {"divergence": total, "reward": total}

    def absorb(self, v: int) -> None:
        assert self.table is not None
        objs = visible_objects(self.table, v)
        self.prob_sum[objs] += self.table.object_probs[v, objs]
        self.views[objs] += 1


def make_reward(active) -> EpisodeReward:
    """The episode reward that ``active.reward`` (cfg.active) names."""
    name = active.reward
    if name == "proposed":
        return ProposedReward(active.lambda_k, active.lambda_e, active.lambda_p, active.score_threshold)
    if name == "semantic_curiosity":
        return SemanticCuriosityReward()
    if name == "divergency_3d":
        return Divergency3DReward()
    raise ValueError(f"active.reward {name!r} is not one of {', '.join(REWARDS)}")
