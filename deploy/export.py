"""``lookout export --run-dir D --out bundle/``: the latest checkpoint of a run as a bundle.

The exported module takes the raw camera frames as the robot's topics carry them (rgb uint8
(H, W, 3), depth metres float32 (H, W, 1), thermal Celsius float32 (H, W, 1)) and does what
:meth:`lookout.envs.spaces.ObsLayout.build` does (resize to the layout, gray / rgb / depth / thermal planes
as uint8), then runs the policy: the pilot needs neither the learner nor the env code.
"""

from __future__ import annotations

import argparse
import logging
import math
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from lookout.config import Config, from_dict
from lookout.deploy import bundle as B
from lookout.envs import spaces as S
from lookout.envs.thermal import THERMAL_SPAN_C

log = logging.getLogger("lookout.export")


class FramePolicy(nn.Module):
    """Raw frames -> Q-values (1, A): ObsLayout.build folded in front of the policy network."""

    def __init__(self, policy: nn.Module, channels: Sequence[str], height: int, width: int):
        super().__init__()
        self.policy = policy
        self.channels: list[str] = list(channels)
        self.height = height
        self.width = width
        self.depth_scale = 255.0 / S.DEPTH_MAX_M
        self.thermal_lo = float(THERMAL_SPAN_C[0])
        self.thermal_scale = 255.0 / (THERMAL_SPAN_C[1] - THERMAL_SPAN_C[0])

    def _planes(self, img: torch.Tensor) -> torch.Tensor:
        """(H, W, K) -> (1, K, height, width) float32, nearest-resized when the size differs."""
        x = img.permute(2, 0, 1).unsqueeze(0).to(torch.float32)
        if x.shape[2] != self.height or x.shape[3] != self.width:
            x = F.interpolate(x, size=[self.height, self.width], mode="nearest")
        return x

    @torch.jit.export
    def observation(self, rgb: torch.Tensor, depth: torch.Tensor, thermal: torch.Tensor) -> torch.Tensor:
        """The uint8 (1, C, H, W) observation, equal to ObsLayout.build on the same frames."""
        planes: list[torch.Tensor] = []
        for c in self.channels:
            if c == "gray":
                x = self._planes(rgb).to(torch.float64)  # float64 like numpy's uint8 * python float
                g = x[:, 0:1] * 0.299 + x[:, 1:2] * 0.587 + x[:, 2:3] * 0.114
                planes.append(g.to(torch.uint8))
            elif c == "rgb":
                planes.append(self._planes(rgb).to(torch.uint8))
            elif c == "depth":
                d = self._planes(depth) * self.depth_scale
                planes.append(d.clamp(0.0, 255.0).to(torch.uint8))
            else:  # thermal
                t = (self._planes(thermal) - self.thermal_lo) * self.thermal_scale
                planes.append(t.clamp(0.0, 255.0).to(torch.uint8))
        return torch.cat(planes, dim=1)

    def forward(self, rgb: torch.Tensor, depth: torch.Tensor, thermal: torch.Tensor) -> torch.Tensor:
        return self.policy(self.observation(rgb, depth, thermal))


# --- the task's layouts, written into the manifest so the pilot needs no env code ---


