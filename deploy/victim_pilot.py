"""Victim search on the robot: the export of a guided-Q policy and the pilot's mode that runs it.

Export (``lookout export`` on a ``victim_search`` run, :func:`export_victim_bundle`) writes::

    policy.pt          TorchScript Q network: state X uint8 (1, 6, horizon, N) -> Q-values (1, N)
    segmentation.pt    S_theta and S_psi (state dicts of envs/victim/segmentation.TinySeg)
    manifest.json      the generic fields (task, policy version, rates, hashes of every file) plus
                       ``victim``: the settings and the runtime spec (envs/victim/online.runtime_spec:
                       path, viewpoints, voxel grid, cameras, state scales) the state depends on
    config.yaml        the resolved config (credentials stripped)

Only a policy whose state a robot can build is exported: ``victim.state_gain=rgbd`` (plane 0 of
``map`` is the labelled gain) trained with ``victim.gain_mode=models`` (``ground_truth`` trains on
analytic probabilities the robot's models do not give).

The pilot (:class:`VictimPilot`, chosen by the bundle's task) keeps the Pilot's safety rules (stale
or missing frames -> hold, so the robot's watchdog stops it; a fresh decision after a hold; one zero
drive command at a clean stop; sd_notify) and runs the paper's loop (Algorithm 1) along the known
path, one viewpoint per path position:

1. drive to path position k (straight along +x from where it started, by odometry) and stop;
2. take the first RGB-D panorama stamped after the stop into the map (S_theta per pixel);
3. build the state X, choose u* = argmax Q(X), clamped to the motion constraint like the env;
4. command the head to that viewpoint (the motion limits are the robot's: it slews there);
5. once the head state says it is there and still, take the first thermal frame stamped after
   that: the voxels it sees are covered (S_psi reruns with their temperatures);
6. k + 1, until the path ends; then it stands still and keeps reporting.

Its PilotStatus carries the coverage: positions done, voxels mapped and covered, the self-supervised
dH estimate and the viewpoint index taken at each position.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from lookout import codec
from lookout.config import Config, DeployConfig, from_dict
from lookout.deploy import bundle as B
from lookout.deploy.pilot import Pilot
from lookout.messages import PanTiltCommand
from lookout.transport import Publisher

log = logging.getLogger("lookout.pilot")

SEGMENTATION = "segmentation.pt"
CONTROL_RATE_HZ = 20.0  # the path follower's and the loop's rate (decisions are one per position)
POS_TOL_M = 0.015  # at a path position: within this of it by odometry ...
STILL_MPS = 0.01  # ... and slower than this
HEAD_TOL_RAD = 0.01  # the head is at its viewpoint
MAX_SPEED_MPS, MIN_SPEED_MPS, SPEED_GAIN = 0.5, 0.05, 1.5


# --- export ---


def export_victim_bundle(
    cfg: Config,
    policy: torch.nn.Module,
    policy_version: int,
    out: str | Path,
    source: dict[str, Any],
    environ: dict[str, str] | None = None,
) -> dict[str, Any]:
    """Write a victim-search bundle for ``policy`` (the acting GainQNetwork of ``cfg``) into ``out``."""
    from lookout.envs.victim.env import NUM_PLANES
    from lookout.envs.victim.online import THERMAL, runtime_spec
    from lookout.envs.victim.scene import THERMAL_TILT_DEG, viewpoint_angles
    from lookout.envs.victim.segmentation import SegModels, default_path

    vc = cfg.victim
    if vc.state_gain != "rgbd":
        raise ValueError(
            f"victim.state_gain={vc.state_gain!r} puts the labelled gain of the simulator's map into the state, "
            "which a robot does not have; train a deployable policy with --set victim.state_gain=rgbd"
        )
    if vc.gain_mode != "models":
        raise ValueError(
            f"victim.gain_mode={vc.gain_mode!r} trained on analytic probabilities from the true classes; "
            "the robot's state comes from the segmentation models: train with victim.gain_mode=models"
        )
    seg_path = Path(vc.seg_model_path) if vc.seg_model_path else default_path(vc.layout)
    if not seg_path.is_file():
        raise FileNotFoundError(f"no segmentation models at {seg_path} (lookout prepare trains them)")
    models = SegModels()
    try:
        models.load_state_dict(torch.load(seg_path, weights_only=True))
    except Exception as e:
        raise ValueError(f"{seg_path} does not hold the victim-search segmentation models: {e}") from None
    shape = (NUM_PLANES, vc.horizon, vc.viewpoints)
    torch.set_num_threads(1)
    out = Path(out)
    with B.staging(out) as tmp:
        clean, redacted = B.scrub_config(cfg.to_dict())
        (tmp / B.CONFIG).write_text(from_dict(clean).to_yaml())
        policy = policy.eval()
        example = torch.randint(0, 256, (1, *shape), dtype=torch.uint8, generator=torch.Generator().manual_seed(0))
        with torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            traced = torch.jit.trace(policy, example)
            for seed in range(3):  # the traced graph is the eager network
                x = torch.randint(0, 256, (1, *shape), dtype=torch.uint8, generator=torch.Generator().manual_seed(seed))
                if not torch.allclose(traced(x), policy(x), atol=1e-5):
                    raise ValueError("the traced Q network differs from the eager one")
        traced.save(str(tmp / B.POLICY_TS))
        torch.save(models.state_dict(), tmp / SEGMENTATION)
        files = [B.POLICY_TS, SEGMENTATION, B.CONFIG]
        dc = cfg.deploy
        manifest = {
            **B.manifest_header(cfg, policy_version),
            "observation": {
                "kind": "victim_state",
                "shape": list(shape),
                "doc": "uint8 state planes built online from the topics (envs/victim/online.py)",
                "inputs": {
                    "rgb": f"uint8 panorama ({runtime_spec(vc)['rgbd']['height']}, "
                    f"{len(runtime_spec(vc)['panorama_yaws_deg'])} x {runtime_spec(vc)['rgbd']['width']}, 3)",
                    "depth": "float32 panorama (H, V x W, 1) metres",
                    "thermal": f"float32 ({THERMAL.height}, {THERMAL.width}, 1) Celsius at the head's pan and tilt",
                },
                "streams": ["depth", "rgb", "thermal"],
            },
            "action": {
                "mode": "viewpoint",
                "num_actions": vc.viewpoints,
                "head": {"pan": 0.0, "tilt": math.radians(THERMAL_TILT_DEG)},
                "viewpoint_pan_rad": [float(a) for a in viewpoint_angles(vc.viewpoints, vc.span_deg)],
                "doc": "action i -> PanTiltCommand(pan=viewpoint_pan_rad[i], tilt=head.tilt) at a path position",
            },
            "control_rate_hz": dc.control_rate_hz or CONTROL_RATE_HZ,
            "command_rate_hz": dc.command_rate_hz,
            "max_frame_age_s": dc.max_frame_age_s,
            "config_sha256": B.config_hash(clean),
            "config_redacted": redacted,
            "source_checkpoint": source,
            "victim": {
                "settings": dataclasses.asdict(vc),
                "runtime": runtime_spec(vc),
                "segmentation": {"file": SEGMENTATION, "source": str(seg_path), "sha256": B.sha256_file(seg_path)},
            },
            "onnx": None,
            "onnx_skipped": "victim search bundles carry TorchScript only",
        }
        B.write_manifest(tmp, manifest, files, environ)
    return manifest


# --- the pilot's mode ---


def check_bundle(manifest: dict[str, Any], cfg: Config) -> None:
    """ValueError naming every way this bundle does not fit this code and robot."""
    from lookout.envs.victim.online import runtime_spec, spec_mismatch

    v = manifest.get("victim")
    if not isinstance(v, dict) or "runtime" not in v or SEGMENTATION not in manifest.get("files", {}):
        raise ValueError("a victim_search bundle needs the manifest's 'victim' section and segmentation.pt")
    problems = spec_mismatch(v["runtime"], runtime_spec(cfg.victim))
    rc = cfg.robot
    pans = manifest["action"]["viewpoint_pan_rad"]
    tilt = float(manifest["action"]["head"]["tilt"])
    if min(pans) < rc.pan_min_rad or max(pans) > rc.pan_max_rad:
        problems.append(
            f"viewpoints span pan {min(pans):.2f}..{max(pans):.2f} rad, the head {rc.pan_min_rad}..{rc.pan_max_rad}"
        )
    if not rc.tilt_min_rad <= tilt <= rc.tilt_max_rad:
        problems.append(f"thermal tilt {tilt:.2f} rad is outside the head's {rc.tilt_min_rad}..{rc.tilt_max_rad}")
    if problems:
        raise ValueError("bundle does not fit: " + "; ".join(problems))


def victim_pilot_factory(manifest: dict[str, Any], bundle: str | Path, cfg: Config) -> Callable[..., Pilot]:
    """Check the bundle (ValueError on a mismatch, before anything moves), load S_theta / S_psi and
    return a constructor with Pilot's signature."""
    from lookout.envs.victim.online import OnlineMap
    from lookout.envs.victim.segmentation import SegModels

    check_bundle(manifest, cfg)
    models = SegModels()
    models.load_state_dict(torch.load(Path(bundle) / SEGMENTATION, weights_only=True))
    models.theta.eval()
    models.psi.eval()
    vc = cfg.victim

    def make(*args: Any, **kw: Any) -> VictimPilot:
        return VictimPilot(*args, online_map=OnlineMap(vc, models), **kw)

    return make


