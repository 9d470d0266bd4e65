"""``victim_search``: choose one thermal viewpoint at each of K path positions (gymnasium env).

State X at position k (the policy's observation), uint8 (C=6, R=horizon, N): row r is path
position k + r (zeros past the path's end), column i viewpoint i. Planes, each clipped to 0..255:

    0  gain feature over the voxels (k+r, i) sees that are mapped (first seen at <= k - victim.map_lag,
       planner.known_upto) and not yet
       thermally covered; ``victim.state_gain``: 'map' = the sum of their gain (dH, or KL with
       gain_target=kl) as the map holds it, the information greedy and optimal-incomplete plan on
       (the paper's synthetic setting); 'rgbd' = the sum of S_theta's binary entropy (RGB-D only,
       what a robot without labels has); 255 = ENT_SCALE nats
    1  RGB-D evidence: sum of S_theta's human probability over those voxels; 255 = P_SCALE
    2  mapped, uncovered voxels (k+r, i) sees; 255 = COUNT_SCALE voxels
    3  thermal coverage mask: fraction of the mapped voxels (k+r, i) sees that are covered; 255 = 1
    4  D: angular distance of viewpoint i from the current one; 255 = pi
    5  positions left (K - k) / K; 255 = 1 (constant plane)

Planes 0-2 are the RGB-D features x from which the gain sub-network g(x) predicts dH. The
feature sets of the paper's comparison (``victim.features``) zero planes: 'dH' keeps planes 0-3
of row 0 and plane 5; 'dH+D' adds plane 4; 'dH+D+dH_cog' keeps every row (the gain to come at
the next positions of the horizon: our reading of the paper's dH_cog).

Actions: N viewpoints; the head starts at the middle one (looking along the path). An action the motion constraint forbids (farther than max_step_deg from
the current viewpoint) is clamped to the nearest reachable viewpoint; ``info["viewpoint"]`` says
which one was taken. Reward = reward_scale * gain of the voxels it newly covers. The episode
terminates after position K - 1.

Guided Q (``victim.guide``): ``info["guide"]`` (N,) = q'(u') / q* at the current state, where
q'(u') = R(u') + best plan over the remaining horizon - 1 positions after u', q* = max_u' q'(u')
(the best horizon plan), 0 for unreachable u' and 1 for every reachable u' when nothing is left to
gain; ``info["expert_action"]`` = argmax q'. Both come from the privileged scene (planner.py).
With ``victim.guide_prob`` < 1 a step's info carries neither with that probability's complement
(the guided + trimmed comparison: those transitions get trimmed-Q TD targets).
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np

from lookout.envs.victim import planner as P
from lookout.envs.victim.gain import entropy

ENT_SCALE, P_SCALE, COUNT_SCALE = 30.0, 15.0, 120.0
NUM_PLANES = 6
EVAL_SEED0 = 20_000_000  # held-out evaluation scenes: EVAL_SEED0 + j (training seeds stay below)
FEATURE_SETS = ("dH", "dH+D", "dH+D+dH_cog")
_POOL: dict[tuple, object] = {}  # scene maps of the training pool, shared by the envs of a process


class VictimSearchEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, vc, models=None):
        if vc.features not in FEATURE_SETS:
            raise ValueError(f"victim.features must be one of {FEATURE_SETS}, got {vc.features!r}")
        if vc.state_gain not in ("map", "rgbd"):
            raise ValueError(f"victim.state_gain must be 'map' or 'rgbd', got {vc.state_gain!r}")
        if vc.map_lag not in (0, 1):
            raise ValueError(f"victim.map_lag must be 0 or 1, got {vc.map_lag!r}")
        if vc.solver not in ("auto", "milp", "enumerate"):
            raise ValueError(f"victim.solver must be auto, milp or enumerate, got {vc.solver!r}")
        self.vc = vc
        self.K, self.N, self.H = vc.positions, vc.viewpoints, vc.horizon
        self.observation_space = gym.spaces.Box(0, 255, (NUM_PLANES, self.H, self.N), np.uint8)
        self.action_space = gym.spaces.Discrete(self.N)
        self._models = models
        self._seed_rng = np.random.default_rng(0)
        self._guide_rng = np.random.default_rng(1)
        self.map = None
        self.start = self.N // 2  # the head starts looking along the path (angle 0 for 180 and 360 deg spans)

    # --- scenes ---
    def _scene(self, seed: int):
        from lookout.envs.victim.world import scene_map_from_config

        key = (
            seed,
            self.vc.positions,
            self.vc.viewpoints,
            self.vc.span_deg,
            self.vc.max_step_deg,
            self.vc.voxel_m,
            self.vc.gain_mode,
            self.vc.seg_model_path,
            self.vc.layout,
        )
        if key in _POOL:
            return _POOL[key]
        models = None
        if self.vc.gain_mode == "models":
            if self._models is None:
                from lookout.envs.victim.segmentation import load_or_train

                self._models = load_or_train(self.vc.seg_model_path, self.vc.layout)
            models = self._models
        m = scene_map_from_config(seed, self.vc, models)
        if self.vc.scene_pool > 0:
            _POOL[key] = m
        return m

    def load_map(self, scene_map) -> tuple[np.ndarray, dict]:
        """Start an episode on a prebuilt SceneMap (evaluation)."""
        self.map = scene_map
        self.gain = scene_map.gain(self.vc.gain_target, self.vc.min_gain)
        self.ent = entropy(scene_map.p_theta)
        self.k, self.prev = 0, self.start
        self.covered = np.zeros(scene_map.vis.shape[-1], bool)
        self.seq: list[int] = []
        self.total_gain = 0.0
        return self._obs(), self._info(at_reset=True)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._seed_rng = np.random.default_rng(seed)
            self._guide_rng = np.random.default_rng(seed + 1)
        if options and "scene_seed" in options:
            scene_seed = int(options["scene_seed"])
        elif self.vc.scene_pool > 0:  # a fixed pool of training scenes 0..scene_pool-1, each built once
            scene_seed = int(self._seed_rng.integers(0, self.vc.scene_pool))
        else:
            scene_seed = int(self._seed_rng.integers(0, EVAL_SEED0 // 2))
        return self.load_map(self._scene(scene_seed))

    # --- dynamics ---
    def clamp(self, action: int) -> int:
        """The action itself if the motion constraint allows it, else the nearest allowed viewpoint."""
        if self.prev is None or self.map.reach[self.prev, action]:
            return int(action)
        d = np.where(self.map.reach[self.prev], self.map.dist[action], np.inf)
        return int(np.argmin(d))

    def step(self, action: int):
        if self.map is None or self.k >= self.K:
            raise RuntimeError("step() on a finished or unstarted episode: call reset()")
        a = self.clamp(int(action))
        new = self.map.vis[self.k, a] & ~self.covered
        g = float(self.gain[new].sum())
        self.covered |= new
        self.total_gain += g
        self.seq.append(a)
        self.prev, self.k = a, self.k + 1
        terminated = self.k >= self.K
        info = self._info() if not terminated else {}
        info.update(viewpoint=a, gain=g)
        return self._obs(), self.vc.reward_scale * g, terminated, False, info

    # --- state and guide ---
    def _obs(self) -> np.ndarray:
        m, k = self.map, self.k
        rows = max(0, min(self.H, self.K - k))
        return state_planes(
            m.vis[k : k + rows],
            self.gain if self.vc.state_gain == "map" else self.ent,
            m.p_theta,
            m.first_seen <= P.known_upto(k, self.K, self.vc.map_lag),
            self.covered,
            m.dist[self.prev] if self.prev is not None else None,
            k,
            self.K,
            self.H,
            self.vc.features,
        )

    def cell_gains(self) -> np.ndarray:
        """(H, N) gain (nats / ENT_SCALE) of the mapped, uncovered voxels each (position k + r,
        viewpoint) sees: the supervised target of the gain sub-network g(x) (stage 1)."""
        m, k = self.map, self.k
        out = np.zeros((self.H, self.N))
        rows = max(0, min(self.H, self.K - k))
        if rows:
            unc = (m.first_seen <= P.known_upto(k, self.K, self.vc.map_lag)) & ~self.covered
            out[:rows] = m.vis[k : k + rows].astype(np.float64) @ (self.gain * unc) / ENT_SCALE
        return out

    def action_values(self) -> np.ndarray:
        """q'(u') for every action at the current state (-inf where unreachable)."""
        m, k = self.map, self.k
        H = min(self.H, self.K - k)
        n_seq = P.count_sequences(self.N, m.reach, self.prev, H)
        if self.vc.solver == "enumerate" or (self.vc.solver == "auto" and n_seq <= P.MAX_ENUMERATE):
            return P.plan_enumerate(m.vis, self.gain, self.covered, k, self.prev, m.reach, self.H)[2]
        q = np.full(self.N, -np.inf)
        for u in range(self.N):
            if self.prev is not None and not m.reach[self.prev, u]:
                continue
            new = m.vis[k, u] & ~self.covered
            rest, _ = (
                P.plan_milp(m.vis, self.gain, self.covered | new, k + 1, u, m.reach, self.H - 1) if H > 1 else (0.0, [])
            )
            q[u] = float(self.gain[new].sum()) + rest
        return q

    def _info(self, at_reset: bool = False) -> dict:
        if not self.vc.guide or self.k >= self.K:
            return {}
        # victim.guide_prob < 1: the planner skips some states (never the first: the actor sizes its
        # guide columns from the reset info); those transitions carry no target (has_guide false)
        if not at_reset and self.vc.guide_prob < 1.0 and self._guide_rng.random() >= self.vc.guide_prob:
            return {}
        q = self.action_values()
        ok = np.isfinite(q)
        q_star = float(q[ok].max())
        if q_star <= 1e-9:
            guide = ok.astype(np.float32)
        else:
            guide = np.clip(np.where(ok, q, 0.0) / q_star, 0.0, 1.0).astype(np.float32)
        return {"guide": guide, "expert_action": int(np.argmax(np.where(ok, q, -np.inf))), "q_star": q_star}


def state_planes(
    vis: np.ndarray,
    gain: np.ndarray,
    p_theta: np.ndarray,
    mapped: np.ndarray,
    covered: np.ndarray,
    dist_from_prev: np.ndarray | None,
    k: int,
    K: int,
    H: int,
    features: str,
) -> np.ndarray:
    """The uint8 state X (NUM_PLANES, H, N) of the module docstring from the voxels the rows ahead
    see: ``vis`` (rows, N, M) bool for path positions k..k+rows-1, per-voxel ``gain`` (plane 0's
    quantity), ``p_theta``, ``mapped`` and ``covered`` (M,) and the angular distance of every
    viewpoint from the current one. The env builds it from its scene map; the pilot on the robot
    (lookout.envs.victim.online) from the map it builds online: the same function."""
    rows, N = vis.shape[0], vis.shape[1]
    obs = np.zeros((NUM_PLANES, H, N), np.float64)
    unc = mapped & ~covered
    if rows:
        v = vis.astype(np.float64)  # (rows, N, M)
        obs[0, :rows] = v @ (gain * unc) / ENT_SCALE
        obs[1, :rows] = v @ (p_theta * unc) / P_SCALE
        obs[2, :rows] = v @ unc.astype(np.float64) / COUNT_SCALE
        seen = v @ mapped.astype(np.float64)
        obs[3, :rows] = np.where(seen > 0, (v @ (mapped & covered).astype(np.float64)) / np.maximum(seen, 1), 0)
    if dist_from_prev is not None:
        obs[4] = dist_from_prev[None, :] / math.pi  # the head starts at the middle viewpoint
    obs[5] = (K - k) / K
    if features in ("dH", "dH+D"):
        obs[:4, 1:] = 0.0
    if features == "dH":
        obs[4] = 0.0
    return np.clip(np.rint(obs * 255.0), 0, 255).astype(np.uint8)
