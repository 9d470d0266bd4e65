"""Observation, action and reward layouts of the robot tasks, declared once.

Actors, the learner and the pilot import this module (numpy only, no PyBullet): the env builds its
observations with :meth:`ObsLayout.build` from the camera images, and the pilot builds the same
observation from the ``robot/<id>/camera/*`` frames with the same call.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lookout.envs.thermal import to_uint8 as thermal_to_uint8

# --- observations ---

#: channel name -> number of uint8 planes it contributes
CHANNELS: dict[str, int] = {"gray": 1, "rgb": 3, "depth": 1, "thermal": 1}
DEPTH_MAX_M = 4.0  # depth channel: 0..DEPTH_MAX_M metres -> 0..255 (farther saturates)


def gray(rgb: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 -> (H, W) uint8 luma."""
    return (rgb[..., 0] * 0.299 + rgb[..., 1] * 0.587 + rgb[..., 2] * 0.114).astype(np.uint8)


@dataclass(frozen=True)
class ObsLayout:
    """What the learner sees: uint8 (C, H, W), the named channels stacked in order."""

    channels: tuple[str, ...]
    height: int
    width: int

    def __post_init__(self) -> None:
        bad = [c for c in self.channels if c not in CHANNELS]
        if bad or not self.channels:
            raise ValueError(f"observation channels {self.channels!r}: each must be one of {sorted(CHANNELS)}")

    @property
    def shape(self) -> tuple[int, int, int]:
        return (sum(CHANNELS[c] for c in self.channels), self.height, self.width)

    @property
    def needs_thermal(self) -> bool:
        return "thermal" in self.channels

    def build(
        self, rgb: np.ndarray, depth_m: np.ndarray | None = None, thermal_c: np.ndarray | None = None
    ) -> np.ndarray:
        """Camera images -> observation. rgb (H, W, 3) uint8; depth (H, W[, 1]) metres; thermal (H, W[, 1]) C."""
        planes: list[np.ndarray] = []
        for c in self.channels:
            if c == "gray":
                planes.append(gray(rgb)[None])
            elif c == "rgb":
                planes.append(np.moveaxis(rgb, -1, 0))
            elif c == "depth":
                if depth_m is None:
                    raise ValueError("observation needs a depth image")
                d = np.asarray(depth_m).reshape(self.height, self.width)
                planes.append(np.clip(d * (255.0 / DEPTH_MAX_M), 0, 255).astype(np.uint8)[None])
            else:
                if thermal_c is None:
                    raise ValueError("observation needs a thermal image")
                planes.append(thermal_to_uint8(np.asarray(thermal_c).reshape(self.height, self.width))[None])
        obs = np.ascontiguousarray(np.concatenate(planes, axis=0), dtype=np.uint8)
        if obs.shape != self.shape:
            raise ValueError(f"observation shape {obs.shape} != layout {self.shape}")
        return obs


def parse_channels(text: str, default: tuple[str, ...]) -> tuple[str, ...]:
    """``"gray,depth"`` -> ("gray", "depth"); empty -> the task's default."""
    names = tuple(c.strip() for c in text.split(",") if c.strip())
    return names or default


# --- actions ---

#: line tracking: fixed forward speed, 5 yaw rates (deg/s, positive = left), as in Choi, Lee and Won (2011)
LINE_SPEED_MPS = 0.3
LINE_ACTIONS_DEG_S: tuple[float, ...] = (-15.0, -7.5, 0.0, 7.5, 15.0)

#: obstacle avoidance: yaw rate (deg/s) x speed change (m/s); index = 3 * turn + speed
OBSTACLE_TURNS_DEG_S: tuple[float, ...] = (-20.0, 0.0, 20.0)
OBSTACLE_SPEED_CHANGES_MPS: tuple[float, ...] = (-0.2, 0.0, 0.2)
OBSTACLE_ACTIONS: tuple[tuple[float, float], ...] = tuple(
    (t, dv) for t in OBSTACLE_TURNS_DEG_S for dv in OBSTACLE_SPEED_CHANGES_MPS
)
OBSTACLE_SPEED_RANGE_MPS = (0.0, 1.0)
OBSTACLE_START_SPEED_MPS = 0.4


def check_action(action: object, n: int, task: str) -> int:
    """A discrete action as an int in [0, n), or a ValueError saying what is wrong with it."""
    a = np.asarray(action)
    if a.shape not in ((), (1,)):
        raise ValueError(f"{task}: action must be one integer in [0, {n}), got an array of shape {a.shape}")
    if a.dtype.kind == "f" and not np.isfinite(a).all():
        raise ValueError(f"{task}: action is not finite ({action!r}); expected an integer in [0, {n})")
    if a.dtype.kind not in "iu":
        raise ValueError(f"{task}: action must be an integer in [0, {n}), got {action!r} of dtype {a.dtype}")
    i = int(a.reshape(()))
    if not 0 <= i < n:
        raise ValueError(f"{task}: action {i} is out of range [0, {n})")
    return i


# --- rewards ---


@dataclass(frozen=True)
class RewardArea:
    """A rectangle of the image as fractions of its size: rows [top, bottom), columns [left, right)."""

    top: float
    bottom: float
    left: float
    right: float

    def slices(self, height: int, width: int) -> tuple[slice, slice]:
        return (
            slice(int(math.floor(self.top * height)), int(math.ceil(self.bottom * height))),
            slice(int(math.floor(self.left * width)), int(math.ceil(self.right * width))),
        )


EDGE_THRESHOLD = 40  # gray-level step between neighbours that counts as an edge pixel


def edge_pixels(g: np.ndarray, threshold: int = EDGE_THRESHOLD) -> np.ndarray:
    """Boolean (H, W) edge map of a uint8 gray image: horizontal or vertical steps above ``threshold``."""
    gi = g.astype(np.int16)
    e = np.zeros(g.shape, dtype=bool)
    e[:, :-1] |= np.abs(np.diff(gi, axis=1)) > threshold
    e[:-1, :] |= np.abs(np.diff(gi, axis=0)) > threshold
    return e


LINE_REWARD_AREA = RewardArea(top=0.25, bottom=1.0, left=0.25, right=0.75)
LINE_MIN_EDGE_PIXELS = 2  # at least this many edge pixels in the area = the line is in it
LINE_REWARD_STAY = 1.0  # line in the reward area for this and the previous period
LINE_REWARD_LEAVE = -10.0  # line left the reward area this period
LINE_END_MARGIN_M = 0.5  # the episode succeeds this far before the end of the line

OBSTACLE_REWARD_AREA = RewardArea(top=0.4, bottom=1.0, left=0.2, right=0.8)
OBSTACLE_SPEED_REF_MPS = 0.5  # r = (N_{t-1} - N_t) + (v_t - 0.5) - 0.02 |w_t|  (w in deg/s)
OBSTACLE_TURN_COST = 0.02
# added on the step that collides (the paper's r has no terminal term). It must make a crash
# worse than any full corridor: over train seeds 0-7 the corridor planner's (all successful) runs
# return -51 before the penalty term, driving straight into the first box -99 and a random policy
# -107 with it; a smaller penalty (-50) lets the straight crash (-49) pay as well as the planner.
OBSTACLE_COLLISION_PENALTY = -100.0
OBSTACLE_END_MARGIN_M = 0.3
