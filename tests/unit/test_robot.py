"""The simulated robot: model limits from the config, drive and head kinematics, cameras, thermal."""

from __future__ import annotations

import math

import numpy as np
import pybullet as p
import pytest

from lookout.config import RobotConfig
from lookout.envs.robot import AMBIENT_C, CameraSpec, RobotSim

RC = RobotConfig()


@pytest.fixture
def sim():
    s = RobotSim(RC, CameraSpec(48, 24, 60.0), CameraSpec(48, 24, 24.0), physics_hz=60.0)
    s.reset((0.0, 0.0, 0.0))
    yield s
    s.close()


def test_urdf_joint_limits_are_the_configs(sim):
    info = {
        p.getJointInfo(sim.robot, j, physicsClientId=sim.client)[1].decode(): p.getJointInfo(
            sim.robot, j, physicsClientId=sim.client
        )
        for j in range(p.getNumJoints(sim.robot, physicsClientId=sim.client))
    }
    pan, tilt = info["pan_joint"], info["tilt_joint"]
    assert (pan[8], pan[9], pan[11]) == pytest.approx((RC.pan_min_rad, RC.pan_max_rad, RC.pan_slew_rps))
    assert (tilt[8], tilt[9], tilt[11]) == pytest.approx((RC.tilt_min_rad, RC.tilt_max_rad, RC.tilt_slew_rps))
    assert info["left_wheel_joint"][11] == pytest.approx(RC.max_wheel_speed_rps)
    # the wheels sit the track width apart
    lw = p.getLinkState(sim.robot, sim.link["left_wheel"], physicsClientId=sim.client)[0]
    rw = p.getLinkState(sim.robot, sim.link["right_wheel"], physicsClientId=sim.client)[0]
    assert math.dist(lw, rw) == pytest.approx(RC.track_width_m, abs=1e-3)


def test_pan_reaches_target_within_slew_rate_bound(sim):
    target = 1.5
    sim.command_pan_tilt(target, 0.0)
    t, pans = 0.0, [sim.head().pan]
    while t < 2.0:
        sim.step(sim.dt)
        t += sim.dt
        pans.append(sim.head().pan)
    rates = np.abs(np.diff(pans)) / sim.dt
    assert rates.max() <= RC.pan_slew_rps * 1.05  # never faster than the slew rate
    need = target / RC.pan_slew_rps
    reached = np.nonzero(np.abs(np.asarray(pans) - target) < 0.01)[0]
    assert reached.size, "pan never reached its target"
    t_reach = reached[0] * sim.dt
    assert need - 0.05 <= t_reach <= need + 0.15  # ... and gets there at about that rate


def test_head_limits_hold(sim):
    assert sim.command_pan_tilt(10.0, -10.0) == (RC.pan_max_rad, RC.tilt_min_rad)
    sim.step(3.0)
    h = sim.head()
    assert h.pan == pytest.approx(RC.pan_max_rad, abs=0.01) and h.pan <= RC.pan_max_rad + 0.01
    assert h.tilt == pytest.approx(RC.tilt_min_rad, abs=0.01) and h.tilt >= RC.tilt_min_rad - 0.01


def test_drive_speed_and_acceleration_limits(sim):
    sim.command_drive(5.0, 0.0)  # way above the limits
    wheels = []
    for _ in range(int(1.5 / sim.dt)):
        sim.step(sim.dt)
        d = sim.drive()
        wheels.append((d.left_wheel, d.right_wheel))
    w = np.asarray(wheels)
    assert np.abs(w).max() <= RC.max_wheel_speed_rps * 1.02
    assert sim.drive().linear <= RC.max_linear_mps * 1.02
    # the ramp bounds the acceleration (measured over 0.1 s windows, like filtered encoders:
    # single-step wheel speeds jitter with the contact solver)
    k = round(0.1 / sim.dt)
    accel = np.abs(w[k::k] - w[:-k:k]).max() / (k * sim.dt)
    assert RC.max_wheel_accel_rps2 * 0.8 <= accel <= RC.max_wheel_accel_rps2 * 1.15


