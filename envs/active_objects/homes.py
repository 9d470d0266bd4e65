"""Procedural homes for active object exploration: a stand-in for the seven real scenes of R3ED.

:func:`generate_home` draws one home from ``(seed, home)``: a room of 7-8 x 5.5-6.5 m with walls,
often an inner wall with a doorway closing off a bathroom, and 13-20 pieces of furniture of
the 11 classes of :data:`~lookout.envs.active_objects.views.CLASSES`, each made of a few boxes,
cylinders and spheres. Every home draws its own furniture *style* (per-class proportions, sizes,
heights, part layout) from its own random stream, so a detector trained on the other homes meets
shapes it never saw: the domain gap that makes collecting in the new home worth it.
:func:`build_scene` puts a spec into a PyBullet client. Only specs are cheap; the views are
rendered by dataset.py.

Frames: the room's floor is ``[0, width] x [0, depth]`` at z = 0. A piece of furniture is built in
its own frame (x across, y front to back with its back at +y, z up from the floor) and turned by
``rot`` quarter turns counter-clockwise about z, so its box stays axis-aligned.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np

from lookout.envs.active_objects.views import CLASSES

C = {name: i for i, name in enumerate(CLASSES)}

WALL_HEIGHT = 2.5
WALL_THICKNESS = 0.1
#: robot disk radius (m): a grid node is free when this disk clears every wall and piece of furniture
ROBOT_RADIUS = 0.25
#: extra clearance (m) beyond the robot radius, so nodes do not graze furniture
CLEARANCE = 0.02
#: gap (m) kept between pieces of furniture
GAP = 0.05
MIN_OBJECTS = 12
MIN_CLASSES = 10
_LAYOUT_TRIES = 200
ROOM_WIDTH = (7.0, 8.0)  # range of the room's extent along x (m)
ROOM_DEPTH = (5.5, 6.5)
#: a layout is kept with at least this many free grid nodes (0.5 m) in one connected piece
MIN_NODES = 80


@dataclasses.dataclass(frozen=True)
class Part:
    """One primitive in the world frame. ``size`` is the full extent (dx, dy, dz); a cylinder (axis
    z) has dx == dy == its diameter, a sphere dx == dy == dz."""

    shape: str  # "box" | "cylinder" | "sphere"
    center: tuple[float, float, float]
    size: tuple[float, float, float]


@dataclasses.dataclass(frozen=True)
class Furniture:
    cls: int  # index into CLASSES
    rot: int  # quarter turns counter-clockwise about z, 0..3
    box: tuple[float, float, float, float, float, float]  # axis-aligned (cx, cy, cz, dx, dy, dz)
    parts: tuple[Part, ...]

    @property
    def name(self) -> str:
        return CLASSES[self.cls]


@dataclasses.dataclass(frozen=True)
class HomeSpec:
    seed: int
    home: int
    width: float  # room extent along x (m)
    depth: float  # room extent along y (m)
    height: float  # wall height (m)
    walls: tuple[tuple[float, float, float, float, float, float], ...]  # boxes, outer and inner walls
    furniture: tuple[Furniture, ...]
    #: the home's style: class name -> the parameters its pieces were drawn around
    style: dict[str, dict[str, float]]
    #: (y0, y1, x) of the doorway in the inner wall at x, or None when the home has no inner wall
    door: tuple[float, float, float] | None = None

    @property
    def boxes(self) -> np.ndarray:
        return np.asarray([f.box for f in self.furniture], np.float32).reshape(-1, 6)

    @property
    def classes(self) -> np.ndarray:
        return np.asarray([f.cls for f in self.furniture], np.int64)


# --- furniture styles --------------------------------------------------------------------------
# A style is a dict of parameters drawn once per home and class; a piece is made from its home's
# style with a small per-piece jitter. Local parts are (shape, (x, y, z) centre, (dx, dy, dz)).

LocalPart = tuple[str, tuple[float, float, float], tuple[float, float, float]]


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def _draw_style(rng: np.random.Generator) -> dict[str, dict[str, float]]:
    u = lambda lo, hi: _u(rng, lo, hi)  # noqa: E731
    b = lambda p: float(rng.random() < p)  # noqa: E731
    return {
        "bed": {
            "w": u(0.9, 1.8),
            "l": u(1.85, 2.2),
            "h": u(0.25, 0.55),
            "head": u(0.2, 0.8),
            "head_t": u(0.04, 0.12),
            "foot": b(0.45),
            "foot_h": u(0.05, 0.35),
            "legs": b(0.4),
            "gap": u(0.08, 0.2),
            "pillow": b(0.6),
        },
        "sofa": {
            "w": u(1.4, 2.4),
            "d": u(0.75, 1.0),
            "seat": u(0.35, 0.5),
            "back": u(0.65, 1.0),
            "back_t": u(0.12, 0.3),
            "arm_w": u(0.06, 0.25),
            "arm_h": u(0.5, 1.0),
            "legs": b(0.5),
            "gap": u(0.05, 0.14),
        },
        "chair": {
            "w": u(0.38, 0.56),
            "d": u(0.38, 0.56),
            "seat": u(0.4, 0.5),
            "seat_t": u(0.03, 0.09),
            "back": u(0.25, 0.55),
            "leg": u(0.025, 0.06),
            "pedestal": b(0.3),
            "slats": b(0.4),
        },
        "table": {
            "w": u(0.8, 1.8),
            "d": u(0.6, 1.0),
            "h": u(0.65, 0.8),
            "top_t": u(0.025, 0.07),
            "round": b(0.35),
            "leg": u(0.04, 0.09),
            "inset": u(0.02, 0.12),
        },
        "desk": {
            "w": u(1.0, 1.6),
            "d": u(0.5, 0.75),
            "h": u(0.7, 0.8),
            "top_t": u(0.025, 0.06),
            "panels": b(0.5),
            "drawers": b(0.5),
            "drawer_w": u(0.3, 0.45),
            "leg": u(0.03, 0.06),
        },
        "cabinet": {
            "w": u(0.5, 1.2),
            "d": u(0.38, 0.6),
            "h": u(0.6, 1.8),
            "plinth": b(0.5),
            "gap": u(0.05, 0.15),
            "top_over": u(0.0, 0.03),
        },
        "bookshelf": {
            "w": u(0.6, 1.2),
            "d": u(0.25, 0.4),
            "h": u(1.1, 2.1),
            "shelves": float(rng.integers(2, 6)),
            "side_t": u(0.02, 0.06),
            "back": b(0.6),
        },
        "toilet": {
            "r": u(0.16, 0.22),
            "bowl_h": u(0.36, 0.45),
            "tank_w": u(0.34, 0.5),
            "tank_d": u(0.14, 0.22),
            "tank_h": u(0.25, 0.45),
            "wall_hung": b(0.3),
        },
        "bathtub": {
            "l": u(1.4, 1.8),
            "d": u(0.68, 0.85),
            "h": u(0.42, 0.62),
            "rim": u(0.05, 0.12),
            "feet": b(0.4),
            "gap": u(0.08, 0.16),
        },
        "lamp": {
            "h": u(0.9, 1.6),
            "shade_r": u(0.15, 0.3),
            "shade_h": u(0.2, 0.4),
            "pole_r": u(0.012, 0.03),
            "base_r": u(0.1, 0.18),
            "box_shade": b(0.35),
        },
        "plant": {
            "pot_r": u(0.1, 0.24),
            "pot_h": u(0.18, 0.45),
            "ball_r": u(0.15, 0.35),
            "stem": u(0.0, 0.6),
            "square_pot": b(0.35),
            "balls": float(rng.integers(1, 4)),
        },
    }


def _box(x: float, y: float, z: float, dx: float, dy: float, dz: float) -> LocalPart:
    """A box with its centre at (x, y) and its bottom at z."""
    return ("box", (x, y, z + dz / 2), (dx, dy, dz))


def _cyl(x: float, y: float, z: float, r: float, h: float) -> LocalPart:
    return ("cylinder", (x, y, z + h / 2), (2 * r, 2 * r, h))


def _legs(w: float, d: float, t: float, h: float, inset: float = 0.0, round_: bool = False) -> list[LocalPart]:
    out = []
    for sx in (-1, 1):
        for sy in (-1, 1):
            x, y = sx * (w / 2 - inset - t / 2), sy * (d / 2 - inset - t / 2)
            out.append(_cyl(x, y, 0.0, t / 2, h) if round_ else _box(x, y, 0.0, t, t, h))
    return out


def _bed(s: dict[str, float], j: Callable[[float], float]) -> tuple[float, float, float, list[LocalPart]]:
    w, ln, h, head, ht = j(s["w"]), j(s["l"]), j(s["h"]), j(s["head"]), s["head_t"]
    parts: list[LocalPart] = []
    mat_l = ln - ht - (ht if s["foot"] else 0.0)
    mat_y = (-ln / 2 + (ht if s["foot"] else 0.0) + ln / 2 - ht) / 2
    if s["legs"]:
        gap = min(s["gap"], h - 0.1)
        parts += [_box(x, y, 0.0, 0.06, 0.06, gap) for x, y in _corners(w - 0.06, mat_l - 0.06, mat_y)]
        parts.append(_box(0.0, mat_y, gap, w, mat_l, h - gap))
    else:
        parts.append(_box(0.0, mat_y, 0.0, w, mat_l, h))
    parts.append(_box(0.0, ln / 2 - ht / 2, 0.0, w, ht, h + head))
    if s["foot"]:
        parts.append(_box(0.0, -ln / 2 + ht / 2, 0.0, w, ht, h + s["foot_h"]))
    top = h + head
    if s["pillow"]:
        pw = min(0.6, w * 0.8)
        parts.append(_box(0.0, ln / 2 - ht - 0.2, h, pw, 0.35, 0.12))
        top = max(top, h + 0.12)
    return w, ln, top, parts


def _corners(w: float, d: float, y0: float = 0.0) -> list[tuple[float, float]]:
    return [(sx * w / 2, y0 + sy * d / 2) for sx in (-1, 1) for sy in (-1, 1)]


def _sofa(s: dict[str, float], j: Callable[[float], float]) -> tuple[float, float, float, list[LocalPart]]:
    w, d, seat, back, bt, aw = j(s["w"]), j(s["d"]), j(s["seat"]), j(s["back"]), s["back_t"], s["arm_w"]
    back = max(back, seat + 0.2)
    arm_h = min(max(s["arm_h"] * back, seat + 0.08), back)
    z0 = s["gap"] if s["legs"] else 0.0
    parts: list[LocalPart] = []
    if s["legs"]:
        parts += [_box(x, y, 0.0, 0.05, 0.05, z0) for x, y in _corners(w - 0.08, d - 0.08)]
    parts.append(_box(0.0, -bt / 2, z0, w - 2 * aw, d - bt, seat - z0))
    parts.append(_box(0.0, d / 2 - bt / 2, z0, w, bt, back - z0))
    for sx in (-1, 1):
        parts.append(_box(sx * (w / 2 - aw / 2), -bt / 2, z0, aw, d - bt, arm_h - z0))
    return w, d, back, parts


def _chair(s: dict[str, float], j: Callable[[float], float]) -> tuple[float, float, float, list[LocalPart]]:
    w, d, seat, st, back, lt = j(s["w"]), j(s["d"]), j(s["seat"]), s["seat_t"], j(s["back"]), s["leg"]
    parts: list[LocalPart] = []
    if s["pedestal"]:
        parts.append(_cyl(0.0, 0.0, 0.0, min(w, d) * 0.42, 0.04))
        parts.append(_cyl(0.0, 0.0, 0.04, max(lt, 0.03), seat - st - 0.04))
    else:
        parts += _legs(w, d, lt, seat - st)
    parts.append(_box(0.0, 0.0, seat - st, w, d, st))
    bt = max(lt, 0.03)
    if s["slats"]:
        for sx in (-1, 1):
            parts.append(_box(sx * (w / 2 - bt / 2), d / 2 - bt / 2, seat, bt, bt, back))
        parts.append(_box(0.0, d / 2 - bt / 2, seat + back * 0.6, w, bt, back * 0.4))
    else:
        parts.append(_box(0.0, d / 2 - bt / 2, seat, w, bt, back))
    return w, d, seat + back, parts


def _table(s: dict[str, float], j: Callable[[float], float]) -> tuple[float, float, float, list[LocalPart]]:
    h, tt = j(s["h"]), s["top_t"]
    if s["round"]:
        r = j(s["d"]) / 2 + 0.1
        parts = [_cyl(0.0, 0.0, 0.0, r * 0.45, 0.04), _cyl(0.0, 0.0, 0.04, s["leg"] / 2 + 0.02, h - tt - 0.04)]
        parts.append(_cyl(0.0, 0.0, h - tt, r, tt))
        return 2 * r, 2 * r, h, parts
    w, d = j(s["w"]), j(s["d"])
    parts = _legs(w, d, s["leg"], h - tt, s["inset"])
    parts.append(_box(0.0, 0.0, h - tt, w, d, tt))
    return w, d, h, parts


def _desk(s: dict[str, float], j: Callable[[float], float]) -> tuple[float, float, float, list[LocalPart]]:
    w, d, h, tt = j(s["w"]), j(s["d"]), j(s["h"]), s["top_t"]
    parts: list[LocalPart] = [_box(0.0, 0.0, h - tt, w, d, tt)]
    if s["panels"]:
        for sx in (-1, 1):
            parts.append(_box(sx * (w / 2 - 0.015), 0.0, 0.0, 0.03, d, h - tt))
        parts.append(_box(0.0, d / 2 - 0.01, h * 0.35, w - 0.06, 0.02, h * 0.65 - tt))
    else:
        parts += _legs(w, d, s["leg"], h - tt, 0.02)
    if s["drawers"]:
        dw = s["drawer_w"]
        parts.append(_box(w / 2 - dw / 2 - 0.04, 0.0, 0.0, dw, d - 0.04, h - tt))
    return w, d, h, parts


def _cabinet(s: dict[str, float], j: Callable[[float], float]) -> tuple[float, float, float, list[LocalPart]]:
    w, d, h, over = j(s["w"]), j(s["d"]), j(s["h"]), s["top_over"]
    z0 = s["gap"] if s["plinth"] else 0.0
    parts: list[LocalPart] = []
    if s["plinth"]:
        parts += _legs(w - 2 * over, d - 2 * over, 0.05, z0, 0.03)
    parts.append(_box(0.0, over / 2, z0, w - 2 * over, d - over, h - z0 - 0.03))
    parts.append(_box(0.0, 0.0, h - 0.03, w, d, 0.03))
    # a door gap line: a thin slab proud of the front, as handles would be
    parts.append(_box(0.0, -d / 2 + over / 2 + 0.005, z0 + 0.1, 0.02, 0.01 + over, max(h - z0 - 0.3, 0.1)))
    return w, d, h, parts


def _bookshelf(s: dict[str, float], j: Callable[[float], float]) -> tuple[float, float, float, list[LocalPart]]:
    w, d, h, t = j(s["w"]), j(s["d"]), j(s["h"]), s["side_t"]
    n = int(s["shelves"])
    parts: list[LocalPart] = [_box(sx * (w / 2 - t / 2), 0.0, 0.0, t, d, h) for sx in (-1, 1)]
    parts.append(_box(0.0, 0.0, h - t, w - 2 * t, d, t))
    parts.append(_box(0.0, 0.0, 0.0, w - 2 * t, d, 0.06))
    for k in range(1, n + 1):
        parts.append(_box(0.0, 0.0, k * (h - t) / (n + 1), w - 2 * t, d, 0.025))
    if s["back"]:
        parts.append(_box(0.0, d / 2 - 0.005, 0.0, w - 2 * t, 0.01, h - t))
    return w, d, h, parts


def _toilet(s: dict[str, float], j: Callable[[float], float]) -> tuple[float, float, float, list[LocalPart]]:
    r, bh, tw, td, th = j(s["r"]), j(s["bowl_h"]), j(s["tank_w"]), s["tank_d"], j(s["tank_h"])
    w = max(tw, 2 * r)
    bowl_l = 2 * r + 0.08
    d = td + bowl_l
    yb = d / 2 - td - bowl_l / 2
    parts: list[LocalPart] = []
    if s["wall_hung"]:
        parts.append(_box(0.0, yb, bh - 0.2, 2 * r, bowl_l, 0.2))
        parts.append(_box(0.0, d / 2 - td / 2, bh - 0.1, tw, td, th + 0.1))
        return w, d, bh + th, parts
    parts.append(_box(0.0, yb + 0.04, 0.0, r * 1.1, bowl_l * 0.6, bh - 0.12))
    parts.append(_cyl(0.0, yb, bh - 0.12, r, 0.12))
    parts.append(_box(0.0, d / 2 - td / 2, bh - 0.1, tw, td, th + 0.1))
    return w, d, bh + th, parts


def _bathtub(s: dict[str, float], j: Callable[[float], float]) -> tuple[float, float, float, list[LocalPart]]:
    ln, d, h, rim = j(s["l"]), j(s["d"]), j(s["h"]), s["rim"]
    z0 = s["gap"] if s["feet"] else 0.0
    parts: list[LocalPart] = []
    if s["feet"]:
        parts += _legs(ln - 0.1, d - 0.1, 0.07, z0, 0.0, round_=True)
    parts.append(_box(0.0, 0.0, z0, ln, d, 0.08))
    for sx in (-1, 1):
        parts.append(_box(sx * (ln / 2 - rim / 2), 0.0, z0 + 0.08, rim, d, h - z0 - 0.08))
    for sy in (-1, 1):
        parts.append(_box(0.0, sy * (d / 2 - rim / 2), z0 + 0.08, ln - 2 * rim, rim, h - z0 - 0.08))
    return ln, d, h, parts


def _lamp(s: dict[str, float], j: Callable[[float], float]) -> tuple[float, float, float, list[LocalPart]]:
    h, sr, sh = j(s["h"]), j(s["shade_r"]), j(s["shade_h"])
    w = 2 * max(sr, s["base_r"])
    parts: list[LocalPart] = [_cyl(0.0, 0.0, 0.0, s["base_r"], 0.03), _cyl(0.0, 0.0, 0.03, s["pole_r"], h - sh - 0.03)]
    parts.append(_box(0.0, 0.0, h - sh, 2 * sr, 2 * sr, sh) if s["box_shade"] else _cyl(0.0, 0.0, h - sh, sr, sh))
    return w, w, h, parts


def _plant(s: dict[str, float], j: Callable[[float], float]) -> tuple[float, float, float, list[LocalPart]]:
    pr, ph, br, stem = j(s["pot_r"]), j(s["pot_h"]), j(s["ball_r"]), s["stem"]
    n = int(s["balls"])
    w = 2 * max(pr, br)
    parts: list[LocalPart] = [
        _box(0.0, 0.0, 0.0, 2 * pr, 2 * pr, ph) if s["square_pot"] else _cyl(0.0, 0.0, 0.0, pr, ph)
    ]
    z = ph
    if stem > 0.05:
        parts.append(_cyl(0.0, 0.0, ph, 0.02, stem))
        z = ph + stem
    top = z
    for k in range(n):
        r = br * (1.0 - 0.25 * k)
        parts.append(("sphere", (0.0, 0.0, z + r), (2 * r, 2 * r, 2 * r)))
        z += 1.4 * r
        top = max(top, parts[-1][1][2] + r)
    return w, w, top, parts


_MAKERS: dict[str, Callable[..., tuple[float, float, float, list[LocalPart]]]] = {
    "bed": _bed,
    "sofa": _sofa,
    "chair": _chair,
    "table": _table,
    "desk": _desk,
    "cabinet": _cabinet,
    "bookshelf": _bookshelf,
    "toilet": _toilet,
    "bathtub": _bathtub,
    "lamp": _lamp,
    "plant": _plant,
}


def make_piece(
    name: str, style: dict[str, float], rng: np.random.Generator
) -> tuple[float, float, float, list[LocalPart]]:
    """(width, depth, height, local parts) of one piece of class ``name`` in a home's style, with a
    small per-piece jitter (a home's pieces of one class look alike, not identical)."""
    if name not in _MAKERS:
        raise ValueError(f"unknown furniture class {name!r}; known: {', '.join(CLASSES)}")
    return _MAKERS[name](style, lambda x: float(x) * float(rng.uniform(0.96, 1.04)))


def place(
    cls: int, width: float, depth: float, height: float, parts: list[LocalPart], x: float, y: float, rot: int
) -> Furniture:
    """The piece turned by ``rot`` quarter turns and put with its footprint centre at (x, y)."""
    if rot not in (0, 1, 2, 3):
        raise ValueError(f"rot must be 0..3 quarter turns, got {rot}")
    c, s = round(math.cos(rot * math.pi / 2)), round(math.sin(rot * math.pi / 2))
    out = []
    for shape, (px, py, pz), (sx, sy, sz) in parts:
        wx, wy = x + c * px - s * py, y + s * px + c * py
        if rot % 2:
            sx, sy = sy, sx
        out.append(Part(shape, (wx, wy, pz), (sx, sy, sz)))
    dx, dy = (depth, width) if rot % 2 else (width, depth)
    return Furniture(cls, rot, (x, y, height / 2, dx, dy, height), tuple(out))


# --- layout ------------------------------------------------------------------------------------


def _overlaps(a: tuple[float, float, float, float], b: tuple[float, float, float, float], gap: float) -> bool:
    """Footprints (x0, y0, x1, y1) closer than ``gap``."""
    return a[0] < b[2] + gap and b[0] < a[2] + gap and a[1] < b[3] + gap and b[1] < a[3] + gap


def _foot(box: tuple[float, ...]) -> tuple[float, float, float, float]:
    cx, cy, _, dx, dy, _ = box[:6]
    return (cx - dx / 2, cy - dy / 2, cx + dx / 2, cy + dy / 2)


def grid_nodes(
    spec: HomeSpec, step: float = 0.5, radius: float = ROBOT_RADIUS, clearance: float = CLEARANCE
) -> np.ndarray:
    """(G, 2) float64 free-floor nodes of a grid centred on the room: nodes whose robot disk clears
    every wall and furniture footprint, restricted to the largest 8-connected component (moves
    checked along the straight segment)."""
    nodes = free_nodes(spec, step, radius, clearance)
    nb = neighbor_table(spec, nodes, step, radius, clearance)
    return nodes[largest_component(nb)]


def free_nodes(spec: HomeSpec, step: float, radius: float, clearance: float = CLEARANCE) -> np.ndarray:
    if not step > 0:
        raise ValueError(f"grid step must be > 0, got {step}")
    r = radius + clearance
    nx, ny = int(spec.width / 2 // step), int(spec.depth / 2 // step)
    xs = spec.width / 2 + step * np.arange(-nx, nx + 1)
    ys = spec.depth / 2 + step * np.arange(-ny, ny + 1)
    gx, gy = np.meshgrid(xs, ys, indexing="xy")  # row-major over y then x: node order is y-major
    pts = np.stack([gx.ravel(), gy.ravel()], axis=1)
    ok = (pts[:, 0] >= r) & (pts[:, 0] <= spec.width - r) & (pts[:, 1] >= r) & (pts[:, 1] <= spec.depth - r)
    return pts[ok & _disk_clear(pts, _obstacles(spec), r)]


def _obstacles(spec: HomeSpec) -> np.ndarray:
    """(K, 4) footprints (x0, y0, x1, y1) of the walls and the furniture."""
    return np.asarray([_foot(w) for w in spec.walls] + [_foot(f.box) for f in spec.furniture], np.float64)


def _disk_clear(pts: np.ndarray, feet: np.ndarray, r: float) -> np.ndarray:
    """(P,) whether each point is at least r from every rectangle of ``feet`` (K, 4) or (4,)."""
    feet = np.asarray(feet, np.float64).reshape(-1, 4)
    x, y = pts[:, 0:1], pts[:, 1:2]
    dx = np.maximum(np.maximum(feet[:, 0] - x, x - feet[:, 2]), 0.0)
    dy = np.maximum(np.maximum(feet[:, 1] - y, y - feet[:, 3]), 0.0)
    return (dx * dx + dy * dy >= r * r).all(axis=1)


def neighbor_table(
    spec: HomeSpec, nodes: np.ndarray, step: float, radius: float = ROBOT_RADIUS, clearance: float = CLEARANCE
) -> np.ndarray:
    """(G, 8) int32: the node reached moving along ``d * 45`` degrees, -1 when there is none or the
    robot disk would hit something on the straight segment (checked at 2 cm spacing)."""
    r = radius + clearance
    ij = np.rint((nodes - [spec.width / 2, spec.depth / 2]) / step).astype(np.int64)
    key = {(int(a), int(b)): i for i, (a, b) in enumerate(ij)}
    obst = _obstacles(spec)
    out = np.full((len(nodes), 8), -1, np.int32)
    for d in range(4):  # each segment checked once, both directions set
        ox, oy = round(math.cos(d * math.pi / 4)), round(math.sin(d * math.pi / 4))
        n = max(2, int(math.ceil(math.hypot(ox, oy) * step / 0.02)) + 1)
        t = np.linspace(0.0, 1.0, n)[:, None]
        for i, (a, b) in enumerate(ij):
            j = key.get((int(a) + ox, int(b) + oy))
            if j is None:
                continue
            seg = nodes[i] * (1 - t) + nodes[j] * t
            if _disk_clear(seg, obst, r).all():
                out[i, d], out[j, d + 4] = j, i
    return out


def largest_component(neighbors: np.ndarray) -> np.ndarray:
    """Sorted indices of the largest connected component (ties: the one with the lowest index)."""
    g = len(neighbors)
    comp = np.full(g, -1)
    sizes = []
    for s in range(g):
        if comp[s] >= 0:
            continue
        c = len(sizes)
        comp[s] = c
        stack, n = [s], 0
        while stack:
            i = stack.pop()
            n += 1
            for j in neighbors[i]:
                if j >= 0 and comp[j] < 0:
                    comp[j] = c
                    stack.append(j)
        sizes.append(n)
    if not sizes:
        return np.zeros(0, np.int64)
    return np.flatnonzero(comp == int(np.argmax(sizes)))


def _walls(width: float, depth: float, door: tuple[float, float, float] | None) -> list[tuple[float, ...]]:
    t, h = WALL_THICKNESS, WALL_HEIGHT
    out: list[tuple[float, ...]] = [
        (width / 2, -t / 2, h / 2, width + 2 * t, t, h),
        (width / 2, depth + t / 2, h / 2, width + 2 * t, t, h),
        (-t / 2, depth / 2, h / 2, t, depth, h),
        (width + t / 2, depth / 2, h / 2, t, depth, h),
    ]
    if door is not None:
        y0, y1, x = door
        if y0 > 0:
            out.append((x, y0 / 2, h / 2, t, y0, h))
        if y1 < depth:
            out.append((x, (y1 + depth) / 2, h / 2, t, depth - y1, h))
    return out


#: (class, how many) of one home; counts drawn in [lo, hi]
_INVENTORY: tuple[tuple[str, int, int], ...] = (
    ("bathtub", 1, 1),
    ("toilet", 1, 1),
    ("bed", 1, 1),
    ("sofa", 1, 1),
    ("table", 1, 1),
    ("desk", 1, 1),
    ("bookshelf", 1, 2),
    ("cabinet", 2, 3),
    ("chair", 3, 5),
    ("lamp", 1, 2),
    ("plant", 2, 3),
)
#: class -> the classes its pieces like to stand beside (nightstands by the bed, a lamp by the sofa)
_BESIDE = {"cabinet": ("bed",), "lamp": ("sofa", "bed"), "plant": ("sofa", "bookshelf", "cabinet")}
_BATH = ("bathtub", "toilet")
_AGAINST_WALL = ("bathtub", "toilet", "bed", "sofa", "desk", "bookshelf", "cabinet")


def generate_home(seed: int, home: int) -> HomeSpec:
    """Home ``home`` (1..7) of dataset ``seed`` (>= 0). Deterministic in (seed, home)."""
    if int(seed) != seed or seed < 0:
        raise ValueError(f"dataset seed must be an integer >= 0, got {seed!r}")
    if int(home) != home or not 1 <= home <= 7:
        raise ValueError(f"home must be 1..7, got {home!r}")
    seed, home = int(seed), int(home)
    style = _draw_style(np.random.default_rng([seed, home, 1]))
    rng = np.random.default_rng([seed, home, 2])
    for _ in range(_LAYOUT_TRIES):
        spec = _try_layout(seed, home, style, rng)
        if spec is not None:
            return spec
    raise RuntimeError(f"no valid layout for home {home} of seed {seed} in {_LAYOUT_TRIES} tries")


def _try_layout(seed: int, home: int, style: dict[str, dict[str, float]], rng: np.random.Generator) -> HomeSpec | None:
    width, depth = _u(rng, *ROOM_WIDTH), _u(rng, *ROOM_DEPTH)
    door = None
    bath = (0.0, 0.0, width, depth)  # region (x0, y0, x1, y1) the bathroom pieces go in
    main = (0.0, 0.0, width, depth)
    if rng.random() < 0.6:
        # an inner wall on a grid column (so doorway nodes sit in it), closing off a bathroom at +x
        # or -x; the doorway is 1.1 m so at least one grid row passes with the robot's clearance
        half = width / 2
        off = 0.5 * int(rng.integers(4, 6))
        x = half + off if rng.random() < 0.5 else half - off
        y0 = _u(rng, 0.4, depth - 1.5)
        door = (y0, y0 + 1.1, x)
        t = WALL_THICKNESS / 2
        if x > half:
            bath, main = (x + t, 0.0, width, depth), (0.0, 0.0, x - t, depth)
        else:
            bath, main = (0.0, 0.0, x - t, depth), (x + t, 0.0, width, depth)
    walls = _walls(width, depth, door)
    placed: list[Furniture] = []
    # the doorway must stay clear on both sides
    keep_out = [] if door is None else [(door[2] - 0.8, door[0], door[2] + 0.8, door[1])]

    def free(box: tuple[float, ...], region: tuple[float, float, float, float]) -> bool:
        f = _foot(box)
        if f[0] < region[0] or f[1] < region[1] or f[2] > region[2] or f[3] > region[3]:
            return False
        if any(_overlaps(f, k, 0.0) for k in keep_out):
            return False
        return not any(_overlaps(f, _foot(p.box), GAP) for p in placed)

    inventory = [(n, int(rng.integers(lo, hi + 1))) for n, lo, hi in _INVENTORY]
    by_name: dict[str, list[Furniture]] = {}
    for name, count in inventory:
        for k in range(count):
            region = bath if name in _BATH else main
            piece = None
            if name == "chair" and k == 0 and by_name.get("desk"):
                desk = by_name["desk"][0]
                front = ((0, 3, 2, 1)[desk.rot] + 2) % 4
                piece = _chair_at_table(name, style, rng, desk, lambda b: free(b, main), (front,))
            elif name == "chair" and by_name.get("table") and rng.random() < 0.9:
                piece = _chair_at_table(name, style, rng, by_name["table"][0], lambda b: free(b, main))
            elif name in _BESIDE and rng.random() < 0.7:
                anchors = [a for c in _BESIDE[name] for a in by_name.get(c, [])]
                if anchors:
                    anchor = anchors[int(rng.integers(len(anchors)))]
                    piece = _beside(name, style, rng, anchor, lambda b: free(b, main))
            if piece is None:
                piece = _place_piece(name, style, rng, region, free)
            if piece is not None:
                placed.append(piece)
                by_name.setdefault(name, []).append(piece)
    if len(placed) < MIN_OBJECTS or len({p.cls for p in placed}) < MIN_CLASSES:
        return None
    spec = HomeSpec(seed, home, width, depth, WALL_HEIGHT, tuple(walls), tuple(placed), style, door)
    nodes = free_nodes(spec, 0.5, ROBOT_RADIUS)
    kept = largest_component(neighbor_table(spec, nodes, 0.5))
    # navigation: nearly all free floor in one piece, and every piece reachable (a node near it)
    if len(kept) < 0.9 * len(nodes) or len(kept) < MIN_NODES:
        return None
    reach = nodes[kept]
    for p in placed:
        f = _foot(p.box)
        if not (~_disk_clear(reach, f, ROBOT_RADIUS + 0.8)).any():
            return None
    return spec


def _place_piece(
    name: str,
    style: dict[str, dict[str, float]],
    rng: np.random.Generator,
    region: tuple[float, float, float, float],
    free: Callable[[tuple[float, ...], tuple[float, float, float, float]], bool],
) -> Furniture | None:
    cls = C[name]
    w, d, h, parts = make_piece(name, style[name], rng)
    x0, y0, x1, y1 = region
    for _ in range(40):
        if name in _AGAINST_WALL or rng.random() < 0.7:
            # back against one of the region's four sides; rot turns the local back (+y) to it
            side = int(rng.integers(4))
            rot = (0, 3, 2, 1)[side]  # back to +y, +x, -y, -x
            fx, fy = (d, w) if rot % 2 else (w, d)
            if side == 0:
                x, y = _u(rng, x0 + fx / 2, max(x0 + fx / 2, x1 - fx / 2)), y1 - fy / 2 - 0.02
            elif side == 1:
                x, y = x1 - fx / 2 - 0.02, _u(rng, y0 + fy / 2, max(y0 + fy / 2, y1 - fy / 2))
            elif side == 2:
                x, y = _u(rng, x0 + fx / 2, max(x0 + fx / 2, x1 - fx / 2)), y0 + fy / 2 + 0.02
            else:
                x, y = x0 + fx / 2 + 0.02, _u(rng, y0 + fy / 2, max(y0 + fy / 2, y1 - fy / 2))
        else:
            rot = int(rng.integers(4))
            fx, fy = (d, w) if rot % 2 else (w, d)
            m = 0.9  # free-standing pieces keep a passage to the walls
            if x1 - x0 < fx + 2 * m or y1 - y0 < fy + 2 * m:
                continue
            x, y = _u(rng, x0 + m + fx / 2, x1 - m - fx / 2), _u(rng, y0 + m + fy / 2, y1 - m - fy / 2)
        piece = place(cls, w, d, h, parts, x, y, rot)
        if free(piece.box, region):
            return piece
    return None


def _chair_at_table(
    name: str,
    style: dict[str, dict[str, float]],
    rng: np.random.Generator,
    table: Furniture,
    free: Callable[[tuple[float, ...]], bool],
    sides: tuple[int, ...] = (0, 1, 2, 3),
) -> Furniture | None:
    """A chair on one of ``sides`` (0: +y, 1: +x, 2: -y, 3: -x) of ``table``, facing it."""
    w, d, h, parts = make_piece(name, style[name], rng)
    tx, ty, _, tdx, tdy, _ = table.box
    for _ in range(8):
        side = sides[int(rng.integers(len(sides)))]
        if side == 0:  # north of the table, facing -y: back to +y
            rot, x, y = 0, tx + _u(rng, -tdx / 4, tdx / 4), ty + tdy / 2 + d / 2 + 0.08
        elif side == 1:  # east, facing -x: back to +x
            rot, x, y = 3, tx + tdx / 2 + d / 2 + 0.08, ty + _u(rng, -tdy / 4, tdy / 4)
        elif side == 2:
            rot, x, y = 2, tx + _u(rng, -tdx / 4, tdx / 4), ty - tdy / 2 - d / 2 - 0.08
        else:
            rot, x, y = 1, tx - tdx / 2 - d / 2 - 0.08, ty + _u(rng, -tdy / 4, tdy / 4)
        piece = place(C[name], w, d, h, parts, x, y, rot)
        if free(piece.box):
            return piece
    return None


def _beside(
    name: str,
    style: dict[str, dict[str, float]],
    rng: np.random.Generator,
    anchor: Furniture,
    free: Callable[[tuple[float, ...]], bool],
) -> Furniture | None:
    """A piece to the left or right of ``anchor``, turned like it, backs in line."""
    w, d, h, parts = make_piece(name, style[name], rng)
    ax, ay, _, adx, ady, _ = anchor.box
    aw, ad = (ady, adx) if anchor.rot % 2 else (adx, ady)
    c, s = round(math.cos(anchor.rot * math.pi / 2)), round(math.sin(anchor.rot * math.pi / 2))
    first = 1 if rng.random() < 0.5 else -1
    for side in (first, -first):
        lx, ly = side * (aw / 2 + w / 2 + GAP + 0.02), ad / 2 - d / 2
        piece = place(C[name], w, d, h, parts, ax + c * lx - s * ly, ay + s * lx + c * ly, anchor.rot)
        if free(piece.box):
            return piece
    return None


# --- PyBullet ----------------------------------------------------------------------------------

_COLORS = {
    "bed": (0.55, 0.45, 0.7, 1),
    "sofa": (0.6, 0.3, 0.3, 1),
    "chair": (0.5, 0.35, 0.2, 1),
    "table": (0.7, 0.55, 0.35, 1),
    "desk": (0.45, 0.45, 0.5, 1),
    "cabinet": (0.8, 0.75, 0.6, 1),
    "bookshelf": (0.4, 0.3, 0.2, 1),
    "toilet": (0.95, 0.95, 0.95, 1),
    "bathtub": (0.9, 0.9, 0.95, 1),
    "lamp": (0.9, 0.85, 0.4, 1),
    "plant": (0.2, 0.6, 0.25, 1),
}


def build_scene(spec: HomeSpec, client: int) -> dict[int, int]:
    """Create the home in PyBullet client ``client`` (visual shapes only: the views are rendered,
    nothing is simulated). Returns body id -> object index (walls, floor and ceiling: -1)."""
    import pybullet as p

    out: dict[int, int] = {}
    t = WALL_THICKNESS
    w, d, h = spec.width, spec.depth, spec.height
    statics = [
        (w / 2, d / 2, -t / 2, w + 2 * t, d + 2 * t, t),  # floor, top face at z = 0
        (w / 2, d / 2, h + t / 2, w + 2 * t, d + 2 * t, t),  # ceiling
        *spec.walls,
    ]
    for cx, cy, cz, dx, dy, dz in statics:
        vis = p.createVisualShape(
            p.GEOM_BOX, halfExtents=[dx / 2, dy / 2, dz / 2], rgbaColor=[0.8, 0.8, 0.8, 1], physicsClientId=client
        )
        out[p.createMultiBody(0, -1, vis, [cx, cy, cz], physicsClientId=client)] = -1
    for m, f in enumerate(spec.furniture):
        cx, cy, cz = f.box[:3]
        types, halves, radii, lengths, frames = [], [], [], [], []
        for part in f.parts:
            sx, sy, sz = part.size
            if part.shape == "box":
                types.append(p.GEOM_BOX)
            elif part.shape == "cylinder":
                types.append(p.GEOM_CYLINDER)
            elif part.shape == "sphere":
                types.append(p.GEOM_SPHERE)
            else:
                raise ValueError(f"unknown part shape {part.shape!r}")
            halves.append([sx / 2, sy / 2, sz / 2])
            radii.append(sx / 2)
            lengths.append(sz)
            frames.append([part.center[0] - cx, part.center[1] - cy, part.center[2] - cz])
        vis = p.createVisualShapeArray(
            shapeTypes=types,
            halfExtents=halves,
            radii=radii,
            lengths=lengths,
            visualFramePositions=frames,
            rgbaColors=[_COLORS[f.name]] * len(types),
            physicsClientId=client,
        )
        out[p.createMultiBody(0, -1, vis, [cx, cy, cz], physicsClientId=client)] = m
    return out
