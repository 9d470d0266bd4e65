"""Deep discrete targets against hand computations, and one real TrimmedQ / ClippedDoubleQ update."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from lookout.config import Config
from lookout.experiments.q_bias import estimate_q_bias, q_values
from lookout.learner.losses import make_algorithm
from lookout.learner.losses.double_dqn import dqn_target
from lookout.learner.losses.trimmed import ClippedDoubleQ, TrimmedQ, clipped_double_q_target, trimmed_target
from lookout.networks import TwinQ, build_policy

# two next states, four actions
QP = torch.tensor([[1.0, 5.0, 3.0, 0.0], [2.0, 0.0, 4.0, 1.0]])
QU = torch.tensor([[4.0, 2.0, 3.0, 1.0], [0.0, 3.0, 1.0, 5.0]])
R = torch.tensor([1.0, -1.0])
DISC = torch.tensor([0.9, 0.9**3])  # a 1-step and a 3-step transition
ALIVE = torch.ones(2)


def test_trimmed_target_by_hand():
    # C=2. row 0: top-2 of QU = {a0 (4), a2 (3)}; QP picks a2 (3 > 1); min(QU[a2]=3, max QP=5) = 3
    #      row 1: top-2 of QU = {a3 (5), a1 (3)}; QP picks a3 (1 > 0); min(QU[a3]=5, max QP=4) = 4
    y = trimmed_target(R, DISC, ALIVE, QP, QU, 2)
    torch.testing.assert_close(y, torch.tensor([1 + 0.9 * 3, -1 + 0.729 * 4]))
    # C=1: min(max QU, max QP) = min(4, 5), min(5, 4)
    torch.testing.assert_close(trimmed_target(R, DISC, ALIVE, QP, QU, 1), torch.tensor([1 + 0.9 * 4, -1 + 0.729 * 4]))


def test_done_masking_keeps_only_the_reward():
    y = trimmed_target(R, DISC, torch.tensor([1.0, 0.0]), QP, QU, 2)
    torch.testing.assert_close(y, torch.tensor([1 + 0.9 * 3, -1.0]))
    y = clipped_double_q_target(R, DISC, torch.tensor([0.0, 0.0]), QP, QU)
    torch.testing.assert_close(y, R)


def test_clipped_double_q_by_hand():
    # a* = argmax QP = a1, a2; min(QU[a1]=2, QP[a1]=5) = 2 and min(QU[a2]=1, QP[a2]=4) = 1
    y = clipped_double_q_target(R, DISC, ALIVE, QP, QU)
    torch.testing.assert_close(y, torch.tensor([1 + 0.9 * 2, -1 + 0.729 * 1]))


def test_trimmed_with_all_candidates_is_clipped_double_q_exactly():
    g = torch.Generator().manual_seed(0)
    for num_actions in (2, 4, 7):
        qp = torch.randint(-3, 4, (256, num_actions), generator=g).float()  # small ints: many ties
        qu = torch.randint(-3, 4, (256, num_actions), generator=g).float()
        r, disc = torch.randn(256, generator=g), torch.rand(256, generator=g)
        alive = (torch.rand(256, generator=g) > 0.2).float()
        assert torch.equal(
            trimmed_target(r, disc, alive, qp, qu, num_actions), clipped_double_q_target(r, disc, alive, qp, qu)
        )
        qp, qu = torch.randn(256, num_actions, generator=g), torch.randn(256, num_actions, generator=g)
        assert torch.equal(
            trimmed_target(r, disc, alive, qp, qu, num_actions), clipped_double_q_target(r, disc, alive, qp, qu)
        )


def test_bias_ordering_of_the_estimators_on_one_state():
    # N^{C+1} adds the action ranked C+1 by Q^U, so a*_{C+1} is a*_C or an action with a lower
    # Q^U: the target can only go down as C grows, C=1 >= C=2 >= ... >= C=|A| (= CDQ)
    g = torch.Generator().manual_seed(1)
    qp, qu = torch.randn(512, 6, generator=g), torch.randn(512, 6, generator=g)
    zeros, ones = torch.zeros(512), torch.ones(512)
    ys = [trimmed_target(zeros, ones, ones, qp, qu, c) for c in range(1, 7)]
    for hi, lo in zip(ys, ys[1:]):
        assert bool((hi >= lo).all())
    assert ys[0].mean() > ys[-1].mean()


def test_candidates_out_of_range():
    with pytest.raises(ValueError):
        trimmed_target(R, DISC, ALIVE, QP, QU, 5)
    with pytest.raises(ValueError):
        trimmed_target(R, DISC, ALIVE, QP, QU, 0)


def test_dqn_and_double_dqn_targets_by_hand():
    online = QU  # Double DQN picks with the online net, evaluates with the target net
    # DQN: max QP = 5, 4. Double: a* = argmax QU = a0, a3 -> QP[a0] = 1, QP[a3] = 1
    torch.testing.assert_close(dqn_target(R, DISC, ALIVE, QP), torch.tensor([1 + 0.9 * 5, -1 + 0.729 * 4]))
    torch.testing.assert_close(dqn_target(R, DISC, ALIVE, QP, online), torch.tensor([1 + 0.9 * 1, -1 + 0.729 * 1]))
    torch.testing.assert_close(dqn_target(R, DISC, torch.zeros(2), QP, online), R)


# --- the Algorithm classes ---

OBS = (3, 8, 8)
A = 4


def _cfg(algorithm: str, **fields) -> Config:
    """``name=v`` sets learner.name, ``section__name=v`` section.name."""
    cfg = Config()
    cfg.learner.algorithm = algorithm
    cfg.net.channels = (4,)
    cfg.net.hidden = 16
    for k, v in fields.items():
        section, _, name = k.rpartition("__")
        sec = getattr(cfg, section or "learner")
        assert hasattr(sec, name), k
        setattr(sec, name, v)
    return cfg


def _batch(b: int = 8, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            "observation": torch.randint(0, 256, (b, *OBS), dtype=torch.uint8, generator=g),
            "action": torch.randint(0, A, (b,), generator=g),
            "next": {
                "observation": torch.randint(0, 256, (b, *OBS), dtype=torch.uint8, generator=g),
                "reward": torch.randn(b, 1, generator=g),
                "done": torch.zeros(b, 1, dtype=torch.bool),
                "terminated": (torch.arange(b) % 3 == 0).view(b, 1),
            },
            "discount": torch.full((b,), 0.95**3),
            "_weight": torch.rand(b, generator=g) + 0.5,
        },
        batch_size=[b],
    )


@pytest.mark.parametrize("use_target", [True, False])
def test_trimmed_update_trains_only_the_chosen_net_and_returns_its_td(use_target):
    torch.manual_seed(0)
    algo = make_algorithm(_cfg("trimmed", trimmed__candidates=2, trimmed__use_target=use_target), OBS, A)
    assert isinstance(algo, TrimmedQ) and isinstance(algo.policy, TwinQ)
    assert (algo.target is not None) == use_target
    batch = _batch()
    before = copy.deepcopy(algo.policy)
    metrics, prio = algo.update(batch)
    p = int(metrics["updated_net"])
    nets_before, nets_after = (before.q1, before.q2), (algo.policy.q1, algo.policy.q2)
    changed = [
        any(not torch.equal(x, y) for x, y in zip(nb.parameters(), na.parameters()))
        for nb, na in zip(nets_before, nets_after)
    ]
    assert changed == [p == 0, p == 1]
    # the priority is the updated net's |TD error| against the trimmed target, before its step
    with torch.no_grad():
        obs, nxt = batch["observation"], batch["next", "observation"]
        alive = 1.0 - batch["next", "terminated"].float().view(-1)
        y = trimmed_target(
            batch["next", "reward"].view(-1), batch["discount"], alive, nets_before[p](nxt), nets_before[1 - p](nxt), 2
        )
        q = nets_before[p](obs).gather(1, batch["action"].view(-1, 1)).squeeze(1)
    assert prio.shape == (8,)
    torch.testing.assert_close(prio, (y - q).abs())
    assert all(torch.isfinite(torch.tensor(v)) for v in metrics.values())


def test_both_nets_get_trained_and_targets_are_copied():
    algo = make_algorithm(_cfg("trimmed", target_update_interval=5), OBS, A)
    chosen = {int(algo.update(_batch(seed=i))[0]["updated_net"]) for i in range(10)}
    assert chosen == {0, 1}
    assert algo.updates == 10
    for x, y in zip(algo.policy.parameters(), algo.target.parameters()):
        assert torch.equal(x, y)  # copied at update 10
    restored = make_algorithm(_cfg("trimmed", target_update_interval=5), OBS, A)
    restored.load_state_dict(algo.state_dict())
    assert restored.updates == 10 and restored.gen.get_state().equal(algo.gen.get_state())
    x = _batch()["observation"]
    assert torch.equal(restored.policy(x), algo.policy(x))


def test_clipped_double_q_is_registered_and_uses_all_actions():
    cfg = _cfg("clipped_double_q")
    algo = make_algorithm(cfg, OBS, A)
    assert isinstance(algo, ClippedDoubleQ) and algo.candidates == A
    assert isinstance(build_policy(cfg, OBS, A), TwinQ)
    _, prio = algo.update(_batch())
    assert prio.shape == (8,) and bool(torch.isfinite(prio).all())


def test_trimmed_rejects_more_candidates_than_actions():
    with pytest.raises(ValueError, match="trimmed.candidates"):
        make_algorithm(_cfg("trimmed", trimmed__candidates=A + 1), OBS, A)


# --- Q(start) vs Monte-Carlo return ---


class _Chain:
    """Reward 1 per step; action 1 terminates at step 3, action 0 truncates at step 5."""

    def reset(self, seed=None):
        self.t = 0
        return np.zeros((1,), dtype=np.float32), {}

    def step(self, a):
        self.t += 1
        return np.full((1,), self.t, dtype=np.float32), 1.0, a == 1 and self.t >= 3, self.t >= 5, {}


class _ConstQ(torch.nn.Module):
    def __init__(self, values):
        super().__init__()
        self.values = torch.tensor(values)

    def forward(self, obs):
        return self.values.expand(obs.shape[0], -1)


def test_q_bias_against_hand_returns():
    g = 0.5
    res = estimate_q_bias(_ConstQ([0.0, 2.0]), _Chain(), episodes=3, gamma=g)
    assert res["mc_return"] == pytest.approx(1 + g + g**2)  # greedy a = 1 -> terminates after 3
    assert res["bias"] == pytest.approx(2.0 - (1 + g + g**2)) and res["truncated_fraction"] == 0.0
    res = estimate_q_bias(_ConstQ([3.0, 1.0]), _Chain(), episodes=2, gamma=g)  # a = 0 -> truncated at 5
    assert res["mc_return"] == pytest.approx(sum(g**t for t in range(5))) and res["truncated_fraction"] == 1.0
    res = estimate_q_bias(_ConstQ([3.0, 1.0]), _Chain(), episodes=2, gamma=g, horizon=8, ignore_truncation=True)
    assert res["mc_return"] == pytest.approx(sum(g**t for t in range(8)))
    twin = TwinQ((3, 8, 8), 2, (4,), 8)
    x = torch.zeros(1, 3, 8, 8, dtype=torch.uint8)
    # the twins' mean, not their sum (and the acting output is that same estimate)
    torch.testing.assert_close(q_values(twin, x), 0.5 * (twin.q1(x) + twin.q2(x)))
