"""FactoredDuelingTransformer (active_objects): eq. 2 on hand tensors, infeasible moves, shapes for
k = 1..4 and both ablations, the padding mask, build_policy / make_algorithm, and export."""

from __future__ import annotations

import itertools
import warnings

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torch import nn

from lookout.config import Config
from lookout.networks import FactoredDuelingTransformer, build_policy

torch.set_num_threads(1)
F_DIM = 6
NET = FactoredDuelingTransformer
COLS = NET.cols(F_DIM)
T = COLS["width"]


def _net(k: int = 4, **kw) -> FactoredDuelingTransformer:
    torch.manual_seed(0)
    kw = {"d_model": 16, "heads": 2, "layers": 1, **kw}
    return NET((1, k, T), 72, **kw).eval()


def _obs(b: int, k: int, valid_from: int = 0, feasible=None, seed: int = 0) -> torch.Tensor:
    """Random tokens; slots before valid_from invalid; the newest view's feasibility (9 bools)."""
    g = torch.Generator().manual_seed(seed)
    x = torch.randint(0, 256, (b, 1, k, T), generator=g, dtype=torch.uint8)
    x[:, 0, :, COLS["valid"]] = 0
    x[:, 0, valid_from:, COLS["valid"]] = 255
    feas = torch.ones(9, dtype=torch.bool) if feasible is None else torch.as_tensor(feasible)
    x[:, 0, :, COLS["feasible"] : COLS["feasible"] + 9] = (feas.to(torch.uint8) * 255).view(1, 1, 9)
    return x


class Const(nn.Module):
    def __init__(self, value):
        super().__init__()
        self.value = torch.as_tensor(value, dtype=torch.float32)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return self.value.expand(h.shape[0], -1)


def _hand_net(v: float, ap, aa, k: int = 4) -> FactoredDuelingTransformer:
    net = _net(k, action_inputs=False)  # Const branches read the state alone
    net.value, net.adv_p, net.adv_a = Const([v]), Const(ap), Const(aa)
    return net


def test_eq2_on_hand_tensors():
    """Q(s, a_p*8 + a_a) = V + (A_p - mean A_p) + (A_a - mean A_a), every feasible."""
    ap = np.arange(9, dtype=np.float32) ** 2 / 7.0  # mean 4.047...
    aa = np.array([3.0, -1.0, 0.5, 2.0, 0.0, -4.0, 1.0, 6.0], np.float32)
    v = 1.25
    q = _hand_net(v, ap, aa)(_obs(2, 4)).detach().numpy()
    assert q.shape == (2, 72)
    for a_p, a_a in itertools.product(range(9), range(8)):
        want = v + (ap[a_p] - ap.mean()) + (aa[a_a] - aa.mean())
        assert q[0, a_p * 8 + a_a] == pytest.approx(want, abs=1e-5)
    qm = q[0].reshape(9, 8)
    # the centred advantages are what the factored means recover
    np.testing.assert_allclose(qm.mean(axis=1) - v, ap - ap.mean(), atol=1e-5)
    np.testing.assert_allclose(qm.mean(axis=0) - v, aa - aa.mean(), atol=1e-5)
    assert qm.mean() == pytest.approx(v, abs=1e-5)


def test_advantages_mean_zero_per_factor_learned_branches():
    net = _net()
    h, feasible = net.encode(_obs(5, 4, seed=3))
    v, ap, aa = net.factored(h, feasible, net.collected(_obs(5, 4, seed=3)))
    assert v.shape == (5, 1) and ap.shape == (5, 9) and aa.shape == (5, 8)
    np.testing.assert_allclose(ap.mean(dim=1).detach().numpy(), 0.0, atol=1e-5)
    np.testing.assert_allclose(aa.mean(dim=1).detach().numpy(), 0.0, atol=1e-5)
    q = net(_obs(5, 4, seed=3)).view(5, 9, 8)
    np.testing.assert_allclose((q.mean(dim=2) - v).detach().numpy(), ap.detach().numpy(), atol=1e-5)


