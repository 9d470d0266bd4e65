"""The voxel map (numpy): occupancy, accumulated temperature and per-voxel human probabilities,
built incrementally from depth, and thermal visibility per viewpoint by ray casting in it.

Voxels are addressed by a flat index into a fixed grid over the scene's bounds. Everything that
the planner and the env need per scene is precomputed once (``SceneMap``); per-step work is
boolean arithmetic on the relevant voxels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lookout.envs.victim.scene import (
    CAMERA_HEIGHT_M,
    RGBD,
    THERMAL_HFOV_DEG,
    THERMAL_TILT_DEG,
    THERMAL_VFOV_DEG,
    Scene,
    backproject,
    path_points,
)

THERMAL_RAYS = (16, 8)  # (vertical, horizontal) rays cast per thermal viewpoint
THERMAL_RANGE_M = 6.0  # farther than this the thermal camera resolves nothing useful


@dataclass(frozen=True)
class Grid:
    lo: np.ndarray  # (3,) min corner, m
    shape: tuple  # (nx, ny, nz)
    size: float  # voxel edge, m

    @classmethod
    def around_path(cls, positions: int, size: float) -> Grid:
        length = (positions - 1) * 0.5
        lo = np.array([-2.5, -3.5, 0.0])
        hi = np.array([length + 2.5, 3.5, 2.0])
        return cls(lo, tuple(int(v) for v in np.ceil((hi - lo) / size)), size)

    @property
    def count(self) -> int:
        return int(np.prod(self.shape))

    def index(self, pts: np.ndarray) -> np.ndarray:
        """Flat voxel index of each point, -1 outside the grid."""
        ijk = np.floor((pts - self.lo) / self.size).astype(np.int64)
        ok = np.all((ijk >= 0) & (ijk < np.array(self.shape)), axis=-1)
        flat = np.ravel_multi_index(tuple(np.clip(ijk, 0, np.array(self.shape) - 1).reshape(-1, 3).T), self.shape)
        return np.where(ok.reshape(-1), flat, -1).reshape(ok.shape)


class VoxelMap:
    """Accumulates depth frames: occupancy hits, temperature sums, probability sums, labels."""

    def __init__(self, grid: Grid, num_classes: int = 4):
        self.grid = grid
        n = grid.count
        self.hits = np.zeros(n, np.int32)
        self.temp_sum = np.zeros(n, np.float64)
        self.p_theta_sum = np.zeros(n, np.float64)
        self.p_psi_sum = np.zeros(n, np.float64)
        self.class_hits = np.zeros((n, num_classes), np.int32)
        self.first_seen = np.full(n, np.iinfo(np.int32).max, np.int32)

    def add(
        self,
        pts: np.ndarray,
        valid: np.ndarray,
        position: int,
        temp: np.ndarray,
        p_theta: np.ndarray,
        p_psi: np.ndarray,
        labels: np.ndarray,
    ) -> None:
        idx = self.grid.index(pts)
        keep = valid & (idx >= 0)
        idx = idx[keep]
        np.add.at(self.hits, idx, 1)
        np.add.at(self.temp_sum, idx, temp[keep])
        np.add.at(self.p_theta_sum, idx, p_theta[keep])
        np.add.at(self.p_psi_sum, idx, p_psi[keep])
        np.add.at(self.class_hits, (idx, labels[keep]), 1)
        np.minimum.at(self.first_seen, idx, position)

    @property
    def occupied(self) -> np.ndarray:
        return self.hits > 0

    def mean(self, total: np.ndarray) -> np.ndarray:
        return total / np.maximum(self.hits, 1)


def thermal_rays(yaw: float, tilt: float = math.radians(THERMAL_TILT_DEG)) -> np.ndarray:
    """(R, 3) unit ray directions of the thermal camera pointing at (yaw, tilt)."""
    nv, nh = THERMAL_RAYS
    a = np.radians(np.linspace(-THERMAL_HFOV_DEG / 2, THERMAL_HFOV_DEG / 2, nh))
    e = np.radians(np.linspace(-THERMAL_VFOV_DEG / 2, THERMAL_VFOV_DEG / 2, nv))
    az, el = np.meshgrid(yaw + a, tilt + e)
    return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1).reshape(-1, 3)


def raycast_first_hits(
    grid: Grid, occupied: np.ndarray, origins: np.ndarray, dirs: np.ndarray, max_range: float = THERMAL_RANGE_M
) -> np.ndarray:
    """First occupied voxel along each ray (vectorized march at half-voxel steps).

    origins (V, 3), dirs (V, R, 3) -> (V, R) flat voxel index, -1 where the ray hits nothing
    within ``max_range`` (or leaves the grid / goes below the floor first).
    """
    step = grid.size / 2
    t = np.arange(1, int(max_range / step) + 1) * step  # (S,)
    pts = origins[:, None, None, :] + dirs[:, :, None, :] * t[None, None, :, None]  # (V, R, S, 3)
    idx = grid.index(pts)  # (V, R, S)
    occ = np.where(idx >= 0, occupied[np.maximum(idx, 0)], False)
    occ &= pts[..., 2] >= grid.size  # the floor is not a target
    first = occ.argmax(axis=-1)
    hit = occ.any(axis=-1)
    return np.where(hit, np.take_along_axis(idx, first[..., None], -1)[..., 0], -1)


def thermal_visibility(grid: Grid, occupied: np.ndarray, positions: int, angles: np.ndarray) -> list[list[np.ndarray]]:
    """vis[k][i] = sorted unique voxels the thermal camera sees from position k, viewpoint i."""
    pts = path_points(positions)
    origins = np.array([[x, y, CAMERA_HEIGHT_M] for x, y in pts])
    dirs = np.stack([thermal_rays(a) for a in angles])  # (N, R, 3)
    out = []
    for k in range(positions):
        hits = raycast_first_hits(grid, occupied, np.repeat(origins[k : k + 1], len(angles), 0), dirs)
        out.append([np.unique(h[h >= 0]) for h in hits])
    return out


def rgbd_frames(scene: Scene, k: int, yaws_deg, rng: np.random.Generator, noise_c: float = 0.2):
    """The RGB-D frames of position k: list of (rgb, depth, seg, thermal, points (H*W, 3), valid (H*W,))."""
    out = []
    for yd in yaws_deg:
        yaw = math.radians(yd)
        rgb, depth, seg, thermal = scene.render_rgbd(k, yaw, rng, noise_c)
        o, f, r, u = scene.camera_pose(k, yaw)
        pts = backproject(depth, o, f, r, u)
        valid = (depth.reshape(-1) < RGBD.far * 0.97) & (pts[:, 2] >= 0.06)  # no sky, no floor
        out.append((rgb, depth, seg, thermal, pts, valid))
    return out
