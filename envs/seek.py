"""Seek: pan a camera until a red target is centred. A small PyBullet task for the training spine.

A camera on a pan axis stands at the origin of a PyBullet scene (ground plane, a red target
sphere and coloured decoy boxes at random bearings). Each step the camera pans left, stays or
pans right by ``pan_step_deg``; the observation is the RGB image rendered by TinyRenderer
(uint8, channels first). Reward is 1 for every step the target's bearing is within
``centre_tol_deg`` of the optical axis, else 0. Episodes are truncated after ``episode_steps``.
The target may start behind the camera, so a good policy searches, then centres and holds.

With ``last_action`` (the default) a fourth channel holds the pan unit's last command (0 left,
127 stay, 255 right), as a real pan unit reports its motion. Without it every out-of-view image
looks alike, so a memoryless policy cannot keep a search direction: trained greedy policies
reversed between two views for the rest of the episode in 9 of 30 held-out episodes
(``lookout eval seek-episodes``, docs/learning-speed.md).
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
import pybullet as p
import pybullet_data

ACTIONS = ("pan_left", "stay", "pan_right")


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class SeekEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"]}

    def __init__(
        self,
        width: int = 48,
        height: int = 24,
        fov_deg: float = 60.0,
        episode_steps: int = 24,
        pan_step_deg: float = 15.0,
        distractors: int = 2,
        centre_tol_deg: float = 10.0,
        last_action: bool = True,
    ):
        self.width, self.height, self.fov_deg = width, height, fov_deg
        self.episode_steps = episode_steps
        self.pan_step = math.radians(pan_step_deg)
        self.centre_tol = math.radians(centre_tol_deg)
        self.n_distractors = distractors
        self.last_action = last_action
        self._last = 1  # stay
        self.observation_space = gym.spaces.Box(0, 255, (4 if last_action else 3, height, width), np.uint8)
        self.action_space = gym.spaces.Discrete(len(ACTIONS))
        self._client = p.connect(p.DIRECT)
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=self._client)
        p.loadURDF("plane.urdf", physicsClientId=self._client)
        self._proj = p.computeProjectionMatrixFOV(
            fov=fov_deg * height / width, aspect=width / height, nearVal=0.05, farVal=20.0
        )
        self._bodies: list[int] = []
        self._rng = np.random.default_rng()
        self.pan = 0.0
        self.target_bearing = 0.0
        self.t = 0

    # --- scene ---
    def _body(self, shape: int, size: Any, rgba: tuple, bearing: float, dist: float, z: float) -> int:
        c = self._client
        if shape == p.GEOM_SPHERE:
            vis = p.createVisualShape(shape, radius=size, rgbaColor=rgba, physicsClientId=c)
        else:
            vis = p.createVisualShape(shape, halfExtents=size, rgbaColor=rgba, physicsClientId=c)
        pos = (dist * math.cos(bearing), dist * math.sin(bearing), z)
        return p.createMultiBody(0, -1, vis, basePosition=pos, physicsClientId=c)

    def _build(self) -> None:
        for b in self._bodies:
            p.removeBody(b, physicsClientId=self._client)
        rng = self._rng
        self.target_bearing = float(rng.uniform(-math.pi, math.pi))
        self._bodies = [
            self._body(p.GEOM_SPHERE, 0.25, (0.9, 0.1, 0.1, 1), self.target_bearing, float(rng.uniform(2.0, 3.0)), 0.35)
        ]
        colours = [(0.1, 0.2, 0.9, 1), (0.1, 0.8, 0.2, 1), (0.9, 0.8, 0.1, 1)]
        for i in range(self.n_distractors):
            while True:  # decoys keep clear of the target's bearing
                b = float(rng.uniform(-math.pi, math.pi))
                if abs(_wrap(b - self.target_bearing)) > math.radians(40):
                    break
            self._bodies.append(
                self._body(
                    p.GEOM_BOX,
                    (0.2, 0.2, float(rng.uniform(0.2, 0.5))),
                    colours[i % len(colours)],
                    b,
                    float(rng.uniform(1.5, 3.5)),
                    0.3,
                )
            )

    def render(self) -> np.ndarray:
        """The observation: the camera image (3, H, W) uint8, and the last-command channel when on."""
        img = self._camera()
        if not self.last_action:
            return img
        motion = np.full((1, self.height, self.width), self._last * 127 + (self._last == 2), np.uint8)
        return np.concatenate([img, motion])

    def _camera(self) -> np.ndarray:
        eye = (0.0, 0.0, 0.4)
        look = (math.cos(self.pan), math.sin(self.pan), 0.4)
        view = p.computeViewMatrix(eye, look, (0, 0, 1))
        _, _, rgba, _, _ = p.getCameraImage(
            self.width,
            self.height,
            view,
            self._proj,
            renderer=p.ER_TINY_RENDERER,
            shadow=0,
            physicsClientId=self._client,
        )
        img = np.asarray(rgba, dtype=np.uint8).reshape(self.height, self.width, 4)[:, :, :3]
        return np.ascontiguousarray(img.transpose(2, 0, 1))

    # --- gymnasium API ---
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._build()
        self.pan = float(self._rng.uniform(-math.pi, math.pi))
        self.t = 0
        self._last = 1
        return self.render(), {"bearing_error": self.bearing_error()}

    def bearing_error(self) -> float:
        return _wrap(self.target_bearing - self.pan)

    def step(self, action):
        a = np.asarray(action)
        if a.shape not in ((), (1,)) or not np.issubdtype(a.dtype, np.integer):
            raise ValueError(f"seek action must be one integer in [0, {len(ACTIONS)}), got {action!r}")
        a = int(a.reshape(()))
        if not 0 <= a < len(ACTIONS):
            raise ValueError(f"seek action must be in [0, {len(ACTIONS)}), got {a}")
        self.pan = _wrap(self.pan + (1 - a) * self.pan_step)
        self._last = a
        self.t += 1
        reward = 1.0 if abs(self.bearing_error()) < self.centre_tol else 0.0
        truncated = self.t >= self.episode_steps
        return self.render(), reward, False, truncated, {"bearing_error": self.bearing_error()}

    def expert_action(self) -> int:
        """Privileged scripted policy: turn toward the target (uses the true bearing)."""
        e = self.bearing_error()
        if abs(e) < self.centre_tol:
            return 1
        return 0 if e > 0 else 2

    def close(self) -> None:
        if self._client is not None and p.isConnected(self._client):
            p.disconnect(self._client)
        self._client = None
