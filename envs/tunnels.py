"""Rendered mine-tunnel sequences for the interestingness eval (a stand-in for the SubT tunnel videos).

A tunnel is 150-250 m long and ~3 m wide, its walls jittered rock-coloured boxes, with repetitive
rails, a pipe and ceiling lights every 10 m (salient, but the same all along: uninteresting). Event
tunnels hold objects (backpack, drill, extinguisher as coloured primitives), a person, an opening
to a bright outdoor area, a door, a hole in the wall, one persistent object (a 12 m tarp along a
wall, in view for ~20 m: it should lose interest) and later repeats of two categories. The robot
drives the centreline with small heading and lateral noise; RGB 96 x 96 every 0.1 m.

Ground truth comes from object identity and visibility only: PyBullet's segmentation buffer says
how many pixels of each event body are in view (never image statistics). An event becomes visible
at the first frame with >= :data:`MIN_PIXELS` of its pixels; interest-1 = the first 10 frames from
then for every event, interest-2 = the first 5 of the first event of each category, written in
SubT's ground-truth format (one frame index per line) by :func:`write_subt`.

Streams per seed (:func:`streams`): 3 event-free training tunnels, 7 eval tunnels (each with a
revisit segment re-driven 0.3 m off the first pass) and 1 validation tunnel. Each is rendered
once and cached (:func:`load_or_render`), validated on load.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import logging
import math
import os
import zipfile
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

log = logging.getLogger("lookout.tunnels")

SIZE = 96  # frames are SIZE x SIZE RGB
STEP_M = 0.1  # one frame per 0.1 m of travel
HALF_WIDTH_M = 1.5  # the tunnel is ~3 m wide
WALL_HEIGHT_M = 2.6
CAMERA_HEIGHT_M = 0.7
FOV_DEG = 60.0
FAR_M = 14.0  # the camera sees this far; farther geometry is clipped
MIN_PIXELS = (
    200  # an event is visible with >= this many pixels: ~2 % of the frame, three cells of the encoder's 8 x 8 px map
)
INTEREST1_FRAMES = 10
INTEREST2_FRAMES = 5
REVISIT_OFFSET_M = 0.3
REVISIT_FRAMES = 150
CHUNK_M = 10.0  # geometry is built in chunks, only those near the camera exist at a time
FORMAT = "lookout-tunnels-2"

#: category -> (shape, size, rgba); the objects are coloured primitives
OBJECTS = {
    "backpack": ("box", (0.18, 0.12, 0.25), (0.95, 0.45, 0.05, 1)),
    "drill": ("box", (0.2, 0.08, 0.12), (0.95, 0.85, 0.1, 1)),
    "extinguisher": ("cylinder", (0.1, 0.55), (0.85, 0.05, 0.05, 1)),
    "person": ("person", (0.2, 1.7), (0.1, 0.3, 0.8, 1)),
}
WALL_EVENTS = ("opening", "door", "hole")
CATEGORIES = (*OBJECTS, *WALL_EVENTS, "persistent")


def default_cache_dir() -> Path:
    return Path(os.path.expanduser("~/.cache/lookout/tunnels"))


@dataclass(frozen=True)
class TunnelSpec:
    seed: int
    kind: str  # train (event-free) | eval | val
    index: int
    length_m: float = 0.0  # 0 = drawn from 150-250 m by the tunnel's seed
    revisit: bool = False

    def rng_seed(self) -> int:
        h = hashlib.sha256(f"tunnel/{self.seed}/{self.kind}/{self.index}".encode()).digest()
        return int.from_bytes(h[:8], "little")

    def name(self) -> str:
        return f"{self.kind}{self.index}-s{self.seed}"


def streams(seed: int, eval_sequences: int = 7, length_m: float = 0.0) -> dict[str, list[TunnelSpec]]:
    return {
        "train": [TunnelSpec(seed, "train", i, length_m) for i in range(3)],
        "eval": [TunnelSpec(seed, "eval", i, length_m, revisit=True) for i in range(eval_sequences)],
        "val": [TunnelSpec(seed, "val", 0, length_m)],
    }


@dataclass
class Event:
    category: str
    s_m: float  # arc length of the event along the centreline
    side: int  # +1 left wall, -1 right wall
    length_m: float = 1.0
    body_ids: list[int] = field(default_factory=list)


@dataclass
class Sequence:
    spec: TunnelSpec
    frames: np.ndarray  # (T, 96, 96, 3) uint8
    visible: np.ndarray  # (T, E) int32: pixels of each event in view
    categories: list[str]  # (E,)
    revisit_frames: np.ndarray  # (R, 96, 96, 3) uint8 (R = 0 without a revisit)
    revisit_start: int = 0  # first-pass frame index the revisit starts at
    min_pixels: int = MIN_PIXELS  # the visibility threshold of the ground truth (interest.min_pixels)

    def onsets(self) -> np.ndarray:
        """First frame each event is visible (-1: never)."""
        vis = self.visible >= self.min_pixels
        return np.where(vis.any(axis=0), vis.argmax(axis=0), -1) if vis.size else np.zeros(0, int)

    def interest1(self) -> np.ndarray:
        return _spans(self.onsets(), INTEREST1_FRAMES, len(self.frames))

    def interest2(self) -> np.ndarray:
        on = self.onsets()
        first: dict[str, int] = {}
        for e, t in enumerate(on):
            if t >= 0 and (self.categories[e] not in first or t < on[first[self.categories[e]]]):
                first[self.categories[e]] = e
        return _spans(np.array([on[e] for e in first.values()], dtype=int), INTEREST2_FRAMES, len(self.frames))


def _spans(onsets: np.ndarray, n: int, length: int) -> np.ndarray:
    idx = sorted({int(t) + k for t in onsets if t >= 0 for k in range(n) if int(t) + k < length})
    return np.array(idx, dtype=int)


def mask(indices: np.ndarray, length: int) -> np.ndarray:
    m = np.zeros(length, dtype=bool)
    m[np.asarray(indices, dtype=int)] = True
    return m


def write_subt(path: str | Path, indices: np.ndarray) -> None:
    """SubT's ground-truth file: one interesting frame index per line."""
    Path(path).write_text("".join(f"{int(i)}\n" for i in indices))


