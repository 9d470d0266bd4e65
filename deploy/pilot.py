"""``lookout pilot --bundle B --robot-id R``: the exported policy driving a robot.

Reads ``robot/<id>/camera/*`` (the streams the observation needs) and ``robot/<id>/state/drive``;
writes ``robot/<id>/cmd/drive``, ``robot/<id>/cmd/pan_tilt`` and ``robot/<id>/pilot/status``.

It decides at the manifest's control rate (the rate the policy was trained at) and re-sends the
current command at ``deploy.command_rate_hz`` so the robot's watchdog stays fed. When a frame it
needs is missing or older than ``deploy.max_frame_age_s`` it stops commanding (the bridge's or sim
twin's watchdog then stops the robot) and says why in the log and in its status. On a clean stop it
sends one zero drive command. Under systemd it notifies READY=1 and WATCHDOG=1 from the loop.

:class:`Pilot` holds all of that logic and knows nothing of Zenoh or threads: it takes raw message
bytes and the time (``step(now)``, plus an injected wall clock for stamps and frame ages), so unit
tests drive it with a fake clock; :class:`RobotLink` is the Zenoh session; :func:`main` wires them.
"""

from __future__ import annotations

import argparse
import logging
import math
import time
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch

from lookout import codec, keys
from lookout.config import Config, DeployConfig
from lookout.deploy import bundle as B
from lookout.deploy.systemd import Watchdog, sd_notify
from lookout.gate import new_incarnation
from lookout.lifecycle import StopFlag
from lookout.messages import CameraFrame, DriveCommand, DriveState, PanTiltCommand, PanTiltState, PilotStatus
from lookout.transport import Latest, Publisher, ZenohBus

log = logging.getLogger("lookout.pilot")

MAX_FRAME_BYTES = 32 * 2**20
MAX_STATE_BYTES = 4096
STATUS_PERIOD_S = 0.2
LOG_PERIOD_S = 5.0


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


