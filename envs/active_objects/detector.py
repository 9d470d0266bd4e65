"""A VoteNet stand-in that trains in seconds on 2 cores: proposals + a small PointNet per proposal.

- **Proposals** (:func:`proposal_labels`): drop floor (z < ``floor_z``) and ceiling (z > ``ceiling_z``)
  points and the points of large vertical axis-aligned planes (walls: a thin slab at constant x or y
  holding many points over a wide and tall span; furniture is only ever rotated by multiples of 90
  degrees, and so are the homes' walls), then label the connected components of the occupied
  ``voxel`` grid (26-connectivity, ``scipy.ndimage.label``). Components under ``min_points``
  points are dropped. Wall pieces that survive become flat clusters the classifier learns to call
  background.
- **Classifier** (:class:`ProposalNet`): a shared MLP on the proposal's ``sample`` points, centred
  on its axis-aligned extent but *not* rescaled (size is what tells a bed from a chair), max-pooled,
  joined with the extent, height and point count, gives logits over NUM_CLASSES + 1 (the last one
  background) and a box residual: centre offset and log size ratio relative to the proposal's
  extent, floored at ``size_floor`` per axis (a wall-facing slab is nearly flat in depth).
- **Labels**: a proposal whose points are >= 50% one object's, and that object detectable in the
  view (>= views.MIN_POINTS points), takes that object's class and full box; otherwise background.
- **Detections**: for every proposal and every object class with probability >= ``min_score`` one
  box (as votenet's per-class proposals), then per-class NMS at IoU ``nms_iou``.

Proposals are cached per view array (keyed by the array's identity), so fitting, fine-tuning and
detecting the same home again does not recluster it.
"""

from __future__ import annotations

import copy
import dataclasses
import logging
import time
import weakref
from collections.abc import Sequence

import numpy as np
import torch
from scipy import ndimage
from torch import nn

from .map_eval import iou_matrix
from .views import MIN_POINTS, NUM_CLASSES, HomeViews

log = logging.getLogger(__name__)
BACKGROUND = NUM_CLASSES
N_EXTRA = 8  # hand features per proposal beside the pooled points


@dataclasses.dataclass(frozen=True)
class DetectorConfig:
    voxel: float = 0.12  # metres per voxel of the connected-components grid
    floor_z: float = 0.05
    ceiling_z: float = 2.2
    wall_bin: float = 0.06  # slab thickness of the wall-plane test
    wall_span: float = 1.2  # a wall slab spans at least this much horizontally ...
    wall_height: float = 0.7  # ... and vertically
    wall_points: int = 40  # ... and holds at least this many points
    wall_cell: float = 0.2  # cells of the slab's connected-patch test
    wall_behind: float = 0.02  # at most this fraction of the view's points beyond a wall
    min_points: int = 12  # smaller components are not proposals
    sample: int = 32  # points per proposal fed to the PointNet
    size_floor: float = 0.2  # metres: the residual's scale per axis is max(extent, size_floor)
    hidden: int = 32
    feat: int = 64
    lr: float = 1e-2
    batch: int = 128
    weight_decay: float = 1e-4
    box_weight: float = 1.0
    min_score: float = 0.05
    nms_iou: float = 0.25
    seed: int = 0

    def proposal_key(self) -> tuple:
        return (
            self.voxel,
            self.floor_z,
            self.ceiling_z,
            self.wall_bin,
            self.wall_span,
            self.wall_height,
            self.wall_points,
            self.wall_cell,
            self.wall_behind,
            self.min_points,
        )


@dataclasses.dataclass
class Detections:
    boxes: np.ndarray  # (K, 6) float32
    classes: np.ndarray  # (K,) int64
    scores: np.ndarray  # (K,) float32
    probs: np.ndarray  # (K, NUM_CLASSES) float32: the proposal's softmax over classes + background, background dropped

    def __len__(self) -> int:
        return len(self.boxes)


# --- proposals -------------------------------------------------------------------------------------


