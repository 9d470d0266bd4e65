"""The routes task: pairs of taught routes in an 8 x 8 m arena, for view-sequence navigation with a
sparse distributed memory (Mendes, Coimbra and Crisostomo; lookout.deploy.view_nav).

A layout is drawn from ``(routes.split, seed)``: the ``train`` stream calibrates the memory's radius,
the ``eval`` stream holds the held-out pairs. In each pair, route L2 joins route L1 at A in the same
heading (``routes.heading=same``), shares a 1.5-3 m straight segment AB with it and leaves it at B
to the other side; with ``heading=opposite`` L2 runs the shared segment from B to A instead (the
paper's stated limit: front views only connect paths that merge in the same heading).

Scenarios: ``country``, walls carrying generated landscape panoramas (textured meshes: PyBullet's
TinyRenderer textures meshes with explicit UVs); ``urban``, facade-textured walls with box
buildings, cars and signs placed clear of the routes; ``urban_changed``, the urban layout plus one
car parked beside AB on the side L2 comes from, which the eval adds after teaching
(``routes.changed``): on AB it changes part of L1's view, as the paper's changed picture did;
``urban_blocked``, the same car across AB from L2's approach, where L2's views run into it and it
fills most of them (not the paper's "small change"; reported beside, not in the eval's default).

The camera is level, 40 degrees wide, 80 x 64; :func:`view_of` turns its RGB into the 8-bit grey,
histogram-equalised view that is stored and compared. The env is a Gymnasium env like the others
(so ``lookout sim`` serves it): the observation is that view, the 9 actions are the motions of
``sdm``: yaw rates (k - 4) * ``sdm.turn_step_rps`` at ``sdm.speed_mps``. :class:`PurePursuit`
is the scripted teacher; its commanded yaw rate becomes the motion label (:func:`motion_index`).
The layout (:class:`RoutePair`: the polylines, true A and B) is ground truth for the eval only.
"""

from __future__ import annotations

import math
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import gymnasium as gym
import numpy as np
import pybullet as p

from lookout.config import ROUTE_HEADINGS, ROUTE_SCENARIOS, ROUTE_SPLITS, Config, SdmConfig
from lookout.envs.robot import CameraSpec, RobotSim

ARENA_M = 8.0
WALL_HEIGHT_M = 1.5  # above the 40-degree camera's view from anywhere inside the arena
MARGIN_M = 0.7  # routes stay this far from the walls
CLEARANCE_M = 0.75  # obstacles' footprints stay this far from any route point
SCENARIOS = ROUTE_SCENARIOS
#: the scenarios whose car the eval adds after teaching, and the side of AB it stands on
CHANGED = {"urban_changed": "approach", "urban_blocked": "far"}
SPLITS = {name: stream for stream, name in enumerate(ROUTE_SPLITS)}  # train 0, eval 1
TEXTURE_W, TEXTURE_H = 512, 96
#: Gaussian blur (sigma, pixels) of a view after equalisation. It keeps the layout of a scene and
#: drops the texture detail that a 0.1 m parallax scrambles: on the training layouts it moved
#: urban's same-place distances (p90 39.3 -> 16.6) below its different-place ones (p5 37.4 -> 21.4)
VIEW_BLUR_SIGMA = 3.0
#: Views are equalised per region of a 4 x 4 grid (CLAHE, clip limit 2), not over the whole image. A
#: whole-image equalisation spreads a change in one part of the view (a car parked in front) over
#: every pixel, so that no column of the view still matched its stored self and the trimmed read
#: could not leave the car out (docs/view-sequence-nav.md, "Views equalised per region").
VIEW_CLAHE_TILES, VIEW_CLAHE_CLIP = 4, 2.0


