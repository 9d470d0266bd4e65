"""Victim search on the robot, in process: the online map's state against the env's on the same
frames, the bundle (export refusals, the pilot's checks, tampering) and the pilot mode's holding."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from lookout import codec
from lookout.config import Config, DeployConfig
from lookout.deploy import bundle as B
from lookout.deploy.victim_pilot import VictimPilot, check_bundle, export_victim_bundle
from lookout.envs.victim.online import OnlineMap, panorama_views, sequence_coverage
from lookout.envs.victim.scene import RGBD, RGBD_YAWS_DEG, Scene
from lookout.envs.victim.segmentation import SegModels
from lookout.messages import CameraFrame, DriveCommand, DriveState, PanTiltState
from lookout.networks import GainQNetwork

SMALL = {
    "victim.positions": 4,
    "victim.viewpoints": 7,
    "victim.horizon": 3,
    "victim.state_gain": "rgbd",
    "victim.guide": False,
}


def small_cfg(**extra) -> Config:
    return Config().replace(**{**SMALL, **extra})


def seeded_models() -> SegModels:
    torch.manual_seed(0)
    m = SegModels()
    m.theta.eval()
    m.psi.eval()
    return m


def panorama(scene: Scene, k: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    views = [scene.render_rgbd(k, math.radians(y), rng) for y in RGBD_YAWS_DEG]
    return np.concatenate([v[0] for v in views], 1), np.concatenate([v[1] for v in views], 1)[:, :, None]


@pytest.mark.parametrize("lag", [1, 0])
def test_online_state_is_close_to_the_env_state_on_the_same_frames(lag):
    from lookout.envs.victim.env import VictimSearchEnv
    from lookout.envs.victim.world import scene_map_from_config

    vc, models, seed = small_cfg(**{"victim.map_lag": lag}).victim, seeded_models(), 20_000_001
    sm = scene_map_from_config(seed, vc, models)
    env = VictimSearchEnv(vc, models)
    obs, _ = env.load_map(sm)
    online, scene = OnlineMap(vc, models), Scene(seed, vc.positions, vc.layout)
    try:
        for k in range(vc.positions):
            rgb, depth = panorama(scene, k)
            assert len(panorama_views(rgb)) == len(RGBD_YAWS_DEG)
            mine = online.arrive(k, env.prev, rgb, depth, 0.5 * k, 0.0, 0.0)
            # distance and positions-left planes are exact; the gain / evidence / count / coverage planes
            # differ only by what the env knows ahead (future frames, the final occupancy)
            assert np.array_equal(mine[4:], obs[4:])
            assert np.abs(mine[:4].astype(int) - obs[:4].astype(int)).mean() < 12, k
            a = env.clamp(int(np.argmax(obs[0, 0])))
            assert online.clamp(env.prev, int(np.argmax(obs[0, 0]))) == a
            from lookout.envs.victim.online import THERMAL

            o, f, _, u = scene.camera_pose(k, float(sm.angles[a]), math.radians(-20))
            online.cover(0.5 * k, 0.0, 0.0, float(sm.angles[a]), scene.render_view(o, f, u, THERMAL)[3])
            obs, *_ = env.step(a)
    finally:
        scene.close()
    report = online.report()
    assert 0 < report["voxels_covered"] <= report["voxels_mapped"] and report["dh_estimate"] >= 0
    gain = sm.gain(vc.gain_target, vc.min_gain)
    got, total = sequence_coverage(sm, env.seq, gain)
    assert got == pytest.approx(env.total_gain) and 0 <= got <= total


@pytest.fixture
def seg_file(tmp_path):
    path = tmp_path / "seg.pt"
    torch.save(seeded_models().state_dict(), path)
    return path


def export(cfg: Config, out) -> dict:
    net = GainQNetwork((6, cfg.victim.horizon, cfg.victim.viewpoints), cfg.victim.viewpoints)
    return export_victim_bundle(cfg, net, 7, out, {"run_dir": "test"}, environ={})


@pytest.mark.parametrize(
    "bad, says", [({"victim.state_gain": "map"}, "state_gain=rgbd"), ({"victim.gain_mode": "ground_truth"}, "models")]
)
def test_export_refuses_a_state_the_robot_cannot_build(tmp_path, seg_file, bad, says):
    with pytest.raises(ValueError, match=says):
        export(small_cfg(**{"victim.seg_model_path": str(seg_file), **bad}), tmp_path / "bundle")
    assert not (tmp_path / "bundle").exists() and not (tmp_path / ".bundle.tmp").exists()


def test_export_needs_the_segmentation_models(tmp_path):
    with pytest.raises(FileNotFoundError, match="segmentation models"):
        export(small_cfg(**{"victim.seg_model_path": str(tmp_path / "none.pt")}), tmp_path / "bundle")
    assert not (tmp_path / "bundle").exists()


def test_bundle_is_checked_against_the_code_and_the_robot(tmp_path, seg_file):
    cfg = small_cfg(**{"victim.seg_model_path": str(seg_file)})
    manifest = export(cfg, tmp_path / "bundle")
    assert set(manifest["files"]) == {"policy.pt", "segmentation.pt", "config.yaml"}
    assert B.verify(tmp_path / "bundle") == manifest
    check_bundle(manifest, cfg)  # fits
    q = torch.jit.load(str(tmp_path / "bundle/policy.pt"))
    assert tuple(q(torch.zeros((1, 6, 3, 7), dtype=torch.uint8)).shape) == (1, 7)

    other = json.loads(json.dumps(manifest))
    other["victim"]["runtime"]["viewpoints"] = 13
    other["victim"]["runtime"]["rgbd"]["width"] = RGBD.width * 2
    with pytest.raises(ValueError, match=r"rgbd.width: bundle 96.*viewpoints: bundle 13"):
        check_bundle(other, cfg)
    with pytest.raises(ValueError, match="pan"):
        check_bundle(manifest, cfg.replace(**{"robot.pan_min_rad": -1.0}))
    with pytest.raises(ValueError, match="segmentation.pt"):
        check_bundle({**manifest, "victim": None}, cfg)
    (tmp_path / "bundle/segmentation.pt").write_bytes(b"tampered")
    with pytest.raises(ValueError, match="segmentation.pt does not match"):
        B.verify(tmp_path / "bundle")


class Sent:
    def __init__(self) -> None:
        self.msgs: list = []

    def put(self, data: bytes) -> None:
        self.msgs.append(codec.decode_any(data, max_bytes=1 << 16))


def test_victim_pilot_drives_to_the_path_and_holds_on_a_stale_thermal_frame(tmp_path, seg_file):
    cfg = small_cfg(**{"victim.seg_model_path": str(seg_file)})
    manifest = export(cfg, tmp_path / "bundle")
    now = [1.7e9]
    drive, head, status = Sent(), Sent(), Sent()
    pilot = VictimPilot(
        manifest,
        torch.jit.load(str(tmp_path / "bundle/policy.pt")),
        DeployConfig(),
        drive,
        head,
        status,
        online_map=OnlineMap(cfg.victim, seeded_models()),
        wall_clock=lambda: now[0],
    )
    pano = np.zeros((RGBD.height, RGBD.width * len(RGBD_YAWS_DEG), 3), np.uint8)

    def frames(thermal: bool = True) -> None:
        t = now[0]
        pilot.on_frame("rgb", codec.encode(CameraFrame(stream="rgb", seq=0, stamp=t, rgb=pano)))
        depth = np.full((*pano.shape[:2], 1), 8.0, np.float32)
        pilot.on_frame("depth", codec.encode(CameraFrame(stream="depth", seq=0, stamp=t, image=depth)))
        th = np.full((16, 8, 1), 20.0, np.float32)
        if thermal:
            pilot.on_frame("thermal", codec.encode(CameraFrame(stream="thermal", seq=0, stamp=t, image=th)))
        st = DriveState(stamp=t, left_wheel=0, right_wheel=0, linear=0, angular=0, x=-0.3, y=0, yaw=0)
        pilot.on_state(codec.encode(st))
        pilot.on_head_state(codec.encode(PanTiltState(stamp=t, pan=0.0, tilt=0.0, pan_velocity=0.0, tilt_velocity=0.0)))

    for i in range(20):
        frames()
        pilot.step(100.0 + 0.05 * i)
        now[0] += 0.05
    cmds = [m for m in drive.msgs if isinstance(m, DriveCommand)]
    assert cmds and cmds[-1].linear > 0  # 0.3 m behind position 0: forward
    assert head.msgs and head.msgs[0].tilt == pytest.approx(math.radians(-20))
    sent = None
    for i in range(30):  # the thermal camera stops: once its last frame is stale, hold, whatever else is fresh
        frames(thermal=False)
        pilot.step(101.0 + 0.05 * i)
        now[0] += 0.05
        if i == 12:  # 0.6 s > deploy.max_frame_age_s
            sent = len(drive.msgs)
    assert len(drive.msgs) == sent
    assert status.msgs[-1].state == "HOLDING" and "thermal frame stale" in status.msgs[-1].reason