def _wall_mask(p: np.ndarray, allp: np.ndarray, cfg: DetectorConfig) -> np.ndarray:
    """Points of p (n, 3) (the view's points above the floor) on walls: vertical planes at constant x
    or y where, within a thin slab, a connected patch of occupied (u, z) cells spans at least
    wall_span x wall_height, and (almost) none of the view's points allp lie beyond the slab on one
    side: a camera sees nothing behind a wall, while a furniture face has the rest of the piece (and
    the wall) behind it. A wall seen edge-on, or faces of different pieces that share the slab, do
    not form one wide and tall patch."""
    wall = np.zeros(len(p), bool)
    for axis in (0, 1):
        other = 1 - axis
        b = np.floor(p[:, axis] / cfg.wall_bin).astype(np.int64)
        b0 = b.min()
        counts = np.bincount(b - b0)
        # a plane may straddle a bin edge: test each bin together with its upper neighbour
        pair = counts[:-1] + counts[1:] if len(counts) > 1 else counts
        for k in np.flatnonzero(pair >= cfg.wall_points):
            lo, hi = (b0 + k) * cfg.wall_bin, (b0 + k + 2) * cfg.wall_bin
            beyond = min(int((allp[:, axis] < lo - cfg.wall_bin).sum()), int((allp[:, axis] > hi + cfg.wall_bin).sum()))
            if beyond > cfg.wall_behind * len(allp):
                continue
            sel = np.flatnonzero((b - b0 == k) | (b - b0 == k + 1))
            q = p[sel][:, [other, 2]]
            if np.ptp(q[:, 0]) < cfg.wall_span or np.ptp(q[:, 1]) < cfg.wall_height:
                continue
            cells = np.floor((q - q.min(axis=0)) / cfg.wall_cell).astype(np.int64)
            grid = np.zeros(cells.max(axis=0) + 1, bool)
            grid[cells[:, 0], cells[:, 1]] = True
            lab, n = ndimage.label(grid, structure=np.ones((3, 3), bool))
            pl = lab[cells[:, 0], cells[:, 1]] - 1
            for c in range(n):
                m = pl == c
                if (
                    m.sum() >= cfg.wall_points
                    and np.ptp(q[m, 0]) >= cfg.wall_span
                    and np.ptp(q[m, 1]) >= cfg.wall_height
                ):
                    wall[sel[m]] = True
    return wall