# --- the tunnel's geometry ---


class _Path:
    """The centreline: a heading that wanders gently, sampled every 0.1 m."""

    def __init__(self, length_m: float, rng: np.random.Generator):
        n = int(length_m / STEP_M) + 1
        curv = np.zeros(n)
        c = 0.0
        for i in range(n):  # curvature random walk, bounded: bends of ~25 m radius at most
            c = float(np.clip(0.995 * c + rng.normal(0, 0.0015), -0.04, 0.04))
            curv[i] = c
        self.heading = np.cumsum(curv) * STEP_M
        self.xy = np.cumsum(np.stack([np.cos(self.heading), np.sin(self.heading)], 1) * STEP_M, axis=0)
        self.xy -= self.xy[0]
        self.n = n

    def at(self, s_m: float) -> tuple[np.ndarray, float]:
        i = int(np.clip(round(s_m / STEP_M), 0, self.n - 1))
        return self.xy[i], float(self.heading[i])

    def point(self, s_m: float, lateral: float, z: float) -> tuple[list[float], float]:
        p, h = self.at(s_m)
        nx, ny = -math.sin(h), math.cos(h)
        return [float(p[0] + lateral * nx), float(p[1] + lateral * ny), z], h


def _draw_events(spec: TunnelSpec, length_m: float, rng: np.random.Generator) -> list[Event]:
    if spec.kind == "train":
        return []
    cats = list(OBJECTS) + list(WALL_EVENTS) + ["persistent"]
    rng.shuffle(cats)
    # two categories come back later on (repeats)
    repeats = [str(c) for c in rng.choice([c for c in cats if c != "persistent"], 2, replace=False)]
    order = [str(c) for c in cats] + repeats
    slots = np.linspace(15.0, length_m - 15.0, len(order) + 1)
    events = []
    for i, cat in enumerate(order):
        lo, hi = slots[i], slots[i + 1]
        span = 12.0 if cat == "persistent" else 1.5
        s = float(rng.uniform(lo, max(lo, hi - span - 3.0)))
        events.append(Event(cat, s, int(rng.choice([-1, 1])), span))
    return events