class Pilot:
    """The policy driving one robot, with the pilot's safety rules. Not thread-safe: one loop feeds
    it (``on_frame``, ``on_state``) and calls ``step(now)`` with the monotonic time; it publishes
    through the three publishers it is given."""

    def __init__(
        self,
        manifest: dict[str, Any],
        model: Callable[..., torch.Tensor],
        dc: DeployConfig,
        drive: Publisher,
        head: Publisher,
        status: Publisher,
        *,
        wall_clock: Callable[[], float] = time.time,
        notify: Callable[[str], object] = lambda _: None,
    ):
        self.manifest, self.model, self.dc = manifest, model, dc
        self.pub_drive, self.pub_head, self.pub_status = drive, head, status
        self.wall, self.notify = wall_clock, notify
        self.decide_period = 1.0 / float(manifest["control_rate_hz"])
        self.command_period = 1.0 / dc.command_rate_hz
        self.streams = list(manifest["observation"]["streams"])
        self.actions = self._action_map(manifest["action"])
        self.head = (float(manifest["action"]["head"]["pan"]), float(manifest["action"]["head"]["tilt"]))
        self.policy_version = int(manifest["policy_version"])
        self.incarnation = new_incarnation()  # a restarted pilot is heard at once (lookout.gate)
        self.frames: dict[str, CameraFrame | None] = {s: None for s in self.streams}
        self.drive: DriveState | None = None
        self.head_state: PanTiltState | None = None
        self.drive_seq = self.head_seq = self.decisions = self.sent = self.rejected = 0
        self.action = -1
        self.command: tuple[float, float] | None = None  # (linear, angular) of the current decision; None while holding
        self.reason = "starting"
        self.next_decision = self.next_command = self.next_status = -math.inf
        self.next_log: float | None = None
        self._empty = torch.zeros((1, 1, 1), dtype=torch.float32)  # stands in for streams the observation does not use

    # --- inputs ---

    def on_frame(self, stream: str, data: bytes) -> None:
        """A camera message: kept when it is the newest of its stream, counted when it does not decode."""
        try:
            frame = codec.decode(data, CameraFrame, max_bytes=MAX_FRAME_BYTES)
            if (frame.rgb is None) if stream == "rgb" else (frame.image is None):
                raise codec.DecodeError("field", f"{stream} frame without its image")
        except codec.DecodeError as e:
            self.rejected += 1
            log.warning("rejected a %s frame: %s", stream, e)
            return
        old = self.frames.get(stream)
        if old is None or frame.stamp >= old.stamp:
            self.frames[stream] = frame

    def on_state(self, data: bytes) -> None:
        try:
            self.drive = codec.decode(data, DriveState, max_bytes=MAX_STATE_BYTES)
        except codec.DecodeError:
            pass  # odometry is only logged

    def on_head_state(self, data: bytes) -> None:
        try:
            self.head_state = codec.decode(data, PanTiltState, max_bytes=MAX_STATE_BYTES)
        except codec.DecodeError:
            pass

    def _action_map(self, layout: dict[str, Any]) -> ActionMap:
        """How a decision becomes a drive command (a task mode may replace it)."""
        return ActionMap(layout)

    def _status_extra(self) -> dict[str, Any]:
        """Task-specific PilotStatus fields (victim search: coverage)."""
        return {}

    # --- the loop ---

    def step(self, now: float) -> float:
        """Everything due at monotonic time ``now``; returns when the next thing falls due."""
        self._check_frames(now)
        if not self.reason and now >= self.next_decision:
            self.next_decision = max(self.next_decision + self.decide_period, now)
            self._decide()
            self.next_command = now
        # re-send the current decision, feeding the robot's watchdog
        if self.command is not None and now >= self.next_command:
            self.next_command = max(self.next_command + self.command_period, now)
            self._send_drive(*self.command)
        if now >= self.next_status:
            self.next_status = now + STATUS_PERIOD_S
            self._publish_status("HOLDING" if self.reason else "COMMANDING", self.reason)
        if self.next_log is None:
            self.next_log = now + LOG_PERIOD_S
        elif now >= self.next_log:
            self.next_log = now + LOG_PERIOD_S
            odo = (
                ""
                if self.drive is None
                else (f", odometry x={self.drive.x:.2f} y={self.drive.y:.2f} v={self.drive.linear:.2f}")
            )
            log.info(
                "decisions %d, commands %d, action %d, frames rejected %d%s%s",
                self.decisions,
                self.sent,
                self.action,
                self.rejected,
                odo,
                f", holding: {self.reason}" if self.reason else "",
            )
        return min(
            self.next_decision if not self.reason else math.inf,
            self.next_command if self.command is not None else math.inf,
            self.next_status,
        )

    def _check_frames(self, now: float) -> None:
        """Stale or missing frames: stop commanding (the robot's watchdog stops it)."""
        why = hold_reason(self.frames, self.wall(), self.dc.max_frame_age_s)
        if why.split(":")[0] != self.reason.split(":")[0]:  # log changes of kind, not of the age
            if why:
                log.warning("holding (not commanding; the robot's watchdog stops it): %s", why)
            else:
                log.info("frames fresh: commanding")
                self.next_decision = now  # decide at once on fresh frames, never resend an old decision
                self.actions.reset()  # the robot stood still: speed-change tasks start from their start speed
            self.notify(f"STATUS={'holding: ' + why if why else 'commanding'}")
        self.reason = why
        if why:
            self.command = None

    def _decide(self) -> None:
        def tensor(stream: str, field: str) -> torch.Tensor:
            frame = self.frames.get(stream)  # decoded arrays are read-only views of the message: copy
            return torch.from_numpy(getattr(frame, field).copy()) if frame is not None else self._empty

        with torch.no_grad():
            q = self.model(tensor("rgb", "rgb"), tensor("depth", "image"), tensor("thermal", "image"))
        self.action = int(q.argmax(dim=1)[0])
        self.command = self.actions(self.action)
        self.decisions += 1
        self.pub_head.put(
            codec.encode(
                PanTiltCommand(
                    incarnation=self.incarnation,
                    seq=self.head_seq,
                    stamp=self.wall(),
                    pan=self.head[0],
                    tilt=self.head[1],
                )
            )
        )
        self.head_seq += 1

    def _send_drive(self, linear: float, angular: float) -> None:
        self.pub_drive.put(
            codec.encode(
                DriveCommand(
                    incarnation=self.incarnation, seq=self.drive_seq, stamp=self.wall(), linear=linear, angular=angular
                )
            )
        )
        self.drive_seq += 1
        self.sent += 1

    def _publish_status(self, state: str, reason: str) -> None:
        self.pub_status.put(
            codec.encode(
                PilotStatus(
                    stamp=self.wall(),
                    state=state,
                    reason=reason,
                    policy_version=self.policy_version,
                    decisions=self.decisions,
                    commands_sent=self.sent,
                    action=self.action,
                    frames_rejected=self.rejected,
                    **self._status_extra(),
                )
            )
        )

    def stop(self, why: str) -> None:
        """A clean stop: one zero drive command (instead of waiting for the robot's watchdog) when
        it commanded at all, and a final HOLDING status."""
        if self.sent:
            self._send_drive(0.0, 0.0)
        self.command = None
        self._publish_status("HOLDING", f"pilot stopped: {why}")
        log.info("pilot stopping (%s): decisions %d, commands %d", why, self.decisions, self.sent)


