"""Victim search online, from the robot's topics: the map the pilot builds as it goes.

The in-process env (env.py) reads everything from a :class:`~lookout.envs.victim.world.SceneMap`
built once from all the path's frames and labels. On the robot there are no labels and no future
frames, so :class:`OnlineMap` builds what the state needs from what arrived so far, with the same
code where the two coincide:

- the panoramic RGB-D frame of each path position (the RGB-D views of ``RGBD_YAWS_DEG`` side by
  side, as the sim twin publishes them on ``camera/rgb`` and ``camera/depth``) is back-projected
  at the odometry pose into the same voxel grid (``voxels.VoxelMap``), with S_theta's human
  probability per pixel;
- the thermal visibility of the positions ahead is ray cast (``voxels.raycast_first_hits``) in the
  occupancy mapped so far, not in the final map;
- a thermal frame taken at the measured pan covers the voxels its rays hit first and stores their
  temperatures; S_psi then runs on every RGB-D view with those temperatures reprojected into it
  (the paper's Algorithm 1, steps 2-4), giving p_psi of the covered voxels and the self-supervised
  gain estimate sum D_KL(p_psi || p_theta) (the paper's eq. 8), the "dH so far" the pilot reports;
- the state planes come from ``env.state_planes``, the env's own function.

Only ``victim.state_gain=rgbd`` can be built this way: plane 0 of ``map`` is the labelled gain.

:func:`runtime_spec` is what an exported bundle records of these settings and what the pilot
checks against its own code before it moves anything.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from lookout.envs.robot import AMBIENT_C, CameraSpec
from lookout.envs.victim.env import COUNT_SCALE, ENT_SCALE, NUM_PLANES, P_SCALE, state_planes
from lookout.envs.victim.gain import entropy, gain_kl
from lookout.envs.victim.scene import (
    CAMERA_HEIGHT_M,
    PATH_STEP_M,
    RGBD,
    RGBD_YAWS_DEG,
    THERMAL_HFOV_DEG,
    THERMAL_TILT_DEG,
    THERMAL_VFOV_DEG,
    angular_distance,
    backproject,
    camera_pose_at,
    path_points,
    reachable,
    viewpoint_angles,
)
from lookout.envs.victim.segmentation import frame_inputs
from lookout.envs.victim.voxels import THERMAL_RANGE_M, THERMAL_RAYS, Grid, VoxelMap, raycast_first_hits, thermal_rays

#: the thermal camera's image: one pixel per ray of ``voxels.thermal_rays`` (16 rows x 8 columns,
#: portrait); CameraSpec's fov is horizontal
THERMAL = CameraSpec(THERMAL_RAYS[1], THERMAL_RAYS[0], THERMAL_HFOV_DEG, near=0.05, far=THERMAL_RANGE_M + 2.0)


def runtime_spec(vc) -> dict[str, Any]:
    """Everything about the victim-search settings and sensors that a policy's state depends on."""
    return {
        "positions": vc.positions,
        "viewpoints": vc.viewpoints,
        "span_deg": vc.span_deg,
        "max_step_deg": vc.max_step_deg,
        "horizon": vc.horizon,
        "map_lag": vc.map_lag,
        "voxel_m": vc.voxel_m,
        "features": vc.features,
        "state_gain": vc.state_gain,
        "min_gain": vc.min_gain,
        "path_step_m": PATH_STEP_M,
        "camera_height_m": CAMERA_HEIGHT_M,
        "rgbd": {"width": RGBD.width, "height": RGBD.height, "fov_deg": RGBD.fov_deg, "far_m": RGBD.far},
        "panorama_yaws_deg": list(RGBD_YAWS_DEG),
        "thermal": {
            "width": THERMAL.width,
            "height": THERMAL.height,
            "hfov_deg": THERMAL_HFOV_DEG,
            "vfov_deg": THERMAL_VFOV_DEG,
            "tilt_deg": THERMAL_TILT_DEG,
            "range_m": THERMAL_RANGE_M,
        },
        "planes": {"count": NUM_PLANES, "ent_scale": ENT_SCALE, "p_scale": P_SCALE, "count_scale": COUNT_SCALE},
    }