def test_drive_tracks_linear_and_angular_commands(sim):
    sim.command_drive(0.3, 0.0)
    sim.step(2.0)
    d = sim.drive()
    assert d.linear == pytest.approx(0.3, abs=0.02)
    assert d.x == pytest.approx(0.3 * 2.0, abs=0.1) and abs(d.y) < 0.05
    sim.command_drive(0.0, 1.0)
    sim.step(1.0)
    yaw0 = sim.pose()[2]
    sim.step(0.5)
    assert (sim.pose()[2] - yaw0) / 0.5 == pytest.approx(1.0, rel=0.15)
    with pytest.raises(ValueError, match="finite"):
        sim.command_drive(float("nan"), 0.0)
    with pytest.raises(ValueError, match="finite"):
        sim.command_pan_tilt(0.0, float("inf"))


def test_cameras_render_rgb_depth_and_segmentation(sim):
    box = sim.add_box((1.5, 0.0, 0.3), (0.2, 0.2, 0.3), (0.9, 0.1, 0.1, 1.0))
    f = sim.render()
    assert f.rgb.shape == (24, 48, 3) and f.rgb.dtype == np.uint8
    assert f.depth.shape == (24, 48) and f.depth.dtype == np.float32
    mask = f.seg == box
    assert mask[:, 20:28].any() and not mask[:, :10].any()  # straight ahead, in the middle
    assert np.median(f.depth[mask]) == pytest.approx(1.3 - 0.16, abs=0.15)  # box face minus camera offset
    assert (f.rgb[mask][:, 0] > 2 * f.rgb[mask][:, 1]).all()  # it is red


def test_thermal_shows_warm_objects_where_the_mask_has_them(sim):
    person = sim.add_person(2.5, 0.0)  # straight ahead: inside both cameras' fields of view
    decoy = sim.add_box((2.5, 0.8, 0.3), (0.05, 0.2, 0.3), (0.6, 0.2, 0.1, 1), temperature_c=45.0)  # ~18 deg left
    sim.add_box((3.5, -0.3, 0.3), (0.2, 0.2, 0.3), (0.5, 0.5, 0.5, 1))  # an ambient box
    rng = np.random.default_rng(0)
    temp, tseg = sim.render_thermal(rng, noise_c=0.2)
    assert temp.shape == (24, 48) and temp.dtype == np.float32
    warm = tseg == person
    assert warm.sum() > 20
    inner = warm & np.roll(warm, 1, 0) & np.roll(warm, -1, 0) & np.roll(warm, 1, 1) & np.roll(warm, -1, 1)
    assert temp[inner].mean() > 30.0  # people are warm
    cold = (tseg != person) & (tseg != decoy)
    cold_inner = cold & np.roll(cold, 1, 1) & np.roll(cold, -1, 1) & np.roll(cold, 1, 0) & np.roll(cold, -1, 0)
    assert np.abs(temp[cold_inner] - AMBIENT_C).max() < 6.0  # walls, floor, sky about ambient
    assert temp[cold_inner].max() < 28.0
    # the narrow thermal FOV (24 deg) misses the decoy that the wide RGB-D camera (60 deg) sees
    wide = sim.render()
    assert (wide.seg == decoy).any() and not (tseg == decoy).any()
    assert (wide.seg == person).any()
    # where the wide camera sees the person, the person is near the middle: so is the warm blob
    cols = np.nonzero(warm)[1]
    assert abs(cols.mean() - 23.5) < 4
    # noise comes from the caller's generator: same seed, same image
    again, _ = sim.render_thermal(np.random.default_rng(0), noise_c=0.2)
    assert np.array_equal(temp, again)


def test_heated_decoy_is_hot_in_thermal(sim):
    decoy = sim.add_box((2.0, 0.0, 0.3), (0.05, 0.3, 0.3), (0.6, 0.2, 0.1, 1), temperature_c=45.0)
    temp, tseg = sim.render_thermal(np.random.default_rng(1), noise_c=0.2)
    hot = tseg == decoy
    inner = hot & np.roll(hot, 1, 1) & np.roll(hot, -1, 1) & np.roll(hot, 1, 0) & np.roll(hot, -1, 0)
    assert inner.any() and temp[inner].mean() > 40.0
