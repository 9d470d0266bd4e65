"""Guided Q-learning: the loss against hand-computed targets, the network, the trimmed mix."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from lookout.config import load
from lookout.learner.losses import make_algorithm
from lookout.learner.losses.guided import guided_loss, pretrain_gain
from lookout.networks import GainQNetwork

pytestmark = pytest.mark.timeout(60)
torch.set_num_threads(1)
OBS = (6, 3, 5)  # 5 columns = 5 actions


def test_guided_loss_by_hand():
    q = torch.tensor([[0.5, 1.0], [0.0, 0.0]])
    guide = torch.tensor([[1.0, 1.0], [0.3, 0.1]])
    has = torch.tensor([True, False])
    w = torch.tensor([2.0, 1.0])
    loss, err = guided_loss(q, guide, has, w)
    # row 0: huber(0.5 - 1) = 0.5 * 0.25 = 0.125, huber(0) = 0 -> mean 0.0625; * w 2 / B 2
    assert float(loss) == pytest.approx(0.0625)
    assert err.tolist() == pytest.approx([0.25, 0.0])


def batch(b=8, guide=True, seed=0):
    g = torch.Generator().manual_seed(seed)
    td = TensorDict(
        {
            "observation": torch.randint(0, 256, (b, *OBS), generator=g, dtype=torch.uint8),
            "action": torch.randint(0, 5, (b,), generator=g),
            ("next", "observation"): torch.randint(0, 256, (b, *OBS), generator=g, dtype=torch.uint8),
            ("next", "reward"): torch.rand(b, generator=g),
            ("next", "done"): torch.zeros(b, dtype=torch.bool),
            ("next", "terminated"): torch.zeros(b, dtype=torch.bool),
            "discount": torch.full((b,), 0.9),
            "guide": torch.rand(b, 5, generator=g),
            "has_guide": torch.tensor([guide, False] * (b // 2)),
        },
        batch_size=[b],
    )
    return td


def test_guided_q_fits_the_guide_targets():
    torch.manual_seed(0)
    cfg = load(None, ["learner.algorithm=guided_q", "learner.lr=3e-3"])
    algo = make_algorithm(cfg, OBS, 5)
    assert isinstance(algo.policy, GainQNetwork)
    b = batch()
    rows = b["has_guide"]
    with torch.no_grad():
        first = (algo.policy(b["observation"])[rows] - b["guide"][rows]).abs().mean()
    for _ in range(300):
        metrics, prio = algo.update(b)
    with torch.no_grad():
        last = (algo.policy(b["observation"])[rows] - b["guide"][rows]).abs().mean()
    assert float(last) < 0.05 < float(first)
    assert prio.shape == (8,) and (prio[~rows] == 0).all()  # no TD rows without trimmed_mix
    assert metrics["guided_rows"] == pytest.approx(0.5)
    algo.load_state_dict(algo.state_dict())


def test_trimmed_mix_and_frozen_gain_stage():
    cfg = load(None, ["learner.algorithm=guided_q", "guided.trimmed_mix=true", "guided.freeze_gain_updates=2"])
    algo = make_algorithm(cfg, OBS, 5)
    g0 = [p.detach().clone() for p in algo.policy.g.parameters()]
    b = batch()
    m1, prio = algo.update(b)
    assert m1["gain_frozen"] == 1.0 and m1["td_rows"] == pytest.approx(0.5)
    assert all(torch.equal(a, p) for a, p in zip(g0, algo.policy.g.parameters()))
    assert (prio[~b["has_guide"]] > 0).all() and torch.isfinite(prio).all()
    algo.update(b)
    m3, _ = algo.update(b)
    assert m3["gain_frozen"] == 0.0
    assert not all(torch.equal(a, p) for a, p in zip(g0, algo.policy.g.parameters()))


def test_pretrain_gain_learns_a_per_cell_map():
    torch.manual_seed(0)
    net = GainQNetwork(OBS, 5)
    obs = torch.randint(0, 256, (64, *OBS), dtype=torch.uint8)
    target = obs[:, 0].float() / 255.0 * 0.5 + obs[:, 2].float() / 255.0 * 0.2
    assert pretrain_gain(net, obs, target, steps=300) < 0.002


@pytest.mark.parametrize(("n", "moves"), [(7, 1), (13, 2), (25, 4)])
def test_q_torso_sees_three_head_moves_at_every_discretization(n, moves):
    """Each torso conv spans one head move (max_step_deg) either side, so viewpoint 0's torso
    features see 3 moves away at N = 7, 13 and 25 alike, and nothing beyond."""
    cfg = load(None).replace(**{"victim.viewpoints": n})
    net = GainQNetwork.from_config(cfg, (6, 6, n), n)
    x = torch.zeros(1, 4, 6, n)
    reach = 3 * moves

    def col0(i):
        y = x.clone()
        y[0, :, :, i] = 1.0
        return net.q_torso(y)[0, :, :, 0] - net.q_torso(x)[0, :, :, 0]

    assert col0(reach).abs().max() > 0
    if reach + 1 < n:
        assert col0(reach + 1).abs().max() == 0
