"""The navigator's pieces (deploy/view_nav.py): the sign of the drift correction, LOST after the
configured reads out of the radius, switching legs where the next leg reads in radius."""

from __future__ import annotations

import numpy as np

from lookout.config import SdmConfig
from lookout.deploy.view_memory import ViewMemory
from lookout.deploy.view_nav import Navigator, best_shift, drift_correction

SHAPE = (64, 80)


def scene(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.kron(rng.integers(0, 256, (8, 20)), np.ones((8, 4))).astype(np.uint8)


def test_drift_correction_sign():
    stored = scene()
    # the scene 3 px further right (the robot turned left of the taught heading): turn right
    live = np.roll(stored, 3, axis=1)
    s = best_shift(live, stored, 8)
    assert s == 3
    assert drift_correction(s, 80, 40.0, 1.0) < 0
    s = best_shift(np.roll(stored, -4, axis=1), stored, 8)
    assert s == -4 and drift_correction(s, 80, 40.0, 1.0) > 0
    assert best_shift(stored, stored, 8) == 0 and drift_correction(0, 80, 40.0, 1.0) == 0.0


def test_lost_after_reads_out_of_radius_and_switching():
    sdm = SdmConfig(lost_reads=3, arrive_s=0.0)  # these views are 0.1 s apart: all "near the goal"
    mem = ViewMemory(radius=10.0)
    a = [scene(k) for k in range(3)]
    b = [scene(10 + k) for k in range(3)]
    for i, v in enumerate(a):
        mem.append(v, 1, i, 100 * i, "4")
    for i, v in enumerate(b):
        mem.append(v, 2, i, 100 * i, "5")
    nav = Navigator(mem, [(1, 0, 2), (2, 0, 2)], sdm)
    assert nav.step(a[0]).state == "FOLLOWING"
    assert nav.step(a[2]).state == "FOLLOWING" and nav.cur == 2
    d = nav.step(b[0])  # at the end of leg 1 the next leg's first view reads in radius
    assert d.state == "SWITCHING" and d.seq == 2 and d.linear > 0
    far = scene(99)
    assert nav.step(far).state == "FOLLOWING"  # 1 and 2 reads out of the radius: still going
    assert nav.step(far).state == "FOLLOWING"
    d = nav.step(far)
    assert d.state == "LOST" and d.linear == 0.0 and d.angular == 0.0  # never drives blind
    assert "no taught view lies within the radius" in d.reason  # the scene changed, or off the routes
    assert nav.step(b[1]).state == "LOST"  # stays stopped


def test_lost_says_where_a_view_outside_the_window_reads():
    sdm = SdmConfig(lost_reads=3, window_back=2, window_ahead=8)
    mem = ViewMemory(radius=10.0)
    a = [scene(k) for k in range(12)]
    for i, v in enumerate(a):
        mem.append(v, 1, i, 1000 * i, "4")
    nav = Navigator(mem, [(1, 0, 11)], sdm)
    assert nav.step(a[0]).state == "FOLLOWING"
    for _ in range(2):  # view 10 lies beyond the window (0..8): out of the radius there
        assert nav.step(a[10]).state == "FOLLOWING"
    d = nav.step(a[10])
    assert d.state == "LOST" and d.linear == 0.0
    assert "within the radius at route 1 view 10, off the stretch" in d.reason


def test_reads_leaving_the_radius_at_the_goals_last_views_arrive():
    """Within sdm.arrive_s taught seconds of the goal view, reads out of the radius mean the robot
    is at the goal (views change fast there), not lost; further back they are LOST."""
    mem = ViewMemory(radius=10.0)
    a = [scene(k) for k in range(6)]
    for i, v in enumerate(a):
        mem.append(v, 1, i, 1000 * i, "4")  # 1 s apart
    far = scene(99)
    for arrive_s, want in ((1.0, "ARRIVED"), (0.5, "LOST")):
        nav = Navigator(mem, [(1, 0, 5)], SdmConfig(lost_reads=1, arrive_s=arrive_s))
        for v in a[:5]:
            assert nav.step(v).state == "FOLLOWING"
        assert nav.cur == 4  # 1 taught second before the goal view
        assert nav.step(far).state == want


def test_shift_tolerant_read_recognises_a_turned_view_and_returns_its_shift():
    mem = ViewMemory(radius=10.0)
    views = [scene(k) for k in range(4)]
    for i, v in enumerate(views):
        mem.append(v, 1, i, 100 * i, "4")
    turned = np.roll(views[2], 5, axis=1)  # the robot pointing left of the taught heading
    plain = mem.read(turned, seq=1)
    assert plain is not None and not plain.in_radius  # a plain L1 read loses the place
    r = mem.read(turned, seq=1, max_shift=8)
    assert r is not None and r.in_radius and r.index == 2 and r.distance == 0.0 and r.shift == 5
    assert drift_correction(r.shift, 80, 40.0, 1.0) < 0  # and turns back right
    d, s = mem.shifted_distances(views[1], np.arange(len(mem)), 8)
    assert d[1] == 0.0 and s[1] == 0 and (d[[0, 2, 3]] > 10.0).all()
    # the distance at shift s equals a brute-force mean over the central columns
    live = np.roll(views[3], -3, axis=1)
    d, s = mem.shifted_distances(live, np.array([3]), 8)
    brute = np.abs(live[:, 8:72].astype(int) - views[3][:, 8 - s[0] : 72 - s[0]].astype(int)).mean()
    assert s[0] == -3 and d[0] == brute == 0.0


def test_trimmed_read_ignores_an_occluder_in_part_of_the_view():
    mem = ViewMemory(radius=10.0)
    views = [scene(k) for k in range(4)]
    for i, v in enumerate(views):
        mem.append(v, 1, i, 100 * i, "4")
    occluded = np.roll(views[1], 2, axis=1)
    occluded[:, 50:62] = 255  # a car parked in 12 of the 64 compared columns, after teaching
    assert not mem.read(occluded, seq=1, max_shift=8).in_radius
    r = mem.read(occluded, seq=1, max_shift=8, trim=0.25)
    assert r.in_radius and r.index == 1 and r.shift == 2 and r.distance == 0.0
    assert not mem.read(scene(50), seq=1, max_shift=8, trim=0.25).in_radius  # another place still is not


def test_timed_runs_the_motion_of_the_taught_time_and_corrects_from_the_view_passed():
    """sdm.timed: the motion executed is that of the stored view whose taught stretch holds the
    taught time reached (the last view passed, at its nearest read, plus the reads since), not
    the recalled view's; the correction's shift is the passed view's at its nearest read."""
    mem = ViewMemory(radius=10.0)
    # pixel noise, not blocks: only the true shift aligns the views (blocks tie under the trim)
    v = [np.random.default_rng(20 + k).integers(0, 256, SHAPE).astype(np.uint8) for k in range(3)]
    for i, (img, m) in enumerate(zip(v, "462", strict=True)):
        mem.append(img, 1, i, 1000 * i, m)  # 1 s apart, motions 4 (straight), 6 (left), 2 (right)
    legs = [(1, 0, 2)]

    def run(sdm: SdmConfig, frames: list[np.ndarray]) -> list[float]:
        nav = Navigator(mem, legs, sdm)
        return [nav.step(f).angular for f in frames]

    sdm = SdmConfig(timed=True, frame_period_s=0.1, arrive_s=0.0)
    rates = {m: (int(m) - 4) * sdm.turn_step_rps for m in "462"}
    live1 = np.roll(v[1], 3, axis=1)  # at view 1 the scene is 3 px right: pointing 3 px left
    frames = [v[0]] * 3 + [live1] * 8 + [v[2]]
    got = run(sdm, frames)
    # reads 1-3 at view 0 (nearest at read 1); from read 4 view 1 is recalled: view 0 was passed
    # at read 1, so the taught time is 300 ms at read 4 -> view 0's motion, not view 1's
    assert got[3] == rates["4"]
    assert got[9] == rates["4"]  # read 10: 900 ms
    assert got[10] == rates["6"]  # read 11: 1000 ms, view 1's stretch (still recalling view 1)
    # read 12 recalls view 2 (shift 0): view 1 was passed at read 4 (its nearest, shift +3), so
    # the taught time is 1000 + 800 ms -> view 1's motion, corrected by view 1's +3 px
    assert abs(got[11] - (rates["6"] + drift_correction(3.0, 80, 40.0, sdm.drift_gain))) < 1e-9
    # without it, each read runs the recalled view's own motion and shift
    plain = run(SdmConfig(frame_period_s=0.1, arrive_s=0.0), frames)
    assert plain[3] == rates["6"] + drift_correction(3.0, 80, 40.0, 2.0)
    assert plain[11] == rates["2"]