class _World:
    """The PyBullet scene of one tunnel, built chunk by chunk around the camera."""

    def __init__(self, spec: TunnelSpec):
        import pybullet as p

        self.p = p
        self.cid = p.connect(p.DIRECT)
        rng = np.random.default_rng(spec.rng_seed())
        self.length_m = spec.length_m or float(rng.uniform(150.0, 250.0))
        self.path = _Path(self.length_m + 2 * FAR_M, rng)
        self.events = _draw_events(spec, self.length_m, rng)
        self.chunk_rng_seed = spec.rng_seed()
        self.chunks: dict[int, list[int]] = {}
        self.event_body: dict[int, int] = {}  # body id -> event index
        self._shapes: dict[tuple, int] = {}
        self.proj = p.computeProjectionMatrixFOV(FOV_DEG, 1.0, 0.05, FAR_M, physicsClientId=self.cid)

    def close(self) -> None:
        self.p.disconnect(self.cid)

    # shapes are cached by (kind, size, colour): thousands of wall boxes share a few dozen
    def _shape(self, kind: str, size: tuple, rgba: tuple) -> int:
        key = (kind, size, rgba)
        if key not in self._shapes:
            p = self.p
            if kind == "box":
                vs = p.createVisualShape(
                    p.GEOM_BOX, halfExtents=list(size), rgbaColor=list(rgba), physicsClientId=self.cid
                )
            elif kind == "cylinder":
                vs = p.createVisualShape(
                    p.GEOM_CYLINDER, radius=size[0], length=size[1], rgbaColor=list(rgba), physicsClientId=self.cid
                )
            else:
                vs = p.createVisualShape(p.GEOM_SPHERE, radius=size[0], rgbaColor=list(rgba), physicsClientId=self.cid)
            self._shapes[key] = vs
        return self._shapes[key]

    def _body(self, kind: str, size: tuple, rgba: tuple, pos: list[float], yaw: float, axis_roll: float = 0.0) -> int:
        p = self.p
        orn = p.getQuaternionFromEuler([axis_roll, 0.0, yaw])
        return p.createMultiBody(
            baseMass=0,
            baseVisualShapeIndex=self._shape(kind, size, rgba),
            basePosition=pos,
            baseOrientation=orn,
            physicsClientId=self.cid,
        )

    def _gaps(self, s0: float, s1: float) -> dict[int, list[tuple[float, float]]]:
        """Where wall events cut the wall: side -> [(s_start, s_end)]."""
        gaps: dict[int, list[tuple[float, float]]] = {-1: [], 1: []}
        for e in self.events:
            if e.category in WALL_EVENTS:
                gaps[e.side].append((e.s_m - 0.1, e.s_m + (2.5 if e.category == "opening" else 1.3)))
        return gaps

    def _build_chunk(self, c: int) -> list[int]:
        rng = np.random.default_rng([self.chunk_rng_seed, c])
        ids: list[int] = []
        s0, s1 = c * CHUNK_M, (c + 1) * CHUNK_M
        gaps = self._gaps(s0, s1)
        rock = [(0.42, 0.36, 0.3), (0.35, 0.32, 0.3), (0.5, 0.42, 0.33), (0.3, 0.28, 0.26), (0.45, 0.4, 0.36)]
        s = s0
        while s < s1:
            for side in (-1, 1):
                if any(a <= s <= b for a, b in gaps[side]):
                    continue
                col = rock[int(rng.integers(len(rock)))]
                j = float(rng.uniform(0.9, 1.1))
                rgba = (round(col[0] * j, 2), round(col[1] * j, 2), round(col[2] * j, 2), 1.0)
                depth = round(float(rng.choice([0.2, 0.3, 0.4])), 1)
                height = round(float(rng.choice([1.2, 1.3, 1.4])), 1)
                lat = side * (HALF_WIDTH_M + depth + float(rng.uniform(-0.12, 0.12)))
                pos, h = self.path.point(s + 0.5, lat, height)
                ids.append(self._body("box", (0.55, depth, height), rgba, pos, h + float(rng.uniform(-0.08, 0.08))))
            # floor and ceiling slabs
            pos, h = self.path.point(s + 0.5, 0.0, -0.05)
            ids.append(self._body("box", (0.55, HALF_WIDTH_M + 0.6, 0.05), (0.25, 0.22, 0.2, 1), pos, h))
            pos, h = self.path.point(s + 0.5, 0.0, WALL_HEIGHT_M + 0.05)
            ids.append(self._body("box", (0.55, HALF_WIDTH_M + 0.6, 0.05), (0.2, 0.19, 0.18, 1), pos, h))
            # the repetitive fixtures: rails on the floor, a pipe on the left wall, a light every 10 m
            for lat in (-0.45, 0.45):
                pos, h = self.path.point(s + 0.5, lat, 0.03)
                ids.append(self._body("box", (0.52, 0.03, 0.03), (0.55, 0.55, 0.6, 1), pos, h))
            pos, h = self.path.point(s + 0.5, HALF_WIDTH_M - 0.15, 1.9)
            ids.append(self._body("box", (0.52, 0.06, 0.06), (0.2, 0.45, 0.25, 1), pos, h))
            if abs(s % 10.0) < 1e-6:
                pos, h = self.path.point(s, 0.0, WALL_HEIGHT_M - 0.05)
                ids.append(self._body("box", (0.3, 0.1, 0.04), (1.0, 0.95, 0.7, 1), pos, h))
            s += 1.0
        for e_idx, e in enumerate(self.events):
            if s0 <= e.s_m < s1:
                ids += self._build_event(e_idx, e)
        return ids

    def _build_event(self, e_idx: int, e: Event) -> list[int]:
        ids: list[int] = []
        side, s = e.side, e.s_m
        if e.category in OBJECTS:
            kind, size, rgba = OBJECTS[e.category]
            lat = side * (HALF_WIDTH_M - 0.4)
            if kind == "box":
                pos, h = self.path.point(s, lat, size[2])
                ids.append(self._body("box", size, rgba, pos, h + 0.4))
                if e.category == "drill":
                    pos, h = self.path.point(s, lat, 2 * size[2] + 0.08)
                    ids.append(self._body("cylinder", (0.04, 0.3), (0.1, 0.1, 0.1, 1), pos, h, axis_roll=math.pi / 2))
            elif kind == "cylinder":
                pos, h = self.path.point(s, lat, size[1] / 2)
                ids.append(self._body("cylinder", size, rgba, pos, h))
            else:  # person: legs/body cylinder, shirt, head
                pos, h = self.path.point(s, lat, 0.45)
                ids.append(self._body("cylinder", (0.16, 0.9), (0.15, 0.15, 0.3, 1), pos, h))
                pos, h = self.path.point(s, lat, 1.2)
                ids.append(self._body("cylinder", (0.2, 0.6), rgba, pos, h))
                pos, h = self.path.point(s, lat, 1.65)
                ids.append(self._body("sphere", (0.13,), (0.9, 0.7, 0.55, 1), pos, h))
        elif e.category == "opening":  # a bright outdoor area seen through a 2.5 m gap in the wall
            pos, h = self.path.point(s + 1.2, side * (HALF_WIDTH_M + 3.0), 1.5)
            ids.append(self._body("box", (2.5, 1.5, 2.5), (0.75, 0.9, 1.0, 1), pos, h))
            pos, h = self.path.point(s + 1.2, side * (HALF_WIDTH_M + 2.0), 0.0)
            ids.append(self._body("box", (2.5, 2.0, 0.05), (0.3, 0.75, 0.25, 1), pos, h))
        elif e.category == "door":
            pos, h = self.path.point(s + 0.6, side * (HALF_WIDTH_M + 0.1), 1.0)
            ids.append(self._body("box", (0.5, 0.05, 1.0), (0.45, 0.25, 0.1, 1), pos, h))
            for ds in (0.0, 1.2):
                pos, h = self.path.point(s + ds, side * (HALF_WIDTH_M + 0.1), 1.1)
                ids.append(self._body("box", (0.06, 0.08, 1.1), (0.6, 0.6, 0.62, 1), pos, h))
        elif e.category == "hole":  # a dark cavity behind a gap in the wall
            pos, h = self.path.point(s + 0.6, side * (HALF_WIDTH_M + 0.9), 1.0)
            ids.append(self._body("box", (0.7, 0.05, 1.2), (0.03, 0.03, 0.03, 1), pos, h))
        else:  # persistent: a blue tarp hung on the wall for 12 m, one identity
            for k in range(int(e.length_m)):
                pos, h = self.path.point(s + k + 0.5, side * (HALF_WIDTH_M - 0.08), 1.1)
                ids.append(self._body("box", (0.52, 0.03, 0.6), (0.1, 0.35, 0.95, 1), pos, h))
        for b in ids:
            self.event_body[b] = e_idx
        return ids

    def _ensure_chunks(self, s_m: float) -> None:
        want = set(range(max(0, int((s_m - 3.0) // CHUNK_M)), int((s_m + FAR_M) // CHUNK_M) + 1))
        for c in list(self.chunks):
            if c not in want:
                for b in self.chunks.pop(c):
                    self.event_body.pop(b, None)
                    self.p.removeBody(b, physicsClientId=self.cid)
        for c in sorted(want - set(self.chunks)):
            self.chunks[c] = self._build_chunk(c)

    def render(self, s_m: float, lateral: float, yaw_noise: float) -> tuple[np.ndarray, np.ndarray]:
        """(rgb (96, 96, 3) uint8, pixels in view per event (E,))."""
        p = self.p
        self._ensure_chunks(s_m)
        eye, h = self.path.point(s_m, lateral, CAMERA_HEIGHT_M)
        yaw = h + yaw_noise
        target = [eye[0] + math.cos(yaw), eye[1] + math.sin(yaw), CAMERA_HEIGHT_M]
        view = p.computeViewMatrix(eye, target, [0, 0, 1], physicsClientId=self.cid)
        _, _, rgba, _, seg = p.getCameraImage(
            SIZE,
            SIZE,
            view,
            self.proj,
            renderer=p.ER_TINY_RENDERER,
            lightDirection=[0.3, 0.2, 1.0],
            shadow=0,
            physicsClientId=self.cid,
        )
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(SIZE, SIZE, 4)[..., :3].copy()
        seg = np.asarray(seg, dtype=np.int64).reshape(-1)
        rgb.reshape(-1, 3)[seg < 0] = 0  # beyond the far plane the tunnel is dark, not the renderer's white
        counts = np.zeros(len(self.events), dtype=np.int32)
        ids, n = np.unique(seg[seg >= 0], return_counts=True)
        for b, k in zip(ids.tolist(), n.tolist()):
            e = self.event_body.get(b)
            if e is not None:
                counts[e] += k
        return rgb, counts


def render(spec: TunnelSpec) -> Sequence:
    """Drive the tunnel's centreline (and, with ``spec.revisit``, a segment again 0.3 m to the side)."""
    w = _World(spec)
    try:
        rng = np.random.default_rng([spec.rng_seed(), 7])
        n = int(w.length_m / STEP_M)
        yaw = lat = 0.0
        yaws, lats = np.zeros(n), np.zeros(n)
        for i in range(n):  # small, smooth heading and lateral noise
            yaw = 0.97 * yaw + rng.normal(0, 0.006)
            lat = 0.99 * lat + rng.normal(0, 0.004)
            yaws[i], lats[i] = float(np.clip(yaw, -0.08, 0.08)), float(np.clip(lat, -0.1, 0.1))
        frames = np.zeros((n, SIZE, SIZE, 3), np.uint8)
        visible = np.zeros((n, len(w.events)), np.int32)
        for i in range(n):
            frames[i], visible[i] = w.render(i * STEP_M, lats[i], yaws[i])
        revisit = np.zeros((0, SIZE, SIZE, 3), np.uint8)
        start = 0
        if spec.revisit:
            start = int(0.4 * n)
            m = min(REVISIT_FRAMES, n - start)
            revisit = np.zeros((m, SIZE, SIZE, 3), np.uint8)
            for k in range(m):
                i = start + k
                revisit[k], _ = w.render(i * STEP_M, lats[i] + REVISIT_OFFSET_M, yaws[i])
        return Sequence(spec, frames, visible, [e.category for e in w.events], revisit, start)
    finally:
        w.close()


# --- the cache ---


def cache_path(spec: TunnelSpec, cache_dir: str | Path | None = None) -> Path:
    d = Path(cache_dir) if cache_dir else default_cache_dir()
    length = f"-L{spec.length_m:g}" if spec.length_m else ""
    return d / f"{spec.name()}{length}{'-r' if spec.revisit else ''}-{FORMAT}.npz"


def _save(seq: Sequence, path: Path) -> None:
    meta = {
        "format": FORMAT,
        "spec": asdict(seq.spec),
        "categories": seq.categories,
        "revisit_start": seq.revisit_start,
    }
    tmp = path.with_name(f"{path.stem}.{os.getpid()}.tmp.npz")
    np.savez_compressed(
        tmp,
        frames=seq.frames,
        visible=seq.visible,
        revisit=seq.revisit_frames,
        meta=np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8),
    )
    tmp.replace(path)  # atomic: a reader never sees half a file


def _load(path: Path, spec: TunnelSpec) -> Sequence:
    """A cached sequence, checked: format, spec, dtypes and shapes that fit each other."""
    with np.load(path, allow_pickle=False) as z:
        meta = json.loads(bytes(z["meta"]).decode())
        frames, visible, revisit = z["frames"], z["visible"], z["revisit"]
    cats = meta.get("categories")
    ok = (
        meta.get("format") == FORMAT
        and meta.get("spec") == asdict(spec)
        and isinstance(cats, list)
        and all(c in CATEGORIES for c in cats)
        and frames.dtype == np.uint8
        and frames.ndim == 4
        and frames.shape[1:] == (SIZE, SIZE, 3)
        and visible.dtype == np.int32
        and visible.shape == (len(frames), len(cats))
        and revisit.dtype == np.uint8
        and revisit.ndim == 4
        and revisit.shape[1:] == (SIZE, SIZE, 3)
        and isinstance(meta.get("revisit_start"), int)
        and 0 <= meta["revisit_start"] <= len(frames)
    )
    if not ok:
        raise ValueError(f"{path}: not a valid cached tunnel for {spec}")
    return Sequence(spec, frames, visible, list(cats), revisit, int(meta["revisit_start"]))


def load_or_render(spec: TunnelSpec, cache_dir: str | Path | None = None) -> Sequence:
    """The cached sequence of ``spec``, rendered (and cached) when absent or invalid."""
    path = cache_path(spec, cache_dir)
    path.parent.mkdir(parents=True, exist_ok=True)
    # one renderer per file at a time: a second process waits and loads the first one's file
    with open(path.with_name(path.name + ".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if path.exists():
            try:
                return _load(path, spec)
            except (ValueError, OSError, KeyError, zipfile.BadZipFile):
                path.unlink()
        seq = render(spec)
        _save(seq, path)
        return seq


# --- the long-term stage's training frames: Lookout's other scenes (the anchor's COCO stand-in) ---

SCENE_TASKS = ("seek", "line_tracking", "obstacle_avoidance")


def scene_frames(n: int, seed: int = 0) -> np.ndarray:
    """``n`` uint8 (96, 96, 3) RGB frames from the seek, line_tracking and obstacle_avoidance scenes
    under random actions (never the tunnels: the encoder is generic, as the anchor's ImageNet/COCO one)."""
    from lookout.config import Config
    from lookout.envs.registry import make_env

    out = np.zeros((n, SIZE, SIZE, 3), np.uint8)
    rng = np.random.default_rng(seed)
    per = -(-n // len(SCENE_TASKS))
    k = 0
    for t, task in enumerate(SCENE_TASKS):
        cfg = Config().replace(**{"env.task": task, "env.width": SIZE, "env.height": SIZE, "nav.obs_channels": "rgb"})
        env = make_env(cfg)
        try:
            episode = 0
            obs, _ = env.reset(seed=seed * 1000 + t * 100 + episode)
            for i in range(per):
                if k >= n:
                    break
                out[k] = np.asarray(obs)[:3].transpose(1, 2, 0)  # RGB: seek adds a last-action channel
                k += 1
                obs, _, term, trunc, _ = env.step(int(rng.integers(env.action_space.n)))
                if term or trunc or i % 40 == 39:
                    episode += 1
                    obs, _ = env.reset(seed=seed * 1000 + t * 100 + episode)
        finally:
            env.close()
    return out[:k]


def load_or_train_encoder(path: str | Path = "", *, frames: int = 3000, steps: int = 1500, seed: int = 0):
    """The cached autoencoder at ``path`` (default :func:`default_encoder_path`), trained on
    :func:`scene_frames` and saved when absent or invalid. Returns (model, path, report or None)."""
    from lookout.interest import default_encoder_path, load_autoencoder, save_autoencoder, train_autoencoder

    path = Path(path) if path else default_encoder_path()
    path.parent.mkdir(parents=True, exist_ok=True)
    # one trainer at a time: a second process waits for the first and loads its file
    with open(path.with_name(path.name + ".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if path.exists():
            try:
                return load_autoencoder(path), path, None
            except ValueError:
                path.unlink()
        model, report = train_autoencoder(scene_frames(frames, seed), steps=steps, seed=seed)
        save_autoencoder(model, path)
        return model, path, report


# --- the robot's calibrated memory: the short-term stage and the flag threshold ---


def calibrate_memory(
    ae,
    options,
    smoothing: float,
    seed: int,
    cache_dir: str | Path | None = None,
    min_pixels: int = MIN_PIXELS,
    length_m: float = 0.0,
):
    """The short-term memory the robot starts from and the threshold it flags at.

    The memory is written with seed ``seed``'s three event-free training tunnels (the eval's
    short-term stage). The threshold is the best frame-level F1 on interest-1 of the validation
    tunnel, taken on what the robot flags on: the smoothed level of online read-then-write from that
    memory. Returns (model, threshold, report)."""
    from lookout.interest import InterestModel, best_threshold, frame_prf

    st = streams(seed, 0, length_m)
    train = [load_or_render(sp, cache_dir) for sp in st["train"]]
    val = load_or_render(st["val"][0], cache_dir)
    val.min_pixels = min_pixels
    gt = mask(val.interest1(), len(val.frames))
    model = InterestModel(ae, options)
    for q in train:
        model.short_term(q.frames)
    levels = model.flag_levels(model.encode(val.frames), smoothing)
    thr = best_threshold(gt, levels)
    report = {
        "seed": seed,
        "train_frames": int(sum(len(q.frames) for q in train)),
        "val_frames": len(val.frames),
        "val_interest1_frames": int(gt.sum()),
        "val_f1": frame_prf(gt, levels, thr),
        "val_flagged_fraction": float((levels >= thr).mean()),
    }
    return model, thr, report


def load_or_calibrate_memory(ic, seed: int, ae, ae_path: str | Path, path: str | Path = "", length_m: float = 0.0):
    """The calibrated memory file at ``path`` (default ``~/.cache/lookout/interest_memory.pt``) for
    the config section ``ic`` and encoder ``ae_path``; calibrated and saved when absent, invalid, or
    made for another encoder or other settings. Returns (calibration, path, fresh)."""
    from lookout.interest import (
        Calibration,
        InterestModel,
        InterestOptions,
        MemoryFileError,
        default_memory_path,
        file_digest,
        load_memory,
        save_memory,
    )

    path = Path(path) if path else default_memory_path()
    path.parent.mkdir(parents=True, exist_ok=True)
    options = InterestOptions.of(ic, seed)
    digest = file_digest(ae_path)
    with open(path.with_name(path.name + ".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if path.exists():
            try:
                return load_memory(path, InterestModel(ae, options), ic.smoothing, digest), path, False
            except MemoryFileError as e:
                log.info("recalibrating the interest memory: %s", e)
        model, thr, report = calibrate_memory(
            ae, options, ic.smoothing, seed, ic.tunnels_cache or None, ic.min_pixels, length_m
        )
        save_memory(path, model, thr, ic.smoothing, digest, report)
        return Calibration(thr, report), path, True
