"""``lookout pilot --bundle B --robot-id R``: the exported policy driving a robot.

Reads ``robot/<id>/camera/*`` (the streams the observation needs) and ``robot/<id>/state/drive``;
writes ``robot/<id>/cmd/drive``, ``robot/<id>/cmd/pan_tilt`` and ``robot/<id>/pilot/status``.

It decides at the manifest's control rate (the rate the policy was trained at) and re-sends the
current command at ``deploy.command_rate_hz`` so the robot's watchdog stays fed. When a frame it
needs is missing or older than ``deploy.max_frame_age_s`` it stops commanding (the bridge's or sim
twin's watchdog then stops the robot) and says why in the log and in its status. On a clean stop it
sends one zero drive command. Under systemd it notifies READY=1 and WATCHDOG=1 from the loop.
"""

from __future__ import annotations

import argparse
import logging
import math
import time
import warnings
from pathlib import Path
from typing import Any, Sequence

import torch

from lookout.deploy import bundle as B
from lookout.deploy.systemd import Watchdog, sd_notify
from lookout import codec, keys
from lookout.lifecycle import Every, StopFlag
from lookout.messages import CameraFrame, DriveCommand, DriveState, PanTiltCommand, PilotStatus
from lookout.transport import Latest, ZenohBus

log = logging.getLogger("lookout.pilot")

MAX_FRAME_BYTES = 32 * 2**20
MAX_STATE_BYTES = 4096
STATUS_PERIOD_S = 0.2


class ActionMap:
    """Discrete action -> (linear m/s, angular rad/s), from the manifest's action layout."""

    def __init__(self, layout: dict[str, Any]):
        self.mode = layout["mode"]
        self.table = [(float(a), float(b)) for a, b in layout["table"]]
        if self.mode not in ("absolute", "speed_delta"):
            raise ValueError(f"unknown action mode {self.mode!r}")
        self.speed_range = tuple(layout.get("speed_range", (0.0, 0.0)))
        self.start_speed = float(layout.get("start_speed", 0.0))
        self.speed = self.start_speed

    def reset(self) -> None:
        self.speed = self.start_speed

    def __call__(self, action: int) -> tuple[float, float]:
        first, angular = self.table[action]
        if self.mode == "absolute":
            return first, angular
        lo, hi = self.speed_range
        self.speed = min(max(self.speed + first, lo), hi)
        return self.speed, angular


def hold_reason(frames: dict[str, CameraFrame | None], now: float, max_age_s: float) -> str:
    """'' when every needed frame is present and fresh, else why not."""
    for stream, frame in frames.items():
        if frame is None:
            return f"no {stream} frame yet"
        age = now - frame.stamp
        if age > max_age_s:
            return f"{stream} frame stale: {age:.2f} s > {max_age_s:.2f} s"
        if age < -max_age_s:
            return f"{stream} frame stamped {-age:.2f} s in the future (clock skew?)"
    return ""


def load_policy(bundle: str | Path) -> tuple[dict[str, Any], torch.jit.ScriptModule]:
    manifest = B.verify(bundle)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", FutureWarning)
        model = torch.jit.load(str(Path(bundle) / B.POLICY_TS), map_location="cpu")
    return manifest, model.eval()


def _args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--bundle", required=True, help="bundle folder written by lookout export")
    p.add_argument("--robot-id", help="the <id> in robot/<id>/... (default: robot.robot_id)")
    p.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (0 = until signalled)")


