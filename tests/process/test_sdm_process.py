"""``lookout sdm teach`` and ``lookout sdm repeat`` as real processes against ``lookout sim`` (the
routes task) over a real Zenoh router.

A scripted teacher in the test (pure pursuit on the twin's odometry, commanding the motion
alphabet) drives the twin along L1, then along L2, while ``lookout sdm teach`` records each route
into one memory file. Then ``lookout sdm repeat --start L1:start --goal L2:end`` drives the robot
until it ends: its DriveCommands carry one incarnation and increasing seq, and its status goes
FOLLOWING (with the plan over both routes) -> SWITCHING -> ARRIVED within 0.5 m of L2's end (exit
0), with one zero command and then none. (Before views were equalised per region, the ending
depended on the frames' timing and LOST was accepted; since, 16 of 16 runs arrived, 0.02-0.21 m
from the end, one and two tests at a time: docs/view-sequence-nav.md.) A second repeat is
SIGKILLed while it commands, and the twin's watchdog stops the robot. Nothing is asserted on speed;
every wait is a condition with a timeout.
"""

from __future__ import annotations

import math
import signal
import threading
import time

import numpy as np
import pytest

from lookout import codec, keys
from lookout.config import Config
from lookout.deploy.view_robot import load_taught
from lookout.envs.routes import PurePursuit, RoutePair, motion_index, motion_rates, path_length, route_pair
from lookout.gate import new_incarnation
from lookout.messages import BridgeStatus, DriveCommand, DriveState, ViewNavStatus
from lookout.transport import ZenohBus

from helpers import Recorder, lookout_cmd, wait_until

pytestmark = [pytest.mark.process, pytest.mark.slow]

RID = "sdm1"
SEED = 0
SPEED = 0.3  # m/s, the eval's speed (at 0.6 the in-process repeat of this pair got LOST)
RADIUS = 5.26  # the country radius lookout eval sdm-nav calibrated (docs/view-sequence-nav.md)
SETS = [
    "--set",
    "env.task=routes",
    "--set",
    "routes.split=train",
    "--set",
    f"sdm.speed_mps={SPEED}",
    "--set",
    f"sdm.radius={RADIUS}",
]


class Teacher(threading.Thread):
    """Pure pursuit along ``path`` on the twin's odometry (from the route's start pose), sending
    the motion alphabet's yaw rates at 10 Hz as DriveCommands, until the path's end."""

    def __init__(self, bus: ZenohBus, path: np.ndarray, cfg: Config):
        super().__init__(daemon=True)
        self.pub = bus.publisher(keys.robot_cmd_drive(RID))
        self.path, self.cfg = path, cfg
        self.pose0 = RoutePair.start_pose(path)
        self.state: DriveState | None = None
        self.lock = threading.Lock()
        self.finished = threading.Event()
        self.abort = threading.Event()
        bus.subscribe(keys.robot_state_drive(RID), self._on_state)

    def _on_state(self, key: str, data: bytes) -> None:
        with self.lock:
            self.state = codec.decode(data, DriveState, max_bytes=4096)

    def pose(self) -> tuple[float, float, float] | None:
        with self.lock:
            s = self.state
        return None if s is None else odometry_pose(s, self.path)

    def run(self) -> None:
        sdm = self.cfg.sdm
        pp = PurePursuit(self.path, SPEED, max_rate=4 * sdm.turn_step_rps)
        rates = motion_rates(sdm)
        inc, seq = new_incarnation(), 0
        while not self.abort.wait(0.1):
            pose = self.pose()
            if pose is None:
                continue
            v, w, done = pp(*pose)
            if done:
                break
            m = motion_index(w, sdm)
            self.pub.put(
                codec.encode(DriveCommand(incarnation=inc, seq=seq, stamp=time.time(), linear=v, angular=rates[m]))
            )
            seq += 1
        self.pub.put(codec.encode(DriveCommand(incarnation=inc, seq=seq, stamp=time.time(), linear=0.0, angular=0.0)))
        self.finished.set()


def start_twin(procs, router: str, start: str, name: str):
    twin = procs.start(
        name,
        lookout_cmd(
            "sim", "--robot-id", RID, "--router", router, "--seed", str(SEED), *SETS, "--set", f"routes.start={start}"
        ),
    )
    return twin


