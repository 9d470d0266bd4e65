"""View-sequence navigation (Mendes, Coimbra and Crisostomo, sections 2 and 5.3): the navigator, and
the ``lookout sdm teach`` / ``lookout sdm repeat`` processes on the robot topics.

:class:`Navigator` follows planned legs ``(seq, i_from, i_to)`` (lookout.deploy.view_routes.plan):
for each live view it reads the memory with the leg's sequence fixed and an index window around
its last match (``restrict=False``: the whole memory, the no-disambiguation baseline), executes the
motion stored with the view it recalls, and corrects lateral drift from the horizontal shift that
best aligns the live view with the recalled one (the shift-tolerant read's own shift, or
:func:`best_shift` with ``sdm.shift_from_read`` off; :func:`drift_correction`).
States: FOLLOWING; SWITCHING (the step it moves to the next leg); LOST after ``sdm.lost_reads``
consecutive reads out of the radius (it stops: never drives blind); ARRIVED once the goal view is
matched and the distance to it stops falling.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from lookout.config import SdmConfig
from lookout.deploy.view_memory import MOTIONS, Recall, ViewMemory, shift_search
from lookout.deploy.view_routes import Leg
from lookout.envs.routes import motion_rates as env_rates

#: after first matching the goal view, ARRIVED at the latest this many reads later
ARRIVE_MAX_READS = 12


def motion_rates(sdm: SdmConfig) -> dict[str, float]:
    """Yaw rate of each motion character, as the routes env's actions."""
    return dict(zip(MOTIONS, env_rates(sdm), strict=True))


def patch_normalised(image: np.ndarray, patch: int = 9) -> np.ndarray:
    """Each pixel minus its patch mean over the patch standard deviation: the shift search then
    matches structure, not brightness."""
    x = image.astype(np.float32)
    mean = cv2.blur(x, (patch, patch))
    var = cv2.blur(x * x, (patch, patch)) - mean * mean
    return (x - mean) / np.sqrt(np.maximum(var, 1.0))


def best_shift(live: np.ndarray, stored: np.ndarray, max_shift: int = 8) -> int:
    """The horizontal shift s (pixels, +- max_shift) with live(x) ~ stored(x - s), by the sum of
    absolute differences on patch-normalised images: s > 0 means the scene appears further right
    than when taught."""
    _, shift = shift_search(patch_normalised(live), patch_normalised(stored)[None], max_shift)
    return int(shift[0])


def drift_correction(shift_px: float, width: int, fov_deg: float, gain: float) -> float:
    """Yaw rate (rad/s, positive = left) that turns the scene back by ``shift_px``: a scene seen
    further right means the robot points further left than when taught, so it turns right."""
    return -gain * shift_px * math.radians(fov_deg) / width


@dataclass(frozen=True)
class Decision:
    state: str  # FOLLOWING | SWITCHING | LOST | ARRIVED
    linear: float
    angular: float
    seq: int = -1
    index: int = -1
    distance: float = math.nan
    shift: float = 0.0
    reason: str = ""


@dataclass
class _Nearest:
    """``sdm.timed``: the nearest read so far of the view being recalled."""

    seq: int
    index: int
    distance: float
    read: int  # the read count at the nearest read
    stamp: float  # the view's taught time, ms
    shift: float  # the read's shift there
    phi: float  # Navigator._phi there
    last_read: int  # the read count at the latest read of this view