def main(argv: Sequence[str]) -> int:
    from lookout.flags import add_config_args, config_from_args, setup_logging

    parser = argparse.ArgumentParser(prog="lookout pilot", description=__doc__.splitlines()[0])
    _args(parser)
    add_config_args(parser)
    args = parser.parse_args(list(argv))
    if args.config is None:  # the bundle's resolved config, unless the robot has its own
        args.config = str(Path(args.bundle) / B.CONFIG)
    cfg = config_from_args(args)
    setup_logging("pilot")
    torch.set_num_threads(1)
    manifest, model = load_policy(args.bundle)
    robot_id = args.robot_id or cfg.robot.robot_id
    dc = cfg.deploy
    decide_period = 1.0 / float(manifest["control_rate_hz"])
    command_period = 1.0 / dc.command_rate_hz
    if command_period >= cfg.robot.watchdog_timeout_s:
        log.warning("deploy.command_rate_hz %.1f re-sends slower than the robot's watchdog (%.2f s): it will stop "
                    "between commands", dc.command_rate_hz, cfg.robot.watchdog_timeout_s)
    streams = list(manifest["observation"]["streams"])
    actions = ActionMap(manifest["action"])
    head = manifest["action"]["head"]
    log.info("pilot robot %s: %s policy v%d, streams %s, decide %.2f Hz, command %.1f Hz, frames stale after %.2f s "
             "(bundle %s, code %s)", robot_id, manifest["task"], manifest["policy_version"], streams, 1 / decide_period,
             dc.command_rate_hz, dc.max_frame_age_s, Path(args.bundle).resolve(), Path(__file__).resolve().parent)

    # --- wiring: the robot keys this process reads and writes ---
    bus = ZenohBus(cfg.transport.router_endpoint, cfg.transport.connect_timeout_s)
    frame_in = {s: Latest() for s in streams}
    for s in streams:
        bus.subscribe(keys.robot_camera(robot_id, s), frame_in[s])
    state_in = Latest()
    bus.subscribe(keys.robot_state_drive(robot_id), state_in)
    pub_drive = bus.publisher(keys.robot_cmd_drive(robot_id), block=False)
    pub_head = bus.publisher(keys.robot_cmd_pan_tilt(robot_id), block=False)
    pub_status = bus.publisher(keys.robot_pilot_status(robot_id), block=False)

    stop = StopFlag()
    watchdog = Watchdog()
    frames: dict[str, CameraFrame | None] = {s: None for s in streams}
    empty = torch.zeros((1, 1, 1), dtype=torch.float32)  # stands in for streams the observation does not use
    seq = decisions = sent = rejected = 0
    action, command = -1, None  # command: (linear, angular) of the current decision; None while holding
    reason, drive = "starting", None
    next_decision = next_command = time.monotonic()
    status_due, log_due = Every(STATUS_PERIOD_S, start_due=True), Every(5.0)
    t0 = time.monotonic()
    watchdog.ready(f"robot {robot_id}, policy v{manifest['policy_version']}")
    try:
        while not stop:
            mono = time.monotonic()
            if args.duration and mono - t0 >= args.duration:
                break

            # --- receive: newest frame per stream, newest drive state ---
            for s, latest in frame_in.items():
                item = latest.take()
                if item is None:
                    continue
                try:
                    frame = codec.decode(item[1], CameraFrame, max_bytes=MAX_FRAME_BYTES)
                    if (frame.rgb is None) if s == "rgb" else (frame.image is None):
                        raise codec.DecodeError("field", f"{s} frame without its image")
                except codec.DecodeError as e:
                    rejected += 1
                    log.warning("rejected a %s frame: %s", s, e)
                    continue
                old = frames[s]
                if old is None or frame.stamp >= old.stamp:
                    frames[s] = frame
            item = state_in.take()
            if item is not None:
                try:
                    drive = codec.decode(item[1], DriveState, max_bytes=MAX_STATE_BYTES)
                except codec.DecodeError:
                    pass

            # --- freshness: stale or missing frames -> stop commanding ---
            now = time.time()
            why = hold_reason(frames, now, dc.max_frame_age_s)
            if why.split(":")[0] != reason.split(":")[0]:  # log changes of kind, not of the age
                if why:
                    log.warning("holding (not commanding; the robot's watchdog stops it): %s", why)
                else:
                    log.info("frames fresh: commanding")
                    next_decision = mono  # decide at once on fresh frames, never resend an old decision
                    actions.reset()  # the robot stood still: speed-change tasks start from their start speed
                sd_notify(f"STATUS={'holding: ' + why if why else 'commanding'}")
            reason = why
            if reason:
                command = None

            # --- decide ---
            if not reason and mono >= next_decision:
                next_decision = max(next_decision + decide_period, mono)
                rgb = frames.get("rgb")
                depth, thermal = frames.get("depth"), frames.get("thermal")
                with torch.no_grad():  # (decoded arrays are read-only views of the message: copy)
                    q = model(torch.from_numpy(rgb.rgb.copy()) if rgb is not None else empty,  # type: ignore[union-attr]
                              torch.from_numpy(depth.image.copy()) if depth is not None else empty,  # type: ignore[union-attr]
                              torch.from_numpy(thermal.image.copy()) if thermal is not None else empty)  # type: ignore[union-attr]
                action = int(q.argmax(dim=1)[0])
                command = actions(action)
                decisions += 1
                pub_head.put(codec.encode(PanTiltCommand(seq=decisions, stamp=time.time(), pan=float(head["pan"]),
                                                         tilt=float(head["tilt"]))))
                next_command = mono

            # --- command: re-send the current decision, feeding the robot's watchdog ---
            if command is not None and mono >= next_command:
                next_command = max(next_command + command_period, mono)
                pub_drive.put(codec.encode(DriveCommand(seq=seq, stamp=time.time(), linear=command[0],
                                                        angular=command[1])))
                seq += 1
                sent += 1

            # --- status, systemd watchdog, log ---
            if status_due():
                pub_status.put(codec.encode(PilotStatus(
                    stamp=time.time(), state="HOLDING" if reason else "COMMANDING", reason=reason,
                    policy_version=int(manifest["policy_version"]), decisions=decisions, commands_sent=sent,
                    action=action, frames_rejected=rejected)))
            watchdog()
            if log_due():
                odo = "" if drive is None else f", odometry x={drive.x:.2f} y={drive.y:.2f} v={drive.linear:.2f}"
                log.info("decisions %d, commands %d, action %d, frames rejected %d%s%s", decisions, sent, action,
                         rejected, odo, f", holding: {reason}" if reason else "")

            wake = min(next_decision if not reason else math.inf, next_command if command else math.inf,
                       mono + STATUS_PERIOD_S)
            stop.wait(max(0.0, min(wake - time.monotonic(), 0.02)))
    finally:
        if sent:  # a clean stop: say so at once instead of waiting for the watchdog
            pub_drive.put(codec.encode(DriveCommand(seq=seq, stamp=time.time(), linear=0.0, angular=0.0)))
        pub_status.put(codec.encode(PilotStatus(
            stamp=time.time(), state="HOLDING", reason=f"pilot stopped: {stop.reason or 'duration'}",
            policy_version=int(manifest["policy_version"]), decisions=decisions, commands_sent=sent, action=action,
            frames_rejected=rejected)))
        log.info("pilot stopping (%s): decisions %d, commands %d", stop.reason or "duration", decisions, sent)
        time.sleep(0.1)  # let the last messages leave
        bus.close()
    return 0