def view_of(rgb: np.ndarray, shape: tuple[int, int] = (64, 80), blur: float = VIEW_BLUR_SIGMA) -> np.ndarray:
    """The stored view of a camera image: grey, ``shape`` (rows, cols), histogram-equalised per
    region (CLAHE, :data:`VIEW_CLAHE_TILES`; the paper's operational layer equalises images, which
    makes views comparable under lighting changes), then blurred by ``blur`` (see VIEW_BLUR_SIGMA)."""
    grey = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)
    if grey.shape != shape:
        grey = cv2.resize(grey, (shape[1], shape[0]), interpolation=cv2.INTER_AREA)
    grey = cv2.createCLAHE(clipLimit=VIEW_CLAHE_CLIP, tileGridSize=(VIEW_CLAHE_TILES,) * 2).apply(grey)
    return cv2.GaussianBlur(grey, (0, 0), blur) if blur > 0 else grey


N_MOTIONS = 9


def motion_rates(sdm: SdmConfig) -> tuple[float, ...]:
    """Yaw rate of each motion index: (k - 4) * sdm.turn_step_rps, 4 = straight (positive = left)."""
    return tuple((k - N_MOTIONS // 2) * sdm.turn_step_rps for k in range(N_MOTIONS))


def motion_index(angular: float, sdm: SdmConfig) -> int:
    """The motion whose yaw rate is nearest a commanded one (the taught label)."""
    return int(np.argmin([abs(angular - r) for r in motion_rates(sdm)]))


# --- layouts ---


def _dir(theta: float) -> np.ndarray:
    return np.array([math.cos(theta), math.sin(theta)])


def _bezier(p0: np.ndarray, p1: np.ndarray, p2: np.ndarray, step: float = 0.03) -> np.ndarray:
    n = max(4, int((np.linalg.norm(p1 - p0) + np.linalg.norm(p2 - p1)) / step))
    t = np.linspace(0.0, 1.0, n)[:, None]
    return (1 - t) ** 2 * p0 + 2 * (1 - t) * t * p1 + t**2 * p2


def _line(a: np.ndarray, b: np.ndarray, step: float = 0.03) -> np.ndarray:
    n = max(2, int(np.linalg.norm(b - a) / step) + 1)
    return a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)


def _join(*parts: np.ndarray) -> np.ndarray:
    out = [parts[0]]
    for q in parts[1:]:
        out.append(q[1:] if np.allclose(q[0], out[-1][-1]) else q)
    return np.concatenate(out)


@dataclass
class Obstacle:
    kind: str  # building, car, sign, occluder
    pos: tuple[float, float]
    half: tuple[float, float, float]
    yaw: float
    rgba: tuple[float, float, float, float]


@dataclass
class RoutePair:
    """One layout: the two routes as polylines (N, 2), the true A and B, and the scene."""

    split: str
    index: int
    heading: str
    scenario: str
    L1: np.ndarray
    L2: np.ndarray
    A: np.ndarray
    B: np.ndarray
    obstacles: list[Obstacle] = field(default_factory=list)
    occluder: Obstacle | None = None
    texture_seed: int = 0

    def route(self, name: str) -> np.ndarray:
        if name not in ("L1", "L2"):
            raise ValueError(f"route must be L1 or L2, got {name!r}")
        return self.L1 if name == "L1" else self.L2

    def approach_normal(self) -> np.ndarray:
        """The unit normal of AB that points to the side L2 comes from."""
        u = (self.B - self.A) / np.linalg.norm(self.B - self.A)
        n = np.array([-u[1], u[0]])
        return n if float((self.L2[0] - self.A) @ n) > 0 else -n

    def occluder_side(self) -> str | None:
        """``approach`` when the occluder stands on the side of AB that L2 comes from, ``far`` when
        it stands across AB from there, where L2's approach to A points the camera at it."""
        if self.occluder is None:
            return None
        return "approach" if float((np.asarray(self.occluder.pos) - self.A) @ self.approach_normal()) > 0 else "far"

    @staticmethod
    def start_pose(path: np.ndarray) -> tuple[float, float, float]:
        d = path[min(5, len(path) - 1)] - path[0]
        return float(path[0, 0]), float(path[0, 1]), math.atan2(d[1], d[0])


def _inside(path: np.ndarray) -> bool:
    return bool(np.all(np.abs(path) <= ARENA_M / 2 - MARGIN_M))


def route_pair(split: str, index: int, heading: str = "same", scenario: str = "country") -> RoutePair:
    """The layout of pair ``index`` of seed stream ``split`` (module docstring)."""
    if split not in SPLITS:
        raise ValueError(f"routes.split must be one of {sorted(SPLITS)}, got {split!r}")
    if heading not in ROUTE_HEADINGS:
        raise ValueError(f"routes.heading must be one of {ROUTE_HEADINGS}, got {heading!r}")
    if scenario not in SCENARIOS:
        raise ValueError(f"routes.scenario must be one of {SCENARIOS}, got {scenario!r}")
    rng = np.random.default_rng([SPLITS[split], int(index), 17])
    for _ in range(1000):
        theta = rng.uniform(-math.pi, math.pi)
        u = _dir(theta)
        s = rng.uniform(1.5, 3.0)
        A = rng.uniform(-0.8, 0.8, 2) - u * s / 2
        B = A + u * s
        side = rng.choice([-1.0, 1.0])  # L2 comes from this side and leaves to the other
        phi_in, phi_out, phi_1 = rng.uniform(math.radians(45), math.radians(75), 3)
        L1 = _join(
            _line(A - 2.0 * u, A), _line(A, B), _bezier(B, B + 1.0 * u, B + 1.0 * u + 1.3 * _dir(theta + side * phi_1))
        )
        if heading == "same":
            qa, qb = A - 1.0 * u, B + 1.0 * u
            L2 = _join(
                _bezier(qa - 1.5 * _dir(theta + side * phi_in), qa, A),
                _line(A, B),
                _bezier(B, qb, qb + 1.5 * _dir(theta - side * phi_out)),
            )
        else:  # from beyond B, along B -> A, away past A
            qb, qa = B + 1.0 * u, A - 1.0 * u
            L2 = _join(
                _bezier(qb + 1.5 * _dir(theta + math.pi + side * phi_in), qb, B),
                _line(B, A),
                _bezier(A, qa, qa + 1.5 * _dir(theta + math.pi - side * phi_out)),
            )
        if not (_inside(L1) and _inside(L2)):
            continue
        pts = np.concatenate([L1, L2])
        pair = RoutePair(split, int(index), heading, scenario, L1, L2, A, B, texture_seed=int(rng.integers(1 << 30)))
        if scenario != "country":
            pair.obstacles = _urban(rng, pts)
            pair.occluder = _occluder(rng, pair, u, theta, CHANGED.get(scenario, "approach"))
        return pair
    raise RuntimeError(f"no layout fits the arena for {split} pair {index}")


def _clear(pts: np.ndarray, pos: np.ndarray, radius: float) -> bool:
    return float(np.min(np.linalg.norm(pts - pos, axis=1))) > radius + CLEARANCE_M


def _urban(rng: np.random.Generator, pts: np.ndarray) -> list[Obstacle]:
    out: list[Obstacle] = []
    lim = ARENA_M / 2 - 0.3
    wants = [("building", 8), ("car", 5), ("sign", 5)]
    for kind, count in wants:
        placed = tries = 0
        while placed < count and tries < 400:
            tries += 1
            yaw = float(rng.uniform(0, math.pi))
            if kind == "building":
                half = (float(rng.uniform(0.3, 0.7)), float(rng.uniform(0.3, 0.7)), float(rng.uniform(0.4, 1.2)))
                rgba = (*rng.uniform(0.2, 0.9, 3), 1.0)
            elif kind == "car":
                half = (0.45, 0.22, 0.2)
                rgba = (*rng.uniform(0.1, 1.0, 3), 1.0)
            else:
                half = (0.03, 0.03, 0.5)
                rgba = (0.9, 0.9, 0.2, 1.0) if rng.random() < 0.5 else (0.2, 0.4, 0.9, 1.0)
            pos = rng.uniform(-lim + 0.4, lim - 0.4, 2)
            r = math.hypot(half[0], half[1])
            if not _clear(pts, pos, r) or any(
                np.hypot(*(pos - o.pos)) < r + math.hypot(*o.half[:2]) + 0.1 for o in out
            ):
                continue
            out.append(Obstacle(kind, (float(pos[0]), float(pos[1])), half, yaw, tuple(float(v) for v in rgba)))  # type: ignore[arg-type]
            placed += 1
    return out


def _occluder(rng: np.random.Generator, pair: RoutePair, u: np.ndarray, theta: float, side: str) -> Obstacle:
    """urban_changed / urban_blocked: a red car parked beside the shared segment, facing along it,
    on ``side`` of AB (:meth:`RoutePair.occluder_side`), the nearest offset clear of both routes."""
    pts = np.concatenate([pair.L1, pair.L2])
    mid = (pair.A + pair.B) / 2
    n = pair.approach_normal() if side == "approach" else -pair.approach_normal()
    for off in (0.75, 0.9, 1.1, 1.3, 1.5):
        pos = mid + off * n + rng.uniform(-0.3, 0.3) * u
        if float(np.min(np.linalg.norm(pts - pos, axis=1))) > 0.6:
            return Obstacle("occluder", (float(pos[0]), float(pos[1])), (0.45, 0.22, 0.2), theta, (0.85, 0.1, 0.1, 1.0))
    raise RuntimeError(f"no place for the car beside AB on the {side} side of {pair.split} pair {pair.index}")


# --- textures ---


def _panorama(rng: np.random.Generator) -> np.ndarray:
    """A landscape strip (H, W, 3) uint8, top row = sky: ridges of hills, trees, houses."""
    h, w = TEXTURE_H, TEXTURE_W
    img = np.zeros((h, w, 3), np.float32)
    sky = rng.uniform([150, 170, 200], [200, 220, 250])
    img[:] = sky
    x = np.arange(w)
    for layer in range(3):
        col = rng.uniform(40, 160, 3) * (1.0 - 0.2 * layer)
        base = h * (0.35 + 0.18 * layer)
        ridge = base + sum(
            rng.uniform(4, 14) * np.sin(2 * math.pi * x / rng.uniform(30, 200) + rng.uniform(0, 6)) for _ in range(3)
        )
        for cx in range(w):
            img[int(np.clip(h - ridge[cx], 0, h)) :, cx] = col
    for _ in range(int(rng.integers(12, 24))):  # trees and houses: vertical structure for the shift search
        cx, ww, hh = int(rng.integers(0, w)), int(rng.integers(3, 12)), int(rng.integers(8, 30))
        img[h - hh - int(rng.integers(0, 10)) : h - int(rng.integers(0, 6)), cx : cx + ww] = rng.uniform(10, 240, 3)
    return np.clip(img, 0, 255).astype(np.uint8)


def _facade(rng: np.random.Generator) -> np.ndarray:
    """A street facade strip: blocks of wall colour with rows of windows."""
    h, w = TEXTURE_H, TEXTURE_W
    img = np.zeros((h, w, 3), np.uint8)
    x = 0
    while x < w:
        bw = int(rng.integers(40, 110))
        img[:, x : x + bw] = rng.uniform(80, 230, 3)
        win = rng.uniform(20, 90, 3)
        for wy in range(8, h - 12, 18):
            for wx in range(x + 6, x + bw - 10, 16):
                img[wy : wy + 9, wx : wx + 7] = win
        x += bw
    return img


# --- the env ---


class RoutesEnv(gym.Env):
    """The routes task as a Gymnasium env (module docstring). ``reset(seed=k)`` builds pair k of
    ``routes.split`` with the robot at the start of ``routes.start``."""

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, cfg: Config | None = None):
        cfg = cfg or Config()
        self.cfg, self.rc_cfg, self.sdm = cfg, cfg.routes, cfg.sdm
        rc = cfg.routes
        if rc.start not in ("L1", "L2"):
            raise ValueError(f"routes.start must be L1 or L2, got {rc.start!r}")
        self.shape = (rc.height, rc.width)
        self.observation_space = gym.spaces.Box(0, 255, (1, rc.height, rc.width), np.uint8)
        self.action_space = gym.spaces.Discrete(N_MOTIONS)
        self.rates = motion_rates(cfg.sdm)
        self.max_steps = cfg.env.episode_steps or 1200
        self.sim = RobotSim(
            cfg.robot,
            CameraSpec(rc.width, rc.height, rc.fov_deg, far=14.0),
            CameraSpec(rc.width, rc.height, cfg.env.thermal_fov_deg),
            physics_hz=cfg.env.physics_hz,
        )
        self.pair: RoutePair | None = None
        self.obstacle_ids: set[int] = set()
        self.occluder_id: int | None = None
        self.t = 0
        self._tex_dir = Path(tempfile.gettempdir()) / "lookout_routes_textures"

    # --- world ---
    def build(self, index: int, start: str | None = None, pose: tuple[float, float, float] | None = None) -> RoutePair:
        """Build pair ``index`` with the robot at the start of ``start`` (or at ``pose``)."""
        rc = self.rc_cfg
        pair = route_pair(rc.split, index, rc.heading, rc.scenario)
        self.pair = pair
        if pose is None:
            pose = RoutePair.start_pose(pair.route(start or rc.start))
        self.sim.reset(pose)
        self.obstacle_ids = set()
        self.occluder_id = None
        rng = np.random.default_rng(pair.texture_seed)
        self._walls(rng, rc.scenario)
        for o in pair.obstacles:
            self._add(o)
        if pair.occluder is not None and rc.changed:
            self.add_occluder()
        self.t = 0
        return pair

    def add_occluder(self) -> None:
        """urban_changed / urban_blocked: put the car beside AB (after teaching)."""
        if self.pair is None or self.pair.occluder is None or self.occluder_id is not None:
            return
        self.occluder_id = self._add(self.pair.occluder)

    def _add(self, o: Obstacle) -> int:
        sim = self.sim
        ids = [sim.add_box((o.pos[0], o.pos[1], o.half[2]), o.half, o.rgba, yaw=o.yaw)]
        if o.kind in ("car", "occluder"):  # a cabin on top
            ids.append(
                sim.add_box(
                    (o.pos[0], o.pos[1], 2 * o.half[2] + 0.1),
                    (0.22, 0.2, 0.1),
                    (0.15, 0.15, 0.2, 1.0),
                    yaw=o.yaw,
                    collide=False,
                )
            )
        elif o.kind == "sign":
            ids.append(sim.add_box((o.pos[0], o.pos[1], 1.15), (0.2, 0.02, 0.15), o.rgba, yaw=o.yaw, collide=False))
        self.obstacle_ids.add(ids[0])
        return ids[0]

    def _walls(self, rng: np.random.Generator, scenario: str) -> None:
        c = self.sim.client
        half = ARENA_M / 2
        corners = [(-half, -half), (half, -half), (half, half), (-half, half)]
        for k in range(4):
            (x0, y0), (x1, y1) = corners[k], corners[(k + 1) % 4]
            img = _panorama(rng) if scenario == "country" else _facade(rng)
            path = self._tex_dir / f"{scenario}_{rng.integers(1 << 40):x}.png"
            path.parent.mkdir(parents=True, exist_ok=True)
            if not path.exists():
                # written aside and renamed: another process building the same arena (a twin beside
                # an eval) never loads a half-written file
                tmp = path.with_name(f".{path.stem}.{os.getpid()}.png")
                cv2.imwrite(str(tmp), img[:, :, ::-1])
                os.replace(tmp, path)
            tex = p.loadTexture(str(path), physicsClientId=c)
            verts = [[x0, y0, 0.0], [x1, y1, 0.0], [x1, y1, WALL_HEIGHT_M], [x0, y0, WALL_HEIGHT_M]]
            uvs = [[0, 0], [1, 0], [1, 1], [0, 1]]
            idx = [0, 1, 2, 0, 2, 3, 0, 2, 1, 0, 3, 2]  # both faces
            vis = p.createVisualShape(
                p.GEOM_MESH, vertices=verts, indices=idx, uvs=uvs, rgbaColor=[1, 1, 1, 1], physicsClientId=c
            )
            col = p.createCollisionShape(
                p.GEOM_BOX, halfExtents=[math.hypot(x1 - x0, y1 - y0) / 2, 0.02, WALL_HEIGHT_M / 2], physicsClientId=c
            )
            yaw = math.atan2(y1 - y0, x1 - x0)
            # a body without a visual shape is drawn from its collision shape: keep the box just
            # behind the textured face (outward: the interior is left of each corner-to-corner edge)
            out = 0.03 * np.array([math.sin(yaw), -math.cos(yaw)])
            b = p.createMultiBody(
                0,
                col,
                -1,
                basePosition=[(x0 + x1) / 2 + out[0], (y0 + y1) / 2 + out[1], WALL_HEIGHT_M / 2],
                baseOrientation=p.getQuaternionFromEuler([0, 0, yaw]),
                physicsClientId=c,
            )
            v = p.createMultiBody(0, -1, vis, physicsClientId=c)
            p.changeVisualShape(v, -1, textureUniqueId=tex, physicsClientId=c)
            self.obstacle_ids.add(b)

    # --- readings ---
    def view(self) -> np.ndarray:
        return view_of(self.sim.render().rgb, self.shape)

    def collided(self) -> bool:
        return self.sim.contacts(self.obstacle_ids)

    # --- gymnasium API ---
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.build(int(seed or 0))
        return self.view()[None], {}

    def step(self, action: Any):
        self.sim.command_drive(self.sdm.speed_mps, self.rates[int(action)])
        self.sim.step(self.rc_cfg.control_period_s)
        self.t += 1
        hit = self.collided()
        return self.view()[None], 0.0, bool(hit), self.t >= self.max_steps, {"collision": hit}

    def close(self) -> None:
        self.sim.close()


