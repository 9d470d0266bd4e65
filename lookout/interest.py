"""Visual interestingness with a memory that loses interest (Wang et al., ECCV 2020, "Visual
Memorability for Robotic Interestingness via Unsupervised Online Learning"; the memory half of
Ali et al.'s memorability paper, docs/interestingness.md).

Three stages:

- **long-term**: a small conv autoencoder; its encoder turns an RGB frame into a feature map
  (C, H, W) (:class:`ConvAutoencoder`, trained by :func:`train_autoencoder`);
- **short-term**: the :class:`VisualMemory` written with the codes of event-free frames
  (:meth:`InterestModel.short_term`);
- **online**: each new frame is read *then* written (:meth:`InterestModel.online`), so a scene
  that stays becomes familiar and stops being interesting.

Torch only, so the robot process (lookout.deploy.interest), ``lookout prepare`` and the eval all
use the same code.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import os
import pickle
from dataclasses import dataclass, fields, replace
from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

#: similarities are clamped this far inside [-1, 1] so tan(pi/2 s) stays finite (tan(pi/2 (1 - 1e-6))
#: ~ 6e5: the best-matching cube still takes all of the softmax)
_SIM_EPS = 1e-6
_NORM_EPS = 1e-8
_WRITE_MIN = 1e-8  # write weights below this leave a cube unchanged to float32 precision
_SPECTRUM_REFRESH = 256  # writes between fresh FFTs of the whole memory


def _tan_weights(sim: torch.Tensor, gamma: float) -> torch.Tensor:
    """softmax(gamma * tan(pi/2 * s)) over the last dim: tan stretches similarities near 1, so a
    near-copy dominates the weights while dissimilar cubes share what is left."""
    s = sim.clamp(-1 + _SIM_EPS, 1 - _SIM_EPS)
    return torch.softmax(gamma * torch.tan(0.5 * math.pi * s), dim=-1)


def _checked_rate(rate: float) -> float:
    """A write rate, refused (before anything changes) outside (0, 1]."""
    if not 0.0 < rate <= 1.0:
        raise ValueError(f"write rate must be in (0, 1], got {rate}")
    return rate


def circular_similarity(key: torch.Tensor, memory: torch.Tensor, memory_f: torch.Tensor | None = None) -> torch.Tensor:
    """Normalised circular cross-correlation of ``key`` (C, H, W) with each cube of ``memory``
    (N, C, H, W) over every 2-D shift, by FFT: ``out[i, s] = sum_x key[x] M_i[x + s] / (|key| |M_i|)``,
    clamped to [-1, 1], shape (N, H, W). A cube that is ``key`` rolled by s (``torch.roll(key, s)``)
    scores 1 at s. A batch of keys (P, C, H, W) gives (P, N, H, W). ``memory_f``: the memory's rfftn
    over (H, W), when the caller keeps it."""
    single = key.dim() == 3
    keys = key.unsqueeze(0) if single else key
    h, w = keys.shape[-2:]
    k = torch.fft.rfftn(keys, dim=(-2, -1))
    m = torch.fft.rfftn(memory, dim=(-2, -1)) if memory_f is None else memory_f
    # the channel sum is taken in the frequency domain (the transform is linear): one inverse FFT per pair
    g = torch.fft.irfftn(torch.einsum("pchk,nchk->pnhk", torch.conj(k), m), s=(h, w), dim=(-2, -1))
    norm = keys.flatten(1).norm(dim=1).unsqueeze(1) * memory.flatten(1).norm(dim=1).unsqueeze(0)
    g = (g / norm.clamp_min(_NORM_EPS).unsqueeze(-1).unsqueeze(-1)).clamp(-1.0, 1.0)
    return g[0] if single else g


def cosine_to_cubes(key: torch.Tensor, memory: torch.Tensor) -> torch.Tensor:
    """Cosine similarity of the flattened key with each flattened cube: (N,), or (P, N) for (P, C, H, W) keys."""
    keys = key.flatten(-3)
    return F.cosine_similarity(keys.unsqueeze(-2), memory.flatten(1), dim=-1, eps=_NORM_EPS)


def map_interest(code: torch.Tensor, read: torch.Tensor, cells: int = 0) -> float:
    """1 - cos(code, read) per map position (cosine over channels), averaged over the map, or with
    ``cells`` > 0 over the ``cells`` most unlike positions (an event at onset covers ~3 of 144). A
    position where both are zero (ReLU codes often are) counts as the same (cos 1), where one is, as
    unlike."""
    cos = F.cosine_similarity(code, read, dim=0, eps=_NORM_EPS)
    both_zero = (code.norm(dim=0) < 1e-6) & (read.norm(dim=0) < 1e-6)
    unlike = (1.0 - torch.where(both_zero, torch.ones_like(cos), cos)).flatten()
    if 0 < cells < unlike.numel():
        unlike = unlike.topk(cells).values
    return float(unlike.mean())


def split_map(code: torch.Tensor, patch: int) -> torch.Tensor:
    """(C, H, W) -> the (H/patch * W/patch, C, patch, patch) tiles of the map, row by row (the anchor's
    Split2d); ``merge_map`` puts them back."""
    c, h, w = code.shape
    if h % patch or w % patch:
        raise ValueError(f"patch {patch} does not tile a {h} x {w} map")
    tiles = code.unfold(1, patch, patch).unfold(2, patch, patch)  # C, H/p, W/p, p, p
    return tiles.permute(1, 2, 0, 3, 4).reshape(-1, c, patch, patch)


def merge_map(tiles: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """The inverse of :func:`split_map`: (P, C, p, p) tiles -> the (C, h, w) map."""
    p, c, ph, pw = tiles.shape
    return tiles.view(h // ph, w // pw, c, ph, pw).permute(2, 0, 3, 1, 4).reshape(c, h, w)


class VisualMemory:
    """N cubes (C, H, W). ``read`` is translation invariant (the best circular shift of each cube by
    FFT, unless ``translation`` is off: plain cosine, no shift); ``write`` blends the key into the
    cubes that resemble it, damped by how much each cube was used (unless ``usage`` is off).

    Keys come one at a time (C, H, W) or as a batch (P, C, H, W): the tiles of one frame's map. A
    batch is read key by key and written as an earlier version of the anchor's ``memory.py`` wrote one
    (its ``(memory + knowledge).mean(0)``): each cube moves by the mean over the batch of ``w_p (key_p - M)``, times ``rate``. So a cube takes
    in a scene in proportion to the share of the frame it covers: a wall that fills the view is
    familiar after a few frames, an object on a few tiles stays new for longer. One key at rate 1 is
    the issue's ``M <- (1 - w) M + w key``."""

    def __init__(
        self,
        n: int,
        c: int,
        h: int,
        w: int,
        *,
        gamma_r: float = 5.0,
        gamma_w: float = 5.0,
        usage: bool = True,
        translation: bool = True,
        rate: float = 1.0,
        seed: int = 0,
    ):
        if min(n, c, h, w) < 1:
            raise ValueError("memory dims must be >= 1")
        self.n, self.c, self.h, self.w = n, c, h, w
        self.gamma_r, self.gamma_w, self.rate = gamma_r, gamma_w, _checked_rate(rate)
        self.use_usage, self.translation = usage, translation
        gen = torch.Generator().manual_seed(seed)
        # small random cubes (the anchor's kaiming-uniform start): an empty memory finds nothing familiar
        self.memory = (torch.rand(n, c, h, w, generator=gen) * 2 - 1) * math.sqrt(6.0 / (c * h * w))
        self.usage = torch.zeros(n)
        self._writes = 0

    @property
    def memory(self) -> torch.Tensor:
        """The cubes (N, C, H, W). Assign a new tensor to change them (their spectrum is kept beside)."""
        return self._memory

    @memory.setter
    def memory(self, value: torch.Tensor) -> None:
        self._memory = value
        self._memory_f: torch.Tensor | None = None

    def _spectrum(self) -> torch.Tensor:
        if self._memory_f is None:
            self._memory_f = torch.fft.rfftn(self._memory, dim=(-2, -1))
        return self._memory_f

    def clone(self) -> VisualMemory:
        return copy.deepcopy(self)

    def address(self, key: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(read weights (N,), best similarity per cube (N,), its shift (N, 2) as (dy, dx)); a batch
        of keys (P, C, H, W) gives (P, N), (P, N), (P, N, 2)."""
        if self.translation:
            g = circular_similarity(key, self.memory, self._spectrum())
            best, idx = g.flatten(-2).max(dim=-1)
            shifts = torch.stack((idx // self.w, idx % self.w), dim=-1)
        else:
            best = cosine_to_cubes(key, self.memory)
            shifts = torch.zeros(*best.shape, 2, dtype=torch.long)
        return _tan_weights(best, self.gamma_r), best, shifts

    def read(self, key: torch.Tensor) -> torch.Tensor:
        """sum_i w_i roll(M_i, -shift_i): each cube moved onto the key, blended by the read weights
        (per key of a batch)."""
        single = key.dim() == 3
        w, _, shifts = self.address(key.unsqueeze(0) if single else key)
        if not self.translation:
            out = torch.einsum("pn,nchw->pchw", w, self.memory)
            return out[0] if single else out
        # roll(M_i, -s_i) is M_i's spectrum times exp(2 pi i k.s_i / size): the blend of the moved
        # cubes is one weighted sum of spectra and one inverse FFT
        ky = torch.arange(self.h).view(1, 1, -1, 1) / self.h
        kx = torch.arange(self.w // 2 + 1).view(1, 1, 1, -1) / self.w
        sy, sx = shifts[..., 0].unsqueeze(-1).unsqueeze(-1), shifts[..., 1].unsqueeze(-1).unsqueeze(-1)
        mag = w.unsqueeze(-1).unsqueeze(-1).expand(-1, -1, self.h, self.w // 2 + 1)
        phase = torch.polar(mag, 2 * math.pi * (ky * sy + kx * sx))
        read_f = torch.einsum("pnhk,nchk->pchk", phase, self._spectrum())
        out = torch.fft.irfftn(read_f, s=(self.h, self.w), dim=(-2, -1))
        return out[0] if single else out

    def write_weights(self, key: torch.Tensor) -> torch.Tensor:
        """The write weights of ``key`` (N,), or of each key of a batch (P, N), after usage damping
        (without changing the memory)."""
        w = _tan_weights(cosine_to_cubes(key, self.memory), self.gamma_w)
        if self.use_usage:
            # a cube already used a lot takes less of a key that it is not the best match for, so
            # one long scene does not overwrite everything the memory holds
            damp = w < self.usage
            w = torch.where(damp, w * (1.0 - self.usage), w)
            w = w / w.sum(dim=-1, keepdim=True).clamp_min(_NORM_EPS)
        return w

    def write(self, key: torch.Tensor, rate: float | None = None) -> torch.Tensor:
        """M <- M + rate * mean_p w_p (key_p - M); usage <- w + (1 - w) usage, with w the batch's
        mean weights. One key: M <- (1 - w) M + w key at rate 1. ``rate``: this write's, instead of
        the memory's. Returns the weights used."""
        rate = self.rate if rate is None else _checked_rate(rate)
        single = key.dim() == 3
        keys = key.unsqueeze(0) if single else key
        w = self.write_weights(keys)  # (P, N)
        if self.use_usage:
            wm = w.mean(dim=0)
            self.usage = wm + (1.0 - wm) * self.usage
        scale = rate / len(keys)
        total = w.sum(dim=0)
        # cubes whose weight is below float resolution would not change: only the others are blended
        rows = torch.nonzero(total > _WRITE_MIN).flatten()
        wr, tr = w[:, rows], (scale * total[rows]).view(-1, 1, 1, 1)
        # in place: the memory owns its tensors (clone() copies them)
        self._memory[rows] = (1.0 - tr) * self._memory[rows] + scale * torch.einsum("pn,pchw->nchw", wr, keys)
        self._writes += 1
        if self._writes % _SPECTRUM_REFRESH == 0:
            self._memory_f = None  # recomputed from the cubes: float error of the blends does not pile up
        elif self._memory_f is not None:  # the same blend of the spectra (linear), instead of N forward FFTs
            kf = torch.fft.rfftn(keys, dim=(-2, -1))
            self._memory_f[rows] = (1.0 - tr) * self._memory_f[rows] + scale * torch.einsum(
                "pn,pchk->nchk", wr.to(kf.dtype), kf
            )
        return w[0] if single else w

    def interest(self, key: torch.Tensor) -> float:
        return map_interest(key, self.read(key))


class ConvAutoencoder(nn.Module):
    """RGB (3, 96, 96) in [0, 1] -> code (C, 12, 12) -> reconstruction. ReLU codes, so the cosine of
    two codes is in [0, 1] and the interest in [0, 1]."""

    def __init__(self, channels: int = 32, width: int = 32):
        super().__init__()
        self.channels, self.width = channels, width
        self.encoder = nn.Sequential(
            nn.Conv2d(3, width, 4, 2, 1),
            nn.ReLU(),
            nn.Conv2d(width, width, 4, 2, 1),
            nn.ReLU(),
            nn.Conv2d(width, channels, 4, 2, 1),
            nn.ReLU(),
        )
        self.decoder = nn.Sequential(
            nn.ConvTranspose2d(channels, width, 4, 2, 1),
            nn.ReLU(),
            nn.ConvTranspose2d(width, width, 4, 2, 1),
            nn.ReLU(),
            nn.ConvTranspose2d(width, 3, 4, 2, 1),
            nn.Sigmoid(),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.decoder(self.encoder(x))


def to_tensor(frames: np.ndarray) -> torch.Tensor:
    """uint8 (B, H, W, 3) or (H, W, 3) -> float (B, 3, H, W) in [0, 1]."""
    a = np.asarray(frames)
    if a.ndim == 3:
        a = a[None]
    if a.dtype != np.uint8 or a.ndim != 4 or a.shape[-1] != 3:
        raise ValueError(f"frames must be uint8 (B, H, W, 3), got {a.dtype} {a.shape}")
    return torch.from_numpy(np.ascontiguousarray(a)).permute(0, 3, 1, 2).float() / 255.0


def default_encoder_path() -> Path:
    """Where ``lookout prepare --task tunnels`` caches the autoencoder."""
    return Path(os.path.expanduser("~/.cache/lookout/interest_ae.pt"))


FRAME_SIZE = 96  # frames are encoded at 96 x 96 (the tunnels renderer's size; the robot process resizes)
_AE_FORMAT = "lookout-interest-autoencoder-1"


def train_autoencoder(
    frames: np.ndarray, *, steps: int = 1500, batch: int = 32, lr: float = 2e-3, seed: int = 0, channels: int = 32
) -> tuple[ConvAutoencoder, dict]:
    """Train the long-term stage on uint8 (B, 96, 96, 3) frames (MSE reconstruction)."""
    torch.manual_seed(seed)
    model = ConvAutoencoder(channels)
    x = to_tensor(frames)
    n_val = max(1, len(x) // 10)
    xv, xt = x[:n_val], x[n_val:]
    gen = torch.Generator().manual_seed(seed)
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    for _ in range(steps):
        i = torch.randint(0, len(xt), (batch,), generator=gen)
        loss = F.mse_loss(model(xt[i]), xt[i])
        opt.zero_grad()
        loss.backward()
        opt.step()
    model.eval()
    with torch.no_grad():
        val = float(F.mse_loss(model(xv), xv))
    return model, {"val_mse": val, "train_frames": len(xt), "steps": steps}


def save_autoencoder(model: ConvAutoencoder, path: str | Path) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".{os.getpid()}.tmp")
    torch.save(
        {"format": _AE_FORMAT, "channels": model.channels, "width": model.width, "state_dict": model.state_dict()}, tmp
    )
    tmp.replace(path)  # atomic: a reader never sees half a file


def load_autoencoder(path: str | Path) -> ConvAutoencoder:
    """A saved autoencoder, validated: the format tag, the sizes and every tensor's shape."""
    try:
        blob = torch.load(Path(path), weights_only=True, map_location="cpu")
    except (RuntimeError, EOFError, pickle.UnpicklingError) as e:
        raise ValueError(f"{path}: unreadable autoencoder file ({type(e).__name__})") from None
    if not isinstance(blob, dict) or blob.get("format") != _AE_FORMAT:
        raise ValueError(f"{path}: not a Lookout interest autoencoder")
    ch, width = blob.get("channels"), blob.get("width")
    if not (isinstance(ch, int) and isinstance(width, int) and 1 <= ch <= 256 and 1 <= width <= 256):
        raise ValueError(f"{path}: bad autoencoder sizes {ch!r}, {width!r}")
    model = ConvAutoencoder(ch, width)
    model.load_state_dict(blob["state_dict"], strict=True)  # raises on a missing key or a wrong shape
    for t in model.state_dict().values():
        if not torch.isfinite(t).all():
            raise ValueError(f"{path}: non-finite weights")
    model.eval()
    return model


@dataclass
class InterestOptions:
    memory_size: int = 100
    gamma_r: float = 5.0
    gamma_w: float = 5.0
    usage: bool = True
    translation: bool = True
    online_write: bool = True
    #: side of the map tiles that are the memory's keys (cubes are C x patch x patch); the map's side
    #: (12) makes one key per frame, the issue's whole-map cube
    patch: int = 1
    write_rate: float = 0.3
    #: 0: the level averages the whole map (the issue's); k: the k most unlike map positions
    level_cells: int = 0
    seed: int = 0

    @classmethod
    def of(cls, section, seed: int, **changes) -> InterestOptions:
        """The options a config's ``interest`` section sets (same field names), for ``seed``."""
        names = [f.name for f in fields(cls) if f.name != "seed"]
        return replace(cls(**{n: getattr(section, n) for n in names}, seed=seed), **changes)


class InterestModel:
    """Encoder + memory: ``short_term(frames)`` writes event-free frames, ``online(frame)`` scores a
    new frame (read, then write unless ``online_write`` is off). The memory's keys are the
    ``patch`` x ``patch`` tiles of the code map (the anchor's Split2d); the interest is taken over the
    merged map."""

    def __init__(self, autoencoder: ConvAutoencoder, options: InterestOptions | None = None):
        self.ae = autoencoder.eval()
        self.opt = options or InterestOptions()
        c = autoencoder.channels
        self.map_size = s = FRAME_SIZE // 8
        o = self.opt
        if o.patch < 1 or s % o.patch:
            raise ValueError(f"interest patch {o.patch} must divide the {s} x {s} code map")
        if not 0 <= o.level_cells <= s * s:
            raise ValueError(f"interest level_cells {o.level_cells} must be in [0, {s * s}] (0 = the whole map)")
        self.memory = VisualMemory(
            o.memory_size,
            c,
            o.patch,
            o.patch,
            gamma_r=o.gamma_r,
            gamma_w=o.gamma_w,
            usage=o.usage,
            translation=o.translation,
            rate=o.write_rate,
            seed=o.seed,
        )

    @torch.no_grad()
    def encode(self, frames: np.ndarray, batch: int = 256) -> torch.Tensor:
        """uint8 (B, 96, 96, 3) -> codes (B, C, 12, 12)."""
        x = to_tensor(frames)
        return torch.cat([self.ae.encoder(x[i : i + batch]) for i in range(0, len(x), batch)])

    def short_term(self, frames: np.ndarray | None = None, codes: torch.Tensor | None = None) -> None:
        """Write event-free frames (or their codes) into the memory."""
        if codes is None:
            if frames is None:
                raise ValueError("short_term needs frames or codes")
            codes = self.encode(frames)
        for code in codes:
            self.write(code)

    def write(self, code: torch.Tensor, rate: float | None = None) -> None:
        """Write one (C, 12, 12) code map into the memory, tile by tile."""
        self.memory.write(split_map(code, self.opt.patch), rate)

    def interest(self, code: torch.Tensor) -> float:
        """The level of one code map against the memory (nothing written)."""
        read = self.memory.read(split_map(code, self.opt.patch))
        # 1 - cos lies in [0, 2]; the clamp only removes float error (the message's bounds)
        level = map_interest(code, merge_map(read, self.map_size, self.map_size), self.opt.level_cells)
        return min(2.0, max(0.0, level))

    def online_code(self, code: torch.Tensor) -> float:
        level = self.interest(code)
        if self.opt.online_write:
            self.write(code)
        return level

    def online(self, frame: np.ndarray) -> float:
        """The interest of one uint8 (96, 96, 3) frame, then (online_write) remembered."""
        return self.online_code(self.encode(frame)[0])

    def fork(self) -> InterestModel:
        """The same encoder with a copy of the memory: what is written to the fork leaves this one as it is."""
        m = copy.copy(self)
        m.memory = self.memory.clone()
        return m

    def flag_levels(self, codes: torch.Tensor, smoothing: float) -> np.ndarray:
        """What the robot flags on over a stream of code maps (B, C, 12, 12): the smoothed online
        level, starting from this memory (scored on a fork, so this one is unchanged)."""
        m, smooth = self.fork(), LevelSmoother(smoothing)
        return smooth.run(m.online_code(c) for c in codes)

    def mark_uninteresting(self, code: torch.Tensor, times: int = 1) -> None:
        """Write a feature map someone else has seen enough of (the fleet channel), at the full rate:
        a deliberate mark, not a passing glance."""
        for _ in range(times):
            self.write(code, rate=1.0)


# --- the flag: the smoothed level against a threshold, calibrated where the ground truth is known ---


class LevelSmoother:
    """The exponential moving average the robot flags on: ``a`` x the newest level + (1 - a) x the
    last smoothed one (the first level is taken as it is)."""

    def __init__(self, a: float):
        if not 0.0 < a <= 1.0:
            raise ValueError(f"smoothing must be in (0, 1], got {a}")
        self.a = a
        self.value: float | None = None

    def __call__(self, level: float) -> float:
        self.value = level if self.value is None else self.a * level + (1.0 - self.a) * self.value
        return self.value

    def run(self, levels) -> np.ndarray:
        return np.asarray([self(float(x)) for x in levels], dtype=float)


def frame_prf(gt_mask: np.ndarray, scores: np.ndarray, threshold: float) -> dict[str, float]:
    """Frame-level precision, recall, F1 of ``score >= threshold`` against a boolean ground truth."""
    flag = np.asarray(scores) >= threshold
    gt_mask = np.asarray(gt_mask, dtype=bool)
    tp = float((flag & gt_mask).sum())
    p = tp / flag.sum() if flag.sum() else 0.0
    r = tp / gt_mask.sum() if gt_mask.sum() else 0.0
    f = 2 * p * r / (p + r) if p + r else 0.0
    return {"precision": p, "recall": r, "f1": f, "flagged": int(flag.sum()), "positives": int(gt_mask.sum())}


def best_threshold(gt_mask: np.ndarray, scores: np.ndarray, candidates: int = 200) -> float:
    """The threshold (a score quantile) with the best frame-level F1: picked on the validation tunnel."""
    qs = np.unique(np.quantile(np.asarray(scores, dtype=float), np.linspace(0.0, 1.0, candidates)))
    f1 = [frame_prf(gt_mask, scores, t)["f1"] for t in qs]
    return float(qs[int(np.argmax(f1))])


# --- the calibrated memory file: what lookout prepare --task tunnels leaves for lookout interest ---

_MEMORY_FORMAT = "lookout-interest-memory-1"
MAX_MEMORY_FILE_BYTES = 64 * 2**20  # 100 cubes of (32, 1, 1) are 13 kB; a whole-map memory 1.8 MB


class MemoryFileError(ValueError):
    """A calibrated memory file that cannot be used: unreadable, foreign, or made for another
    encoder or other settings (the message says which, and what to run)."""


def default_memory_path() -> Path:
    """Where ``lookout prepare --task tunnels`` leaves the short-term memory and its threshold."""
    return Path(os.path.expanduser("~/.cache/lookout/interest_memory.pt"))


def file_digest(path: str | Path) -> str:
    """sha256 of a file: ties a memory file to the encoder whose codes it holds."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _settings(opt: InterestOptions, smoothing: float) -> dict:
    """What shaped a calibrated memory and its threshold (the seed only drew the starting cubes)."""
    d = {f.name: getattr(opt, f.name) for f in fields(opt) if f.name != "seed"}
    d["smoothing"] = smoothing
    return d


@dataclass
class Calibration:
    """A calibrated memory's threshold on the smoothed level, and how it was chosen."""

    threshold: float
    report: dict


def save_memory(
    path: str | Path, model: InterestModel, threshold: float, smoothing: float, encoder_digest: str, report: dict
) -> None:
    """Save ``model``'s memory (cubes and usage) with the threshold calibrated for it; atomic."""
    if not (math.isfinite(threshold) and 0.0 <= threshold <= 2.0):
        raise ValueError(f"threshold must be in [0, 2], got {threshold}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    meta = {
        "format": _MEMORY_FORMAT,
        "settings": _settings(model.opt, smoothing),
        "encoder": encoder_digest,
        "threshold": float(threshold),
        "report": report,
    }
    tmp = path.with_suffix(f".{os.getpid()}.tmp")
    mem = model.memory
    torch.save({"meta": json.dumps(meta), "memory": mem.memory.clone(), "usage": mem.usage.clone()}, tmp)
    tmp.replace(path)  # atomic: a reader never sees half a file


def load_memory(path: str | Path, model: InterestModel, smoothing: float, encoder_digest: str) -> Calibration:
    """Put a saved memory into ``model`` and return its calibration. Refused (MemoryFileError,
    ``model`` unchanged) when the file is oversized, unreadable, not a memory file, holds cubes of
    another shape or non-finite values, or was made for another encoder or other settings."""
    path = Path(path)
    try:
        size = path.stat().st_size
    except OSError as e:
        raise MemoryFileError(f"{path}: no calibrated interest memory ({e.strerror})") from None
    if size > MAX_MEMORY_FILE_BYTES:
        raise MemoryFileError(f"{path}: {size} bytes, more than a memory file's {MAX_MEMORY_FILE_BYTES}")
    try:
        blob = torch.load(path, weights_only=True, map_location="cpu")
        meta = json.loads(blob["meta"]) if isinstance(blob, dict) and isinstance(blob.get("meta"), str) else None
    except (RuntimeError, EOFError, OSError, pickle.UnpicklingError, ValueError, KeyError, RecursionError) as e:
        raise MemoryFileError(f"{path}: unreadable memory file ({type(e).__name__})") from None
    if not isinstance(meta, dict) or meta.get("format") != _MEMORY_FORMAT:
        raise MemoryFileError(f"{path}: not a Lookout interest memory")
    rerun = "rerun `lookout prepare --task tunnels` with this config"
    if meta.get("encoder") != encoder_digest:
        raise MemoryFileError(f"{path}: calibrated with another encoder file; {rerun}")
    want = _settings(model.opt, smoothing)
    if meta.get("settings") != want:
        got = meta.get("settings")
        got = got if isinstance(got, dict) else {}
        diff = sorted(k for k in want if got.get(k) != want[k])
        raise MemoryFileError(f"{path}: calibrated with other interest settings ({', '.join(diff)}); {rerun}")
    mem, cubes, usage = model.memory, blob.get("memory"), blob.get("usage")
    shape = (mem.n, mem.c, mem.h, mem.w)
    if not (isinstance(cubes, torch.Tensor) and cubes.dtype == torch.float32 and tuple(cubes.shape) == shape):
        raise MemoryFileError(f"{path}: cubes are not float32 {shape}")
    if not (isinstance(usage, torch.Tensor) and usage.dtype == torch.float32 and tuple(usage.shape) == (mem.n,)):
        raise MemoryFileError(f"{path}: usage is not float32 ({mem.n},)")
    if not (torch.isfinite(cubes).all() and ((usage >= 0) & (usage <= 1)).all()):
        raise MemoryFileError(f"{path}: non-finite cubes or usage outside [0, 1]")
    thr, report = meta.get("threshold"), meta.get("report")
    if not (isinstance(thr, float) and math.isfinite(thr) and 0.0 <= thr <= 2.0 and isinstance(report, dict)):
        raise MemoryFileError(f"{path}: bad threshold {thr!r}")
    mem.memory, mem.usage = cubes.clone(), usage.clone()
    return Calibration(thr, report)
