"""``lookout sdm teach`` and ``lookout sdm repeat``: view-sequence navigation (Mendes, Coimbra and
Crisostomo; lookout.deploy.view_nav) on the robot topics, so the same processes drive
``lookout sim --set env.task=routes`` or the bridge.

``lookout sdm teach --robot-id R --route NAME --memory M`` reads ``robot/<id>/camera/rgb`` and
``robot/<id>/cmd/drive`` (whoever drives: a person with a joystick, a scripted teacher). Teaching
starts at the first drive command that moves the robot and ends ``--idle-s`` after the last one
(or on SIGINT / SIGTERM, or after ``--duration``). Each new camera frame taken while a fresh
command moves the robot is a taught view. Its motion label is the motion character nearest the
commanded yaw rate. The route is taught into the memory at ``M`` by
:class:`~lookout.deploy.view_routes.RouteTeacher`, with connection points to the routes already
there. The file holds the memory, the route names, the connections, the graph (node-link JSON)
and the radius. An existing file is validated first. A route name already taught, a radius that
disagrees with the file's, a file that does not load, or a route with no views is an error, and
the file is left as it was. Saves are atomic (:meth:`ViewMemory.save`).

``lookout sdm repeat --robot-id R --memory M --goal L2[:end] [--start L1[:start]]`` plans over the
taught graph and follows it with :class:`~lookout.deploy.view_nav.Navigator`, one read per new
camera frame. Without ``--start`` the start is the stored view nearest the first live frame. It
publishes :class:`~lookout.messages.DriveCommand` on ``robot/<id>/cmd/drive`` and
:class:`~lookout.messages.ViewNavStatus` on ``robot/<id>/sdm/status``. The safety rules are the
pilot's: :class:`ViewPilot` is a :class:`~lookout.deploy.pilot.Pilot`, so commands carry its
incarnation and increasing ``seq``, the current command is re-sent at ``sdm.command_rate_hz``,
and on a missing or stale frame (``sdm.max_frame_age_s``) it stops commanding, so the robot's
watchdog stops the robot. On LOST or ARRIVED it sends one zero command and stops commanding. It
exits 0 on ARRIVED, 3 on LOST, 0 on a signal or ``--duration``.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import networkx as nx
import numpy as np

from lookout import codec, keys
from lookout.config import Config, DeployConfig, SdmConfig
from lookout.deploy import view_memory as vm
from lookout.deploy.pilot import MAX_FRAME_BYTES, Pilot, RobotLink
from lookout.deploy.view_nav import Navigator, motion_rates
from lookout.deploy.view_routes import Connection, RouteTeacher, build_graph, plan, resolve
from lookout.envs.routes import motion_index, view_of
from lookout.lifecycle import StopFlag
from lookout.messages import CameraFrame, DriveCommand, ViewNavStatus
from lookout.transport import Latest, Publisher, ZenohBus

log = logging.getLogger("lookout.sdm")

#: a drive command older than this when a frame arrives does not label it (the robot may have stopped)
COMMAND_FRESH_S = 0.5
MAX_COMMAND_BYTES = 4096
MOVING_MPS = 1e-3
LINGER_S = 1.0  # after ARRIVED / LOST: keep reporting this long before exiting


# --- the memory file: memory + route names + connections + graph + radius ---


def graph_json(graph: nx.DiGraph) -> dict[str, Any]:
    return {
        "nodes": [list(n) for n in graph.nodes],
        "edges": [
            [list(a), list(b), float(d.get("weight", 1.0)), d.get("kind", "")] for a, b, d in graph.edges(data=True)
        ],
    }


def load_taught(path: str | Path) -> tuple[vm.ViewMemory, dict[str, int], list[Connection], dict[str, Any]]:
    """A taught memory file: the memory, route name -> sequence id, the connections, the extra.
    MemoryFileError on anything that does not fit."""
    mem, extra = vm.load(path)
    try:
        routes = {str(k): int(v) for k, v in extra.get("routes", {}).items()}
        conns = [Connection.from_json(c) for c in extra.get("connections", [])]
    except (AttributeError, TypeError, ValueError) as e:
        raise vm.MemoryFileError(f"{path}: bad routes or connections ({e})") from None
    unknown = set(mem.sequences()) - set(routes.values())
    if unknown:
        raise vm.MemoryFileError(f"{path}: sequences {sorted(unknown)} have no route name")
    return mem, routes, conns, extra


def save_taught(
    path: str | Path,
    mem: vm.ViewMemory,
    routes: dict[str, int],
    conns: list[Connection],
    taught: dict[str, Any],
) -> nx.DiGraph:
    graph = build_graph(mem, conns)
    mem.save(
        path,
        {
            "routes": routes,
            "connections": [c.to_json() for c in conns],
            "graph": graph_json(graph),
            "radius": mem.radius,
            "taught": taught,
        },
    )
    return graph


# --- teach ---


class Teaching:
    """One route being taught from raw messages (no Zenoh, no threads): ``on_command`` and
    ``on_frame`` with the monotonic time; ``done(now)`` once the teacher stopped moving."""

    def __init__(self, teacher: RouteTeacher, sdm: SdmConfig, idle_s: float):
        self.teacher, self.sdm, self.idle_s = teacher, sdm, idle_s
        self.command: DriveCommand | None = None
        self.command_at = -math.inf
        self.last_moving = -math.inf
        self.started = False
        self.last_frame = -1
        self.t0_ms: int | None = None
        self.frames = self.rejected = 0
        self.events: list[str] = []

    def on_command(self, data: bytes, now: float) -> None:
        try:
            cmd = codec.decode(data, DriveCommand, max_bytes=MAX_COMMAND_BYTES)
        except codec.DecodeError as e:
            self.rejected += 1
            log.warning("rejected a drive command: %s", e)
            return
        self.command, self.command_at = cmd, now
        if abs(cmd.linear) > MOVING_MPS or abs(cmd.angular) > MOVING_MPS:
            self.last_moving = now
            if not self.started:
                log.info("teaching: the robot moves, views are taught from now")
            self.started = True

    def on_frame(self, data: bytes, now: float) -> None:
        try:
            frame = codec.decode(data, CameraFrame, max_bytes=MAX_FRAME_BYTES)
            if frame.rgb is None:
                raise codec.DecodeError("field", "rgb frame without its image")
        except codec.DecodeError as e:
            self.rejected += 1
            log.warning("rejected a camera frame: %s", e)
            return
        if frame.seq == self.last_frame or self.command is None or now - self.command_at > COMMAND_FRESH_S:
            return
        if now - self.last_moving > COMMAND_FRESH_S:
            return  # standing still: nothing to teach
        self.last_frame = frame.seq
        ms = int(round(frame.stamp * 1000))
        if self.t0_ms is None:
            self.t0_ms = ms
        motion = vm.MOTIONS[motion_index(self.command.angular, self.sdm)]
        event = self.teacher.observe(view_of(frame.rgb, vm.IMAGE_SHAPE), max(0, ms - self.t0_ms), motion)
        self.frames += 1
        if event:
            self.events.append(event)
            log.info("connection point %s at taught frame %d", event, self.frames - 1)

    def done(self, now: float) -> bool:
        return self.started and now - self.last_moving > self.idle_s


def _teach_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--route", required=True, help="name of the route being taught (letters, digits, '_', '-')")
    p.add_argument("--memory", required=True, help="memory file (.npz): created, or extended by this route")
    p.add_argument("--idle-s", type=float, default=2.0, help="the route ends this long after the last moving command")
    p.add_argument(
        "--duration", type=float, default=0.0, help="stop after this many seconds (0 = until idle or signalled)"
    )


def teach_main(argv: Sequence[str]) -> int:
    from lookout.flags import parse_config, setup_logging

    args, cfg = parse_config("sdm teach", argv, _teach_args, description="teach one route into a view memory")
    setup_logging("sdm-teach")
    sdm = cfg.sdm

    def fail(why: str) -> int:
        log.error("%s", why)
        print(f"lookout sdm teach: {why}", flush=True)
        return 1

    try:
        keys._check(args.route, "route name")
    except ValueError as e:
        return fail(str(e))
    path = Path(args.memory)
    if path.exists():
        try:
            mem, routes, conns, _ = load_taught(path)
        except vm.MemoryFileError as e:
            return fail(f"refusing to extend it: {e}")
        if args.route in routes:
            return fail(f"route {args.route!r} is already taught in {path} (teach it under another name)")
        if sdm.radius > 0 and abs(sdm.radius - mem.radius) > 1e-9:
            return fail(f"sdm.radius {sdm.radius} disagrees with the file's radius {mem.radius}")
    else:
        if sdm.radius <= 0:
            return fail("a new memory needs sdm.radius > 0 (lookout eval sdm-nav reports the calibrated radius)")
        mem = vm.ViewMemory(
            sdm.radius,
            min_locations=sdm.min_locations,
            alpha=sdm.alpha,
            spread=sdm.spread,
            write_radius=sdm.radius * sdm.write_fraction,
        )
        routes, conns = {}, []
    seq = max(routes.values(), default=0) + 1
    teacher = RouteTeacher.from_config(mem, seq, sdm)
    teaching = Teaching(teacher, sdm, args.idle_s)
    rid = cfg.robot.robot_id
    log.info("teaching route %r (sequence %d) on robot %s into %s, radius %.2f", args.route, seq, rid, path, mem.radius)
    stop = StopFlag()
    bus = ZenohBus(cfg.transport.router_endpoint, cfg.transport.connect_timeout_s)
    try:
        frames, commands = Latest(), _Queue()
        bus.subscribe(keys.robot_camera(rid, "rgb"), frames)
        bus.subscribe(keys.robot_cmd_drive(rid), commands)
        t0 = time.monotonic()
        while not stop:
            now = time.monotonic()
            if (args.duration and now - t0 >= args.duration) or teaching.done(now):
                break
            for data in commands.take():
                teaching.on_command(data, now)
            item = frames.take()
            if item is not None:
                teaching.on_frame(item[1], time.monotonic())
            stop.wait(0.01)
    finally:
        bus.close()
    if teaching.frames == 0:
        return fail(
            f"no views taught for {args.route!r} (no frames while a drive command moved the robot); nothing written"
        )
    teacher.finish()
    conns = conns + teacher.connections
    routes = {**routes, args.route: seq}
    stored = int(len(mem.indices(seq)))
    try:
        graph = save_taught(path, mem, routes, conns, {args.route: {"frames": teaching.frames, "views_stored": stored}})
    except (OSError, MemoryError) as e:
        return fail(f"could not save {path}: {e}")
    log.info(
        "taught %r: %d frames, %d views stored, connections %s; memory %d locations, graph %d nodes %d edges; "
        "reads of the other routes: %d within the radius, longest in-order run %d views (%d connect), nearest %.2f",
        args.route,
        teaching.frames,
        stored,
        [c.kind for c in teacher.connections] or "none",
        len(mem),
        graph.number_of_nodes(),
        graph.number_of_edges(),
        teacher.other_hits,
        teacher.best_run,
        teacher.connect_hits,
        teacher.nearest_other,
    )
    print(
        f"taught {args.route}: {teaching.frames} frames, {stored} views stored, "
        f"connections {''.join(c.kind for c in teacher.connections) or 'none'}, radius {mem.radius:.2f} -> {path}",
        flush=True,
    )
    return 0


class _Queue:
    """A bounded subscriber callback that keeps every message (drive commands: each one counts)."""

    def __init__(self, limit: int = 1000):
        import threading

        self.lock, self.items, self.limit = threading.Lock(), [], limit

    def __call__(self, key: str, data: bytes) -> None:
        with self.lock:
            if len(self.items) < self.limit:
                self.items.append(bytes(data))

    def take(self) -> list[bytes]:
        with self.lock:
            out, self.items = self.items, []
        return out


# --- repeat ---


class ViewPilot(Pilot):
    """The navigator driving a robot with the pilot's rules (module docstring). Decides once per
    new camera frame; ``navigator_for(view)`` makes the navigator at the first one (the start may
    depend on it)."""

    def __init__(
        self,
        navigator_for: Callable[[np.ndarray], Navigator],
        radius: float,
        cfg: Config,
        drive: Publisher,
        head: Publisher,
        status: Publisher,
        *,
        wall_clock: Callable[[], float] = time.time,
        notify: Callable[[str], object] = lambda _: None,
    ):
        sdm = cfg.sdm
        manifest = {  # what Pilot reads of a bundle's manifest: the rates, the rgb stream, a level head
            "control_rate_hz": cfg.robot.camera_rate_hz,
            "observation": {"streams": ["rgb"]},
            "action": {
                "mode": "absolute",
                "table": [(sdm.speed_mps, r) for r in motion_rates(sdm).values()],
                "head": {"pan": 0.0, "tilt": 0.0},
            },
            "policy_version": 0,
        }
        dc: DeployConfig = dataclasses.replace(
            cfg.deploy, command_rate_hz=sdm.command_rate_hz, max_frame_age_s=sdm.max_frame_age_s
        )
        super().__init__(manifest, _no_model, dc, drive, head, status, wall_clock=wall_clock, notify=notify)
        self.navigator_for, self.radius = navigator_for, radius
        self.nav: Navigator | None = None
        self.last_frame = -1
        self.nav_state = ""  # FOLLOWING | SWITCHING | LOST | ARRIVED once deciding
        self.switched = False  # a SWITCHING since the last report
        self.final = ""  # LOST or ARRIVED
        self.final_reason = ""
        self.seq_now = self.index_now = -1
        self.distance = -1.0
        self.status_seq = 0

    def _decide(self) -> None:
        frame = self.frames.get("rgb")
        if self.final or frame is None or frame.rgb is None or frame.seq == self.last_frame:
            return  # keep the current command until a new view
        self.last_frame = frame.seq
        view = view_of(frame.rgb, vm.IMAGE_SHAPE)
        if self.nav is None:
            try:
                self.nav = self.navigator_for(view)
            except ValueError as e:
                self._finish("LOST", f"no plan: {e}")
                return
            log.info("plan %s", self.nav.plan_text)
        d = self.nav.step(view)
        self.decisions += 1
        self.seq_now, self.index_now = d.seq, d.index
        self.distance = float(d.distance) if math.isfinite(d.distance) else -1.0
        self.nav_state = d.state
        self.switched |= d.state == "SWITCHING"
        if d.state in ("LOST", "ARRIVED"):
            self._finish(d.state, d.reason)
            return
        self.command = (d.linear, d.angular)

    def _finish(self, state: str, reason: str) -> None:
        self.final, self.final_reason, self.nav_state = state, reason, state
        self.command = None
        if self.sent:
            self._send_drive(0.0, 0.0)  # stop now rather than at the watchdog
        log.info("%s: %s", state, reason)
        self.notify(f"STATUS={state.lower()}: {reason}")

    def _publish_status(self, state: str, reason: str) -> None:
        if self.final:
            state, reason = self.final, self.final_reason
        elif state == "HOLDING" or not self.nav_state:  # Pilot's HOLDING: no fresh frame (or stopped)
            state, reason = "HOLDING", reason or "waiting for the first view"
        else:
            state, reason = ("SWITCHING" if self.switched else self.nav_state), ""
        self.switched = False
        self.pub_status.put(
            codec.encode(
                ViewNavStatus(
                    stamp=self.wall(),
                    status_seq=self.status_seq,
                    state=state,
                    seq=max(self.seq_now, -1),
                    index=max(self.index_now, -1),
                    distance=min(max(self.distance, -1.0), 255.0),
                    radius=self.radius,
                    leg=self.nav.leg if self.nav is not None else 0,
                    plan=self.nav.plan_text if self.nav is not None else "",
                    reason=reason[:500],
                    reads=self.nav.reads if self.nav is not None else 0,
                    commands_sent=self.sent,
                    frames_rejected=self.rejected,
                )
            )
        )
        self.status_seq += 1


def _no_model(*_: Any) -> Any:
    raise RuntimeError("ViewPilot decides with its navigator, not a policy")


def navigator_factory(
    mem: vm.ViewMemory, routes: dict[str, int], conns: list[Connection], cfg: Config, goal: str, start: str | None
) -> Callable[[np.ndarray], Navigator]:
    """The start (``start`` or the stored view nearest the first live one), the plan, the navigator.
    ValueError for a goal or start that is not taught, or no path."""
    graph = build_graph(mem, conns)
    goal_node = resolve(goal, routes, mem)
    start_node = resolve(start, routes, mem) if start else None

    def make(view: np.ndarray) -> Navigator:
        s = start_node
        if s is None:
            r = mem.read(view)
            if r is None:
                raise ValueError("the memory is empty")
            s = (r.seq, r.index)
            log.info("start: the stored view nearest the first live one, %s (distance %.2f)", s, r.distance)
        return Navigator(mem, plan(graph, s, goal_node), cfg.sdm, fov_deg=cfg.routes.fov_deg)

    return make


def _repeat_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--memory", required=True, help="memory file written by lookout sdm teach")
    p.add_argument("--goal", required=True, help="ROUTE[:end|:start|:INDEX] (ROUTE alone: its end)")
    p.add_argument(
        "--start", default=None, help="ROUTE[:start|:end|:INDEX] (default: the view nearest the first frame)"
    )
    p.add_argument(
        "--duration", type=float, default=0.0, help="stop after this many seconds (0 = until done or signalled)"
    )


def repeat_main(argv: Sequence[str]) -> int:
    from lookout.deploy.systemd import Watchdog, sd_notify
    from lookout.flags import parse_config, setup_logging

    args, cfg = parse_config("sdm repeat", argv, _repeat_args, description="follow taught views to a goal")
    setup_logging("sdm-repeat")
    try:
        mem, routes, conns, _ = load_taught(args.memory)
        if cfg.sdm.radius > 0:
            mem.radius = cfg.sdm.radius
        if args.start is None and args.goal.partition(":")[0] not in routes:
            raise ValueError(f"unknown route {args.goal!r}; taught: {', '.join(sorted(routes)) or 'none'}")
        make_nav = navigator_factory(mem, routes, conns, cfg, args.goal, args.start)
        if args.start:  # plan now: a goal it cannot reach is an error before anything moves
            plan(build_graph(mem, conns), resolve(args.start, routes, mem), resolve(args.goal, routes, mem))
    except (vm.MemoryFileError, ValueError) as e:
        log.error("%s", e)
        print(f"lookout sdm repeat: {e}", flush=True)
        return 1
    rid = cfg.robot.robot_id
    if 1.0 / cfg.sdm.command_rate_hz >= cfg.robot.watchdog_timeout_s:
        log.warning("sdm.command_rate_hz %.1f re-sends slower than the robot's watchdog", cfg.sdm.command_rate_hz)
    log.info(
        "repeat on robot %s: memory %s (%d locations, routes %s, radius %.2f), goal %s, start %s",
        rid,
        args.memory,
        len(mem),
        routes,
        mem.radius,
        args.goal,
        args.start or "nearest view",
    )
    stop = StopFlag()
    watchdog = Watchdog()
    with RobotLink(cfg, rid, ["rgb"]) as link:
        status = link.bus.publisher(keys.robot_sdm_status(rid), block=False)
        pilot = ViewPilot(make_nav, mem.radius, cfg, link.drive, link.head, status, notify=sd_notify)
        t0 = time.monotonic()
        ended: float | None = None
        watchdog.ready(f"robot {rid}, sdm repeat to {args.goal}")
        try:
            while not stop:
                now = time.monotonic()
                if args.duration and now - t0 >= args.duration:
                    break
                if pilot.final and ended is None:
                    ended = now
                if ended is not None and now - ended >= LINGER_S:
                    break
                link.deliver(pilot)
                wake = pilot.step(now)
                watchdog()
                stop.wait(max(0.0, min(wake - time.monotonic(), 0.02)))
        finally:
            pilot.stop(stop.reason or pilot.final or "duration")
    return 3 if pilot.final == "LOST" else 0
