"""The robot processes' logic without Zenoh (deploy/view_robot.py): teaching from raw drive
commands and frames, the repeat's pilot rules (incarnation, increasing seq, hold on stale frames,
one zero command on LOST, then silence), and memory files that are refused, never overwritten."""

from __future__ import annotations

import numpy as np

from lookout import codec
from lookout.config import Config, SdmConfig
from lookout.deploy.view_memory import ViewMemory
from lookout.deploy.view_nav import Navigator
from lookout.deploy.view_robot import Teaching, ViewPilot, load_taught, save_taught, teach_main
from lookout.deploy.view_routes import RouteTeacher
from lookout.envs.routes import view_of
from lookout.messages import CameraFrame, DriveCommand, ViewNavStatus


def scene(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    grey = np.kron(rng.integers(0, 256, (8, 20)), np.ones((8, 4))).astype(np.uint8)
    return np.repeat(grey[:, :, None], 3, axis=2)


def frame(seq: int, rgb: np.ndarray, stamp: float) -> bytes:
    return codec.encode(CameraFrame(stream="rgb", seq=seq, stamp=stamp, rgb=rgb))


def cmd(seq: int, linear: float, angular: float) -> bytes:
    return codec.encode(DriveCommand(incarnation=1, seq=seq, stamp=0.0, linear=linear, angular=angular))


class Pub:
    def __init__(self) -> None:
        self.items: list[bytes] = []

    def put(self, data: bytes) -> None:
        self.items.append(data)

    def has_subscribers(self) -> bool:
        return True


def test_teaching_labels_frames_while_moving_and_ends_when_idle():
    sdm = SdmConfig()
    mem = ViewMemory(10.0)
    t = Teaching(RouteTeacher(mem, 1), sdm, idle_s=1.0)
    t.on_frame(frame(0, scene(0), 0.0), 0.0)  # no command yet: not taught
    assert t.frames == 0 and not t.done(0.0)
    t.on_command(cmd(0, 0.3, 2 * sdm.turn_step_rps), 0.1)
    for k in range(1, 6):
        t.on_frame(frame(k, scene(k), 0.1 * k), 0.1 * k + 0.05)
    t.on_frame(frame(5, scene(5), 0.5), 0.6)  # the same frame again: once
    assert t.frames == 5
    assert mem.read(scene(1)[:, :, 0]).motion == "6"  # two turn steps left of straight (4)
    assert not t.done(0.5) and t.done(1.2)


def _memory() -> tuple[ViewMemory, list]:
    mem = ViewMemory(10.0)
    for i in range(4):
        mem.append(view_of(scene(i)), 1, i, 100 * i, "4")  # as the pilot sees the frame
    return mem, [(1, 0, 3)]


def test_repeat_commands_with_incarnation_holds_on_stale_frames_and_stops_when_lost():
    cfg = Config()
    cfg.sdm.arrive_s = 0.0  # the test route's views are 0.1 s apart
    mem, legs = _memory()
    clock = [100.0]
    drive, head, status = Pub(), Pub(), Pub()
    p = ViewPilot(
        lambda view: Navigator(mem, legs, cfg.sdm), mem.radius, cfg, drive, head, status, wall_clock=lambda: clock[0]
    )
    p.step(0.0)
    st = codec.decode(status.items[-1], ViewNavStatus, max_bytes=1 << 20)
    assert st.state == "HOLDING" and not drive.items
    now = 0.0
    for k in range(3):  # fresh frames of the taught route: FOLLOWING, commands
        now += 0.25
        clock[0] += 0.25
        p.on_frame("rgb", frame(k, scene(k), clock[0]))
        p.step(now)
    sent = [codec.decode(d, DriveCommand, max_bytes=4096) for d in drive.items]
    assert sent and {c.incarnation for c in sent} == {p.incarnation}
    assert [c.seq for c in sent] == list(range(len(sent)))
    assert sent[-1].linear == cfg.sdm.speed_mps
    st = codec.decode(status.items[-1], ViewNavStatus, max_bytes=1 << 20)
    assert st.state == "FOLLOWING" and st.seq == 1 and st.plan == "1:0-3"
    # frames stop: after max_frame_age_s nothing is sent, the status says HOLDING
    n = len(drive.items)
    for _ in range(5):
        now += 0.25
        clock[0] += 0.25
        p.step(now)
    assert len(drive.items) <= n + 2  # re-sends until the frame is stale, then silence
    n = len(drive.items)
    now += 0.5
    clock[0] += 0.5
    p.step(now)
    assert len(drive.items) == n
    assert codec.decode(status.items[-1], ViewNavStatus, max_bytes=1 << 20).state == "HOLDING"
    # unknown views: LOST after sdm.lost_reads, one zero command, then silence
    for k in range(cfg.sdm.lost_reads + 2):
        now += 0.25
        clock[0] += 0.25
        p.on_frame("rgb", frame(10 + k, scene(50 + k), clock[0]))
        p.step(now)
    assert p.final == "LOST"
    last = codec.decode(drive.items[-1], DriveCommand, max_bytes=4096)
    assert last.linear == 0.0 and last.angular == 0.0
    n = len(drive.items)
    for _ in range(4):
        now += 0.25
        clock[0] += 0.25
        p.on_frame("rgb", frame(100 + _, scene(1), clock[0]))
        p.step(now)
    assert len(drive.items) == n
    assert codec.decode(status.items[-1], ViewNavStatus, max_bytes=1 << 20).state == "LOST"


def test_taught_file_round_trip_and_refusals(tmp_path):
    mem, _ = _memory()
    path = tmp_path / "m.npz"
    save_taught(path, mem, {"L1": 1}, [], {})
    mem2, routes, conns, extra = load_taught(path)
    assert routes == {"L1": 1} and conns == [] and len(mem2) == 4 and extra["graph"]["edges"]
    before = path.read_bytes()
    # the route is taught already, or a radius disagrees: refused before connecting, file untouched
    assert teach_main(["--route", "L1", "--memory", str(path)]) == 1
    assert teach_main(["--route", "L2", "--memory", str(path), "--set", "sdm.radius=3"]) == 1
    assert path.read_bytes() == before
    bad = tmp_path / "bad.npz"
    bad.write_bytes(before[: len(before) // 2])
    assert teach_main(["--route", "L2", "--memory", str(bad)]) == 1
    assert bad.read_bytes() == before[: len(before) // 2]
    # a new memory needs a radius
    assert teach_main(["--route", "L1", "--memory", str(tmp_path / "new.npz")]) == 1
    assert not (tmp_path / "new.npz").exists()
