"""The navigation tasks of Choi, Lee and Won (2011) on the simulated robot, as gymnasium envs.

- :class:`LineTrackingEnv` ("line_tracking"): follow a dark line on a light floor with the camera
  pitched down 45 degrees; fixed 0.3 m/s forward, 5 yaw-rate actions in [-15, +15] deg/s.
- :class:`ObstacleAvoidanceEnv` ("obstacle_avoidance"): drive down a corridor with dark wall-floor
  borders past box obstacles; 9 actions = yaw rate {-20, 0, +20} deg/s x speed change
  {-0.2, 0, +0.2} m/s.

Both step the robot for ``control_period_s`` (0.5 s) per action, observe a uint8 (C, H, W) image
(layout in :mod:`lookout.envs.spaces`), and compute rewards from edge pixels inside a reward area of the
gray image, as the paper does. ``reset(seed=s)`` rebuilds the world from scratch, so a seed always
gives the same episode.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np

from lookout.config import Config
from lookout.envs import spaces as S
from lookout.envs.layouts import CorridorLayout, LineLayout, corridor_layout, line_layout
from lookout.envs.robot import CameraSpec, Frame, RobotSim


class NavEnv(gym.Env):
    """Shared machinery: the robot sim, the seed, the observation and the step clock."""

    metadata = {"render_modes": ["rgb_array"]}
    task: str = "nav"
    default_channels: tuple[str, ...] = ("gray",)
    default_episode_steps: int = 100
    camera_tilt_rad: float = 0.0
    num_actions: int = 1

    def __init__(self, cfg: Config | None = None):
        cfg = cfg or Config()
        self.cfg, self.nav, self.rc = cfg.env, cfg.nav, cfg.robot  # camera and physics, the task's own, the robot
        e, nav = cfg.env, cfg.nav
        if nav.layout not in ("train", "eval"):
            raise ValueError(f"nav.layout must be 'train' or 'eval', got {nav.layout!r}")
        self.layout_kind = nav.layout
        self.obs_layout = S.ObsLayout(S.parse_channels(nav.obs_channels, self.default_channels), e.height, e.width)
        self.observation_space = gym.spaces.Box(0, 255, self.obs_layout.shape, np.uint8)
        self.action_space = gym.spaces.Discrete(self.num_actions)
        self.max_steps = e.episode_steps or self.default_episode_steps
        self.period = nav.control_period_s
        self.sim = RobotSim(
            self.rc,
            CameraSpec(e.width, e.height, e.fov_deg),
            CameraSpec(e.width, e.height, e.thermal_fov_deg),
            physics_hz=e.physics_hz,
        )
        self._rng = np.random.default_rng()
        self._seed = 0
        self.t = 0
        self.frame: Frame | None = None
        self.thermal_c: np.ndarray | None = None

    # --- to be filled by a task ---
    def _build(self, seed: int) -> None:
        raise NotImplementedError

    def _apply(self, action: int) -> None:
        raise NotImplementedError

    def _score(self, first: bool = False) -> tuple[float, bool, dict[str, Any]]:
        """(reward, terminated, info) of the current frame; ``first`` at reset (no reward)."""
        raise NotImplementedError

    # --- gymnasium API ---
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._rng = np.random.default_rng([int(seed), 7])  # sensor noise
            self._seed = int(seed)
        else:
            self._seed = int(self._rng.integers(1 << 31))
        self.t = 0
        self._build(self._seed)
        self._observe()
        _, _, info = self._score(first=True)
        return self._obs(), info

    def step(self, action: Any):
        a = S.check_action(action, self.num_actions, self.task)
        if self.frame is None:
            raise RuntimeError(f"{self.task}: call reset() before step()")
        self._apply(a)
        self.sim.step(self.period)
        self._observe()
        reward, terminated, info = self._score()
        self.t += 1
        truncated = (not terminated) and self.t >= self.max_steps
        return self._obs(), float(reward), bool(terminated), bool(truncated), info

    def render(self) -> np.ndarray:
        """The last RGB camera image, (H, W, 3) uint8."""
        assert self.frame is not None, "call reset() first"
        return self.frame.rgb

    def close(self) -> None:
        self.sim.close()

    # --- helpers ---
    def _observe(self) -> None:
        self.frame = self.sim.render()
        if self.obs_layout.needs_thermal:
            self.thermal_c, _ = self.sim.render_thermal(self._rng, self.cfg.thermal_noise_c)

    def _obs(self) -> np.ndarray:
        assert self.frame is not None
        return self.obs_layout.build(self.frame.rgb, self.frame.depth, self.thermal_c)

    def _edges(self, area: S.RewardArea) -> tuple[np.ndarray, int]:
        """(edge map of the whole gray image, edge pixels inside ``area``)."""
        assert self.frame is not None
        e = S.edge_pixels(S.gray(self.frame.rgb))
        rows, cols = area.slices(*e.shape)
        return e, int(e[rows, cols].sum())


class LineTrackingEnv(NavEnv):
    """Follow the line. Reward +1 while the line stays in the reward area for two consecutive
    periods, -10 on the period it leaves it. Terminates at the end of the line (success) or when
    no edge is left in the image (line lost); truncates after ``max_steps``."""

    task = "line_tracking"
    default_channels = ("gray",)
    default_episode_steps = 120
    camera_tilt_rad = math.radians(-45.0)
    num_actions = len(S.LINE_ACTIONS_DEG_S)

    def _build(self, seed: int) -> None:
        self.line: LineLayout = line_layout(seed, self.layout_kind)
        self.sim.reset(self.line.start_pose, pan=0.0, tilt=self.camera_tilt_rad)
        self.bodies = self.line.spawn(self.sim)
        self.line_body = self.bodies["line"]
        self.in_area = False

    def _apply(self, action: int) -> None:
        self.sim.command_drive(S.LINE_SPEED_MPS, math.radians(S.LINE_ACTIONS_DEG_S[action]))

    def line_mask(self) -> np.ndarray:
        """Ground truth: (H, W) bool, the camera pixels that see the line (for the scripted expert)."""
        assert self.frame is not None
        return self.frame.seg == self.line_body

    def _score(self, first: bool = False) -> tuple[float, bool, dict[str, Any]]:
        edges, n = self._edges(S.LINE_REWARD_AREA)
        was_in, self.in_area = self.in_area, n >= S.LINE_MIN_EDGE_PIXELS
        x, y, _ = self.sim.pose()
        s, dist = self.line.project(x, y)
        success = s >= self.line.length_m - S.LINE_END_MARGIN_M
        lost = (not success) and int(edges.sum()) < S.LINE_MIN_EDGE_PIXELS
        reward = 0.0
        if not first:
            if was_in and self.in_area:
                reward = S.LINE_REWARD_STAY
            elif was_in and not self.in_area:
                reward = S.LINE_REWARD_LEAVE
        info = {
            "progress": s / self.line.length_m,
            "success": bool(success),
            "lost": bool(lost),
            "edge_pixels": n,
            "distance_m": dist,
        }
        return reward, bool(success or lost) and not first, info


class ObstacleAvoidanceEnv(NavEnv):
    """Drive down the corridor. r = (N_{t-1} - N_t) + (v_t - 0.5) - 0.02 |w_t| with N the edge pixels
    in the reward area per image column, v (m/s) and w (deg/s); -100 more on a collision
    (envs.spaces.OBSTACLE_COLLISION_PENALTY, which says why).
    Terminates at the corridor's end (success) or on a collision."""

    task = "obstacle_avoidance"
    default_channels = ("gray", "depth")
    default_episode_steps = 200
    camera_tilt_rad = math.radians(-20.0)
    num_actions = len(S.OBSTACLE_ACTIONS)
    speed_range_mps: tuple[float, float] = S.OBSTACLE_SPEED_RANGE_MPS  # vision_obstacle raises the floor

    def _build(self, seed: int) -> None:
        self.corridor: CorridorLayout = corridor_layout(seed, self.layout_kind, self.nav.corridor_min_corner_deg)
        self.sim.reset(self.corridor.start_pose, pan=0.0, tilt=self.camera_tilt_rad)
        self.bodies = self.corridor.spawn(self.sim)
        b = self.bodies
        self.solid = set(b["walls"]) | set(b["obstacles"]) | {b["person"], b["decoy"]}  # type: ignore[arg-type]
        self.speed = S.OBSTACLE_START_SPEED_MPS
        self.turn_deg_s = 0.0
        self.n_prev = 0.0

    def _apply(self, action: int) -> None:
        turn, dv = S.OBSTACLE_ACTIONS[action]
        lo, hi = self.speed_range_mps
        self.speed = min(max(self.speed + dv, lo), hi)
        self.turn_deg_s = turn
        self.sim.command_drive(self.speed, math.radians(turn))

    def _score(self, first: bool = False) -> tuple[float, bool, dict[str, Any]]:
        _, n_pix = self._edges(S.OBSTACLE_REWARD_AREA)
        cols = S.OBSTACLE_REWARD_AREA.slices(self.cfg.height, self.cfg.width)[1]
        n = n_pix / max(1, cols.stop - cols.start)
        x, y, _ = self.sim.pose()
        s, _ = self.corridor.project(x, y)
        success = s >= self.corridor.length_m - S.OBSTACLE_END_MARGIN_M
        collision = self.sim.contacts(self.solid)
        reward = 0.0
        if not first:
            reward = (
                (self.n_prev - n)
                + (self.speed - S.OBSTACLE_SPEED_REF_MPS)
                - S.OBSTACLE_TURN_COST * abs(self.turn_deg_s)
            )
            if collision:
                reward += S.OBSTACLE_COLLISION_PENALTY
        self.n_prev = n
        info = {
            "progress": s / self.corridor.length_m,
            "success": bool(success),
            "collision": bool(collision),
            "edge_pixels": n_pix,
            "speed": self.speed,
        }
        return float(reward), bool(success or collision) and not first, info
