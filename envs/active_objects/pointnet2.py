"""PointNet++ (single-scale grouping) in plain PyTorch: one feature vector per view.

Three set-abstraction levels (Qi et al. 2017, SSG): farthest point sampling picks centres, a ball
query groups up to ``k`` neighbours within a radius, a shared MLP on (neighbour - centre) / radius
and the neighbours' features, max-pooled per centre. Defaults: 512 input points -> 64 centres
(r = 0.4 m, 16 neighbours) -> 16 centres (r = 0.8 m, 16 neighbours) -> one global vector of
``feature_dim`` = 256 (small, so pretraining fits in about a minute on one core).

Points are taken in the robot's frame (x along the view's yaw, y to its left, z up from the
floor), so the feature describes what the camera sees, not where in the home it is; the pose
enters the policy separately.

Sampling and grouping do not depend on the weights, so :func:`group` runs once per view and
pretraining and encoding only run the MLPs. Pretraining (:func:`pretrain`): a multi-label head
predicting which classes have a detectable object in the view (BCE over NUM_CLASSES), on the
split's pre-train-home views; then the encoder is frozen and :func:`encode_home` computes the
features once per view (pipeline.py caches them). That keeps the policy's updates cheap on 2
cores. On a machine with a GPU the encoder could instead be trained with the policy: build
:class:`PointNet2` in the Q-network, feed it :func:`group`'s tensors per window frame and leave its
parameters trainable (``PointNet2Config.finetune`` records that choice; nothing here uses it).
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Sequence

import numpy as np
import torch
from torch import nn

from .views import MIN_POINTS, NUM_CLASSES, YAWS, HomeViews

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class PointNet2Config:
    points: int = 512  # input points per view (a seeded random subset of the view's points)
    centres1: int = 64
    radius1: float = 0.4
    k1: int = 16
    centres2: int = 16
    radius2: float = 0.8
    k2: int = 16
    mlp1: tuple[int, ...] = (32, 32, 64)
    mlp2: tuple[int, ...] = (64, 64, 128)
    mlp3: tuple[int, ...] = (128, 256)
    epochs: int = 6
    batch: int = 32
    lr: float = 3e-3
    max_views: int = 2000  # pretraining views drawn from the pre-train homes (all when fewer)
    seed: int = 0
    finetune: bool = False  # train with the policy (GPU machines); here always frozen

    @property
    def feature_dim(self) -> int:
        return self.mlp3[-1]


def ego_points(home: HomeViews, v: int) -> np.ndarray:
    """View v's points (N, 3) in the robot frame of its node and yaw."""
    node, yaw = divmod(int(v), YAWS)
    a = yaw * np.pi / 4
    c, s = np.cos(a), np.sin(a)
    d = home.points[v, :, :2] - home.nodes[node]
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], home.points[v, :, 2]], axis=1).astype(
        np.float32
    )


def _fps(x: torch.Tensor, k: int) -> torch.Tensor:
    """(B, k) farthest point sampling indices into x (B, N, 3), starting at point 0."""
    b, n, _ = x.shape
    idx = torch.zeros((b, k), dtype=torch.long)
    dist = torch.full((b, n), float("inf"))
    cur = torch.zeros(b, dtype=torch.long)
    ar = torch.arange(b)
    for i in range(k):
        idx[:, i] = cur
        d = ((x - x[ar, cur][:, None]) ** 2).sum(-1)
        dist = torch.minimum(dist, d)
        cur = dist.argmax(dim=1)
    return idx


def _ball(x: torch.Tensor, centres: torch.Tensor, r: float, k: int) -> torch.Tensor:
    """(B, S, k) indices of up to k points of x (B, N, 3) within r of each centre (B, S, 3), the
    first ones in index order, padded with the first (each centre is one of x's points, so there
    always is one)."""
    n = x.shape[1]
    d2 = ((centres[:, :, None] - x[:, None]) ** 2).sum(-1)
    key = torch.where(d2 <= r * r, torch.arange(n).expand_as(d2), n)
    key = key.topk(min(k, n), dim=-1, largest=False).values
    first = key[..., :1].expand_as(key)
    return torch.where(key == n, first, key)


@dataclasses.dataclass
class Groups:
    """Weight-independent sampling and grouping of B views."""

    xyz: torch.Tensor  # (B, P, 3) input points
    c1: torch.Tensor  # (B, S1) centre indices into xyz
    g1: torch.Tensor  # (B, S1, K1) neighbour indices into xyz
    c2: torch.Tensor  # (B, S2) centre indices into the S1 centres
    g2: torch.Tensor  # (B, S2, K2) neighbour indices into the S1 centres

    def __getitem__(self, i) -> Groups:
        return Groups(self.xyz[i], self.c1[i], self.g1[i], self.c2[i], self.g2[i])

    def __len__(self) -> int:
        return len(self.xyz)