def task_layout(cfg: Config) -> tuple[S.ObsLayout, dict[str, Any]]:
    """(observation layout, action layout) of a robot task."""
    from lookout.envs.tasks import LineTrackingEnv, ObstacleAvoidanceEnv

    classes = {"line_tracking": LineTrackingEnv, "obstacle_avoidance": ObstacleAvoidanceEnv}
    if cfg.env.task not in classes:
        raise ValueError(
            f"export: task {cfg.env.task!r} does not run on the robot; robot tasks: {', '.join(classes)}, victim_search"
        )
    cls = classes[cfg.env.task]
    obs = S.ObsLayout(S.parse_channels(cfg.nav.obs_channels, cls.default_channels), cfg.env.height, cfg.env.width)
    head = {"pan": 0.0, "tilt": float(cls.camera_tilt_rad)}
    if cfg.env.task == "line_tracking":
        action = {
            "mode": "absolute",
            "num_actions": len(S.LINE_ACTIONS_DEG_S),
            "head": head,
            "table": [[S.LINE_SPEED_MPS, math.radians(d)] for d in S.LINE_ACTIONS_DEG_S],
            "doc": "action i -> DriveCommand(linear=table[i][0] m/s, angular=table[i][1] rad/s)",
        }
    else:
        action = {
            "mode": "speed_delta",
            "num_actions": len(S.OBSTACLE_ACTIONS),
            "head": head,
            "table": [[dv, math.radians(t)] for t, dv in S.OBSTACLE_ACTIONS],
            "speed_range": list(S.OBSTACLE_SPEED_RANGE_MPS),
            "start_speed": S.OBSTACLE_START_SPEED_MPS,
            "doc": "action i -> speed = clip(speed + table[i][0]); DriveCommand(speed, angular=table[i][1])",
        }
    return obs, action


def example_frames(layout: S.ObsLayout, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Random frames at the layout's size (rgb, depth m, thermal C), for tracing and tests."""
    rng = np.random.default_rng(seed)
    h, w = layout.height, layout.width
    return (
        rng.integers(0, 256, (h, w, 3), dtype=np.uint8),
        rng.uniform(0.0, 6.0, (h, w, 1)).astype(np.float32),
        rng.uniform(0.0, 60.0, (h, w, 1)).astype(np.float32),
    )


def _export_onnx(module: FramePolicy, layout: S.ObsLayout, path: Path) -> tuple[list[str], str | None]:
    """Write ONNX (legacy exporter, frames at the layout's size): (graph input names, None) or
    ([], why it was skipped). Inputs the observation does not use are not in the graph."""
    try:
        import onnx  # the legacy exporter needs it
    except ImportError:
        return [], "onnx is not installed (pip install 'lookout[export]')"
    args = tuple(torch.from_numpy(a) for a in example_frames(layout))
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the size check traces as a constant: frames at the layout's size
            torch.onnx.export(
                module,
                args,
                str(path),
                input_names=["rgb", "depth", "thermal"],
                output_names=["q"],
                dynamo=False,
                opset_version=17,
            )
        inputs = [i.name for i in onnx.load(str(path)).graph.input]
    except Exception as e:  # the network does not allow it: the bundle is still complete without ONNX
        path.unlink(missing_ok=True)
        return [], f"torch.onnx.export failed: {type(e).__name__}: {e}"
    return inputs, None


def export_bundle(
    cfg: Config,
    policy: nn.Module,
    policy_version: int,
    out: str | Path,
    source: dict[str, Any],
    environ: dict[str, str] | None = None,
) -> dict[str, Any]:
    """Write a bundle for ``policy`` (an eager acting network of ``cfg``) into ``out``; return its manifest."""
    torch.set_num_threads(1)
    layout, action = task_layout(cfg)
    out = Path(out)
    with B.staging(out) as tmp:
        # --- config, credentials stripped ---
        clean, redacted = B.scrub_config(cfg.to_dict())
        if redacted:
            log.warning("export: blanked credential-like config fields: %s", ", ".join(redacted))
        clean_cfg = from_dict(clean)
        (tmp / B.CONFIG).write_text(clean_cfg.to_yaml())

        # --- TorchScript (and ONNX) ---
        module = FramePolicy(policy.eval(), layout.channels, layout.height, layout.width).eval()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)  # torch.jit is deprecated, still what runs everywhere
            scripted = torch.jit.script(module)
        scripted.save(str(tmp / B.POLICY_TS))
        onnx_inputs, onnx_skipped = _export_onnx(module, layout, tmp / B.POLICY_ONNX)
        if onnx_skipped:
            log.warning("export: no ONNX: %s", onnx_skipped)

        # --- manifest ---
        dc = cfg.deploy
        control_rate = dc.control_rate_hz or 1.0 / cfg.nav.control_period_s
        files = [B.POLICY_TS, B.CONFIG] + ([] if onnx_skipped else [B.POLICY_ONNX])
        manifest = {
            **B.manifest_header(cfg, policy_version),
            "observation": {
                "channels": list(layout.channels),
                "height": layout.height,
                "width": layout.width,
                "shape": list(layout.shape),
                "depth_max_m": S.DEPTH_MAX_M,
                "thermal_span_c": list(THERMAL_SPAN_C),
                "inputs": {
                    "rgb": "uint8 (H, W, 3)",
                    "depth": "float32 (H, W, 1) metres",
                    "thermal": "float32 (H, W, 1) Celsius",
                },
                "streams": needed_streams(layout.channels),
            },
            "action": action,
            "control_rate_hz": control_rate,
            "command_rate_hz": dc.command_rate_hz,
            "max_frame_age_s": dc.max_frame_age_s,
            "config_sha256": B.config_hash(clean),
            "config_redacted": redacted,
            "source_checkpoint": source,
            "onnx": None
            if onnx_skipped
            else {
                "file": B.POLICY_ONNX,
                "opset": 17,
                "inputs": onnx_inputs,
                "note": "frames at the layout's size (no resize in the graph)",
            },
            "onnx_skipped": onnx_skipped,
        }
        B.write_manifest(tmp, manifest, files, environ)
    return manifest


