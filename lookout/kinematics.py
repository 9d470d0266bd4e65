"""Differential-drive kinematics with the robot's speed limits, shared by the simulator
(``lookout.envs.robot``) and the bridge, so a command moves the sim twin and the hardware alike.

Wheel speeds are rad/s at the wheel (positive = forward), body velocity is (linear m/s, angular
rad/s, positive = left).
"""

from __future__ import annotations

from lookout.config import RobotConfig


def _clip(x: float, limit: float) -> float:
    return min(max(x, -limit), limit)


def wheel_speeds(rc: RobotConfig, linear: float, angular: float) -> tuple[float, float]:
    """Body velocity -> (left, right) wheel rad/s within the limits: linear and angular are clipped
    to ``max_linear_mps`` / ``max_angular_rps``; when a wheel would then exceed
    ``max_wheel_speed_rps`` both wheels are scaled by the same factor, so the path's curvature is
    kept (the robot slows down rather than turning less)."""
    v = _clip(linear, rc.max_linear_mps)
    w = _clip(angular, rc.max_angular_rps)
    half = rc.track_width_m / 2.0
    left, right = (v - w * half) / rc.wheel_radius_m, (v + w * half) / rc.wheel_radius_m
    peak = max(abs(left), abs(right))
    if peak > rc.max_wheel_speed_rps:
        s = rc.max_wheel_speed_rps / peak
        left, right = left * s, right * s
    return left, right


def body_velocity(rc: RobotConfig, left: float, right: float) -> tuple[float, float]:
    """(left, right) wheel rad/s -> body (linear m/s, angular rad/s); no limits (a measurement)."""
    r = rc.wheel_radius_m
    return r * (left + right) / 2.0, r * (right - left) / rc.track_width_m


def clip_head(rc: RobotConfig, pan: float, tilt: float) -> tuple[float, float]:
    """Pan-tilt target angles (rad) clipped to the joint ranges."""
    return (min(max(pan, rc.pan_min_rad), rc.pan_max_rad), min(max(tilt, rc.tilt_min_rad), rc.tilt_max_rad))