def spec_mismatch(expected: dict[str, Any], actual: dict[str, Any], prefix: str = "") -> list[str]:
    """Dotted names whose values differ between two runtime specs (empty = compatible)."""
    out = []
    for key in sorted(set(expected) | set(actual)):
        a, b = expected.get(key), actual.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            out += spec_mismatch(a, b, f"{prefix}{key}.")
        elif a != b:
            out.append(f"{prefix}{key}: bundle {a!r}, this robot's code {b!r}")
    return out


def panorama_views(img: np.ndarray) -> list[np.ndarray]:
    """Split a panoramic frame (H, V * W, C) into its V RGB-D views (H, W, C), in RGBD_YAWS_DEG order."""
    v = len(RGBD_YAWS_DEG)
    if img.shape[1] != v * RGBD.width or img.shape[0] != RGBD.height:
        raise ValueError(f"panorama {img.shape[:2]} is not {v} views of {RGBD.height}x{RGBD.width}")
    return [img[:, i * RGBD.width : (i + 1) * RGBD.width] for i in range(v)]


def sequence_coverage(scene_map, seq, gain: np.ndarray) -> tuple[float, float]:
    """(sum of the gain the viewpoint sequence ``seq`` covers, the scene's total coverable gain): the
    coverage of one run over a SceneMap, computed the way VictimSearchEnv.step adds it up."""
    covered = np.zeros(scene_map.vis.shape[-1], bool)
    for k, a in enumerate(seq):
        covered |= scene_map.vis[k, int(a)]
    return float(gain[covered].sum()), float(gain[scene_map.vis.any(axis=(0, 1))].sum())


