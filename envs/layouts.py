"""Scene layouts per seed: pure numpy generation, then :meth:`spawn` into a :class:`~envs.robot.RobotSim`.

``kind="train"`` and ``kind="eval"`` draw from disjoint seed streams; eval layouts also have
sharper line curves, and corridors with a right-angle corner (layouts unseen in training).
Headings stay within +-80 degrees of +x (+-90 after the right angle) so paths never fold back
onto themselves.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from lookout.envs.robot import AMBIENT_C, RobotSim

FLOOR_SAMPLE_M = 0.02
MAX_HEADING = math.radians(80)
LINE_RGBA = (0.08, 0.08, 0.08, 1.0)
WALL_RGBA = (0.78, 0.78, 0.74, 1.0)
BORDER_RGBA = (0.1, 0.1, 0.1, 1.0)
OBSTACLE_RGBA = (0.55, 0.38, 0.22, 1.0)
DECOY_RGBA = (0.7, 0.2, 0.15, 1.0)
# With yaw rates of +-20 deg/s per 0.5 s step the robot turns on a 1.15 m radius at 0.4 m/s; a
# corridor must leave room for that beside its obstacles. At 2.4 m a teleoperator steering by the
# camera image (envs.expert.VisualTeleop, with 5 s of memory) finished 18/20 train and 17/20 eval
# corridors; at 1.6 m (0.75 m gaps for a 0.5 m robot) it finished 0/10 and only the privileged
# planner got through.
CORRIDOR_WIDTH_M = 2.4


def layout_rng(seed: int, kind: str) -> np.random.Generator:
    if kind not in ("train", "eval"):
        raise ValueError(f"layout kind must be 'train' or 'eval', got {kind!r}")
    return np.random.default_rng([int(seed), 0 if kind == "train" else 1])


def _arc_length(points: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])


def _project(points: np.ndarray, arclen: np.ndarray, x: float, y: float) -> tuple[float, float]:
    """(arc length of the nearest path point, distance to it)."""
    d2 = (points[:, 0] - x) ** 2 + (points[:, 1] - y) ** 2
    i = int(np.argmin(d2))
    return float(arclen[i]), float(math.sqrt(d2[i]))


# --- line tracking ---


@dataclass
class LineLayout:
    """A dark line of straight and curved segments on the light floor, starting at the origin along +x."""

    points: np.ndarray  # (N, 2), sampled every FLOOR_SAMPLE_M
    width_m: float
    start_pose: tuple[float, float, float]
    arclen: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.arclen = _arc_length(self.points)

    @property
    def length_m(self) -> float:
        return float(self.arclen[-1])

    def project(self, x: float, y: float) -> tuple[float, float]:
        return _project(self.points, self.arclen, x, y)

    def spawn(self, sim: RobotSim) -> dict[str, int]:
        return {"line": sim.add_strip(self.points, self.width_m, LINE_RGBA, temperature_c=AMBIENT_C)}


def line_layout(seed: int, kind: str = "train") -> LineLayout:
    rng = layout_rng(seed, kind)
    radius = (1.6, 3.0) if kind == "train" else (1.2, 1.5)
    total = rng.uniform(5.0, 7.0)
    pts = [np.zeros(2)]
    heading, length = 0.0, 0.0
    segments: list[tuple[float, float]] = [(1.0, 0.0)]  # (length, curvature): start on a straight
    while length < total:
        seg_len, curv = segments.pop(0) if segments else (0.0, 0.0)
        if seg_len == 0.0:
            if rng.random() < 0.4:
                seg_len, curv = rng.uniform(0.5, 1.5), 0.0
            else:
                r = rng.uniform(*radius)
                turn = rng.uniform(math.radians(30), math.radians(90))
                sign = float(rng.choice([-1.0, 1.0]))
                if abs(heading + sign * turn) > MAX_HEADING:
                    sign = -sign
                turn = min(turn, MAX_HEADING - sign * heading)  # stay within +-MAX_HEADING
                seg_len, curv = r * turn, sign / r
        n = max(1, int(round(seg_len / FLOOR_SAMPLE_M)))
        ds = seg_len / n
        for _ in range(n):
            heading += curv * ds
            pts.append(pts[-1] + ds * np.array([math.cos(heading), math.sin(heading)]))
        length += seg_len
    lateral = rng.uniform(-0.03, 0.03)
    yaw = rng.uniform(-math.radians(5), math.radians(5))
    # the robot starts 0.3 m before the line so the camera sees its first part
    return LineLayout(np.asarray(pts), 0.05, (-0.3, lateral, yaw))


# --- obstacle avoidance ---


@dataclass
class CorridorLayout:
    """A corridor of straight segments joined by corners: light walls with dark wall-floor borders,
    box obstacles, a warm person past the end and a heated decoy against a wall."""

    centre: np.ndarray  # (N, 2) centreline, sampled every FLOOR_SAMPLE_M
    corners: np.ndarray  # (K, 2) centreline vertices
    width_m: float
    obstacles: list[tuple[float, float, float, float, float]]  # x, y, half_x, half_y, yaw
    person: tuple[float, float]
    decoy: tuple[float, float, float]  # x, y, yaw
    start_pose: tuple[float, float, float]
    arclen: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.arclen = _arc_length(self.centre)

    @property
    def length_m(self) -> float:
        return float(self.arclen[-1])

    def project(self, x: float, y: float) -> tuple[float, float]:
        return _project(self.centre, self.arclen, x, y)

    def offset(self, side: float) -> np.ndarray:
        """The corner polyline shifted by ``side`` metres to the left (mitred corners)."""
        c = self.corners
        d = np.diff(c, axis=0)
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        n = np.stack([-d[:, 1], d[:, 0]], axis=1)
        out = [c[0] + side * n[0]]
        for k in range(1, len(c) - 1):
            m = n[k - 1] + n[k]
            m /= np.linalg.norm(m)
            out.append(c[k] + side * m / max(float(m @ n[k]), 0.3))
        out.append(c[-1] + side * n[-1])
        return np.asarray(out)

    def spawn(self, sim: RobotSim) -> dict[str, int | list[int]]:
        walls: list[int] = []
        half = self.width_m / 2
        for side in (half + 0.05, -half - 0.05):
            poly = self.offset(side)
            for a, b in zip(poly[:-1], poly[1:]):
                mid, vec = (a + b) / 2, b - a
                seg = float(np.linalg.norm(vec))
                walls.append(
                    sim.add_box(
                        (mid[0], mid[1], 0.25), (seg / 2 + 0.05, 0.05, 0.25), WALL_RGBA, yaw=math.atan2(vec[1], vec[0])
                    )
                )
            border = self.offset(0.97 * side - math.copysign(0.05, side))
            dense = np.concatenate(
                [
                    np.linspace(a, b, max(2, int(np.linalg.norm(b - a) / 0.05)), endpoint=False)
                    for a, b in zip(border[:-1], border[1:])
                ]
                + [border[-1:]]
            )
            sim.add_strip(dense, 0.06, BORDER_RGBA)
        # a wall behind the start
        walls.append(
            sim.add_box((self.corners[0][0] - 0.6, self.corners[0][1], 0.25), (0.05, half + 0.1, 0.25), WALL_RGBA)
        )
        obstacles = [
            sim.add_box((x, y, 0.2), (hx, hy, 0.2), OBSTACLE_RGBA, yaw=yaw) for x, y, hx, hy, yaw in self.obstacles
        ]
        person = sim.add_person(*self.person)
        decoy = sim.add_box(
            (self.decoy[0], self.decoy[1], 0.3), (0.3, 0.04, 0.3), DECOY_RGBA, yaw=self.decoy[2], temperature_c=45.0
        )
        return {"walls": walls, "obstacles": obstacles, "person": person, "decoy": decoy}


def corridor_layout(seed: int, kind: str = "train", min_corner_deg: float = 20.0) -> CorridorLayout:
    """A corridor of three segments. Two obstacles per segment; train: corners drawn from
    ``min_corner_deg``-90 degrees (headings clipped to +-80); eval: one right-angle corner and
    one of 50-75 degrees."""
    if not 0.0 <= min_corner_deg <= 90.0:
        raise ValueError(f"min_corner_deg must be in [0, 90], got {min_corner_deg}")
    rng = layout_rng(seed, kind)
    corner = tuple(map(math.radians, (min_corner_deg, 90.0) if kind == "train" else (50.0, 75.0)))
    width = CORRIDOR_WIDTH_M
    corners = [np.zeros(2)]
    heading = 0.0
    seg_range = (3.5, 4.2)
    # eval: one of the two corners (drawn per seed) is a right angle; the heading may then reach
    # +-90 degrees, and the other corner turns back towards +x, so the path never folds back
    right_angle = int(rng.integers(2)) if kind == "eval" else -1
    for k in range(3):
        seg = rng.uniform(*seg_range)
        corners.append(corners[-1] + seg * np.array([math.cos(heading), math.sin(heading)]))
        turn = (math.pi / 2 if k == right_angle else rng.uniform(*corner)) * rng.choice([-1.0, 1.0])
        if abs(heading + turn) > (math.pi / 2 + 1e-9 if k == right_angle else MAX_HEADING):
            turn = -turn
        heading += turn
    corners_a = np.asarray(corners)
    centre = np.concatenate(
        [
            np.linspace(a, b, max(2, int(np.linalg.norm(b - a) / FLOOR_SAMPLE_M)), endpoint=False)
            for a, b in zip(corners_a[:-1], corners_a[1:])
        ]
        + [corners_a[-1:]]
    )
    obstacles = []
    for k in range(len(corners_a) - 1):
        a, b = corners_a[k], corners_a[k + 1]
        vec = b - a
        seg = float(np.linalg.norm(vec))
        d = vec / seg
        n = np.array([-d[1], d[0]])
        # two, 1.4-1.6 m apart, both clear of the corners: 1.0-1.3 m after the segment's start keeps
        # the start clear and leaves room to come out of a corner
        first = rng.uniform(1.0, 1.3)
        slots = [first, min(first + rng.uniform(1.4, 1.6), seg - 0.5)]
        for s in slots:
            # off the centre by 0.25-0.5 m per 1.6 m of width (0.375-0.75 m at 2.4 m): the wide side
            # always leaves about 0.47 x the width (1.1 m at 2.4 m; the robot is ~0.5 m wide)
            side = rng.uniform(0.25, 0.5) * (width / 1.6) * rng.choice([-1.0, 1.0])
            x, y = a + s * d + side * n
            obstacles.append(
                (
                    float(x),
                    float(y),
                    float(rng.uniform(0.12, 0.2)),
                    float(rng.uniform(0.12, 0.2)),
                    float(rng.uniform(-0.5, 0.5)),
                )
            )
    d_end = corners_a[-1] - corners_a[-2]
    d_end /= np.linalg.norm(d_end)
    person = tuple((corners_a[-1] + 1.2 * d_end).tolist())
    # the decoy leans on the wall of the second segment
    a, b = corners_a[1], corners_a[2]
    d = (b - a) / np.linalg.norm(b - a)
    n = np.array([-d[1], d[0]]) * rng.choice([-1.0, 1.0])
    dx, dy = a + rng.uniform(0.8, 1.8) * d + n * (width / 2 - 0.06)
    decoy = (float(dx), float(dy), float(math.atan2(d[1], d[0])))
    start = (0.0, float(rng.uniform(-0.1, 0.1)), float(rng.uniform(-0.1, 0.1)))
    return CorridorLayout(centre, corners_a, width, obstacles, person, decoy, start)  # type: ignore[arg-type]
