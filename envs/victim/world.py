"""Everything known about one scene, built once per seed: :class:`SceneMap`.

Rendering all RGB-D frames along the path fills the voxel map (occupancy, temperature, labels,
the two models' probabilities, and the position at which each voxel was first seen). The
thermal visibility of every (position, viewpoint) is ray cast in that occupancy. Only the
"relevant" voxels (seen by at least one thermal viewpoint) are kept for planning, as a boolean
matrix ``vis`` (K, N, M), with their gains ``dh`` and ``kl``.

This is the privileged state actors hold in simulation. The robot's own knowledge at position k
is the part with ``first_seen <= k`` (the map built so far), used by the state features and by the
optimal-incomplete baseline.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lookout.envs.victim.gain import gain_dh, gain_kl
from lookout.envs.victim.scene import PERSON, RGBD_YAWS_DEG, Scene, angular_distance, reachable, viewpoint_angles
from lookout.envs.victim.voxels import Grid, VoxelMap, rgbd_frames, thermal_visibility

#: ground-truth-gain mode: (p_theta, p_psi) of "human" per true class (background, person, decoy, doll),
#: an analytic stand-in for the trained models (ablation, fast tests). RGB-D cannot tell a doll from a
#: person (0.5), thermal can; a heated decoy fools thermal a little.
ANALYTIC_P = {"theta": np.array([0.05, 0.5, 0.3, 0.5]), "psi": np.array([0.03, 0.9, 0.35, 0.1])}


@dataclass
class SceneMap:
    seed: int
    K: int
    N: int
    angles: np.ndarray  # (N,) rad
    reach: np.ndarray  # (N, N) bool motion constraint
    dist: np.ndarray  # (N, N) angular distance, rad
    vis: np.ndarray  # (K, N, M) bool: viewpoint (k, i) sees relevant voxel m
    y: np.ndarray  # (M,) 1 = human
    p_theta: np.ndarray  # (M,)
    p_psi: np.ndarray  # (M,)
    dh: np.ndarray  # (M,) cross-entropy drop (may be negative)
    kl: np.ndarray  # (M,) self-supervised estimate
    first_seen: np.ndarray  # (M,) first path position whose RGB-D frames saw the voxel
    # every occupied (non-floor) voxel, for the final segmentation's average precision
    all_y: np.ndarray
    all_p_theta: np.ndarray
    all_p_psi: np.ndarray
    relevant_in_all: np.ndarray  # (M,) index of each relevant voxel in the all_* arrays

    def gain(self, target: str = "dh", min_gain: float = 0.0) -> np.ndarray:
        """Per-voxel gain the planner and the reward use: the positive part of dH (a measurement
        that makes the model worse gains nothing), or the KL estimate; gains below ``min_gain``
        (the noise floor of near-certain background voxels) count as 0, which keeps the MILP small."""
        if target not in ("dh", "kl"):
            raise ValueError(f"victim.gain_target must be 'dh' or 'kl', got {target!r}")
        g = self.dh if target == "dh" else self.kl
        return np.where(g >= max(min_gain, 1e-12), g, 0.0)


def build_scene_map(
    seed: int,
    positions: int = 14,
    viewpoints: int = 13,
    span_deg: float = 180.0,
    max_step_deg: float = 30.0,
    voxel_m: float = 0.1,
    gain_mode: str = "ground_truth",
    models=None,
    noise_c: float = 0.2,
    layout: str = "maze",
) -> SceneMap:
    """Render the scene of ``seed`` along its path and build its :class:`SceneMap`.

    gain_mode 'models' uses ``models`` (envs.victim.segmentation.SegModels) on the rendered frames;
    'ground_truth' is the analytic stand-in (segmentation.ANALYTIC_P) from the true classes.
    """
    if gain_mode not in ("models", "ground_truth"):
        raise ValueError(f"victim.gain_mode must be 'models' or 'ground_truth', got {gain_mode!r}")
    if gain_mode == "models" and models is None:
        raise ValueError("gain_mode 'models' needs the segmentation models")
    scene = Scene(seed, positions, layout)
    rng = np.random.default_rng(seed + 17)
    grid = Grid.around_path(positions, voxel_m)
    vmap = VoxelMap(grid)
    try:
        for k in range(positions):
            frames = rgbd_frames(scene, k, RGBD_YAWS_DEG, rng, noise_c)
            labels = [scene.labels(f[2]).reshape(-1) for f in frames]
            if gain_mode == "models":
                pt, pp = models.predict(
                    np.stack([f[0] for f in frames]), np.stack([f[1] for f in frames]), np.stack([f[3] for f in frames])
                )
            for j, (_rgb, _depth, _seg, thermal, pts, valid) in enumerate(frames):
                if gain_mode == "models":
                    p_t, p_p = pt[j].reshape(-1), pp[j].reshape(-1)
                else:
                    p_t, p_p = ANALYTIC_P["theta"][labels[j]], ANALYTIC_P["psi"][labels[j]]
                vmap.add(pts, valid, k, thermal.reshape(-1), p_t, p_p, labels[j])
    finally:
        scene.close()
    occupied = vmap.occupied
    angles = viewpoint_angles(viewpoints, span_deg)
    vis_lists = thermal_visibility(grid, occupied, positions, angles)
    relevant = np.unique(np.concatenate([v for row in vis_lists for v in row] + [np.zeros(0, np.int64)]))
    col = {int(v): m for m, v in enumerate(relevant)}
    vis = np.zeros((positions, viewpoints, len(relevant)), bool)
    for k, row in enumerate(vis_lists):
        for i, v in enumerate(row):
            vis[k, i, [col[int(x)] for x in v]] = True
    all_idx = np.flatnonzero(occupied)
    cls = vmap.class_hits.argmax(axis=1)
    y_all = (cls[all_idx] == PERSON).astype(np.float64)
    pt_all, pp_all = vmap.mean(vmap.p_theta_sum)[all_idx], vmap.mean(vmap.p_psi_sum)[all_idx]
    pos_in_all = np.searchsorted(all_idx, relevant)
    y, pt, pp = y_all[pos_in_all], pt_all[pos_in_all], pp_all[pos_in_all]
    return SceneMap(
        seed=seed,
        K=positions,
        N=viewpoints,
        angles=angles,
        reach=reachable(angles, max_step_deg),
        dist=angular_distance(angles),
        vis=vis,
        y=y,
        p_theta=pt,
        p_psi=pp,
        dh=gain_dh(y, pt, pp),
        kl=gain_kl(pp, pt),
        first_seen=vmap.first_seen[relevant].astype(np.int64),
        all_y=y_all,
        all_p_theta=pt_all,
        all_p_psi=pp_all,
        relevant_in_all=pos_in_all,
    )


def scene_map_from_config(seed: int, vc, models=None) -> SceneMap:
    """build_scene_map with the settings of a VictimConfig (cfg.victim)."""
    return build_scene_map(
        seed,
        vc.positions,
        vc.viewpoints,
        vc.span_deg,
        vc.max_step_deg,
        vc.voxel_m,
        vc.gain_mode,
        models,
        layout=vc.layout,
    )
