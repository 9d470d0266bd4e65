"""Tabular estimators and updates by hand; the grid world and its exact V*; the bias bench's output."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from lookout.experiments import bench_bias as bias_bench
from lookout.experiments.bench_bias import NoisyGrid, run_method
from lookout.experiments.tabular_estimators import (
    TabularLearner,
    clipped_double_q_value,
    double_q_value,
    q_value,
    trimmed_value,
)
from lookout.learner.losses.trimmed import trimmed_target

QP = np.array([[1.0, 5.0, 3.0, 0.0], [2.0, 0.0, 4.0, 1.0]])
QU = np.array([[4.0, 2.0, 3.0, 1.0], [0.0, 3.0, 1.0, 5.0]])


def test_estimators_by_hand():
    np.testing.assert_allclose(q_value(QP), [5, 4])
    np.testing.assert_allclose(double_q_value(QP, QU), [2, 1])  # QU at argmax QP = a1, a2
    np.testing.assert_allclose(clipped_double_q_value(QP, QU), [2, 1])  # min(2, 5), min(1, 4)
    np.testing.assert_allclose(trimmed_value(QP, QU, 1), [4, 4])  # min(max QU, max QP)
    np.testing.assert_allclose(trimmed_value(QP, QU, 2), [3, 4])  # a*_2 = a2 (row 0), a3 (row 1)
    with pytest.raises(ValueError):
        trimmed_value(QP, QU, 5)


def test_all_candidates_is_clipped_double_q_and_matches_the_deep_target():
    rng = np.random.default_rng(0)
    for a in (2, 4, 8):
        qp, qu = rng.integers(-2, 3, (500, a)).astype(float), rng.integers(-2, 3, (500, a)).astype(float)
        np.testing.assert_array_equal(trimmed_value(qp, qu, a), clipped_double_q_value(qp, qu))
        qp, qu = rng.normal(size=(500, a)), rng.normal(size=(500, a))
        for c in range(1, a + 1):  # numpy and torch implementations agree (no ties in normals)
            deep = trimmed_target(
                torch.zeros(500), torch.ones(500), torch.ones(500), torch.from_numpy(qp), torch.from_numpy(qu), c
            )
            np.testing.assert_allclose(trimmed_value(qp, qu, c), deep.numpy())


def test_trimmed_update_by_hand():
    agent = TabularLearner("trimmed", runs=2, states=3, actions=2, gamma=0.5, lr_exp=0.8, candidates=1)
    agent.q[:, 2] = [[[1.0, 3.0], [2.0, -1.0]]]  # Q(s=2, a, e): e0 = (1, 2), e1 = (3, -1)
    s, a, s2 = np.array([0, 0]), np.array([1, 1]), np.array([2, 2])
    r, term, p = np.array([1.0, 1.0]), np.array([0.0, 1.0]), np.array([0, 1])
    agent.update(s, a, r, s2, term, p)
    # run 0, P = e0, U = e1: C = 1 -> a*_1 = argmax QU = a0; min(QU[a0] = 3, max QP = 2) = 2
    #   y = 1 + 0.5 * 2 = 2; first visit: lr = 1 -> Q = 2
    # run 1, P = e1: terminal -> y = 1
    assert agent.q[0, 0, 1, 0] == pytest.approx(2.0) and agent.q[0, 0, 1, 1] == 0.0
    assert agent.q[1, 0, 1, 1] == pytest.approx(1.0) and agent.q[1, 0, 1, 0] == 0.0
    agent.update(s, a, np.array([-3.0, -3.0]), s2, np.array([1.0, 1.0]), p)
    # second update of the same entry: lr = 1 / 2^0.8; run 0: 2 + (-3 - 2) / 2^0.8
    assert agent.q[0, 0, 1, 0] == pytest.approx(2.0 - 5.0 / 2**0.8)
    assert agent.q[1, 0, 1, 1] == pytest.approx(1.0 - 4.0 / 2**0.8)
    assert agent.n_sa[0, 0, 1, 0] == 2 and agent.n_sa[0, 0, 1, 1] == 0


def test_q_learning_and_double_q_updates_by_hand():
    q = TabularLearner("q", runs=1, states=2, actions=2, gamma=0.9)
    q.q[0, 1, :, 0] = [1.0, 4.0]
    q.update(np.array([0]), np.array([0]), np.array([2.0]), np.array([1]), np.array([0.0]))
    assert q.q[0, 0, 0, 0] == pytest.approx(2.0 + 0.9 * 4.0)
    dq = TabularLearner("double_q", runs=1, states=2, actions=2, gamma=0.9)
    dq.q[0, 1] = [[1.0, 5.0], [4.0, 0.0]]  # e0 = (1, 4), e1 = (5, 0)
    dq.update(np.array([0]), np.array([1]), np.array([2.0]), np.array([1]), np.array([0.0]), np.array([0]))
    assert dq.q[0, 0, 1, 0] == pytest.approx(2.0 + 0.9 * 0.0)  # argmax e0 = a1, e1[a1] = 0


def test_epsilon_greedy_acts_on_the_mean_of_the_estimators():
    agent = TabularLearner("clipped_double_q", runs=3, states=2, actions=3)
    agent.q[:, 1] = [[0.0, 3.0], [2.0, 0.0], [0.0, 0.0]]  # means 1.5, 1.0, 0.0 -> a0
    agent.n_s[:, 1] = 1e12  # epsilon ~ 1e-6
    assert (agent.act(np.array([1, 1, 1]), np.random.default_rng(0)) == 0).all()
    fresh = TabularLearner("q", runs=4000, states=1, actions=4)  # first visit: epsilon = 1
    counts = np.bincount(fresh.act(np.zeros(4000, dtype=int), np.random.default_rng(0)), minlength=4)
    assert counts.min() > 850


def test_grid_moves_rewards_and_exact_value():
    env = NoisyGrid()
    assert (env.start, env.goal, env.actions) == (6, 2, 4)
    s = np.array([6, 6, 6, 6, 4])
    np.testing.assert_array_equal(env.move(s, np.array([0, 1, 2, 3, 3])), [3, 6, 6, 7, 5])  # walls stay
    rng = np.random.default_rng(0)
    r, s2, term = env.step(np.array([2] * 1000 + [4] * 1000), np.zeros(2000, dtype=int), rng)
    assert set(r[:1000]) == {-30.0, 40.0} and (s2[:1000] == 6).all() and (term[:1000] == 1).all()
    assert set(r[1000:]) == {-6.0, 4.0} and (s2[1000:] == 1).all() and (term[1000:] == 0).all()
    g = 0.95
    assert env.optimal_values(g)[env.start] == pytest.approx(5 * g**4 - (1 + g + g**2 + g**3))
    wide = NoisyGrid(action_copies=2)
    assert wide.actions == 8 and wide.optimal_values(g)[wide.start] == pytest.approx(0.36270, abs=1e-4)


def test_bench_writes_the_documented_json(tmp_path):
    res = run_method(NoisyGrid(), "trimmed", runs=8, steps=200, seed=0)
    assert set(res) == {"reward", "bias", "reward_se", "bias_se"} and all(np.isfinite(list(res.values())))
    out = tmp_path / "bias.json"
    assert bias_bench.main(["--runs", "4", "--steps", "50", "--json", str(out)]) == 0
    data = json.loads(out.read_text())
    assert set(data["methods"]) == {"q", "double_q", "clipped_double_q", "trimmed"}
    assert set(data["sweep_c"]) == {"1", "2", "3", "4"}
    assert (data["runs"], data["steps"]) == (4, 50)
    assert all({"reward", "bias"} <= set(v) for v in [*data["methods"].values(), *data["sweep_c"].values()])
