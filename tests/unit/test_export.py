"""lookout export: the TorchScript (and ONNX) bundle equals the eager network on the same frames,
the manifest describes the policy, and no secret lands in a bundle."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import yaml

from lookout import checkpoint
from lookout.config import Config
from lookout.deploy import bundle as B
from lookout.deploy.export import example_frames, export_bundle, export_run, task_layout
from lookout.deploy.pilot import ActionMap, hold_reason, load_policy
from lookout.envs import spaces as S
from lookout.messages import CameraFrame
from lookout.networks import build_policy

torch.set_num_threads(1)


def _cfg(task: str, algorithm: str = "double_dqn", channels: str = "") -> Config:
    cfg = Config()
    cfg.env.task, cfg.learner.algorithm, cfg.nav.obs_channels = task, algorithm, channels
    return cfg


def _policy(cfg: Config, seed: int = 0) -> torch.nn.Module:
    torch.manual_seed(seed)
    layout, action = task_layout(cfg)
    return build_policy(cfg, layout.shape, action["num_actions"]).eval()


def _frames_from_env(cfg: Config):
    """Real rendered frames (rgb, depth, thermal) of the task's scene."""
    from lookout.envs.registry import make_env

    env = make_env(cfg)
    try:
        env.reset(seed=3)
        sim = env.unwrapped.sim
        f = sim.render()
        thermal, _ = sim.render_thermal(np.random.default_rng(0), 0.2)
        return (
            np.ascontiguousarray(f.rgb),
            f.depth[:, :, None].astype(np.float32),
            thermal[:, :, None].astype(np.float32),
        )
    finally:
        env.close()


@pytest.mark.parametrize(
    "task,algorithm,channels",
    [
        ("line_tracking", "double_dqn", ""),  # gray
        ("obstacle_avoidance", "trimmed", "gray,rgb,depth,thermal"),  # every channel, twin Q
    ],
)
def test_exported_policy_equals_eager_network(tmp_path, task, algorithm, channels):
    cfg = _cfg(task, algorithm, channels)
    policy = _policy(cfg)
    layout, _ = task_layout(cfg)
    manifest = export_bundle(cfg, policy, 5, tmp_path / "bundle", {"test": True})
    _, scripted = load_policy(tmp_path / "bundle")
    inputs = [example_frames(layout, seed) for seed in range(5)] + [_frames_from_env(cfg)]
    for rgb, depth, thermal in inputs:
        obs = layout.build(rgb, depth, thermal)
        with torch.no_grad():
            eager = policy(torch.from_numpy(obs)[None])
            t = [torch.from_numpy(a) for a in (rgb, depth, thermal)]
            got_obs = scripted.observation(*t)
            got = scripted(*t)
        assert torch.equal(got_obs[0], torch.from_numpy(obs))  # preprocessing folded in, bit for bit
        assert torch.allclose(got, eager, rtol=1e-5, atol=1e-6), (got, eager)
        assert int(got.argmax()) == int(eager.argmax())
    # frames at another size are resized inside the module
    big = np.zeros((layout.height * 2, layout.width * 2, 3), np.uint8)
    z = torch.zeros((layout.height * 2, layout.width * 2, 1))
    assert tuple(scripted.observation(torch.from_numpy(big), z, z).shape) == (1, *layout.shape)
    assert manifest["observation"]["shape"] == list(layout.shape)

    # --- ONNX, where the network allows it ---
    ort = pytest.importorskip("onnxruntime", reason="onnxruntime not installed: ONNX output not checked")
    assert manifest["onnx"] is not None, manifest["onnx_skipped"]
    sess = ort.InferenceSession(str(tmp_path / "bundle" / B.POLICY_ONNX))
    names = [i.name for i in sess.get_inputs()]
    assert names == manifest["onnx"]["inputs"]
    for rgb, depth, thermal in inputs:
        feed = {"rgb": rgb, "depth": depth, "thermal": thermal}
        (q,) = sess.run(None, {n: feed[n] for n in names})
        eager = policy(torch.from_numpy(layout.build(rgb, depth, thermal))[None]).detach().numpy()
        np.testing.assert_allclose(q, eager, rtol=1e-4, atol=1e-5)


def _fake_checkpoint(run_dir, cfg: Config, policy: torch.nn.Module, version: int) -> None:
    layout, action = task_layout(cfg)
    state = {
        "policy": policy.state_dict(),
        "config": cfg.to_dict(),
        "obs_shape": list(layout.shape),
        "num_actions": action["num_actions"],
        "counters": {"policy_version": version, "updates": version},
    }
    checkpoint.save(run_dir, "ckpt-000000042", state, lambda p: p.mkdir())