class RobotLink:
    """The pilot's Zenoh session: the newest message per camera stream and of the drive state in,
    its three publishers out. A context manager: the session is closed on exit, after the last
    messages had a moment to leave."""

    def __init__(self, cfg: Config, robot_id: str, streams: Sequence[str]):
        self.cfg, self.robot_id, self.streams = cfg, robot_id, list(streams)

    def __enter__(self) -> RobotLink:
        rid = self.robot_id
        self.bus = ZenohBus(self.cfg.transport.router_endpoint, self.cfg.transport.connect_timeout_s)
        try:
            self._frames = {s: Latest() for s in self.streams}
            for s, latest in self._frames.items():
                self.bus.subscribe(keys.robot_camera(rid, s), latest)
            self._state, self._head_state = Latest(), Latest()
            self.bus.subscribe(keys.robot_state_drive(rid), self._state)
            self.bus.subscribe(keys.robot_state_pan_tilt(rid), self._head_state)
            self.drive = self.bus.publisher(keys.robot_cmd_drive(rid), block=False)
            self.head = self.bus.publisher(keys.robot_cmd_pan_tilt(rid), block=False)
            self.status = self.bus.publisher(keys.robot_pilot_status(rid), block=False)
        except BaseException:
            self.bus.close()
            raise
        return self

    def deliver(self, pilot: Pilot) -> None:
        """Hand what arrived since the last call to ``pilot`` (on the caller's thread). The
        backstop: a message whose handling raises is counted (``handler_errors``) and dropped."""
        for s, latest in self._frames.items():
            item = latest.take()
            if item is not None:
                self._handle(pilot.on_frame, s, item[1])
        item = self._state.take()
        if item is not None:
            self._handle(pilot.on_state, item[1])
        item = self._head_state.take()
        if item is not None:
            self._handle(pilot.on_head_state, item[1])

    handler_errors = 0

    def _handle(self, fn: Callable[..., None], *args: Any) -> None:
        try:
            fn(*args)
        except Exception:
            self.handler_errors += 1
            if self.handler_errors <= 10 or self.handler_errors % 100 == 0:
                log.exception("dropped a message whose handling failed (%d so far)", self.handler_errors)

    def __exit__(self, *exc: object) -> None:
        time.sleep(0.1)  # let the last messages leave
        self.bus.close()


def _pilot_factory(manifest: dict[str, Any], bundle: str | Path, cfg: Config) -> Callable[..., Pilot]:
    """The Pilot class for the bundle's task: victim search has its own mode (deploy/victim_pilot.py),
    which checks the bundle's runtime settings against this code first (ValueError on a mismatch)."""
    if manifest["task"] != "victim_search":
        return Pilot
    from lookout.deploy.victim_pilot import victim_pilot_factory

    return victim_pilot_factory(manifest, bundle, cfg)


def _args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--bundle", required=True, help="bundle folder written by lookout export")
    p.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (0 = until signalled)")


def main(argv: Sequence[str]) -> int:
    from lookout.flags import add_config_args, process_config, setup_logging

    parser = argparse.ArgumentParser(prog="lookout pilot", description=__doc__.splitlines()[0])
    _args(parser)
    add_config_args(parser)
    args = parser.parse_args(list(argv))
    if args.config is None:  # the bundle's resolved config, unless the robot has its own
        args.config = str(Path(args.bundle) / B.CONFIG)
    cfg = process_config("pilot", args)  # mutual TLS as the pilot where the robot has credentials
    setup_logging("pilot")
    torch.set_num_threads(1)
    try:
        manifest, model = load_policy(args.bundle)
        make_pilot = _pilot_factory(manifest, args.bundle, cfg)
    except ValueError as e:  # a bundle this code cannot run: say why, move nothing
        log.error("refusing bundle %s: %s", args.bundle, e)
        print(f"lookout pilot: {e}", flush=True)
        return 1
    robot_id = cfg.robot.robot_id  # --robot-id: the shared shortcut
    dc = cfg.deploy
    if 1.0 / dc.command_rate_hz >= cfg.robot.watchdog_timeout_s:
        log.warning(
            "deploy.command_rate_hz %.1f re-sends slower than the robot's watchdog (%.2f s): it will stop "
            "between commands",
            dc.command_rate_hz,
            cfg.robot.watchdog_timeout_s,
        )
    streams = list(manifest["observation"]["streams"])
    log.info(
        "pilot robot %s: %s policy v%d, streams %s, decide %.2f Hz, command %.1f Hz, frames stale after %.2f s "
        "(bundle %s, code %s)",
        robot_id,
        manifest["task"],
        manifest["policy_version"],
        streams,
        float(manifest["control_rate_hz"]),
        dc.command_rate_hz,
        dc.max_frame_age_s,
        Path(args.bundle).resolve(),
        Path(__file__).resolve().parent,
    )

    stop = StopFlag()
    watchdog = Watchdog()
    with RobotLink(cfg, robot_id, streams) as link:
        pilot = make_pilot(manifest, model, dc, link.drive, link.head, link.status, notify=sd_notify)
        t0 = time.monotonic()
        watchdog.ready(f"robot {robot_id}, policy v{manifest['policy_version']}")
        try:
            while not stop:
                now = time.monotonic()
                if args.duration and now - t0 >= args.duration:
                    break
                link.deliver(pilot)
                wake = pilot.step(now)
                watchdog()
                # frames arrive without waking the loop: look again within 20 ms
                stop.wait(max(0.0, min(wake - time.monotonic(), 0.02)))
        finally:
            pilot.stop(stop.reason or "duration")
    return 0
