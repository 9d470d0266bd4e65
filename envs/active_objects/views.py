"""The two data types the active-objects pieces exchange, declared once.

- :class:`HomeViews`: one home's views, built once per machine from PyBullet renders
  (dataset.py): grid nodes on free floor, their 8 neighbours, the furniture boxes, and per view
  (node x 8 yaws) the world-frame point cloud with per-point instance ids.
- :class:`ViewTable`: what the env needs per view of one home for one split (pipeline.py):
  frozen PointNet++ features, ground-truth detectable objects per class, the detections of the
  two detectors V_1 (pre-train homes only) and V_2 (pre-train + train homes), and V_1's class
  distribution per visible object (for the semantic-curiosity and 3D-divergency baselines).

Conventions: view index ``v = node * YAWS + yaw``; yaw index j looks along ``j * 45`` degrees
from +x (counter-clockwise); move direction d goes along ``d * 45`` degrees to the neighbouring
grid node (diagonals included). Boxes are axis-aligned ``(cx, cy, cz, dx, dy, dz)`` in metres in
the world frame (furniture is only ever rotated by multiples of 90 degrees).
"""

from __future__ import annotations

import dataclasses
from collections import deque
from collections.abc import Iterable
from pathlib import Path

import numpy as np

CLASSES: tuple[str, ...] = (
    "bed",
    "sofa",
    "chair",
    "table",
    "desk",
    "cabinet",
    "bookshelf",
    "toilet",
    "bathtub",
    "lamp",
    "plant",
)
NUM_CLASSES = len(CLASSES)
YAWS = 8  # camera yaw options, 45 degrees apart
MOVES = 8  # move directions, 45 degrees apart; action "stay" is index MOVES
POSITION_ACTIONS = MOVES + 1
NUM_ACTIONS = POSITION_ACTIONS * YAWS  # joint a = a_p * YAWS + a_a
HOMES = 7
#: a ground-truth object counts in a view ("detectable") with at least this many of its points
MIN_POINTS = 40
FORMAT = 1


def joint_action(a_p: int, a_a: int) -> int:
    if not (0 <= a_p < POSITION_ACTIONS and 0 <= a_a < YAWS):
        raise ValueError(f"position action {a_p} / angle action {a_a} out of range")
    return a_p * YAWS + a_a


def split_action(a: int) -> tuple[int, int]:
    if not 0 <= a < NUM_ACTIONS:
        raise ValueError(f"joint action {a} out of range 0..{NUM_ACTIONS - 1}")
    return divmod(int(a), YAWS)


#: Table I of the paper: split -> (pre-train homes, train homes, test home), homes numbered 1..7
SPLITS: dict[int, tuple[tuple[int, ...], tuple[int, ...], int]] = {
    1: ((1, 2, 3, 4), (5, 6), 7),
    2: ((2, 3, 4, 5), (6, 7), 1),
    3: ((3, 4, 5, 6), (7, 1), 2),
    4: ((4, 5, 6, 7), (1, 2), 3),
}


def _check(cond: bool, what: str) -> None:
    if not cond:
        raise ValueError(what)


def _save_npz(path: str | Path, arrays: dict[str, np.ndarray]) -> None:
    """Written beside the target, then moved into place: a reader never sees half a file."""
    tmp = Path(str(path) + ".tmp.npz")
    np.savez_compressed(tmp, **arrays, format=np.asarray(FORMAT))
    tmp.replace(path)


def _load_npz(path: str | Path, cls: type) -> dict[str, np.ndarray]:
    """The arrays of ``cls``'s fields from a file :func:`_save_npz` wrote (format checked)."""
    with np.load(path, allow_pickle=False) as z:
        _check(int(z["format"]) == FORMAT, f"{path}: format {int(z['format'])}, expected {FORMAT}")
        return {f.name: z[f.name] for f in dataclasses.fields(cls)}