def _gather(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """x (B, N, C), idx (B, ...) -> (B, ..., C)."""
    b = x.shape[0]
    flat = idx.reshape(b, -1)
    out = torch.gather(x, 1, flat[..., None].expand(-1, -1, x.shape[-1]))
    return out.reshape(*idx.shape, x.shape[-1])


@torch.no_grad()
def group(points: np.ndarray, cfg: PointNet2Config, chunk: int = 128) -> Groups:
    """Sampling and grouping of views (B, P, 3) with P == cfg.points."""
    if points.ndim != 3 or points.shape[1:] != (cfg.points, 3):
        raise ValueError(f"points must be (B, {cfg.points}, 3), got {points.shape}")
    out = []
    for lo in range(0, len(points), chunk):
        x = torch.from_numpy(np.ascontiguousarray(points[lo : lo + chunk], np.float32))
        c1 = _fps(x, cfg.centres1)
        x1 = _gather(x, c1)
        g1 = _ball(x, x1, cfg.radius1, cfg.k1)
        c2 = _fps(x1, cfg.centres2)
        g2 = _ball(x1, _gather(x1, c2), cfg.radius2, cfg.k2)
        out.append((x, c1, g1.short(), c2, g2.short()))
    if not out:
        z = torch.zeros
        return Groups(
            z((0, cfg.points, 3)),
            z((0, cfg.centres1), dtype=torch.long),
            z((0, cfg.centres1, cfg.k1), dtype=torch.int16),
            z((0, cfg.centres2), dtype=torch.long),
            z((0, cfg.centres2, cfg.k2), dtype=torch.int16),
        )
    return Groups(*(torch.cat([o[i] for o in out]) for i in range(5)))


def _mlp(sizes: Sequence[int]) -> nn.Sequential:
    # LayerNorm stands in for PointNet++'s BatchNorm (batch statistics of a few views are noisy);
    # without a norm the few hundred pretraining steps barely move the presence head
    layers: list[nn.Module] = []
    for a, b in zip(sizes[:-1], sizes[1:], strict=True):
        layers += [nn.Linear(a, b), nn.LayerNorm(b), nn.ReLU()]
    return nn.Sequential(*layers)


class PointNet2(nn.Module):
    """Groups -> (B, feature_dim) view features; ``head`` gives the class-presence logits."""

    def __init__(self, cfg: PointNet2Config | None = None):
        super().__init__()
        self.cfg = cfg = cfg or PointNet2Config()
        self.sa1 = _mlp((6, *cfg.mlp1))
        self.sa2 = _mlp((3 + cfg.mlp1[-1], *cfg.mlp2))
        self.sa3 = _mlp((3 + cfg.mlp2[-1], *cfg.mlp3))
        self.head = nn.Linear(cfg.feature_dim, NUM_CLASSES)

    def forward(self, g: Groups) -> torch.Tensor:
        cfg = self.cfg
        x1 = _gather(g.xyz, g.c1)  # (B, S1, 3)
        nb = _gather(g.xyz, g.g1.long())
        # the neighbours' own positions (robot frame, metres / 4) beside the offsets: the height of
        # a surface says a lot about what it belongs to, and offsets alone lose it
        f1 = self.sa1(torch.cat([(nb - x1[:, :, None]) / cfg.radius1, nb / 4.0], dim=-1)).amax(dim=2)  # (B, S1, C1)
        x2 = _gather(x1, g.c2)
        g2 = g.g2.long()
        rel2 = (_gather(x1, g2) - x2[:, :, None]) / cfg.radius2
        f2 = self.sa2(torch.cat([rel2, _gather(f1, g2)], dim=-1)).amax(dim=2)  # (B, S2, C2)
        # global level: centre positions relative to the robot (metres / 4: the views reach ~5 m)
        return self.sa3(torch.cat([x2 / 4.0, f2], dim=-1)).amax(dim=1)

    def logits(self, g: Groups) -> torch.Tensor:
        return self.head(self.forward(g))


def view_inputs(home: HomeViews, views: Sequence[int], cfg: PointNet2Config) -> np.ndarray:
    """(len(views), cfg.points, 3) robot-frame encoder inputs: a subset seeded by (home, view)."""
    n = home.points.shape[1]
    if cfg.points > n:
        raise ValueError(f"the encoder takes {cfg.points} points but the views hold {n}")
    out = np.empty((len(views), cfg.points, 3), np.float32)
    for i, v in enumerate(views):
        rng = np.random.default_rng([cfg.seed, home.seed, home.home, int(v)])
        pick = np.sort(rng.choice(n, cfg.points, replace=False))
        out[i] = ego_points(home, v)[pick]
    return out


def presence(home: HomeViews, views: Sequence[int]) -> np.ndarray:
    """(len(views), NUM_CLASSES) 1 where the view has a detectable object of the class."""
    out = np.zeros((len(views), NUM_CLASSES), np.float32)
    for i, v in enumerate(views):
        out[i, home.classes[home.visible[v] >= MIN_POINTS]] = 1.0
    return out


def pretrain(homes: Sequence[HomeViews], cfg: PointNet2Config | None = None) -> tuple[PointNet2, dict]:
    """Train the encoder + class-presence head on (up to cfg.max_views of) the homes' views."""
    cfg = cfg or PointNet2Config()
    t0 = time.perf_counter()
    refs = [(h, v) for h in homes for v in range(h.num_views)]
    if not refs:
        raise ValueError("pretrain needs at least one view")
    rng = np.random.default_rng(cfg.seed)
    if len(refs) > cfg.max_views:
        refs = [refs[i] for i in np.sort(rng.choice(len(refs), cfg.max_views, replace=False))]
    pts = np.concatenate([view_inputs(h, [v], cfg) for h, v in refs])
    y = torch.from_numpy(np.concatenate([presence(h, [v]) for h, v in refs]))
    groups = group(pts, cfg)
    t_group = time.perf_counter() - t0
    with torch.random.fork_rng(devices=[]):  # seeded, leaving the caller's torch RNG alone
        torch.manual_seed(cfg.seed)
        net = PointNet2(cfg)
    # the detector's hand-written AdamW: torch.optim imports torch._dynamo (~3 s) on first use
    from .detector import Adam, one_cycle

    opt = Adam(net.parameters(), lr=cfg.lr, weight_decay=1e-4)
    # most classes are absent from most views: weigh the present ones up (else all-absent wins)
    pos = y.mean(dim=0).clamp(0.01, 0.99)
    pos_w = ((1 - pos) / pos).clamp(max=20.0)
    n = len(groups)
    steps = cfg.epochs * ((n + cfg.batch - 1) // cfg.batch)
    gen = torch.Generator().manual_seed(cfg.seed)
    step = 0
    net.train()
    for _ in range(cfg.epochs):
        perm = torch.randperm(n, generator=gen)
        for lo in range(0, n, cfg.batch):
            idx = perm[lo : lo + cfg.batch]
            loss = nn.functional.binary_cross_entropy_with_logits(net.logits(groups[idx]), y[idx], pos_weight=pos_w)
            opt.zero_grad()
            loss.backward()
            opt.step(one_cycle(step, steps, cfg.lr))
            step += 1
    net.eval()
    for p in net.parameters():
        p.requires_grad_(False)
    with torch.no_grad():
        pred = torch.cat([net.logits(groups[lo : lo + 256]) for lo in range(0, n, 256)]) > 0
    acc = float((pred == (y > 0.5)).float().mean())
    info = {
        "views": n,
        "epochs": cfg.epochs,
        "group_s": t_group,
        "seconds": time.perf_counter() - t0,
        "bit_acc": acc,
        "recall": float(pred[y > 0.5].float().mean()),
    }
    log.info("PointNet++ pretrain: %s", info)
    return net, info


@torch.no_grad()
def encode(net: PointNet2, home: HomeViews, views: Sequence[int] | None = None, chunk: int = 256) -> np.ndarray:
    """(len(views), feature_dim) float32 frozen features of a home's views (all by default)."""
    views = list(range(home.num_views)) if views is None else list(views)
    net.eval()
    out = []
    for lo in range(0, len(views), chunk):
        g = group(view_inputs(home, views[lo : lo + chunk], net.cfg), net.cfg)
        out.append(net(g).numpy())
    if not out:
        return np.zeros((0, net.cfg.feature_dim), np.float32)
    return np.concatenate(out).astype(np.float32)


def presence_accuracy(net: PointNet2, home: HomeViews) -> float:
    """Per-class bit accuracy of the class-presence head on a home (a sanity check of the features)."""
    f = torch.from_numpy(encode(net, home))
    with torch.no_grad():
        pred = (net.head(f) > 0).numpy()
    return float((pred == (presence(home, range(home.num_views)) > 0.5)).mean())


def state_dict(net: PointNet2) -> dict:
    cfg = dataclasses.asdict(net.cfg)
    return {"cfg": cfg, "net": net.state_dict()}


def from_state_dict(state: dict) -> PointNet2:
    kw = dict(state["cfg"])
    for k in ("mlp1", "mlp2", "mlp3"):
        kw[k] = tuple(kw[k])
    net = PointNet2(PointNet2Config(**kw))
    net.load_state_dict(state["net"])
    net.eval()
    for p in net.parameters():
        p.requires_grad_(False)
    return net
