"""Random victim-search scenes in PyBullet, the known path and the thermal viewpoints.

A scene (one seed -> one scene, exactly) is a maze-like strip around a straight path along +x:
side walls with gaps, partition walls, rubble boxes, and three kinds of human-sized objects built
as compound bodies:

- people (class PERSON): warm (31..35 C), human-shaped, standing / sitting / lying, often partly
  behind rubble;
- heated decoys (class DECOY): coats and bags at body temperature, not human-shaped;
- dolls (class DOLL): human-shaped, same clothing colours as people, at ambient temperature.

So RGB-D alone cannot tell a doll from a person, and thermal alone cannot tell a decoy from one:
the thermal measurement helps the segmentation exactly where it is not already sure.

The robot follows K positions along the path (``path_points``). At each it points the narrow
thermal camera at one of N pan viewpoints (``viewpoint_angles``: over 180 deg about the path
heading, or 360 deg); from viewpoint i the next may only be one within ``max_step_deg``
(``reachable``). The wide RGB-D camera sees each position in ``RGBD_YAWS_DEG`` directions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pybullet as p

from lookout.envs.robot import AMBIENT_C, CameraSpec
from lookout.envs.thermal import synthesize

BACKGROUND, PERSON, DECOY, DOLL = 0, 1, 2, 3
LAYOUTS = ("maze", "strip")
CLASS_NAMES = ("background", "person", "decoy", "doll")

PATH_STEP_M = 0.5  # spacing of the path positions along x
CAMERA_HEIGHT_M = 1.0  # head height of the robot
RGBD = CameraSpec(48, 36, 90.0, near=0.05, far=8.0)  # wide RGB-D camera (small for CPU speed)
RGBD_YAWS_DEG = (-60.0, 0.0, 60.0)  # RGB-D frames per position
THERMAL_HFOV_DEG, THERMAL_VFOV_DEG = 24.0, 44.0  # narrow thermal camera (portrait)
THERMAL_TILT_DEG = -20.0  # fixed tilt of the thermal viewpoints
CLOTHES = ((0.2, 0.25, 0.5), (0.5, 0.15, 0.1), (0.15, 0.35, 0.15), (0.35, 0.3, 0.25), (0.6, 0.5, 0.2))
SKIN = ((0.85, 0.65, 0.5), (0.6, 0.42, 0.3), (0.95, 0.78, 0.65))


def path_points(positions: int) -> np.ndarray:
    """(K, 2) x, y of the path positions."""
    return np.stack([np.arange(positions) * PATH_STEP_M, np.zeros(positions)], axis=1)


def viewpoint_angles(n: int, span_deg: float = 180.0) -> np.ndarray:
    """(N,) pan angles in radians about the path heading: N evenly over [-span/2, span/2] for a
    180 deg span, or N evenly around the circle (no duplicate end) for 360."""
    if span_deg >= 360.0:
        return np.radians(np.arange(n) * 360.0 / n - 180.0)
    return np.radians(np.linspace(-span_deg / 2, span_deg / 2, n))


def angular_distance(angles: np.ndarray) -> np.ndarray:
    """(N, N) absolute angular distance (rad, wrapped to [0, pi])."""
    d = np.abs(angles[:, None] - angles[None, :])
    return np.minimum(d, 2 * np.pi - d)


def reachable(angles: np.ndarray, max_step_deg: float) -> np.ndarray:
    """(N, N) bool: R[i, j] = from viewpoint i the next may be j (the motion constraint)."""
    return angular_distance(angles) <= math.radians(max_step_deg) + 1e-9


def camera_pose_at(
    x: float, y: float, yaw: float, tilt: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(origin, forward, right, up) of a head camera at (x, y) looking at world heading ``yaw``, ``tilt``."""
    o = np.array([x, y, CAMERA_HEIGHT_M])
    f = np.array([math.cos(yaw) * math.cos(tilt), math.sin(yaw) * math.cos(tilt), math.sin(tilt)])
    right = np.array([math.sin(yaw), -math.cos(yaw), 0.0])
    up = np.cross(right, f)
    return o, f, right, up


@dataclass
class SceneSpec:
    """What was placed (for tests and plots); the PyBullet bodies live in :class:`Scene`."""

    seed: int
    boxes: list = field(default_factory=list)  # (center, half, yaw) of walls and rubble
    objects: list = field(default_factory=list)  # (class, pose name, x, y)