def start_repeat(procs, router: str, memory, name: str):
    return procs.start(
        name,
        lookout_cmd(
            "sdm", "repeat", "--robot-id", RID, "--router", router, "--memory", str(memory),
            "--start", "L1:start", "--goal", "L2:end", *SETS,
        ),
    )  # fmt: skip


def odometry_pose(state: DriveState, path: np.ndarray) -> tuple[float, float, float]:
    """The twin's odometry (from the start pose of ``path``) in the arena's frame."""
    x0, y0, t0 = RoutePair.start_pose(path)
    c, n = math.cos(t0), math.sin(t0)
    return x0 + c * state.x - n * state.y, y0 + n * state.x + c * state.y, t0 + state.yaw


def teach_route(procs, router, bus, rec, name, memory, cfg, path) -> str:
    """The twin at the start of ``path``, lookout sdm teach, the scripted teacher along it; the
    teach process's log once it saved the route."""
    since = time.time()
    twin = start_twin(procs, router, name, f"sim-{name}")
    wait_until(lambda: rec.get(keys.robot_state_drive(RID), since), 60, lambda: "twin: " + twin.log()[-2000:])
    teach = procs.start(
        f"teach-{name}",
        lookout_cmd(
            "sdm", "teach", "--robot-id", RID, "--router", router, "--route", name,
            "--memory", str(memory), "--idle-s", "1.0", *SETS,
        ),
    )  # fmt: skip
    wait_until(lambda: "teaching route" in teach.log(), 30, lambda: teach.log()[-2000:])
    time.sleep(1.0)  # its subscriptions reach the router
    teacher = Teacher(bus, path, cfg)
    teacher.start()
    wait_until(teacher.finished.is_set, 60, "the teacher reaches the route's end")
    assert teach.wait(30) == 0, teach.log()[-3000:]
    log = teach.log()
    assert f"taught {name}" in log
    twin.stop()
    return log


