"""The two segmentation models of victim search: tiny per-pixel CNNs on rendered frames.

- S_theta(x): RGB-D (4 planes) -> per-pixel logit of "human";
- S_psi(x, z): RGB-D + the thermal image registered to it (5 planes) -> the same.

Trained on frames rendered from training scenes (seeds from ``TRAIN_SEED0``, disjoint from the
evaluation seeds) with ground-truth masks from PyBullet's segmentation buffer (class PERSON).
:func:`load_or_train` caches both in one file (``victim.seg_model_path``).

The ground-truth-gain mode (``victim.gain_mode=ground_truth``) does not use these models: it
is an analytic stand-in (``lookout.envs.victim.world.ANALYTIC_P``), probabilities from the true class of the voxel,
for ablations and fast tests only.
"""

from __future__ import annotations

import logging
import math
import os
from pathlib import Path

import numpy as np
import torch
from torch import nn

from lookout.envs.victim.scene import PERSON, RGBD_YAWS_DEG, Scene
from lookout.envs.victim.world import ANALYTIC_P  # noqa: F401  (the ground-truth-gain stand-in)

log = logging.getLogger(__name__)

TRAIN_SEED0 = 10_000_000


def default_path(layout: str = "maze") -> Path:
    """The cache of the models trained on ``layout``'s scenes (victim.layout)."""
    return Path(os.path.expanduser(f"~/.cache/lookout/victim_seg-{layout}.pt"))


class TinySeg(nn.Module):
    def __init__(self, in_ch: int, width: int = 16):
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv2d(in_ch, width, 3, padding=1),
            nn.ReLU(),
            nn.Conv2d(width, width, 3, padding=2, dilation=2),
            nn.ReLU(),
            nn.Conv2d(width, width, 3, padding=4, dilation=4),
            nn.ReLU(),
            nn.Conv2d(width, 1, 1),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)[:, 0]


def frame_inputs(rgb: np.ndarray, depth: np.ndarray, thermal: np.ndarray | None) -> np.ndarray:
    """(C, H, W) float32 network input: rgb/255, depth/8 m, (thermal - 10)/40 C."""
    planes = [rgb.transpose(2, 0, 1) / 255.0, depth[None] / 8.0]
    if thermal is not None:
        planes.append((thermal[None] - 10.0) / 40.0)
    return np.concatenate(planes).astype(np.float32)


class SegModels:
    """S_theta and S_psi; ``predict`` gives per-pixel probabilities for a batch of frames."""

    def __init__(self, theta: TinySeg | None = None, psi: TinySeg | None = None):
        self.theta = theta or TinySeg(4)
        self.psi = psi or TinySeg(5)

    @torch.no_grad()
    def predict(self, rgb: np.ndarray, depth: np.ndarray, thermal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """rgb (F, H, W, 3), depth (F, H, W), thermal (F, H, W) -> p_theta, p_psi (F, H, W)."""
        x = torch.from_numpy(np.stack([frame_inputs(r, d, t) for r, d, t in zip(rgb, depth, thermal)]))
        return torch.sigmoid(self.theta(x[:, :4])).numpy(), torch.sigmoid(self.psi(x)).numpy()

    def state_dict(self) -> dict:
        return {"theta": self.theta.state_dict(), "psi": self.psi.state_dict()}

    def load_state_dict(self, s: dict) -> None:
        self.theta.load_state_dict(s["theta"])
        self.psi.load_state_dict(s["psi"])


def render_dataset(
    scenes: int, positions: int = 14, seed0: int = TRAIN_SEED0, layout: str = "maze"
) -> tuple[np.ndarray, np.ndarray]:
    """(X (F, 5, H, W) float32 with thermal, Y (F, H, W) float32 person masks) from training scenes."""
    xs, ys = [], []
    for s in range(scenes):
        scene = Scene(seed0 + s, positions, layout)
        rng = np.random.default_rng(seed0 + s)
        try:
            for k in range(positions):
                for yd in RGBD_YAWS_DEG:
                    rgb, depth, seg, thermal = scene.render_rgbd(k, math.radians(yd), rng)
                    xs.append(frame_inputs(rgb, depth, thermal))
                    ys.append((scene.labels(seg) == PERSON).astype(np.float32))
        finally:
            scene.close()
    return np.stack(xs), np.stack(ys)


def train(
    scenes: int = 24, steps: int = 600, batch: int = 32, seed: int = 0, layout: str = "maze"
) -> tuple[SegModels, dict]:
    """Train both models on the same frames; returns them and their held-out pixel accuracy / loss."""
    torch.manual_seed(seed)
    x, y = render_dataset(scenes, layout=layout)
    n_val = max(1, len(x) // 8)
    xt, yt, xv, yv = map(torch.from_numpy, (x[n_val:], y[n_val:], x[:n_val], y[:n_val]))
    pos = float(yt.mean())
    pos_weight = torch.tensor(min(10.0, (1 - pos) / max(pos, 1e-4)))
    models = SegModels()
    report = {}
    gen = torch.Generator().manual_seed(seed)
    for name, net, ch in (("theta", models.theta, 4), ("psi", models.psi, 5)):
        opt = torch.optim.Adam(net.parameters(), lr=3e-3)
        for _ in range(steps):
            i = torch.randint(0, len(xt), (batch,), generator=gen)
            loss = nn.functional.binary_cross_entropy_with_logits(net(xt[i, :ch]), yt[i], pos_weight=pos_weight)
            opt.zero_grad()
            loss.backward()
            opt.step()
        with torch.no_grad():
            logits = net(xv[:, :ch])
            report[name] = {
                "val_bce": float(nn.functional.binary_cross_entropy_with_logits(logits, yv)),
                "val_acc": float(((logits > 0).float() == yv).float().mean()),
            }
        net.eval()
    log.info("victim segmentation models trained: %s", report)
    return models, report


def load_or_train(path: str | Path = "", layout: str = "maze", **train_kw) -> SegModels:
    """The cached models at ``path`` (default :func:`default_path` of ``layout``); trained on
    ``layout``'s scenes and saved when absent."""
    import fcntl

    path = Path(path) if path else default_path(layout)
    path.parent.mkdir(parents=True, exist_ok=True)
    # one trainer at a time: the other processes of a first run (actors, compose services) wait
    # for it and load its file instead of training their own copies
    with open(path.with_name(path.name + ".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        models = SegModels()
        if path.exists():
            models.load_state_dict(torch.load(path, weights_only=True))
            models.theta.eval()
            models.psi.eval()
            return models
        log.info("training the victim-search segmentation models (first use; cached at %s)", path)
        models, report = train(layout=layout, **train_kw)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        torch.save(models.state_dict(), tmp)
        tmp.replace(path)  # atomic: a reader never sees half a file
        return models