class Scene:
    """One PyBullet DIRECT client holding one scene; ``render_*`` look from the path."""

    def __init__(self, seed: int, positions: int = 14, layout: str = "maze"):
        if layout not in LAYOUTS:
            raise ValueError(f"victim.layout must be one of {LAYOUTS}, got {layout!r}")
        self.seed, self.positions, self.layout = seed, positions, layout
        self.client = p.connect(p.DIRECT)
        self.rng = np.random.default_rng(seed)
        self.body_class: dict[int, int] = {}
        self.temperatures: dict[int, float] = {}
        self.spec = SceneSpec(seed)
        self._proj = RGBD.projection()
        self._build()

    # --- building ---
    def _box(self, pos, half, rgba, yaw=0.0, temp=AMBIENT_C, cls=BACKGROUND) -> int:
        c = self.client
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=rgba, physicsClientId=c)
        b = p.createMultiBody(
            0, -1, vis, basePosition=pos, baseOrientation=p.getQuaternionFromEuler([0, 0, yaw]), physicsClientId=c
        )
        self.body_class[b], self.temperatures[b] = cls, temp
        self.spec.boxes.append((tuple(pos), tuple(half), yaw))
        return b

    def _compound(self, parts, x, y, yaw, temp, cls, name) -> int:
        """parts: list of (shape, dims, local pos, local euler, rgba); shape 'box' dims=half, 'cyl' (r, len), 'sph' r."""
        c = self.client
        types, radii, lengths, halves, poss, orns, cols = [], [], [], [], [], [], []
        for shape, dims, pos, eul, rgba in parts:
            types.append({"box": p.GEOM_BOX, "cyl": p.GEOM_CYLINDER, "sph": p.GEOM_SPHERE}[shape])
            radii.append(dims[0] if shape != "box" else 0.0)
            lengths.append(dims[1] if shape == "cyl" else 0.0)
            halves.append(list(dims) if shape == "box" else [0, 0, 0])
            poss.append(list(pos))
            orns.append(list(p.getQuaternionFromEuler(eul)))
            cols.append(list(rgba) + [1.0])
        vis = p.createVisualShapeArray(
            shapeTypes=types,
            radii=radii,
            lengths=lengths,
            halfExtents=halves,
            rgbaColors=cols,
            visualFramePositions=poss,
            visualFrameOrientations=orns,
            physicsClientId=c,
        )
        b = p.createMultiBody(
            0, -1, vis, basePosition=[x, y, 0], baseOrientation=p.getQuaternionFromEuler([0, 0, yaw]), physicsClientId=c
        )
        self.body_class[b], self.temperatures[b] = cls, temp
        self.spec.objects.append((cls, name, x, y))
        return b

    def _human(self, x, y, yaw, temp, cls) -> int:
        r = self.rng
        cloth, trousers, skin = (
            (CLOTHES[i] for i in r.integers(0, len(CLOTHES), 2)),
            None,
            SKIN[r.integers(0, len(SKIN))],
        )
        cloth, trousers = list(cloth)
        pose = ("standing", "sitting", "lying")[r.integers(0, 3)]
        if pose == "standing":
            parts = [
                ("cyl", (0.16, 0.7), (0, 0, 1.05), (0, 0, 0), cloth),
                ("sph", (0.11,), (0, 0, 1.55), (0, 0, 0), skin),
                ("box", (0.08, 0.14, 0.35), (0, 0, 0.35), (0, 0, 0), trousers),
            ]
        elif pose == "sitting":
            parts = [
                ("cyl", (0.16, 0.6), (0, 0, 0.6), (0, 0, 0), cloth),
                ("sph", (0.11,), (0, 0, 1.05), (0, 0, 0), skin),
                ("box", (0.25, 0.14, 0.08), (0.2, 0, 0.25), (0, 0, 0), trousers),
            ]
        else:
            parts = [
                ("cyl", (0.16, 0.7), (0, 0, 0.16), (0, math.pi / 2, 0), cloth),
                ("sph", (0.11,), (0.48, 0, 0.13), (0, 0, 0), skin),
                ("box", (0.35, 0.14, 0.08), (-0.7, 0, 0.08), (0, 0, 0), trousers),
            ]
        return self._compound(parts, x, y, yaw, temp, cls, pose)

    def _decoy(self, x, y, yaw, temp) -> int:
        r = self.rng
        cloth = CLOTHES[r.integers(0, len(CLOTHES))]
        if r.random() < 0.5:  # a coat draped over rubble
            parts = [
                ("box", (0.3, 0.25, 0.05), (0, 0, 0.45), (0.2, 0, 0), cloth),
                ("box", (0.3, 0.05, 0.2), (0, 0.25, 0.25), (0, 0, 0), cloth),
            ]
            name = "coat"
        else:  # a heated bag
            parts = [("box", (0.22, 0.15, 0.2), (0, 0, 0.2), (0, 0, 0), cloth)]
            name = "bag"
        return self._compound(parts, x, y, yaw, temp, DECOY, name)

    def _free_spot(self, taken: list, draw) -> tuple[float, float]:
        """A spot from ``draw()`` at least 0.8 m from every spot taken (the last draw after 100 tries)."""
        for _ in range(100):
            x, y = draw()
            if all((x - a) ** 2 + (y - b) ** 2 > 0.8**2 for a, b in taken):
                break
        taken.append((x, y))
        return x, y

    def _strip_walls(self, xlo: float, xhi: float, wall) -> object:
        """The open strip: side walls at |y| = 3 with gaps, 1-2 partitions per side reaching toward
        the path; objects anywhere 0.9-2.6 m from it. Returns the spot sampler."""
        r = self.rng
        for side in (-1, 1):
            x = xlo - 1.0
            while x < xhi + 1.0:
                seg = r.uniform(1.0, 3.0)
                self._box([x + seg / 2, side * 3.0, 1.0], [seg / 2, 0.08, 1.0], wall, temp=AMBIENT_C - r.uniform(0, 2))
                x += seg + r.uniform(0.0, 1.0)
            # partition walls reaching toward the path (maze-like)
            for _ in range(r.integers(1, 3)):
                px, ln = r.uniform(xlo, xhi), r.uniform(0.6, 1.6)
                self._box([px, side * (3.0 - ln / 2), 1.0], [0.08, ln / 2, 1.0], wall, temp=AMBIENT_C - r.uniform(0, 2))
        return lambda taken: self._free_spot(
            taken, lambda: (r.uniform(xlo, xhi), r.choice([-1, 1]) * r.uniform(0.9, 2.6))
        )

    def _maze_walls(self, xlo: float, xhi: float, wall) -> object:
        """Maze-like: a corridor along the path with rooms on both sides, entered through doorways.
        What is in a room is seen only through its door, from the few positions that face it.
        Returns the spot sampler: a draw picks a room 19 times in 20, else the corridor's edge; as
        draws too close to an earlier object are redrawn, crowded rooms push a few more out there."""
        r = self.rng
        temp = lambda: AMBIENT_C - r.uniform(0, 2)  # noqa: E731
        rooms = []  # (x0, x1, side, w)
        for side in (-1, 1):
            w = r.uniform(0.9, 1.3)  # corridor half-width on this side
            x = xlo - 1.0
            while x < xhi + 1.0:
                ln = r.uniform(1.6, 3.0)
                x0, x1 = x, min(x + ln, xhi + 1.5)
                rooms.append((x0, x1, side, w))
                # the corridor wall of this room, with one doorway
                dw = r.uniform(0.7, 1.2)
                dx = r.uniform(x0 + 0.2, max(x0 + 0.2, x1 - dw - 0.2))
                for a, b in ((x0, dx), (dx + dw, x1)):
                    if b - a > 0.05:
                        self._box([(a + b) / 2, side * w, 1.0], [(b - a) / 2, 0.06, 1.0], wall, temp=temp())
                # the cross wall closing the room
                self._box([x1, side * (w + 3.2) / 2, 1.0], [0.06, (3.2 - w) / 2, 1.0], wall, temp=temp())
                x = x1
            self._box([(xlo + xhi) / 2, side * 3.2, 1.0], [(xhi - xlo) / 2 + 2.5, 0.06, 1.0], wall, temp=temp())

        def draw():
            if r.random() < 0.95:
                x0, x1, side, w = rooms[r.integers(0, len(rooms))]
                return r.uniform(x0 + 0.35, max(x0 + 0.35, x1 - 0.35)), side * r.uniform(w + 0.4, 2.85)
            return r.uniform(xlo, xhi), r.choice([-1, 1]) * 0.7

        return lambda taken: self._free_spot(taken, draw)

    def _build(self) -> None:
        r, c = self.rng, self.client
        p.resetSimulation(physicsClientId=c)
        floor_vis = p.createVisualShape(
            p.GEOM_BOX, halfExtents=[15, 15, 0.001], rgbaColor=[0.55, 0.52, 0.48, 1], physicsClientId=c
        )
        self.floor = p.createMultiBody(0, -1, floor_vis, basePosition=[0, 0, -0.001], physicsClientId=c)
        self.body_class[self.floor], self.temperatures[self.floor] = BACKGROUND, AMBIENT_C - 1.0
        length = (self.positions - 1) * PATH_STEP_M
        xlo, xhi = -1.0, length + 1.0
        wall = (0.7, 0.7, 0.68, 1)
        spot = self._strip_walls(xlo, xhi, wall) if self.layout == "strip" else self._maze_walls(xlo, xhi, wall)
        taken: list = []
        # people, decoys, dolls
        self.n_people = int(r.integers(3, 6))
        for _ in range(self.n_people):
            x, y = spot(taken)
            self._human(x, y, r.uniform(-math.pi, math.pi), r.uniform(31.0, 35.0), PERSON)
        for _ in range(r.integers(2, 4)):
            x, y = spot(taken)
            self._decoy(x, y, r.uniform(-math.pi, math.pi), r.uniform(30.0, 36.0))
        for _ in range(r.integers(2, 4)):
            x, y = spot(taken)
            self._human(x, y, r.uniform(-math.pi, math.pi), AMBIENT_C + r.uniform(-1.0, 1.0), DOLL)
        # rubble: some between the path and the objects (partial occlusion), some anywhere
        for _ in range(r.integers(6, 11)):
            if taken and r.random() < 0.6:
                ox, oy = taken[r.integers(0, len(taken))]
                x, y = ox + r.uniform(-0.4, 0.4), oy * r.uniform(0.55, 0.75)
            else:
                x, y = r.uniform(xlo, xhi), r.choice([-1, 1]) * r.uniform(0.7, 2.8)
            half = [r.uniform(0.1, 0.35), r.uniform(0.1, 0.3), r.uniform(0.1, 0.35)]
            grey = r.uniform(0.35, 0.6)
            self._box(
                [x, y, half[2]],
                half,
                (grey, grey * 0.95, grey * 0.9, 1),
                yaw=r.uniform(0, math.pi),
                temp=AMBIENT_C + r.uniform(-2.0, 1.0),
            )

    # --- rendering ---
    def camera_pose(
        self, k: int, yaw: float, tilt: float = 0.0
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(origin, forward, right, up) of a camera at path position k looking at (yaw, tilt)."""
        x, y = path_points(self.positions)[k]
        return camera_pose_at(x, y, yaw, tilt)

    def render_rgbd(self, k: int, yaw: float, thermal_rng: np.random.Generator | None = None, noise_c: float = 0.2):
        """rgb (H, W, 3) uint8, depth (H, W) m, seg (H, W) body id, and (privileged, registered to
        the RGB-D frame) thermal (H, W) C from the wide camera at position k, heading ``yaw``."""
        o, f, _, up = self.camera_pose(k, yaw)
        return self.render_view(o, f, up, RGBD, thermal_rng, noise_c)

    def render_view(
        self,
        origin: np.ndarray,
        fwd: np.ndarray,
        up: np.ndarray,
        spec: CameraSpec = RGBD,
        thermal_rng: np.random.Generator | None = None,
        noise_c: float = 0.2,
    ):
        """rgb, depth (m), seg and thermal (C) of a ``spec`` camera at ``origin`` looking along
        ``fwd`` (any pose: the sim twin renders where its robot stands)."""
        o, f = np.asarray(origin, float), np.asarray(fwd, float)
        view = p.computeViewMatrix(o.tolist(), (o + f).tolist(), np.asarray(up, float).tolist())
        _, _, rgba, zbuf, seg = p.getCameraImage(
            spec.width,
            spec.height,
            view,
            self._proj if spec == RGBD else spec.projection(),
            renderer=p.ER_TINY_RENDERER,
            shadow=0,
            physicsClientId=self.client,
        )
        h, w = spec.height, spec.width
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(h, w, 4)[:, :, :3]
        z = np.asarray(zbuf, dtype=np.float32).reshape(h, w)
        depth = (spec.far * spec.near / (spec.far - (spec.far - spec.near) * z)).astype(np.float32)
        segm = np.asarray(seg, dtype=np.int32).reshape(h, w)
        rng = thermal_rng if thermal_rng is not None else np.random.default_rng(self.seed)
        thermal = synthesize(segm, depth, self.temperatures, AMBIENT_C - 5.0, AMBIENT_C, rng, noise_c)
        return rgb, depth, segm, thermal

    def labels(self, seg: np.ndarray) -> np.ndarray:
        """Per-pixel class (BACKGROUND / PERSON / DECOY / DOLL) from a segmentation buffer."""
        lut = np.zeros(max(self.body_class) + 2, dtype=np.int64)
        for b, cl in self.body_class.items():
            lut[b] = cl
        return lut[np.where(seg >= 0, seg, len(lut) - 1)]

    def close(self) -> None:
        if self.client is not None and p.isConnected(self.client):
            p.disconnect(self.client)
        self.client = None  # type: ignore[assignment]


def backproject(
    depth: np.ndarray, origin: np.ndarray, fwd: np.ndarray, right: np.ndarray, up: np.ndarray, spec: CameraSpec = RGBD
) -> np.ndarray:
    """(H*W, 3) world points of a depth image (eye-space z, as RGBD renders it)."""
    h, w = depth.shape
    tx = math.tan(math.radians(spec.fov_deg) / 2)
    ty = tx * h / w
    u = (2 * (np.arange(w) + 0.5) / w - 1) * tx
    v = (1 - 2 * (np.arange(h) + 0.5) / h) * ty
    d = depth.reshape(h, w, 1)
    dirs = fwd[None, None] + u[None, :, None] * right[None, None] + v[:, None, None] * up[None, None]
    return (origin[None, None] + d * dirs).reshape(-1, 3)