class Navigator:
    """Follows ``legs`` through ``memory`` (module docstring), one live view per :meth:`step`."""

    def __init__(
        self,
        memory: ViewMemory,
        legs: list[Leg],
        sdm: SdmConfig,
        *,
        restrict: bool = True,
        fov_deg: float = 40.0,
        aim_next: bool = False,
        progress_motion: bool | None = None,
    ):
        if not legs:
            raise ValueError("no legs to follow")
        self.mem, self.legs, self.sdm, self.restrict, self.fov = memory, list(legs), sdm, restrict, fov_deg
        self.rates = motion_rates(sdm)
        self.aim_next = aim_next
        self.progress_motion = sdm.progress_motion if progress_motion is None else progress_motion
        self.max_rate = max(abs(v) for v in self.rates.values())
        self.leg = 0
        self.cur = self.legs[0][1]
        self.misses = 0
        self.goal_reads = 0
        self.goal_best = math.inf
        self.goal_worse = 0
        self.done: Decision | None = None
        self.reads = 0
        self._recalled: tuple[int, int] | None = None  # the view recalled, and since when (reads)
        self._recalled_at = 0
        # timed: the recalled view's nearest read so far; the last view passed (seq, taught ms,
        # read); the heading estimate is _est_base + _phi
        self._track: _Nearest | None = None
        self._anchor: tuple[int, float, int] = (-1, 0.0, 0)
        self._est_base = 0.0
        self._phi = 0.0  # the turn commanded beyond the taught motions so far, in pixels of scene

    def _timed(self, r: Recall, seq: int, lo: int, hi: int) -> tuple[str, float]:
        tr = self._track
        if tr is None or (tr.seq, tr.index) != (r.seq, r.index):
            # the reads moved on: the last view recalled was passed at its nearest read, unless that
            # was its last read (still closing in) or it is no newer than the last view passed
            if (
                tr is not None
                and tr.seq == seq
                and tr.read < tr.last_read
                and (self._anchor[0] != seq or tr.stamp > self._anchor[1])
            ):
                self._anchor = (seq, tr.stamp, tr.read)
                self._est_base = tr.shift - tr.phi
            self._track = _Nearest(
                r.seq, r.index, r.distance, self.reads, r.timestamp, float(r.shift), self._phi, self.reads
            )
        else:
            tr.last_read = self.reads
            if r.distance < tr.distance:
                tr.distance, tr.read, tr.shift, tr.phi = r.distance, self.reads, float(r.shift), self._phi
        if self._anchor[0] != seq:
            return r.motion, float(r.shift)
        tau = self._anchor[1] + (self.reads - self._anchor[2]) * self.sdm.frame_period_s * 1000.0
        m = self.mem.meta
        rows = np.flatnonzero((m[:, 0] == seq) & (m[:, 1] >= lo) & (m[:, 1] <= hi) & (m[:, 2] <= tau))
        motion = MOTIONS[int(m[rows[np.argmax(m[rows, 2])], 3])] if rows.size else r.motion
        return motion, self._est_base + self._phi

    @property
    def plan_text(self) -> str:
        return " ".join(f"{s}:{a}-{b}" for s, a, b in self.legs)

    def _taught_s(self, seq: int, i: int, j: int) -> float:
        """Taught seconds from view ``i`` to view ``j`` of ``seq`` (inf when one is not stored)."""
        m = self.mem.meta
        ti, tj = m[(m[:, 0] == seq) & (m[:, 1] == i), 2], m[(m[:, 0] == seq) & (m[:, 1] == j), 2]
        return float(tj[0] - ti[0]) / 1000.0 if ti.size and tj.size else math.inf

    def _motion_at(self, seq: int, index: int) -> str | None:
        rows = np.flatnonzero((self.mem.meta[:, 0] == seq) & (self.mem.meta[:, 1] == index))
        return MOTIONS[int(self.mem.meta[rows[0], 3])] if rows.size else None

    def _read(self, view: np.ndarray) -> Recall | None:
        seq, lo, hi = self.legs[self.leg]
        if not self.restrict:  # the same read over the whole memory: only the restriction differs
            return self._read_any(view)
        window = (max(lo, self.cur - self.sdm.window_back), min(hi, self.cur + self.sdm.window_ahead))
        return self._read_on(view, seq, window)

    def _read_any(self, view: np.ndarray) -> Recall | None:
        """A read over the whole memory, shift-tolerant and trimmed like a repeat's."""
        return self.mem.read(view, max_shift=self.sdm.read_shift_px, trim=self.sdm.read_trim)

    def _lost_why(self, view: np.ndarray) -> str:
        """What an operator needs when the robot stops LOST: whether the view matches a taught one
        anywhere (the robot is off the stretch it was following) or nowhere (the scene changed, or
        the robot is off the taught routes). One read over the whole memory, once per run."""
        r = self._read_any(view)
        if r is not None and r.in_radius:
            return f"the view reads within the radius at route {r.seq} view {r.index}, off the stretch being followed"
        best = "none stored" if r is None else f"the nearest is {r.distance:.1f}"
        return (
            f"no taught view lies within the radius ({best}): the scene changed, or the robot is off the taught routes"
        )

    def _read_on(self, view: np.ndarray, seq: int, window: tuple[int, int]) -> Recall | None:
        """A repeat's read: the sequence fixed, an index window, shift-tolerant and trimmed."""
        return self.mem.read(view, seq=seq, window=window, max_shift=self.sdm.read_shift_px, trim=self.sdm.read_trim)

    def step(self, view: np.ndarray) -> Decision:
        if self.done is not None:
            return self.done
        r = self._read(view)
        self.reads += 1
        seq, lo, hi = self.legs[self.leg]
        if r is None or not r.in_radius:
            self.misses += 1
            last = self.leg == len(self.legs) - 1
            near_goal = last and self._taught_s(seq, self.cur, hi) <= self.sdm.arrive_s
            if r is not None and (self.goal_reads or near_goal) and self.misses >= self.sdm.lost_reads:
                # the goal's last views were matched and the reads have since left the radius: at
                # the goal (views change fast there, e.g. close to a wall), not lost
                self.done = Decision(
                    "ARRIVED",
                    0.0,
                    0.0,
                    seq,
                    self.cur,
                    r.distance,
                    reason="reads left the radius at the goal's last views",
                )
                return self.done
            if r is None or self.misses >= self.sdm.lost_reads:
                d = math.nan if r is None else r.distance
                self.done = Decision(
                    "LOST",
                    0.0,
                    0.0,
                    seq,
                    self.cur,
                    d,
                    reason=f"{self.misses} reads out of the radius {self.mem.radius:.1f}; {self._lost_why(view)}",
                )
                return self.done
        else:
            self.misses = 0
        if r.in_radius and r.seq == seq:  # restricted reads always are; unrestricted ones may recall another route
            # a read out of the radius is no evidence of progress: moving on on it would move the
            # window ahead of the robot, where it can never read within the radius again
            self.cur = max(self.cur, r.index)
        state = "FOLLOWING"
        last = self.leg == len(self.legs) - 1
        if self.cur >= hi and not last:
            # at the end of a leg: move to the next one once its first views read within the radius
            # (how the connection was found while teaching), until then keep to this one
            nseq, nlo, nhi = self.legs[self.leg + 1]
            r2 = self._read_on(view, nseq, (nlo, min(nhi, nlo + self.sdm.window_ahead))) if self.restrict else r
            if r2 is not None and r2.in_radius and (r2.seq == nseq or not self.restrict):
                self.leg += 1
                self.cur = r2.index if r2.seq == nseq else nlo
                seq, lo, hi = self.legs[self.leg]
                r, state, self.misses = r2, "SWITCHING", 0
        target = r.image
        if self.aim_next and self.restrict and r.seq == seq and r.index < hi:
            nxt = self.mem.read(r.image, seq=seq, window=(r.index + 1, r.index + 1))
            if nxt is not None:
                target = nxt.image
        if self.sdm.read_shift_px and self.sdm.shift_from_read:
            shift = float(r.shift)
        else:
            shift = best_shift(view, target, self.sdm.max_shift_px)
        if self.sdm.turn_lead and r.seq == seq and not self.sdm.timed:
            # the robot moves on through the recalled view's stretch while it recalls it, turning
            # at its motion: by now it should point that much further round than the view did
            if self._recalled != (r.seq, r.index):
                self._recalled, self._recalled_at = (r.seq, r.index), self.reads
            t = (self.reads - self._recalled_at) * self.sdm.frame_period_s
            t = min(t, self._taught_s(r.seq, r.index, r.index + 1))
            shift -= self.rates[r.motion] * t * view.shape[1] / math.radians(self.fov)
        motion = r.motion
        if self.sdm.timed and self.restrict and r.seq == seq:
            motion, shift = self._timed(r, seq, lo, hi)
        if self.progress_motion and self.restrict and r.seq == seq and r.index < self.cur:
            # a recall behind the progress made (a near-duplicate view further back): execute the
            # motion taught at the furthest view matched, never an older one
            motion = self._motion_at(seq, self.cur) or motion
        angular = self.rates[motion] + drift_correction(shift, view.shape[1], self.fov, self.sdm.drift_gain)
        angular = float(np.clip(angular, -self.max_rate, self.max_rate))
        if self.cur >= hi and last and r.seq == seq:
            self.goal_reads += 1
            if r.index == hi and r.distance < self.goal_best:
                self.goal_best, self.goal_worse = r.distance, 0
            else:
                self.goal_worse += 1
            if self.goal_worse >= 2 or self.goal_reads >= ARRIVE_MAX_READS:
                self.done = Decision(
                    "ARRIVED", 0.0, 0.0, r.seq, r.index, r.distance, reason="goal view passed its nearest"
                )
                return self.done
        if self.sdm.timed:
            # the turn commanded beyond the taught motion moves the scene by as many pixels
            self._phi += (
                (angular - self.rates[motion]) * self.sdm.frame_period_s * view.shape[1] / math.radians(self.fov)
            )
        return Decision(state, self.sdm.speed_mps, angular, r.seq, r.index, r.distance, shift)
