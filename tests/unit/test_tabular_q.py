"""tabular_q: the per-sample Q-learning update against a hand computation, the TabularQ table's
rows, and the algorithm through its Algorithm interface."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from lookout.config import load
from lookout.learner.losses import make_algorithm
from lookout.learner.losses.tabular_q import q_update
from lookout.networks import TabularQ, build_policy


def test_update_equals_hand_computation():
    q = np.zeros((3, 2))
    s = np.array([0, 1, 0, 2])
    a = np.array([1, 0, 1, 1])
    r = np.array([1.0, 2.0, 0.0, -10.0])
    disc = np.full(4, 0.9)
    nt = np.array([1.0, 1.0, 0.0, 1.0])
    s2 = np.array([1, 0, 2, 0])
    td = q_update(q, s, a, r, disc, nt, s2, alpha=0.5)
    # 1) Q(0,1) = 0 + 0.5 (1 + 0.9 * max Q(1) = 0 - 0) = 0.5
    # 2) Q(1,0) = 0 + 0.5 (2 + 0.9 * max Q(0) = 0.45 - 0) = 1.225
    # 3) terminal: Q(0,1) = 0.5 + 0.5 (0 - 0.5) = 0.25
    # 4) Q(2,1) = 0 + 0.5 (-10 + 0.9 * max Q(0) = 0.9 * 0.25 - 0) = -4.8875
    np.testing.assert_allclose(td, [1.0, 2.45, -0.5, -9.775])
    np.testing.assert_allclose(q, [[0.0, 0.25], [1.225, 0.0], [0.0, -4.8875]])


def test_table_rows_mixed_radix():
    t = TabularQ((5, 6), 9)
    assert t.q.shape == (30, 9) and not t.q.requires_grad
    obs = torch.tensor([[0, 0], [0, 5], [1, 0], [4, 5], [9, 200]], dtype=torch.uint8).view(-1, 2, 1, 1)
    assert t.rows(obs).tolist() == [0, 5, 6, 29, 29]  # out-of-range indices clip into the table
    with torch.no_grad():
        t.q[6] = torch.arange(9.0)
    assert t(obs[2:3]).argmax(dim=1).item() == 8
    assert list(t.state_dict()) == ["q"]  # the published weights are exactly the table


def cfg_for(channels: int):
    task = "vision_line" if channels == 1 else "vision_obstacle"
    return load(None, ["learner.algorithm=tabular_q", f"env.task={task}", "tabular.lr=0.5", "learner.gamma=0.9"])


def test_build_policy_from_config_and_bad_shape():
    assert build_policy(cfg_for(1), (1, 1, 1), 5).q.shape == (7, 5)
    assert build_policy(cfg_for(2), (2, 1, 1), 9).q.shape == (30, 9)
    with pytest.raises(ValueError, match="tabular_q"):
        build_policy(cfg_for(1), (1, 24, 48), 5)


def test_algorithm_update_through_the_interface():
    cfg = cfg_for(1)
    algo = make_algorithm(cfg, (1, 1, 1), 5)
    obs = torch.tensor([3, 4], dtype=torch.uint8).view(2, 1, 1, 1)
    nxt = torch.tensor([4, 4], dtype=torch.uint8).view(2, 1, 1, 1)
    batch = TensorDict(
        {
            "observation": obs,
            "action": torch.tensor([2, 1]),
            ("next", "observation"): nxt,
            ("next", "reward"): torch.tensor([1.0, -10.0]),
            ("next", "done"): torch.tensor([False, True]),
            ("next", "terminated"): torch.tensor([False, True]),
            "discount": torch.tensor([0.9, 0.9]),
            "_weight": torch.tensor([0.3, 2.0]),
        },
        batch_size=[2],
    )
    metrics, prio = algo.update(batch)
    q = algo.policy.q.detach().numpy()
    # Q(3,2) = 0.5 * (1 + 0.9 * 0) = 0.5; then terminal Q(4,1) = 0.5 * (-10) = -5 (importance weights unused)
    assert q[3, 2] == pytest.approx(0.5) and q[4, 1] == pytest.approx(-5.0)
    assert np.count_nonzero(q) == 2
    np.testing.assert_allclose(prio.numpy(), [1.0, 10.0])
    assert metrics["loss"] == pytest.approx((1 + 100) / 2)
    # checkpoint round trip
    other = make_algorithm(cfg, (1, 1, 1), 5)
    other.load_state_dict(algo.state_dict())
    np.testing.assert_array_equal(other.policy.q.detach().numpy(), q)
    assert other.updates == 1


def test_learning_rate_schedule_and_bad_values():
    cfg = cfg_for(1).replace(**{"tabular.lr_decay_updates": 4, "tabular.lr_final": 0.1})
    algo = make_algorithm(cfg, (1, 1, 1), 5)
    alphas = []
    for _ in range(6):
        alphas.append(algo.alpha)
        algo.updates += 1
    np.testing.assert_allclose(alphas, [0.5, 0.4, 0.3, 0.2, 0.1, 0.1])  # linear over 4 updates, then flat
    # the decayed alpha is the one the update applies: Q(3,2) = 0.1 * 1
    obs = torch.tensor([3], dtype=torch.uint8).view(1, 1, 1, 1)
    batch = TensorDict(
        {
            "observation": obs,
            "action": torch.tensor([2]),
            ("next", "observation"): obs,
            ("next", "reward"): torch.tensor([1.0]),
            ("next", "done"): torch.tensor([True]),
            ("next", "terminated"): torch.tensor([True]),
            "discount": torch.tensor([0.9]),
            "_weight": torch.tensor([1.0]),
        },
        batch_size=[1],
    )
    algo.update(batch)
    assert algo.policy.q.detach().numpy()[3, 2] == pytest.approx(0.1)
    assert make_algorithm(cfg_for(1), (1, 1, 1), 5).alpha == 0.5  # 0 decay updates: constant
    for bad, match in (
        ({"tabular.lr_final": 0.0}, "tabular.lr_final"),
        ({"tabular.lr_decay_updates": -1}, "tabular.lr_decay_updates"),
    ):
        with pytest.raises(ValueError, match=match):
            make_algorithm(cfg_for(1).replace(**bad), (1, 1, 1), 5)
