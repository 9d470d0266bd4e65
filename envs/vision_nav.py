"""Vision-only navigation tasks (Choi, Lee and Won 2011): the camera image -> edge-distribution
features -> the neural environment recognizer -> a discrete state for tabular Q-learning.

- ``vision_line`` wraps :class:`lookout.envs.tasks.LineTrackingEnv`: the state is the recognizer's output
  (the angular velocity a teleoperator would command, in [-1, 1]) in ``vision.line_states``
  (7) equal bins; observation uint8 (1, 1, 1) = [state]; the 5 yaw-rate actions and the task's
  rewards (+1 / -10).
- ``vision_obstacle`` wraps :class:`lookout.envs.tasks.ObstacleAvoidanceEnv`: visual state = recognizer
  output in ``vision.visual_states`` (5) bins, velocity state = the current speed 0..1 m/s
  in 0.2 m/s steps (``vision.speed_states`` = 6); observation uint8 (2, 1, 1) =
  [visual, velocity]; the 9 actions and the task's reward.

The camera renders at ``vision.width`` x ``vision.height`` (80 x 40) and is resized to
40 x 30 by :mod:`lookout.envs.vision_features`. ``vision_obstacle`` looks through a wide-angle camera
(``vision.obstacle_fov_deg`` 90, pitched ``vision.obstacle_tilt_deg`` -30): the
recognizer sees one frame, so what it must react to has to be in that frame. Measured with the
visual teleoperator steering from the current frame only (20 unseen corridors): 0.15 of them
finished through the obstacle task's own 60-degree camera pitched -20, 0.80 at 90 / -30 and 1.00
at 120 / -30; with the 90-degree camera the recognizer explained 0.61 of the teleoperator's
command variance on held-out corridors (0.33 at 120 / -30), and the Q-table on its state did best
(``lookout eval vision-nav`` measures it). Its speed never drops below
``vision.obstacle_min_speed_mps`` (0.2 m/s): under the paper's reward a stopped robot pays
-0.5 a step and is truncated, not terminated, so with gamma 0.98 standing by a wall is worth
-25 and never risks the -100 of a collision, and tabular Q learned to stop (measured with
the 90-degree camera, recognizer state, 60000 steps: training success over the last third of the
episodes 0.08 with the floor at 0, 0.63 at 0.2 m/s). The recognizer (a 10-5 MLP, trained by
:mod:`lookout.experiments.recognizer_training`) is a numpy forward pass loaded from ``vision.recognizer``; it is
loaded at the first ``reset`` so ``env_spec`` needs no file.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from lookout.config import Config
from lookout.envs import vision_features as vf

BASE_TASK = {"vision_line": "line_tracking", "vision_obstacle": "obstacle_avoidance"}
SPEED_STEP_MPS = 0.2


# --- the recognizer (numpy forward pass) ---


@dataclasses.dataclass
class Recognizer:
    """MLP: selected candidate bins -> standardize -> tanh(10) -> tanh(5) -> tanh(1) in [-1, 1]."""

    subset: tuple[int, ...]  # 1-based candidate numbers (envs.vision_features)
    mean: np.ndarray  # (D,) input standardization
    std: np.ndarray  # (D,)
    weights: list[np.ndarray]  # W1 (D, 10), b1, W2 (10, 5), b2, W3 (5, 1), b3
    task: str = ""
    diff_threshold: float = vf.DIFF_THRESHOLD

    def __call__(self, cands: np.ndarray) -> np.ndarray:
        """(..., 10, 10) candidates -> (...) recognizer output in [-1, 1]."""
        h = (vf.select(cands, self.subset) - self.mean) / self.std
        w = self.weights
        for i in range(0, len(w), 2):
            h = np.tanh(h @ w[i] + w[i + 1])
        return h[..., 0]

    def from_image(self, rgb: np.ndarray) -> float:
        return float(self(vf.candidates(rgb, self.diff_threshold)))

    def save(self, path: str | Path, meta: dict[str, Any] | None = None) -> None:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays = {f"w{i}": w for i, w in enumerate(self.weights)}
        tmp = path.with_name(f".{path.name}.{os.getpid()}.npz")
        np.savez(
            tmp,
            subset=np.asarray(self.subset, np.int64),
            mean=self.mean,
            std=self.std,
            task=np.asarray(self.task),
            diff_threshold=np.asarray(self.diff_threshold),
            meta=np.asarray(json.dumps(meta or {})),
            **arrays,
        )
        os.replace(tmp, path)

    @staticmethod
    def load_meta(path: str | Path) -> dict[str, Any]:
        """The report saved with the recognizer (``save(meta=...)``)."""
        with np.load(path) as z:
            return json.loads(str(z["meta"]))

    @classmethod
    def load(cls, path: str | Path) -> Recognizer:
        with np.load(path) as z:
            n = len([k for k in z.files if k.startswith("w")])
            return cls(
                tuple(int(k) for k in z["subset"]),
                z["mean"].astype(np.float32),
                z["std"].astype(np.float32),
                [z[f"w{i}"].astype(np.float32) for i in range(n)],
                str(z["task"]),
                float(z["diff_threshold"]),
            )


def default_recognizer_path(task: str) -> str:
    return f"runs/vision_nav/recognizer_{task}.npz"


# --- discretization ---


def state_edges(n: int) -> np.ndarray:
    """The n - 1 inner boundaries of n equal bins over [-1, 1]."""
    return np.linspace(-1.0, 1.0, n + 1)[1:-1]


def discretize(y: np.ndarray | float, n: int) -> np.ndarray:
    """Recognizer output(s) in [-1, 1] -> bin index 0..n-1; a value on a boundary goes to the upper bin."""
    return np.searchsorted(state_edges(n), np.asarray(y, dtype=np.float64), side="right").astype(np.int64)


def speed_state(speed_mps: float, n: int) -> int:
    """Speed 0, 0.2, ..., 1.0 m/s -> 0..n-1 (nearest 0.2 m/s step, clipped)."""
    return int(np.clip(round(speed_mps / SPEED_STEP_MPS), 0, n - 1))


# --- the env ---


def make_base_env(vision_task: str, cfg: Config, **changes: Any):
    """The robot task under a vision task, with the vision camera (gray, ``vision.width`` x
    ``vision.height``; obstacles: the wide-angle camera and its pitch). ``changes`` are further
    ``section.field`` overrides (e.g. ``{"nav.layout": "eval"}``)."""
    import math

    from lookout.envs.tasks import LineTrackingEnv, ObstacleAvoidanceEnv

    if vision_task not in BASE_TASK:
        raise ValueError(f"vision task must be one of {sorted(BASE_TASK)}, got {vision_task!r}")
    obstacle = vision_task == "vision_obstacle"
    top = ObstacleAvoidanceEnv.speed_range_mps[1]
    v = cfg.vision
    if obstacle and not 0.0 <= v.obstacle_min_speed_mps <= top:
        raise ValueError(f"vision.obstacle_min_speed_mps must be in [0, {top}], got {v.obstacle_min_speed_mps}")
    base_cfg = cfg.replace(
        **{
            "env.width": v.width,
            "env.height": v.height,
            "nav.obs_channels": "gray",
            "env.fov_deg": v.obstacle_fov_deg if obstacle else cfg.env.fov_deg,
            **changes,
        }
    )
    env = (ObstacleAvoidanceEnv if obstacle else LineTrackingEnv)(base_cfg)
    if obstacle:
        env.camera_tilt_rad = math.radians(v.obstacle_tilt_deg)  # used from the next reset on
        lo, hi = env.speed_range_mps
        env.speed_range_mps = (max(lo, v.obstacle_min_speed_mps), hi)
    return env


class VisionNavEnv(gym.Wrapper):
    """A robot task whose observation is the discretized recognizer state, uint8 (C, 1, 1)."""

    def __init__(self, task: str, cfg: Config | None = None):
        cfg = cfg or Config()
        self.cfg = cfg
        self.vision_task = task
        base = make_base_env(task, cfg)
        super().__init__(base)
        v = cfg.vision
        if task == "vision_line":
            self.state_dims: tuple[int, ...] = (v.line_states,)
        else:
            self.state_dims = (v.visual_states, v.speed_states)
        if max(self.state_dims) > 256:
            raise ValueError(f"{task}: at most 256 states per channel (uint8), got {self.state_dims}")
        self.observation_space = gym.spaces.Box(0, 255, (len(self.state_dims), 1, 1), np.uint8)
        self.action_space = base.action_space
        self.recognizer_path = v.recognizer or default_recognizer_path(task)
        self.recognizer: Recognizer | None = None
        self.episode_log = v.episode_log
        self._steps, self._return, self._seed = 0, 0.0, None

    def _load(self) -> Recognizer:
        if self.recognizer is None:
            if not Path(self.recognizer_path).exists():
                raise FileNotFoundError(
                    f"{self.vision_task}: no recognizer at {self.recognizer_path}; train one with "
                    "`lookout eval vision-nav` (or set vision.recognizer)"
                )
            self.recognizer = Recognizer.load(self.recognizer_path)
        return self.recognizer

    def recognize(self) -> float:
        """The recognizer's output for the current camera image."""
        return self._load().from_image(self.env.unwrapped.frame.rgb)

    def state(self) -> tuple[np.ndarray, float]:
        y = self.recognize()
        s = [int(discretize(y, self.state_dims[0]))]
        if self.vision_task == "vision_obstacle":
            s.append(speed_state(self.env.unwrapped.speed, self.state_dims[1]))
        return np.asarray(s, np.uint8).reshape(-1, 1, 1), y

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        self._load()
        _, info = self.env.reset(seed=seed, options=options)
        self._steps, self._return, self._seed = 0, 0.0, self.env.unwrapped._seed
        obs, y = self.state()
        info = dict(info, recognizer=y, state=obs.reshape(-1).tolist())
        return obs, info

    def step(self, action: Any):
        _, reward, terminated, truncated, info = self.env.step(action)
        obs, y = self.state()
        self._steps += 1
        self._return += reward
        info = dict(info, recognizer=y, state=obs.reshape(-1).tolist())
        if (terminated or truncated) and self.episode_log:
            self.log_episode(info)
        return obs, reward, terminated, truncated, info

    def log_episode(self, info: dict[str, Any]) -> None:
        sim_s = self._steps * self.cfg.nav.control_period_s
        row = {
            "time": time.time(),
            "pid": os.getpid(),
            "task": self.vision_task,
            "seed": self._seed,
            "steps": self._steps,
            "sim_s": sim_s,
            "return": self._return,
            "reward_per_s": self._return / max(sim_s, 1e-9),
            "success": bool(info.get("success", False)),
        }
        with open(self.episode_log, "a") as f:  # one short O_APPEND write per line: safe across actors
            f.write(json.dumps(row) + "\n")