class OnlineMap:
    """The voxel map, coverage and state of one run along the path, built from frames as they come."""

    def __init__(self, vc, models):
        self.vc, self.models = vc, models
        self.K, self.N, self.H = vc.positions, vc.viewpoints, vc.horizon
        self.grid = Grid.around_path(self.K, vc.voxel_m)
        self.vmap = VoxelMap(self.grid)
        self.angles = viewpoint_angles(self.N, vc.span_deg)
        self.reach = reachable(self.angles, vc.max_step_deg)
        self.dist = angular_distance(self.angles)
        n = self.grid.count
        self.covered = np.zeros(n, bool)
        self.temp = np.full(n, np.nan)
        self.p_psi = np.full(n, np.nan)  # S_psi's mean over the views, for covered voxels
        self.views: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # (rgb, depth, voxel per pixel)
        self.dirs = np.stack([thermal_rays(a) for a in self.angles])  # (N, R, 3), about heading 0

    # --- inputs ---

    def add_panorama(self, k: int, rgb: np.ndarray, depth: np.ndarray, x: float, y: float, heading: float) -> None:
        """The RGB-D panorama taken at path position k from odometry pose (x, y, heading)."""
        rgbs, depths = panorama_views(rgb), [d[:, :, 0] for d in panorama_views(depth)]
        with torch.no_grad():
            inp = torch.from_numpy(np.stack([frame_inputs(r, d, None) for r, d in zip(rgbs, depths)]))
            p_theta = torch.sigmoid(self.models.theta(inp)).numpy()
        zeros = np.zeros(RGBD.width * RGBD.height)
        for j, yd in enumerate(RGBD_YAWS_DEG):
            o, f, r, u = camera_pose_at(x, y, heading + math.radians(yd))
            pts = backproject(depths[j], o, f, r, u)
            valid = (depths[j].reshape(-1) < RGBD.far * 0.97) & (pts[:, 2] >= 0.06)  # no sky, no floor
            self.vmap.add(pts, valid, k, zeros, p_theta[j].reshape(-1), zeros, zeros.astype(np.int64))
            idx = np.where(valid, self.grid.index(pts), -1)
            self.views.append((rgbs[j], depths[j], idx))

    def visibility(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """(vis (rows, N, M) bool, voxel ids (M,)) of path positions k.. k+rows-1 in the map so far."""
        rows = max(0, min(self.H, self.K - k))
        occ = self.vmap.occupied
        origins = np.array([[px, py, CAMERA_HEIGHT_M] for px, py in path_points(self.K)[k : k + rows]])
        hits = [raycast_first_hits(self.grid, occ, np.repeat(o[None], self.N, 0), self.dirs) for o in origins]
        ids = np.unique(np.concatenate([h[h >= 0] for h in hits] + [np.zeros(0, np.int64)]))
        vis = np.zeros((rows, self.N, len(ids)), bool)
        for r, h in enumerate(hits):
            for i in range(self.N):
                vis[r, i, np.searchsorted(ids, np.unique(h[i][h[i] >= 0]))] = True
        return vis, ids

    def arrive(
        self, k: int, prev: int | None, rgb: np.ndarray, depth: np.ndarray, x: float, y: float, heading: float
    ) -> np.ndarray:
        """Position k's panorama taken, the state its viewpoint decision sees. With victim.map_lag 1
        (the paper's Algorithm 1) that decision is made on the map of the positions before k, as if
        while moving here (the env's ``planner.known_upto``), and this panorama joins the map after."""
        lag = self.vc.map_lag > 0 and k > 0
        if not lag:
            self.add_panorama(k, rgb, depth, x, y, heading)
        obs = self.state(k, prev)
        if lag:
            self.add_panorama(k, rgb, depth, x, y, heading)
        return obs

    def state(self, k: int, prev: int | None) -> np.ndarray:
        """The uint8 state X at position k, the head at viewpoint ``prev``."""
        vis, ids = self.visibility(k)
        p_theta = self.vmap.mean(self.vmap.p_theta_sum)[ids]
        return state_planes(
            vis,
            entropy(p_theta),
            p_theta,
            np.ones(len(ids), bool),  # what the rays hit is mapped by construction
            self.covered[ids],
            self.dist[prev] if prev is not None else None,
            k,
            self.K,
            self.H,
            self.vc.features,
        )

    def clamp(self, prev: int | None, action: int) -> int:
        """The env's rule: the action if the motion constraint allows it, else the nearest allowed one."""
        if prev is None or self.reach[prev, action]:
            return int(action)
        return int(np.argmin(np.where(self.reach[prev], self.dist[action], np.inf)))

    def cover(self, x: float, y: float, heading: float, pan: float, thermal: np.ndarray) -> int:
        """A thermal frame (H, W) C taken from (x, y) with the head at world yaw heading + pan: the
        voxels its rays hit first become covered and get its temperatures. Returns how many were new."""
        dirs = thermal_rays(heading + pan)  # (R, 3): elevation rows bottom-up, azimuth columns right-to-left
        hits = raycast_first_hits(self.grid, self.vmap.occupied, np.array([[x, y, CAMERA_HEIGHT_M]]), dirs[None])[0]
        temps = np.asarray(thermal, np.float64)[::-1, ::-1].reshape(-1)  # image rows top-down, columns left-right
        ok = hits >= 0
        new = int((~self.covered[np.unique(hits[ok])]).sum())
        self.covered[hits[ok]] = True
        self.temp[hits[ok]] = temps[ok]
        self._update_psi()
        return new

    def _update_psi(self) -> None:
        """S_psi on every view with the measured temperatures reprojected into it (ambient elsewhere)."""
        if not self.views:
            return
        inputs = []
        for rgb, depth, idx in self.views:
            t = np.where(idx >= 0, self.temp[np.maximum(idx, 0)], np.nan)
            t = np.where(np.isfinite(t), t, AMBIENT_C).reshape(depth.shape)
            inputs.append(frame_inputs(rgb, depth, t))
        with torch.no_grad():
            p = torch.sigmoid(self.models.psi(torch.from_numpy(np.stack(inputs)))).numpy()
        s = np.zeros(self.grid.count)
        c = np.zeros(self.grid.count)
        for (_, _, idx), pv in zip(self.views, p):
            ok = idx >= 0
            np.add.at(s, idx[ok], pv.reshape(-1)[ok])
            np.add.at(c, idx[ok], 1.0)
        self.p_psi = np.where(c > 0, s / np.maximum(c, 1), np.nan)

    # --- report ---

    def report(self) -> dict[str, float]:
        """voxels mapped and covered, and the self-supervised gain estimate of the covered voxels:
        sum D_KL(p_psi || p_theta) in nats, with no noise floor (min_gain is the planner's)."""
        cov = self.covered & self.vmap.occupied & np.isfinite(self.p_psi)
        p_theta = self.vmap.mean(self.vmap.p_theta_sum)[cov]
        kl = gain_kl(self.p_psi[cov], p_theta)
        return {
            "voxels_mapped": int(self.vmap.occupied.sum()),
            "voxels_covered": int((self.covered & self.vmap.occupied).sum()),
            "dh_estimate": float(kl.sum()),
        }