@dataclasses.dataclass
class HomeViews:
    seed: int  # dataset seed
    home: int  # 1..HOMES
    grid_step: float  # metres between neighbouring nodes
    nodes: np.ndarray  # (G, 2) float32 world xy of free-floor grid nodes
    neighbors: np.ndarray  # (G, MOVES) int32: node reached moving along direction d, -1 = infeasible
    boxes: np.ndarray  # (M, 6) float32 furniture boxes (cx, cy, cz, dx, dy, dz)
    classes: np.ndarray  # (M,) int64 class index into CLASSES
    points: np.ndarray  # (V, N, 3) float32 world-frame points per view, V = G * YAWS
    inst: np.ndarray  # (V, N) int16 object index into boxes, -1 = floor / wall / ceiling
    visible: np.ndarray  # (V, M) int32 points of each object in each view
    footprint: np.ndarray | None = None  # (H, W) uint8 occupancy map for plots (1 = occupied), optional
    footprint_origin: tuple[float, float, float] = (0.0, 0.0, 0.05)  # x0, y0, metres per cell

    @property
    def num_nodes(self) -> int:
        return len(self.nodes)

    @property
    def num_views(self) -> int:
        return len(self.points)

    @staticmethod
    def view(node: int, yaw: int) -> int:
        return int(node) * YAWS + int(yaw)

    def detectable(self, v: int, min_points: int = MIN_POINTS) -> np.ndarray:
        """Indices of the objects with at least ``min_points`` points in view v."""
        return np.flatnonzero(self.visible[v] >= min_points)

    def gt(self, v: int, min_points: int = MIN_POINTS) -> tuple[np.ndarray, np.ndarray]:
        """Ground-truth (boxes, classes) of view v: its detectable objects."""
        idx = self.detectable(v, min_points)
        return self.boxes[idx], self.classes[idx]

    def validate(self) -> HomeViews:
        g, m, v = len(self.nodes), len(self.boxes), len(self.points)
        _check(self.nodes.shape == (g, 2), "nodes must be (G, 2)")
        _check(self.neighbors.shape == (g, MOVES), "neighbors must be (G, 8)")
        _check(bool(((self.neighbors >= -1) & (self.neighbors < g)).all()), "neighbors out of range")
        _check(self.boxes.shape == (m, 6) and self.classes.shape == (m,), "boxes (M, 6) and classes (M,)")
        _check(bool(((self.classes >= 0) & (self.classes < NUM_CLASSES)).all()), "class index out of range")
        _check(v == g * YAWS and self.points.ndim == 3 and self.points.shape[2] == 3, "points must be (G*8, N, 3)")
        _check(self.inst.shape == self.points.shape[:2], "inst must be (V, N)")
        _check(bool(((self.inst >= -1) & (self.inst < m)).all()), "inst out of range")
        _check(self.visible.shape == (v, m), "visible must be (V, M)")
        return self

    def save(self, path: str | Path) -> None:
        arrays = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        arrays["footprint"] = np.zeros((0, 0), np.uint8) if self.footprint is None else self.footprint
        arrays["footprint_origin"] = np.asarray(self.footprint_origin, np.float64)
        _save_npz(path, arrays)

    @classmethod
    def load(cls, path: str | Path) -> HomeViews:
        kw = _load_npz(path, cls)
        kw["seed"], kw["home"], kw["grid_step"] = int(kw["seed"]), int(kw["home"]), float(kw["grid_step"])
        kw["footprint"] = kw["footprint"] if kw["footprint"].size else None
        kw["footprint_origin"] = tuple(float(x) for x in kw["footprint_origin"])
        return cls(**kw).validate()


@dataclasses.dataclass
class ViewTable:
    """Per-view quantities of one home for one split. Detections are stored flat: view v's are
    rows ``det_offsets[v]:det_offsets[v+1]`` of det*_boxes / det*_classes / det*_scores."""

    features: np.ndarray  # (V, F) float32 frozen PointNet++ feature per view
    class_counts: np.ndarray  # (V, NUM_CLASSES) int32 ground-truth detectable objects per class
    det1_boxes: np.ndarray  # (T1, 6) float32, V_1 (pre-train homes only)
    det1_classes: np.ndarray  # (T1,) int64
    det1_scores: np.ndarray  # (T1,) float32
    det1_offsets: np.ndarray  # (V + 1,) int64
    det2_boxes: np.ndarray  # (T2, 6) float32, V_2 (pre-train + train homes)
    det2_classes: np.ndarray
    det2_scores: np.ndarray
    det2_offsets: np.ndarray
    # (V, M, NUM_CLASSES) float32: V_1's class distribution per visible object (0 rows if unseen)
    object_probs: np.ndarray

    @property
    def n_detectable(self) -> np.ndarray:
        """(V,) number of ground-truth detectable objects per view (n_t of eq. 3)."""
        return self.class_counts.sum(axis=1)

    def detections(self, which: int, v: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(boxes, classes, scores) of detector V_which (1 or 2) in view v."""
        _check(which in (1, 2), "detector is 1 or 2")
        off = getattr(self, f"det{which}_offsets")
        lo, hi = int(off[v]), int(off[v + 1])
        return tuple(getattr(self, f"det{which}_{k}")[lo:hi] for k in ("boxes", "classes", "scores"))  # type: ignore[return-value]

    def validate(self) -> ViewTable:
        v = len(self.features)
        _check(self.features.ndim == 2, "features must be (V, F)")
        _check(self.class_counts.shape == (v, NUM_CLASSES), "class_counts must be (V, C)")
        for d in (1, 2):
            off = getattr(self, f"det{d}_offsets")
            t = len(getattr(self, f"det{d}_boxes"))
            _check(off.shape == (v + 1,) and off[0] == 0 and off[-1] == t, f"det{d}_offsets must span the detections")
            _check(bool((np.diff(off) >= 0).all()), f"det{d}_offsets must not decrease")
        _check(self.object_probs.ndim == 3 and self.object_probs.shape[0] == v, "object_probs must be (V, M, C)")
        return self

    def save(self, path: str | Path) -> None:
        _save_npz(path, {f.name: getattr(self, f.name) for f in dataclasses.fields(self)})

    @classmethod
    def load(cls, path: str | Path) -> ViewTable:
        return cls(**_load_npz(path, cls)).validate()


def bfs(neighbors: np.ndarray, sources: Iterable[int]) -> np.ndarray:
    """Hops from the nearest source to every node over the move graph (-1 = unreachable). Moves are
    symmetric (a free segment is free both ways), so this is also each node's hops to its nearest source."""
    dist = np.full(len(neighbors), -1, np.int64)
    queue: deque[int] = deque()
    for s in sources:
        if dist[s] < 0:
            dist[s] = 0
            queue.append(int(s))
    while queue:
        u = queue.popleft()
        for w in neighbors[u]:
            if w >= 0 and dist[w] < 0:
                dist[w] = dist[u] + 1
                queue.append(int(w))
    return dist
