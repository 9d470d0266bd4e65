"""Scripted experts. Line tracking: steer from the line's position in the ground-truth mask.

It reads the segmentation (privileged sim state), not the image, and picks the discrete yaw-rate
action closest to a proportional law on where the line crosses a near row band and a far one.
It proves the task is solvable and is the "teleoperation" data source for vision features.

Obstacle avoidance: :class:`CorridorExpert`, a privileged planner on the layout and the true pose
(pure pursuit of the centreline, shifted into the gap beside the next obstacle). It shows the
corridors are passable with the 9 discrete actions. :class:`VisualTeleop`: a teleoperator that
steers by the camera frame only (free floor and depth of what it sees; by default no memory of
earlier frames), the obstacle-avoidance teleoperation data source of the vision pipeline.
"""

from __future__ import annotations

import numpy as np

from lookout.envs import spaces as S


def line_offsets(mask: np.ndarray) -> tuple[float | None, float | None]:
    """Normalized column (-1 = left edge, +1 = right edge) of the line in the near (bottom) and far
    (top) halves of the image; None where the line is not seen."""
    h, w = mask.shape
    centre = (w - 1) / 2

    def band(rows: np.ndarray) -> float | None:
        cols = np.nonzero(rows)[1]
        return None if cols.size == 0 else float((cols.mean() - centre) / (w / 2))

    return band(mask[h // 2 :]), band(mask[: h // 2])


def steer(mask: np.ndarray, last_turn: float = 0.0, k_near: float = 10.0, k_far: float = 20.0) -> int:
    """Action index of :data:`lookout.envs.spaces.LINE_ACTIONS_DEG_S` for a ground-truth line mask (H, W)."""
    near, far = line_offsets(mask)
    if near is None and far is None:
        want = last_turn  # keep turning the way we were: the line left on that side
    else:
        near = far if near is None else near
        far = near if far is None else far
        # line to the right (positive offset) -> turn right (negative yaw rate)
        want = -(k_near * near + k_far * far)  # deg/s; the far band anticipates curves
    rates = np.asarray(S.LINE_ACTIONS_DEG_S)
    return int(np.argmin(np.abs(rates - want)))


class LineExpert:
    """Stateful wrapper: ``act(env)`` for a :class:`lookout.envs.tasks.LineTrackingEnv` (or a wrapper of one)."""

    def __init__(self) -> None:
        self.last_turn = 0.0

    def act(self, env) -> int:
        base = env.unwrapped
        a = steer(base.line_mask(), self.last_turn)
        self.last_turn = S.LINE_ACTIONS_DEG_S[a]
        return a


def run_episode(env, seed: int, expert=None) -> tuple[bool, float, int]:
    """Drive one episode with ``expert`` (default the line expert): (reached the end, return, steps)."""
    expert = expert if expert is not None else LineExpert()
    env.reset(seed=seed)
    ret, steps = 0.0, 0
    while True:
        _, r, term, trunc, info = env.step(expert.act(env))
        ret += r
        steps += 1
        if term or trunc:
            return bool(info["success"]), ret, steps


# --- obstacle avoidance: a privileged planner on the layout (proves the corridors are passable) ---


def _wrap(a: float) -> float:
    return (a + np.pi) % (2 * np.pi) - np.pi


def corridor_action(env, turn: int, want_v: float) -> int:
    """The obstacle-avoidance action index (3 * turn + speed change) for a turn (0 right, 1 none,
    2 left) and a wanted speed: the speed change (-0.2, 0, +0.2 m/s) that moves towards it."""
    dv = env.unwrapped.speed - want_v
    speed = 0 if dv > 0.1 + 1e-6 else (2 if dv < -0.1 - 1e-6 else 1)
    return 3 * turn + speed


class CorridorExpert:
    """Pure pursuit of a point ahead on the corridor's centreline, shifted to the free side of the
    next obstacle; picks the nearest of the 9 discrete actions. Uses the layout and the true pose."""

    lookahead_m = 0.8
    cruise_mps = 0.4
    slow_mps = 0.2  # near an obstacle (within 1.8 m) or off heading by more than slow_err_rad
    slow_err_rad = 0.2
    stop_err_rad = 0.5  # off heading by more than this: stop and turn on the spot (right-angle corners)

    def aim(self, env) -> tuple[float, float]:
        """(heading error to the pursuit point in rad, + = left; distance to the next obstacle)."""
        base = env.unwrapped
        lay, (x, y, yaw) = base.corridor, base.sim.pose()
        s, _ = lay.project(x, y)

        def point(at: float) -> tuple[np.ndarray, np.ndarray]:
            i = min(int(np.searchsorted(lay.arclen, at)), len(lay.centre) - 2)
            t = lay.centre[i + 1] - lay.centre[i]
            t = t / (np.linalg.norm(t) + 1e-9)
            return lay.centre[i], np.array([-t[1], t[0]])

        c, n = point(s + self.lookahead_m)
        shift, nearest = 0.0, np.inf
        half = lay.width_m / 2
        for ox, oy, hx, hy, _ in lay.obstacles:
            so, _ = lay.project(ox, oy)
            if -0.4 < so - s < 1.8 and so - s < nearest:
                nearest = so - s
                co, no = point(so)
                lateral = float(no @ (np.array([ox, oy]) - co))
                side = -1.0 if lateral > 0 else 1.0  # the wide side
                # aim at the middle of the gap between the obstacle and the wall
                shift = (lateral + side * float(np.hypot(hx, hy)) + side * half) / 2
        target = c + n * shift
        return _wrap(float(np.arctan2(target[1] - y, target[0] - x)) - yaw), nearest

    def act(self, env) -> int:
        err, nearest = self.aim(env)
        turn = 2 if err > 0.08 else (0 if err < -0.08 else 1)
        # speeds are multiples of 0.2 m/s (start 0.4, steps of 0.2): stop, slow or cruise
        want_v = (
            0.0
            if abs(err) > self.stop_err_rad
            else self.slow_mps
            if abs(err) > self.slow_err_rad or nearest < 1.8
            else self.cruise_mps
        )
        return corridor_action(env, turn, want_v)


def run_corridor_episode(env, seed: int) -> tuple[bool, float, int]:
    """Drive one obstacle-avoidance episode with :class:`CorridorExpert`: (reached the end, return, steps)."""
    return run_episode(env, seed, CorridorExpert())


# --- obstacle avoidance: a teleoperator that steers by what the camera shows ---


class VisualTeleop:
    """A scripted teleoperator that watches the camera, not the map (Choi, Lee and Won's
    teleoperator steered from the camera image; :class:`CorridorExpert` steers by the privileged
    layout, whose turns are often not visible in the image, so a recognizer cannot learn them).

    Every call it reads the camera frame's floor pixels (the segmentation's floor body; the robot's
    own body, seen by a camera pitched far down, counts as floor) and depth: in each image column,
    the lowest pixel that is not floor is where an obstacle or wall meets the floor, back-projected
    with the depth into the robot's frame. It can remember those floor-contact points for
    ``memory_s`` (carried along with the pose, as a person remembers an obstacle that just left the
    view; default 0: it steers by the current frame only, so its command is a function of the image
    the recognizer sees; measured on 20 unseen corridors: 0.85 with 5 s of memory behind the
    obstacle task's 60-degree camera, 0.15 without, 0.80 without behind the vision task's
    90-degree camera pitched -30), then scores headings -90..90 degrees by the free distance of a
    ``clearance_m`` half-wide lane (capped at ``free_cap_m`` inside the camera's field of view and
    ``unseen_cap_m`` outside it) and steers towards the best, the one nearest straight ahead on
    ties. When nothing in view is free beyond ``dead_end_m`` (a wall ahead: a corner), it stops and
    turns on the spot towards the freer side until straight ahead is clear, keeping that side
    (where the env has a speed floor, as ``vision_obstacle`` does, it turns at that speed).

    :meth:`command` gives the continuous command in [-1, 1] (+ = left; heading / 30 degrees, or
    +-1 while turning on the spot) and whether it is turning on the spot; :meth:`act` the nearest
    of the 9 discrete actions (0.4 m/s cruising, 0.2 near obstacles or in a sharp turn, 0 on the
    spot).
    """

    clearance_m = 0.4
    free_cap_m = 3.0
    unseen_cap_m = 1.2
    dead_end_m = 0.9
    scale_rad = float(np.radians(30.0))
    turn_threshold = 0.15
    headings = np.radians(np.arange(-90.0, 91.0, 2.0))

    def __init__(self, memory_s: float = 0.0) -> None:
        self.memory_s = float(memory_s)
        self.memory: list[tuple[float, np.ndarray]] = []
        self.spin = 0
        self._key: tuple | None = None
        self._last: tuple[float, np.ndarray, bool] = (0.0, np.zeros(0), False)

    @staticmethod
    def floor_contacts(env) -> np.ndarray:
        """(N, 2) robot-frame (forward, left) metres where non-floor meets the floor, one per column."""
        base = env.unwrapped
        f = base.frame
        h, w = f.seg.shape
        tilt = -base.camera_tilt_rad
        th = np.tan(np.radians(base.cfg.fov_deg) / 2)
        tv = th * h / w
        ground = (f.seg == base.sim.floor) | (f.seg == base.sim.robot)
        low = np.where(~ground, np.arange(h)[:, None], -1).max(axis=0)
        cols = np.nonzero(low >= 0)[0]
        r = low[cols]
        d = f.depth[r, cols].astype(np.float64)
        xi = (cols + 0.5 - w / 2) / (w / 2) * th
        yi = (h / 2 - r - 0.5) / (h / 2) * tv
        return np.stack([d * (np.cos(tilt) + yi * np.sin(tilt)), -d * xi], axis=1)

    def command(self, env) -> tuple[float, np.ndarray, bool]:
        """(command in [-1, 1], free distance per heading, turning on the spot)."""
        base = env.unwrapped
        x, y, yaw = base.sim.pose()
        t = base.sim.time_s
        key = (id(base), t)
        if key == self._key:  # act() after command() on the same frame
            return self._last
        c0, s0 = np.cos(yaw), np.sin(yaw)
        p = self.floor_contacts(env)
        world = np.stack([x + p[:, 0] * c0 - p[:, 1] * s0, y + p[:, 0] * s0 + p[:, 1] * c0], axis=1)
        self.memory = [(tt, q) for tt, q in self.memory if t - tt <= self.memory_s] + [(t, world)]
        rel = np.concatenate([q for _, q in self.memory]) - np.array([x, y])
        X, Y = rel[:, 0] * c0 + rel[:, 1] * s0, -rel[:, 0] * s0 + rel[:, 1] * c0
        c, s = np.cos(self.headings)[:, None], np.sin(self.headings)[:, None]
        fwd, lat = X * c + Y * s, -X * s + Y * c
        hit = (fwd > -0.1) & (np.abs(lat) < self.clearance_m)
        free = np.where(hit, np.maximum(fwd, 0.0), np.inf).min(axis=1, initial=np.inf)
        in_view = np.abs(self.headings) <= np.radians(base.cfg.fov_deg) / 2 + 1e-9
        free = np.minimum(free, np.where(in_view, self.free_cap_m, self.unseen_cap_m))
        ahead = free[len(free) // 2]
        if self.spin == 0 and free[in_view].max() < self.dead_end_m:
            self.spin = 1 if free[self.headings > 0].mean() >= free[self.headings < 0].mean() else -1
        if self.spin != 0 and ahead >= self.dead_end_m + 0.4:
            self.spin = 0
        if self.spin != 0:
            out = (float(self.spin), free, True)
        else:
            cand = np.nonzero(free >= free.max() - 0.05)[0]
            k = cand[np.argmin(np.abs(self.headings[cand]))]
            out = (float(np.clip(self.headings[k] / self.scale_rad, -1.0, 1.0)), free, False)
        self._key, self._last = key, out
        return out

    def act(self, env) -> int:
        y, free, spin = self.command(env)
        turn = 2 if y > self.turn_threshold else (0 if y < -self.turn_threshold else 1)
        want_v = 0.0 if spin else (0.2 if abs(y) > 0.5 or free[len(free) // 2] < 1.5 else 0.4)
        return corridor_action(env, turn, want_v)