def test_export_run_manifest(tmp_path):
    cfg = _cfg("line_tracking")
    policy = _policy(cfg, seed=1)
    _fake_checkpoint(tmp_path / "run", cfg, policy, 42)
    m = export_run(tmp_path / "run", tmp_path / "bundle")
    assert m == B.verify(tmp_path / "bundle")
    assert m["policy_version"] == 42 and m["task"] == "line_tracking"
    assert m["source_checkpoint"]["checkpoint"] == "ckpt-000000042"
    assert m["source_checkpoint"]["state_sha256"] == B.sha256_file(tmp_path / "run/checkpoints/ckpt-000000042/state.pt")
    assert m["control_rate_hz"] == pytest.approx(1 / cfg.nav.control_period_s)
    assert m["max_frame_age_s"] == cfg.deploy.max_frame_age_s
    assert m["observation"]["channels"] == ["gray"] and m["observation"]["streams"] == ["rgb"]
    assert m["action"]["table"] == [[S.LINE_SPEED_MPS, math.radians(d)] for d in S.LINE_ACTIONS_DEG_S]
    assert m["action"]["head"]["tilt"] == pytest.approx(math.radians(-45))
    saved = yaml.safe_load((tmp_path / "bundle" / B.CONFIG).read_text())
    assert B.config_hash(saved) == m["config_sha256"]
    # a tampered file fails verification
    (tmp_path / "bundle" / B.CONFIG).write_text("run: {}\n")
    with pytest.raises(ValueError, match="hash"):
        B.verify(tmp_path / "bundle")


def test_no_secret_lands_in_a_bundle(tmp_path, monkeypatch):
    secret = "hunter2-Sup3rSecret"
    monkeypatch.setenv("LOOKOUT_API_TOKEN", secret)
    monkeypatch.setenv("AWS_SECRET_ACCESS_KEY", secret + "-aws")
    cfg = _cfg("line_tracking")
    cfg.transport.router_endpoint = f"tcp/admin:{secret}@127.0.0.1:7447"  # a credential in a config value
    _fake_checkpoint(tmp_path / "run", cfg, _policy(cfg), 1)
    m = export_run(tmp_path / "run", tmp_path / "bundle")
    # the credential in the endpoint, and where this host keeps its credentials (the robot has its own)
    assert sorted(m["config_redacted"]) == ["security.secrets_dir", "transport.router_endpoint"]
    for f in (tmp_path / "bundle").rglob("*"):
        assert secret.encode() not in f.read_bytes(), f
    # the scan after writing refuses a bundle that holds a credential-like env value
    (tmp_path / "bundle" / "notes.txt").write_text(f"oops {secret}-aws")
    with pytest.raises(B.SecretError, match="notes.txt contains the value of"):
        B.assert_no_secrets(tmp_path / "bundle")


def test_scrub_config_names_and_values():
    data = {
        "a": {
            "password": "x",
            "db_token": "y",
            "plain": "tcp/127.0.0.1:7447",
            "n": 3,
            "pem": "-----BEGIN RSA PRIVATE KEY-----",
        }
    }
    clean, redacted = B.scrub_config(data)
    assert sorted(redacted) == ["a.db_token", "a.password", "a.pem"]
    assert clean["a"]["plain"] == "tcp/127.0.0.1:7447" and clean["a"]["n"] == 3 and clean["a"]["password"] == ""


def test_export_refuses_a_task_the_robot_cannot_run(tmp_path):
    with pytest.raises(ValueError, match="robot tasks"):
        task_layout(_cfg("seek"))


def test_action_maps():
    cfg = _cfg("line_tracking")
    _, line = task_layout(cfg)
    amap = ActionMap(line)
    assert amap(0) == (pytest.approx(0.3), pytest.approx(math.radians(-15)))
    assert amap(4)[1] == pytest.approx(math.radians(15))
    _, obst = task_layout(_cfg("obstacle_avoidance"))
    amap = ActionMap(obst)
    faster = 3 * 1 + 2  # straight, +0.2 m/s
    speeds = [amap(faster)[0] for _ in range(5)]
    assert speeds == pytest.approx([0.6, 0.8, 1.0, 1.0, 1.0])  # from 0.4, clipped at 1.0
    left_slower = 3 * 2 + 0
    assert amap(left_slower) == (pytest.approx(0.8), pytest.approx(math.radians(20)))


def test_hold_reason():
    f = CameraFrame(stream="rgb", seq=0, stamp=100.0, rgb=np.zeros((2, 2, 3), np.uint8))
    assert hold_reason({"rgb": None}, 100.0, 0.5) == "no rgb frame yet"
    assert hold_reason({"rgb": f}, 100.2, 0.5) == ""
    assert "stale" in hold_reason({"rgb": f}, 101.0, 0.5)
    assert "future" in hold_reason({"rgb": f}, 99.0, 0.5)


def test_export_without_a_checkpoint_says_so(tmp_path, capsys):
    from lookout.deploy.export import main

    assert main(["--run-dir", str(tmp_path), "--out", str(tmp_path / "bundle")]) == 1
    assert "no checkpoint in" in capsys.readouterr().out
    assert not (tmp_path / "bundle").exists()