def proposal_labels(points: np.ndarray, cfg: DetectorConfig | None = None) -> np.ndarray:
    """(N,) int16 proposal index per point of one view (N, 3); -1 = floor, ceiling, wall or too small."""
    cfg = cfg or DetectorConfig()
    points = np.asarray(points, np.float32)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be (N, 3), got {points.shape}")
    out = np.full(len(points), -1, np.int16)
    keep = np.flatnonzero((points[:, 2] >= cfg.floor_z) & (points[:, 2] <= cfg.ceiling_z))
    if len(keep) < cfg.min_points:
        return out
    keep = keep[~_wall_mask(points[keep], points, cfg)]
    if len(keep) < cfg.min_points:
        return out
    p = points[keep]
    ijk = np.floor((p - p.min(axis=0)) / cfg.voxel).astype(np.int64)
    grid = np.zeros(ijk.max(axis=0) + 1, bool)
    grid[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = True
    lab, n = ndimage.label(grid, structure=np.ones((3, 3, 3), bool))
    pl = lab[ijk[:, 0], ijk[:, 1], ijk[:, 2]] - 1
    sizes = np.bincount(pl, minlength=n)
    ok = np.flatnonzero(sizes >= cfg.min_points)
    remap = np.full(n, -1, np.int64)
    remap[ok] = np.arange(len(ok))
    out[keep] = remap[pl]
    return out


_CACHE: dict[int, tuple[weakref.ref, tuple, np.ndarray]] = {}


def _remember(points: np.ndarray, key: tuple, labels: np.ndarray) -> None:
    i = id(points)
    _CACHE[i] = (weakref.ref(points, lambda _r: _CACHE.pop(i, None)), key, labels)


def home_proposals(points: np.ndarray, cfg: DetectorConfig | None = None) -> np.ndarray:
    """(V, N) int16 proposal labels of every view of a (V, N, 3) array, cached by the array's identity."""
    cfg = cfg or DetectorConfig()
    key = cfg.proposal_key()
    hit = _CACHE.get(id(points))
    if hit is not None and hit[0]() is points and hit[1] == key:
        return hit[2]
    labels = np.stack([proposal_labels(p, cfg) for p in points]) if len(points) else np.zeros((0, 0), np.int16)
    _remember(points, key, labels)
    return labels


def set_home_proposals(points: np.ndarray, labels: np.ndarray, cfg: DetectorConfig | None = None) -> None:
    """Seed the cache with proposals loaded from disk (pipeline.py)."""
    cfg = cfg or DetectorConfig()
    if labels.shape != points.shape[:2]:
        raise ValueError(f"proposal labels {labels.shape} do not match points {points.shape}")
    _remember(points, cfg.proposal_key(), labels)


@dataclasses.dataclass
class ProposalBatch:
    """Every proposal of a set of views, ready for the network."""

    pts: np.ndarray  # (T, S, 3) float32 sampled points, centred on the extent's centre
    extra: np.ndarray  # (T, N_EXTRA) float32
    prop_box: np.ndarray  # (T, 6) float32 the proposal's axis-aligned extent
    view: np.ndarray  # (T,) int64 position of the view in the input list
    label: np.ndarray  # (T,) int64 class or BACKGROUND (training only)
    target: np.ndarray  # (T, 6) float32 residual target (training only, zeros for background)
    obj: np.ndarray  # (T,) int64 majority object (>= 50% of the points), -1 none

    def __len__(self) -> int:
        return len(self.view)


def _residual(gt: np.ndarray, prop: np.ndarray, floor: float) -> np.ndarray:
    s = np.maximum(prop[:, 3:], floor)
    return np.concatenate([(gt[:, :3] - prop[:, :3]) / s, np.log(np.maximum(gt[:, 3:], 1e-3) / s)], axis=1)


def _apply_residual(res: np.ndarray, prop: np.ndarray, floor: float) -> np.ndarray:
    s = np.maximum(prop[:, 3:], floor)
    return np.concatenate([prop[:, :3] + res[:, :3] * s, s * np.exp(np.clip(res[:, 3:], -3, 3))], axis=1)


def gather_proposals(
    views: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray | None]],
    cfg: DetectorConfig,
    rng: np.random.Generator | None,
    home_boxes: Sequence[np.ndarray | None] | None = None,
    home_classes: Sequence[np.ndarray | None] | None = None,
    home_visible: Sequence[np.ndarray | None] | None = None,
) -> ProposalBatch:
    """views: (points (N, 3), proposal labels (N,), instance ids (N,) or None). With instance ids,
    home_boxes / home_classes / home_visible[i] (boxes, classes, visible counts of view i's objects)
    give the training labels. rng draws each proposal's points (None: evenly spaced, deterministic)."""
    pts, extra, pbox, vidx, lab, tgt, objs = [], [], [], [], [], [], []
    s = cfg.sample
    for i, (p, pl, inst) in enumerate(views):
        n = int(pl.max()) + 1 if len(pl) else 0
        if n <= 0:
            continue
        order = np.argsort(pl, kind="stable")
        counts = np.bincount(pl[pl >= 0], minlength=n)
        starts = np.searchsorted(pl[order], np.arange(n))
        for k in range(n):
            idx = order[starts[k] : starts[k] + counts[k]]
            q = p[idx]
            lo, hi = q.min(axis=0), q.max(axis=0)
            c = (lo + hi) / 2
            if len(idx) == s:
                pick = idx
            elif rng is None:  # inference: the same points whatever else is in the batch
                pick = idx[(np.arange(s) * len(idx)) // s]
            else:
                pick = idx[rng.integers(0, len(idx), s)]
            pts.append(p[pick] - c)
            ext = hi - lo
            extra.append([*ext, c[2], lo[2], hi[2], np.log(len(idx)), len(idx) / 100.0])
            pbox.append(np.concatenate([c, ext]))
            vidx.append(i)
            o, label, t = -1, BACKGROUND, np.zeros(6, np.float32)
            if inst is not None:
                ids, cnt = np.unique(inst[idx], return_counts=True)
                j = int(np.argmax(cnt))
                if ids[j] >= 0 and cnt[j] * 2 >= len(idx):
                    o = int(ids[j])
                    if home_visible[i][o] >= MIN_POINTS:
                        label = int(home_classes[i][o])
                        t = _residual(home_boxes[i][o][None], pbox[-1][None], cfg.size_floor)[0]
            objs.append(o)
            lab.append(label)
            tgt.append(t)
    if not pts:
        z = np.zeros
        return ProposalBatch(
            z((0, s, 3), np.float32),
            z((0, N_EXTRA), np.float32),
            z((0, 6), np.float32),
            z(0, np.int64),
            z(0, np.int64),
            z((0, 6), np.float32),
            z(0, np.int64),
        )
    return ProposalBatch(
        np.asarray(pts, np.float32),
        np.asarray(extra, np.float32),
        np.asarray(pbox, np.float32),
        np.asarray(vidx, np.int64),
        np.asarray(lab, np.int64),
        np.asarray(tgt, np.float32),
        np.asarray(objs, np.int64),
    )


# --- network ---------------------------------------------------------------------------------------


class ProposalNet(nn.Module):
    def __init__(self, hidden: int = 64, feat: int = 128):
        super().__init__()
        self.point_mlp = nn.Sequential(
            nn.Linear(3, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, feat)
        )
        self.head = nn.Sequential(
            nn.Linear(feat + N_EXTRA, 128), nn.ReLU(), nn.Linear(128, 128), nn.ReLU(), nn.Linear(128, NUM_CLASSES + 7)
        )

    def forward(self, pts: torch.Tensor, extra: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        g = self.point_mlp(pts).amax(dim=1)
        out = self.head(torch.cat([g, extra], dim=1))
        return out[:, : NUM_CLASSES + 1], out[:, NUM_CLASSES + 1 :]


def _nms(boxes: np.ndarray, scores: np.ndarray, thr: float) -> np.ndarray:
    order = np.argsort(-scores, kind="stable")
    if len(order) <= 1:
        return order
    iou = iou_matrix(boxes[order], boxes[order])
    keep = np.ones(len(order), bool)
    for a in range(len(order)):
        if keep[a]:
            keep[a + 1 :] &= iou[a, a + 1 :] <= thr
    return order[keep]


class Adam:
    """AdamW with a one-cycle-like schedule, by hand: torch.optim's first construction imports
    torch._dynamo (~3 s on these cores), more than a whole fine-tuning run is allowed to take."""

    def __init__(self, params, lr: float, weight_decay: float = 0.0, betas=(0.9, 0.999), eps: float = 1e-8):
        self.params = [p for p in params if p.requires_grad]
        self.lr, self.wd, self.b1, self.b2, self.eps = lr, weight_decay, betas[0], betas[1], eps
        self.m = [torch.zeros_like(p) for p in self.params]
        self.v = [torch.zeros_like(p) for p in self.params]
        self.t = 0

    def zero_grad(self) -> None:
        for p in self.params:
            p.grad = None

    @torch.no_grad()
    def step(self, lr: float) -> None:
        self.t += 1
        c1, c2 = 1 - self.b1**self.t, 1 - self.b2**self.t
        for p, m, v in zip(self.params, self.m, self.v, strict=True):
            if p.grad is None:
                continue
            g = p.grad
            m.mul_(self.b1).add_(g, alpha=1 - self.b1)
            v.mul_(self.b2).addcmul_(g, g, value=1 - self.b2)
            if self.wd:
                p.mul_(1 - lr * self.wd)
            p.addcdiv_(m, (v / c2).sqrt_().add_(self.eps), value=-lr / c1)


def one_cycle(step: int, total: int, peak: float, warm: float = 0.15) -> float:
    """Linear warm-up to ``peak`` over the first ``warm`` of the steps, cosine down to peak / 100."""
    w = max(1, int(total * warm))
    if step < w:
        return peak * (0.1 + 0.9 * step / w)
    f = (step - w) / max(1, total - w)
    return peak * (0.01 + 0.99 * 0.5 * (1 + np.cos(np.pi * f)))


ViewRef = tuple[HomeViews, int]


class Detector:
    def __init__(self, cfg: DetectorConfig | None = None):
        self.cfg = cfg or DetectorConfig()
        self.net = self._new_net()
        self._rng = np.random.default_rng(self.cfg.seed)
        self.last_fit: dict = {}

    def _new_net(self) -> ProposalNet:
        with torch.random.fork_rng(devices=[]):  # seeded, leaving the caller's torch RNG alone
            torch.manual_seed(self.cfg.seed)
            return ProposalNet(self.cfg.hidden, self.cfg.feat)

    # -- training -----------------------------------------------------------------------------------

    def _batch(self, refs: Sequence[ViewRef], train: bool) -> ProposalBatch:
        views, boxes, classes, visible = [], [], [], []
        for home, v in refs:
            pl = home_proposals(home.points, self.cfg)[v]
            views.append((home.points[v], pl, home.inst[v] if train else None))
            boxes.append(home.boxes)
            classes.append(home.classes)
            visible.append(home.visible[v])
        return gather_proposals(views, self.cfg, self._rng, boxes, classes, visible)

    @staticmethod
    def _refs(homes_or_views) -> list[ViewRef]:
        refs: list[ViewRef] = []
        for x in homes_or_views:
            if isinstance(x, HomeViews):
                refs.extend((x, v) for v in range(x.num_views))
            elif isinstance(x, tuple) and len(x) == 2 and isinstance(x[0], HomeViews):
                if not 0 <= int(x[1]) < x[0].num_views:
                    raise ValueError(f"view {x[1]} out of range for home {x[0].home} ({x[0].num_views} views)")
                refs.append((x[0], int(x[1])))
            else:
                raise ValueError(f"expected HomeViews or (HomeViews, view index), got {type(x).__name__}")
        return refs

    def _train(self, batch: ProposalBatch, epochs: int, lr: float) -> dict:
        if epochs < 0:
            raise ValueError(f"epochs must be >= 0, got {epochs}")
        t0 = time.perf_counter()
        if len(batch) == 0 or epochs == 0:
            return {"proposals": len(batch), "epochs": epochs, "seconds": 0.0, "train_acc": float("nan")}
        pts = torch.from_numpy(batch.pts)
        extra = torch.from_numpy(batch.extra)
        label = torch.from_numpy(batch.label)
        target = torch.from_numpy(batch.target)
        fg = label != BACKGROUND
        opt = Adam(self.net.parameters(), lr=lr, weight_decay=self.cfg.weight_decay)
        n = len(batch)
        bs = self.cfg.batch
        steps = epochs * ((n + bs - 1) // bs)
        step = 0
        gen = torch.Generator().manual_seed(int(self._rng.integers(1 << 31)))
        self.net.train()
        for _ in range(epochs):
            perm = torch.randperm(n, generator=gen)
            for lo in range(0, n, bs):
                idx = perm[lo : lo + bs]
                p = pts[idx]
                # jitter: a few millimetres of noise and a random 90-degree turn/flip would break the
                # box targets' axes, so only the point noise is augmented
                p = p + 0.01 * torch.randn(p.shape, generator=gen)
                logits, res = self.net(p, extra[idx])
                loss = nn.functional.cross_entropy(logits, label[idx])
                f = fg[idx]
                if f.any():
                    loss = loss + self.cfg.box_weight * nn.functional.smooth_l1_loss(res[f], target[idx][f], beta=0.1)
                opt.zero_grad()
                loss.backward()
                opt.step(one_cycle(step, steps, lr))
                step += 1
        self.net.eval()
        with torch.no_grad():
            acc = float((self._logits(batch).argmax(1) == label).float().mean())
        out = {"proposals": n, "epochs": epochs, "seconds": time.perf_counter() - t0, "train_acc": acc}
        self.last_fit = out
        return out

    def fit(self, homes_or_views, epochs: int = 30) -> dict:
        """Train from scratch on whole homes (HomeViews) and/or (HomeViews, view) pairs."""
        refs = self._refs(homes_or_views)
        self.net = self._new_net()
        self._rng = np.random.default_rng(self.cfg.seed)
        out = self._train(self._batch(refs, train=True), epochs, self.cfg.lr)
        log.info("detector fit: %d views, %s", len(refs), out)
        return out

    def finetune(self, views: Sequence[ViewRef], epochs: int = 20, lr: float | None = None) -> dict:
        """Keep training the current weights on (HomeViews, view) pairs with their ground truth."""
        refs = self._refs(views)
        return self._train(self._batch(refs, train=True), epochs, lr if lr is not None else self.cfg.lr / 3)

    def copy(self, seed: int | None = None) -> Detector:
        """An independent copy; ``seed`` reseeds its training draws (proposal points, batches, noise)."""
        d = Detector(self.cfg)
        d.net = copy.deepcopy(self.net)
        if seed is not None:
            d._rng = np.random.default_rng([self.cfg.seed, int(seed)])
        return d

    # -- inference ----------------------------------------------------------------------------------

    def _logits(self, batch: ProposalBatch) -> torch.Tensor:
        return self._forward(batch)[0]

    @torch.no_grad()
    def _forward(self, batch: ProposalBatch) -> tuple[torch.Tensor, torch.Tensor]:
        self.net.eval()
        outs_l, outs_r = [], []
        for lo in range(0, len(batch), 4096):
            lg, r = self.net(torch.from_numpy(batch.pts[lo : lo + 4096]), torch.from_numpy(batch.extra[lo : lo + 4096]))
            outs_l.append(lg)
            outs_r.append(r)
        if not outs_l:
            return torch.zeros((0, NUM_CLASSES + 1)), torch.zeros((0, 6))
        return torch.cat(outs_l), torch.cat(outs_r)

    def proposal_outputs(self, batch: ProposalBatch) -> tuple[np.ndarray, np.ndarray]:
        """(probs (T, NUM_CLASSES + 1) softmax incl. background, boxes (T, 6)) of every proposal."""
        logits, res = self._forward(batch)
        probs = torch.softmax(logits, dim=1).numpy()
        boxes = _apply_residual(res.numpy().astype(np.float64), batch.prop_box.astype(np.float64), self.cfg.size_floor)
        return probs, boxes.astype(np.float32)

    def _detections(self, probs: np.ndarray, boxes: np.ndarray) -> Detections:
        cls_p = probs[:, :NUM_CLASSES]
        pi, ci = np.nonzero(cls_p >= self.cfg.min_score)
        keep_b, keep_c, keep_s, keep_p = [], [], [], []
        for c in np.unique(ci):
            sel = pi[ci == c]
            k = sel[_nms(boxes[sel].astype(np.float64), cls_p[sel, c], self.cfg.nms_iou)]
            keep_b.append(boxes[k])
            keep_c.append(np.full(len(k), c, np.int64))
            keep_s.append(cls_p[k, c])
            keep_p.append(cls_p[k])
        if not keep_b:
            return Detections(
                np.zeros((0, 6), np.float32),
                np.zeros(0, np.int64),
                np.zeros(0, np.float32),
                np.zeros((0, NUM_CLASSES), np.float32),
            )
        return Detections(
            np.concatenate(keep_b).astype(np.float32),
            np.concatenate(keep_c),
            np.concatenate(keep_s).astype(np.float32),
            np.concatenate(keep_p).astype(np.float32),
        )

    def detect(self, points: np.ndarray) -> Detections:
        """Detections in one view's points (N, 3)."""
        pl = proposal_labels(points, self.cfg)
        batch = gather_proposals([(np.asarray(points, np.float32), pl, None)], self.cfg, None)
        return self._detections(*self.proposal_outputs(batch))

    def detect_views(self, refs: Sequence[ViewRef]) -> list[Detections]:
        """Detections of many views at once (proposals from the cache, one batched forward)."""
        refs = self._refs(refs)
        batch = gather_proposals(
            [(h.points[v], home_proposals(h.points, self.cfg)[v], None) for h, v in refs],
            self.cfg,
            None,
        )
        probs, boxes = self.proposal_outputs(batch)
        out = []
        bounds = np.searchsorted(batch.view, np.arange(len(refs) + 1))
        for i in range(len(refs)):
            lo, hi = bounds[i], bounds[i + 1]
            out.append(self._detections(probs[lo:hi], boxes[lo:hi]))
        return out

    # -- state --------------------------------------------------------------------------------------

    def state_dict(self) -> dict:
        return {"cfg": dataclasses.asdict(self.cfg), "net": self.net.state_dict()}

    def load_state_dict(self, state: dict) -> Detector:
        cfg = DetectorConfig(**state["cfg"])
        if cfg != self.cfg:
            self.cfg = cfg
            self.net = ProposalNet(cfg.hidden, cfg.feat)
        self.net.load_state_dict(state["net"])
        self.net.eval()
        return self

    @classmethod
    def from_state_dict(cls, state: dict) -> Detector:
        return cls(DetectorConfig(**state["cfg"])).load_state_dict(state)