class _PathDrive:
    """Stands in for Pilot's ActionMap: the base follows the path, there is no speed to reset."""

    def reset(self) -> None:
        pass


class VictimPilot(Pilot):
    """Pilot mode of victim search: one thermal viewpoint per path position (module docstring)."""

    def __init__(
        self,
        manifest: dict[str, Any],
        model: Callable[..., torch.Tensor],
        dc: DeployConfig,
        drive: Publisher,
        head: Publisher,
        status: Publisher,
        *,
        online_map: Any,
        wall_clock: Callable[[], float] = time.time,
        notify: Callable[[str], object] = lambda _: None,
    ):
        super().__init__(manifest, model, dc, drive, head, status, wall_clock=wall_clock, notify=notify)
        self.map = online_map
        self.K, self.N = self.map.K, self.map.N
        self.pans = [float(a) for a in manifest["action"]["viewpoint_pan_rad"]]
        self.tilt = float(manifest["action"]["head"]["tilt"])
        self.step_m = float(manifest["victim"]["runtime"]["path_step_m"])
        self.k, self.prev = 0, self.N // 2  # the head starts at the middle viewpoint, like the env
        self.phase = "start"
        self.since = 0.0  # wall time the current phase's wait began
        self.seq: list[int] = []
        self.coverage = self.map.report()
        self.origin: tuple[float, float, float] | None = None

    def _action_map(self, layout: dict[str, Any]) -> Any:
        return _PathDrive()

    def _status_extra(self) -> dict[str, Any]:
        return {
            "positions_done": len(self.seq),
            "voxels_mapped": self.coverage["voxels_mapped"],
            "voxels_covered": self.coverage["voxels_covered"],
            "dh_estimate": self.coverage["dh_estimate"],
            "viewpoints": np.array(self.seq, np.int64),
        }

    def _aim(self, viewpoint: int) -> None:
        cmd = PanTiltCommand(
            incarnation=self.incarnation, seq=self.head_seq, stamp=self.wall(), pan=self.pans[viewpoint], tilt=self.tilt
        )
        self.pub_head.put(codec.encode(cmd))
        self.head_seq += 1

    def _decide(self) -> None:
        """One tick of the loop (at the manifest's control rate, only while frames are fresh)."""
        d, h, now = self.drive, self.head_state, self.wall()
        self.command = (0.0, 0.0)
        if d is None or h is None:
            return  # no odometry or head state yet: stand still
        if self.phase == "start":
            self._aim(self.prev)
            self.phase = "drive"
        if self.phase == "drive":
            err = self.k * self.step_m - d.x
            if abs(err) > POS_TOL_M or abs(d.linear) > STILL_MPS:
                speed = 0.0 if abs(err) <= POS_TOL_M else min(MAX_SPEED_MPS, max(MIN_SPEED_MPS, SPEED_GAIN * abs(err)))
                self.command = (math.copysign(speed, err), max(-0.5, min(0.5, -2.0 * d.yaw - 1.5 * d.y)))
                return
            self.phase, self.since = "map", now
        if self.phase == "map":
            rgb, depth = self.frames["rgb"], self.frames["depth"]
            if rgb is None or depth is None or min(rgb.stamp, depth.stamp) <= self.since:
                return  # wait for a panorama taken after the stop
            state = self.map.arrive(self.k, self.prev, rgb.rgb, depth.image, d.x, d.y, d.yaw)
            with torch.no_grad():
                q = self.model(torch.from_numpy(state)[None])
            self.action = self.map.clamp(self.prev, int(q.argmax(dim=1)[0]))
            self.decisions += 1
            self._aim(self.action)
            self.phase, self.since = "aim", now
        if self.phase == "aim":
            there = (
                h.stamp > self.since
                and abs(h.pan - self.pans[self.action]) < HEAD_TOL_RAD
                and abs(h.tilt - self.tilt) < HEAD_TOL_RAD
                and abs(h.pan_velocity) < 1e-3
            )
            if not there:
                return
            self.phase, self.since = "measure", now
        if self.phase == "measure":
            th = self.frames["thermal"]
            if th is None or th.stamp <= self.since:
                return  # a thermal frame taken with the head there
            self.map.cover(d.x, d.y, d.yaw, h.pan, th.image[:, :, 0])
            self.seq.append(self.action)
            self.prev, self.k = self.action, self.k + 1
            self.coverage = self.map.report()
            log.info(
                "position %d: viewpoint %d (pan %.2f rad), voxels mapped %d covered %d, dH estimate %.2f nats",
                self.k - 1,
                self.action,
                h.pan,
                self.coverage["voxels_mapped"],
                self.coverage["voxels_covered"],
                self.coverage["dh_estimate"],
            )
            self.phase = "drive" if self.k < self.K else "done"
            if self.phase == "done":
                log.info("path done: viewpoints %s", self.seq)