def needed_streams(channels: Sequence[str]) -> list[str]:
    """Camera streams an observation needs: gray and rgb come from rgb."""
    need = {"gray": "rgb", "rgb": "rgb", "depth": "depth", "thermal": "thermal"}
    return sorted({need[c] for c in channels})


def export_run(run_dir: str | Path, out: str | Path) -> dict[str, Any]:
    """Export the latest checkpoint of ``run_dir``."""
    from lookout import checkpoint

    cfg, policy, state, path = checkpoint.load_policy(run_dir)
    if cfg.env.task == "victim_search":  # its own bundle: Q on state planes + the segmentation models
        from lookout.deploy.victim_pilot import export_victim_bundle

        return export_victim_bundle(
            cfg, policy, int(state["counters"]["policy_version"]), out, _source(run_dir, path, state)
        )
    layout, action = task_layout(cfg)
    if tuple(state["obs_shape"]) != layout.shape or int(state["num_actions"]) != action["num_actions"]:
        raise ValueError(
            f"checkpoint obs {state['obs_shape']} x {state['num_actions']} actions does not match "
            f"the task layout {layout.shape} x {action['num_actions']}"
        )
    version = int(state["counters"]["policy_version"])
    return export_bundle(cfg, policy, version, out, _source(run_dir, path, state))


def _source(run_dir: str | Path, path: Path, state: dict[str, Any]) -> dict[str, Any]:
    """The manifest's source_checkpoint."""
    return {
        "run_dir": str(Path(run_dir).resolve()),
        "checkpoint": path.name,
        "state_sha256": B.sha256_file(path / "state.pt"),
        "updates": int(state["counters"].get("updates", 0)),
    }


def main(argv: Sequence[str]) -> int:
    from lookout.flags import setup_logging

    p = argparse.ArgumentParser(prog="lookout export", description=__doc__.splitlines()[0])
    p.add_argument("--run-dir", required=True, help="run directory with checkpoints/")
    p.add_argument("--out", required=True, help="bundle folder to write (replaced if it exists)")
    a = p.parse_args(list(argv))
    setup_logging("export")
    try:
        manifest = export_run(a.run_dir, a.out)
    except (FileNotFoundError, ValueError, B.SecretError) as e:
        print(f"lookout export: {e}", flush=True)
        return 1
    print(
        f"bundle {a.out}: {manifest['task']} policy v{manifest['policy_version']}, files "
        f"{', '.join(manifest['files'])}, control {manifest['control_rate_hz']:g} Hz, "
        f"config {manifest['config_sha256'][:12]}"
        + (f" (no ONNX: {manifest['onnx_skipped']})" if manifest["onnx_skipped"] else "")
    )
    return 0
