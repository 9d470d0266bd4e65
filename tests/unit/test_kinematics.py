"""Diff-drive kinematics (lookout.kinematics), shared by the simulator and the bridge."""

from __future__ import annotations

import pytest

from lookout import kinematics as K
from lookout.config import RobotConfig

RC = RobotConfig()


def test_wheel_speeds_and_back():
    left, right = K.wheel_speeds(RC, 0.4, 0.5)
    assert left == pytest.approx((0.4 - 0.5 * RC.track_width_m / 2) / RC.wheel_radius_m)
    assert right == pytest.approx((0.4 + 0.5 * RC.track_width_m / 2) / RC.wheel_radius_m)
    assert K.body_velocity(RC, left, right) == pytest.approx((0.4, 0.5))


def test_limits_clip_then_scale_keeping_curvature():
    assert K.body_velocity(RC, *K.wheel_speeds(RC, 50.0, 0.0)) == pytest.approx((RC.max_linear_mps, 0.0))
    assert K.body_velocity(RC, *K.wheel_speeds(RC, 0.0, -50.0)) == pytest.approx((0.0, -RC.max_angular_rps))
    left, right = K.wheel_speeds(RC, 1.0, 2.0)  # clipped, then a wheel over its limit: both scaled
    assert max(abs(left), abs(right)) == pytest.approx(RC.max_wheel_speed_rps)
    v, w = K.body_velocity(RC, left, right)
    assert w / v == pytest.approx(2.0 / 1.0) and v < 1.0


def test_head_targets_clip_to_the_joint_ranges():
    assert K.clip_head(RC, 10.0, -10.0) == (RC.pan_max_rad, RC.tilt_min_rad)
    assert K.clip_head(RC, 0.1, 0.2) == (0.1, 0.2)