def test_infeasible_moves_take_the_value_of_stay_and_are_never_greedy():
    feasible = [True, False, True, False, False, True, True, False, False]  # stay (8) forced feasible
    ap = np.array([9.0, 50.0, 1.0, 40.0, 30.0, 2.0, 3.0, 60.0, 0.0], np.float32)  # infeasible ones look best
    aa = np.linspace(-1, 1, 8).astype(np.float32)
    net = _hand_net(0.5, ap, aa, k=3)
    q = net(_obs(1, 3, feasible=feasible)).detach().numpy()[0].reshape(9, 8)
    ok = np.array(feasible[:8] + [True])
    centred = ap - ap[ok].mean()  # A_p centred over the feasible positions (N_p of eq. 2)
    np.testing.assert_allclose(q[ok], 0.5 + centred[ok, None] + (aa - aa.mean())[None], atol=1e-5)
    np.testing.assert_allclose(q[~ok], np.broadcast_to(q[8] - NET.INFEASIBLE_MARGIN, q[~ok].shape), atol=1e-6)
    assert ok[int(q.argmax()) // 8]
    # no dueling: the plain head obeys the same rule
    plain = _net(k=3, dueling=False)
    qp = plain(_obs(4, 3, feasible=feasible, seed=2)).detach().numpy().reshape(4, 9, 8)
    np.testing.assert_allclose(
        qp[:, ~ok], np.repeat(qp[:, 8:9] - NET.INFEASIBLE_MARGIN, (~ok).sum(), axis=1), atol=1e-6
    )
    assert all(ok[a // 8] for a in qp.reshape(4, 72).argmax(axis=1))
    # an all-zero frame (no feasibility bits at all) still has stay, and finite values
    zero = _net()(torch.zeros(2, 1, 4, T, dtype=torch.uint8))
    assert torch.isfinite(zero).all()


def test_action_inputs_score_every_position_and_yaw_with_one_set_of_weights():
    """active.action_inputs: A_p(s, i) = f(state, one-hot i, collected share i, frontier i, feasible i),
    one f for all 9 positions (and one g for the 8 yaws): without the one-hot, two positions with the
    same bytes get the same advantage, and a position's own bytes move its advantage."""
    net = _net(action_inputs=True)
    d = net.d_model
    with torch.no_grad():
        net.adv_p[0].weight[:, d : d + 9] = 0.0  # drop the one-hot: positions differ only by their bytes
        net.adv_a[0].weight[:, d : d + 8] = 0.0
    x = _obs(1, 4, seed=5)
    seen = COLS["seen"]
    x[0, 0, -1, seen : seen + 9] = torch.tensor([0, 0, 255, 0, 128, 0, 0, 0, 0], dtype=torch.uint8)
    x[0, 0, -1, seen + 9 : seen + 17] = torch.tensor([0, 255, 0, 0, 0, 0, 0, 255], dtype=torch.uint8)
    x[0, 0, -1, COLS["frontier"] : COLS["width"]] = 0
    x[0, 0, -1, COLS["frontier"] + 6] = 64  # position 6: new ground 4 moves away
    h, feasible = net.encode(x)
    _, ap, aa = net.factored(h, feasible, net.collected(x))
    ap, aa = ap[0].detach().numpy(), aa[0].detach().numpy()
    same = [0, 1, 3, 5, 7, 8]
    np.testing.assert_allclose(ap[same], ap[0], atol=1e-6)
    assert min(abs(ap[i] - ap[j]) for i, j in [(2, 0), (4, 0), (4, 2), (6, 0), (6, 2), (6, 4)]) > 1e-4
    np.testing.assert_allclose(aa[[0, 2, 3, 4, 5, 6]], aa[0], atol=1e-6)
    assert aa[1] == pytest.approx(aa[7], abs=1e-6) and abs(aa[1] - aa[0]) > 1e-4
    assert ap.mean() == pytest.approx(0.0, abs=1e-5) and aa.mean() == pytest.approx(0.0, abs=1e-5)


@pytest.mark.parametrize("k", [1, 2, 3, 4])
@pytest.mark.parametrize(
    "context,dueling,action_inputs",
    [
        (True, True, False),
        (False, True, False),
        (True, False, False),
        (False, False, False),
        (True, True, True),
        (False, True, True),
    ],
)
def test_shapes(k, context, dueling, action_inputs):
    net = _net(k, context=context, dueling=dueling, action_inputs=action_inputs)
    q = net(_obs(3, k, valid_from=k - 1))
    assert q.shape == (3, 72) and q.dtype == torch.float32 and torch.isfinite(q).all()
    assert net.window == k and net.feature_dim == F_DIM


def test_padding_mask_ignores_invalid_slots():
    """A window whose early slots are invalid gives the same Q as the same valid tokens alone."""
    net = _net(4)
    a = _obs(2, 4, valid_from=2, seed=1)
    b = a.clone()
    b[:, 0, :2] = torch.randint(0, 256, (2, 2, T), dtype=torch.uint8)  # other garbage in the invalid slots
    b[:, 0, :2, COLS["valid"]] = 0
    torch.testing.assert_close(net(a), net(b), atol=1e-5, rtol=1e-5)
    short = _net(2)  # same weights; the slot embeddings are by age (0 = newest), so rows 0..1 carry over
    short.load_state_dict({k: (v[:2] if k == "slot" else v) for k, v in net.state_dict().items()})
    torch.testing.assert_close(net(a), short(a[:, :, 2:]), atol=1e-5, rtol=1e-5)
    # ... and the mask matters: the same slots marked valid change the output
    c = b.clone()
    c[:, 0, :2, COLS["valid"]] = 255
    assert not torch.allclose(net(b), net(c), atol=1e-4)


def test_no_context_sees_only_the_newest_token():
    net = _net(4, context=False)
    a = _obs(2, 4, seed=4)
    b = a.clone()
    b[:, 0, :3] = 7
    torch.testing.assert_close(net(a), net(b))


def test_bad_shapes_are_rejected():
    with pytest.raises(ValueError, match="token frame"):
        NET((2, 4, T), 72)
    with pytest.raises(ValueError, match="feature columns"):
        NET((1, 4, 20), 72)
    with pytest.raises(ValueError, match="joint actions"):
        NET((1, 4, T), 9)
    with pytest.raises(ValueError, match="window"):
        NET((1, 4, T), 72, window=3)
    with pytest.raises(ValueError, match="feature_dim"):
        NET((1, 4, T), 72, feature_dim=F_DIM + 1)


def _cfg(**active) -> Config:
    cfg = Config()
    cfg.env.task = "active_objects"
    cfg.active.d_model, cfg.active.heads, cfg.active.layers, cfg.active.window = 16, 2, 1, 3
    for k, v in active.items():
        setattr(cfg.active, k, v)
    return cfg


def test_build_policy_and_algorithm_from_config():
    from lookout.learner.losses import make_algorithm
    from lookout.learner.losses.active import ActiveDuelingDQN

    cfg = _cfg(dueling=False, context=False)
    net = build_policy(cfg, (1, 3, T), 72)
    assert isinstance(net, FactoredDuelingTransformer)
    assert (net.d_model, net.window, net.context, net.dueling) == (16, 3, False, False)
    with pytest.raises(ValueError, match="window"):
        build_policy(_cfg(window=4), (1, 3, T), 72)

    cfg = _cfg()
    cfg.learner.batch_size = 8
    algo = make_algorithm(cfg, (1, 3, T), 72)
    assert isinstance(algo, ActiveDuelingDQN) and isinstance(algo.policy, FactoredDuelingTransformer)
    b = 8
    batch = TensorDict(
        {
            "observation": _obs(b, 3, valid_from=1, seed=5),
            "action": torch.arange(b) * 9 % 72,
            "discount": torch.full((b,), 0.95),
            "next": TensorDict(
                {
                    "observation": _obs(b, 3, seed=6),
                    "reward": torch.ones(b),
                    "done": torch.zeros(b, dtype=torch.bool),
                    "terminated": torch.zeros(b, dtype=torch.bool),
                },
                batch_size=[b],
            ),
        },
        batch_size=[b],
    )
    before = [p.detach().clone() for p in algo.policy.parameters()]
    metrics, td = algo.update(batch)
    assert np.isfinite(metrics["loss"]) and td.shape == (b,) and torch.isfinite(td).all()
    assert any(not torch.equal(p0, p) for p0, p in zip(before, algo.policy.parameters()))


@pytest.mark.parametrize(
    "context,dueling,action_inputs", [(True, True, False), (False, False, False), (True, True, True)]
)
def test_script_trace_and_onnx_equal_eager(context, dueling, action_inputs, tmp_path):
    net = _net(3, context=context, dueling=dueling, action_inputs=action_inputs)
    x = _obs(2, 3, valid_from=1, feasible=[True] * 4 + [False] * 4 + [True])
    x2 = _obs(5, 3, valid_from=2, seed=9)
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scripted = torch.jit.script(net)
        traced = torch.jit.trace(net, x, check_trace=False)
        for m in (scripted, traced):
            torch.testing.assert_close(m(x2), net(x2))
    onnx = pytest.importorskip("onnx")
    path = tmp_path / "q.onnx"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(net, (x,), str(path), input_names=["obs"], output_names=["q"], dynamo=False, opset_version=17)
    onnx.checker.check_model(onnx.load(str(path)))
    try:
        import onnxruntime as ort
    except ImportError:
        return
    got = ort.InferenceSession(str(path)).run(None, {"obs": x.numpy()})[0]
    np.testing.assert_allclose(got, net(x).detach().numpy(), atol=1e-5)