@pytest.mark.timeout(420)
def test_teach_two_routes_repeat_arrives_and_the_watchdog_stops_a_killed_repeat(
    procs, router, tmp_path, record_property
):
    cfg = Config()
    cfg.sdm.speed_mps = SPEED
    pair = route_pair("train", SEED)
    memory = tmp_path / "routes.npz"
    bus = ZenohBus(router, timeout_s=20)
    rec = Recorder()
    k_status, k_drive, k_state, k_bridge = (
        keys.robot_sdm_status(RID),
        keys.robot_cmd_drive(RID),
        keys.robot_state_drive(RID),
        keys.robot_bridge_status(RID),
    )
    bus.subscribe(k_status, rec.handler(ViewNavStatus))
    bus.subscribe(k_drive, rec.handler(DriveCommand))
    bus.subscribe(k_state, rec.handler(DriveState))
    bus.subscribe(k_bridge, rec.handler(BridgeStatus))
    try:
        # --- teach L1 then L2, each on a twin started at the route's start ---
        logs = []
        for k, name in enumerate(("L1", "L2")):
            logs.append(teach_route(procs, router, bus, rec, name, memory, cfg, pair.route(name)))
            mem, routes, conns, extra = load_taught(memory)
            assert routes == dict(list({"L1": 1, "L2": 2}.items())[: k + 1])
            assert len(mem.indices(k + 1)) >= 5, extra
        kinds = [c.kind for c in conns]
        why = [ln.split("; ")[-1] for ln in logs[1].splitlines() if "reads of the other routes" in ln]
        record_property("figure", f"sdm teach over Zenoh: L2's connections {''.join(kinds)}; {''.join(why)}")
        # L2 joined L1: connection point A found over Zenoh (a string message: pytest prints it whole)
        assert "A" in kinds, f"{kinds}\n" + "\n".join(lg[-3000:] for lg in logs)
        assert extra["radius"] == pytest.approx(RADIUS) and extra["graph"]["edges"]

        # --- teaching twice under one name: refused, the file untouched ---
        before = memory.read_bytes()
        again = procs.start(
            "teach-again",
            lookout_cmd(
                "sdm", "teach", "--robot-id", RID, "--router", router, "--route", "L1", "--memory", str(memory), *SETS
            ),
        )
        assert again.wait(30) == 1 and "already taught" in again.log()
        assert memory.read_bytes() == before

        # --- repeat from the start of L1 to the end of L2 until it ends (ARRIVED or LOST) ---
        since = time.time()
        twin = start_twin(procs, router, "L1", "sim-repeat")
        wait_until(lambda: rec.get(k_state, since), 60, lambda: "twin state: " + twin.log()[-2000:])
        repeat = start_repeat(procs, router, memory, "repeat")
        sts = wait_until(
            lambda: [s for s in rec.get(k_status, since) if s.state == "FOLLOWING"][:1],
            40,
            lambda: "FOLLOWING status: " + repeat.log()[-3000:],
        )
        assert sts[0].plan.startswith("1:") and " 2:" in sts[0].plan, sts[0]  # L1 then L2
        cmds = wait_until(lambda: (c := rec.get(k_drive, since)) and len(c) >= 10 and c, 30, "10 drive commands")
        assert len({c.incarnation for c in cmds}) == 1
        seqs = [c.seq for c in cmds]
        assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
        final = wait_until(
            lambda: [s for s in rec.get(k_status, since) if s.state in ("LOST", "ARRIVED")][:1],
            4 * path_length(pair.route("L2")) / SPEED,
            lambda: "the repeat ends: " + repeat.log()[-3000:],
        )
        end = final[0].state
        assert end == "ARRIVED", f"{final[0]}\n{repeat.log()[-3000:]}"
        assert repeat.wait(20) == 0, repeat.log()[-3000:]
        x, y, _ = odometry_pose(rec.get(k_state, since)[-1], pair.route("L1"))
        goal = pair.route("L2")[-1]
        assert math.hypot(x - goal[0], y - goal[1]) <= 0.5, (x, y, goal)  # the end of L2
        states = [s.state for s in rec.get(k_status, since)]
        assert set(states) <= {"HOLDING", "FOLLOWING", "SWITCHING", "LOST", "ARRIVED"}, states
        order = [st for i, st in enumerate(states) if st != "HOLDING" and (i == 0 or states[i - 1] != st)]
        assert order[0] == "FOLLOWING" and "SWITCHING" in order and order[-1] == "ARRIVED", order
        assert order.index("SWITCHING") > 0  # FOLLOWING -> SWITCHING -> ARRIVED
        status_seqs = [s.status_seq for s in rec.get(k_status, since)]
        assert status_seqs == sorted(status_seqs)
        last = rec.get(k_drive, since)[-1]
        assert last.linear == 0.0 and last.angular == 0.0  # one zero command at the end
        n = len(rec.get(k_drive, since))
        time.sleep(0.5)
        assert len(rec.get(k_drive, since)) == n  # then nothing: it never drives blind
        twin.stop()

        # --- repeat again, SIGKILLed while it commands ---
        since = time.time()
        twin = start_twin(procs, router, "L1", "sim-kill")
        wait_until(lambda: rec.get(k_state, since), 60, lambda: "twin state: " + twin.log()[-2000:])
        repeat = start_repeat(procs, router, memory, "repeat-kill")
        wait_until(
            lambda: any(s.linear > 0.05 for s in rec.get(k_state, since)), 40, "the robot moves under the repeat"
        )

        # --- SIGKILL: the twin's watchdog stops the robot ---
        final = [s for s in rec.get(k_status, since) if s.state in ("LOST", "ARRIVED")]
        if not final:
            stops0 = max((b.watchdog_stops for b in rec.get(k_bridge, since)), default=0)
            repeat.send_signal(signal.SIGKILL)
            repeat.wait(10)
            killed = time.time()
            wait_until(
                lambda: any(b.watchdog_stops > stops0 for b in rec.get(k_bridge, killed)),
                20,
                lambda: "a watchdog stop: " + twin.log()[-2000:],
            )
            wait_until(
                lambda: (s := rec.get(k_state, killed)) and abs(s[-1].linear) < 1e-3, 20, "the robot stands still"
            )
            assert not rec.get(k_drive, killed + 0.5)  # nothing commands it any more
        else:
            pytest.fail(f"the repeat ended before the kill: {final[0]}")
    finally:
        bus.close()