class PurePursuit:
    """The scripted teacher: pure pursuit along ``path`` (N, 2) at ``speed``. Progress along the
    path only moves forward (within ``search`` points), so a route that passes near itself is
    followed in order."""

    def __init__(
        self, path: np.ndarray, speed: float = 0.3, lookahead: float = 0.35, max_rate: float = 1.0, search: int = 40
    ):
        self.path, self.speed, self.lookahead, self.max_rate, self.search = (
            np.asarray(path, float),
            speed,
            lookahead,
            max_rate,
            search,
        )
        self.k = 0

    def __call__(self, x: float, y: float, yaw: float) -> tuple[float, float, bool]:
        """(linear, angular, done) at pose (x, y, yaw)."""
        pos = np.array([x, y])
        window = self.path[self.k : self.k + self.search]
        self.k += int(np.argmin(np.linalg.norm(window - pos, axis=1)))
        if self.k >= len(self.path) - 1 or (
            self.k >= len(self.path) - 3 and np.linalg.norm(self.path[-1] - pos) < 0.05
        ):
            return 0.0, 0.0, True
        ahead = np.linalg.norm(self.path[self.k :] - pos, axis=1)
        j = self.k + int(np.argmax(ahead >= self.lookahead)) if np.any(ahead >= self.lookahead) else len(self.path) - 1
        dx, dy = self.path[j] - pos
        alpha = math.atan2(dy, dx) - yaw
        alpha = math.atan2(math.sin(alpha), math.cos(alpha))
        angular = 2 * self.speed * math.sin(alpha) / max(self.lookahead, 1e-6)
        return self.speed, float(np.clip(angular, -self.max_rate, self.max_rate)), False


def path_length(path: np.ndarray) -> float:
    return float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1)))
