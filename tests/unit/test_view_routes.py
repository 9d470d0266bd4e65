"""Connection points while teaching (3 hits on distinct views in order connect, 2 do not; 3 misses split) and the planner on
a hand-made graph (deploy/view_routes.py); which side of AB the urban_changed car stands on (envs/routes.py)."""

from __future__ import annotations

from dataclasses import replace

import networkx as nx
import numpy as np
import pytest

from lookout.config import SdmConfig
from lookout.deploy.view_memory import ViewMemory
from lookout.deploy.view_routes import (
    Connection,
    RouteTeacher,
    build_graph,
    legs_of,
    plan,
    resolve,
)
from lookout.envs.routes import route_pair

SHAPE = (64, 80)


def views(n: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, SHAPE, dtype=np.uint8) for _ in range(n)]


def teach(mem: ViewMemory, seq: int, frames: list[np.ndarray]) -> tuple[RouteTeacher, list[str]]:
    t = RouteTeacher(mem, seq)
    events = [t.observe(f, timestamp=100 * k, motion="4") for k, f in enumerate(frames)]
    t.finish()
    return t, events


def route1() -> tuple[ViewMemory, list[np.ndarray]]:
    mem = ViewMemory(radius=10.0)
    v = views(10, seed=1)
    teach(mem, 1, v)
    return mem, v


def test_three_consecutive_hits_connect_and_three_misses_split():
    mem, v = route1()
    w = views(8, seed=2)
    t, events = teach(mem, 2, [w[0], w[1], v[3], v[4], v[5], v[6], v[7], w[2], w[3], w[4], w[5]])
    assert events == ["", "", "", "", "A", "", "", "", "", "B", ""]
    a, b = t.connections
    assert a == Connection("A", (2, 1), (1, 3), 2)  # from L2's last stored view to the first match
    assert b == Connection("B", (1, 7), (2, 3), 7)  # from the last match to L2's first view after
    # the shared stretch v3..v6 is not stored again (index 2 is the gap that stands for it); its
    # last frame v7 is L2's first view after B (seen in the shared heading, before the paths part)
    assert set(mem.indices(2)) == {0, 1, 3, 4, 5, 6, 7}
    assert mem.read(v[7], seq=2).index == 3
    g = build_graph(mem, t.connections)
    assert not g.has_edge((2, 1), (2, 3))
    assert plan(g, (1, 0), (2, 6)) == [(1, 0, 7), (2, 3, 6)]
    assert plan(g, (2, 0), (1, 9)) == [(2, 0, 1), (1, 3, 9)]


def test_two_hits_do_not_connect_and_two_misses_do_not_split():
    mem, v = route1()
    w = views(8, seed=3)
    t, events = teach(mem, 2, [w[0], v[3], v[4], w[1], w[2], v[6], v[7], w[3]])
    assert "A" not in events and t.connections == []
    mem, v = route1()
    t, events = teach(mem, 2, [w[0], v[2], v[3], v[4], w[1], w[2], v[5], v[6], w[3]])
    assert events.count("A") == 1 and "B" not in events  # two misses, then back on route 1
    assert not t.learning


def test_hits_must_recall_distinct_views_in_order():
    # three frames that all recall the same view of route 1 (a robot standing, or a far wall seen
    # from a parallel path) are one view, not three: no connection
    mem, v = route1()
    w = views(8, seed=4)
    t, events = teach(mem, 2, [w[0], v[4], v[4], v[4], v[4], w[1], w[2]])
    assert "A" not in events and t.connections == []
    # hits that jump around route 1 are not a traversal of it: no connection
    mem, v = route1()
    t, events = teach(mem, 2, [w[0], v[8], v[2], v[6], v[0], w[1]])
    assert "A" not in events
    # a run that restarts on the out-of-order hit connects once it has three views in order
    mem, v = route1()
    t, events = teach(mem, 2, [w[0], v[8], v[2], v[3], v[4], w[1]])
    assert events[4] == "A" and t.connections[0].dst == (1, 2) and t.connections[0].frame == 2
    # a route passing the other way recalls route 1's views backwards, each within the window
    # behind the last: three distinct views, but not in order, so no connection
    mem, v = route1()
    t, events = teach(mem, 2, [w[0], v[7], v[6], v[5], v[6], w[1]])
    assert "A" not in events
    # a step back inside a forward run does not count, and does not break it
    mem, v = route1()
    t, events = teach(mem, 2, [w[0], v[3], v[4], v[3], v[5], w[1]])
    assert events[4] == "A" and t.connections[0].dst == (1, 3)


def test_a_route_taught_a_little_off_the_other_heading_still_connects():
    # route 2 drives route 1's stretch v3..v7 with the head turned 2 px (about 1 degree): a plain
    # read misses every view; the shipped teacher (RouteTeacher.from_config, sdm.teach_shift_px)
    # finds A there and B where it leaves
    w = views(8, seed=5)
    frames = [w[0], w[1], *(np.roll(f, 2, axis=1) for f in route1()[1][3:8]), w[2], w[3], w[4], w[5]]
    for sdm, want in ((SdmConfig(teach_shift_px=0), []), (SdmConfig(), ["A", "B"])):
        mem, _ = route1()
        t = RouteTeacher.from_config(mem, 2, sdm)
        events = [t.observe(f, timestamp=100 * k, motion="4") for k, f in enumerate(frames)]
        assert [e for e in events if e] == want, sdm.teach_shift_px
    assert t.connections[0].dst == (1, 3) and t.connections[1].src == (1, 7)


def test_detect_off_teaches_alone():
    mem, v = route1()
    t = RouteTeacher(mem, 2, detect=False)
    for f in v:
        assert t.observe(f, 0, "4") == ""
    t.finish()
    assert t.connections == [] and list(mem.indices(2)) == [0, 1]  # filtered: only start and goal
    t3 = RouteTeacher(mem, 3, detect=False, filtering=False)
    for f in v:
        t3.observe(f, 0, "4")
    assert len(mem.indices(3)) == len(v)


def test_planner_on_a_hand_graph():
    # two routes: 1: a-b-c-d-e; 2: p-q, joining 1 at b, leaving it after d to r-s; a detour costs more
    g = nx.DiGraph()
    for seq, i in ((1, 0), (1, 1), (1, 2), (1, 3), (2, 0), (2, 2)):
        g.add_edge((seq, i), (seq, i + 1), weight=1.0)
    g.add_edge((2, 1), (1, 1), weight=0.1)  # A
    g.add_edge((1, 3), (2, 2), weight=0.1)  # B
    g.add_edge((1, 0), (2, 3), weight=10.0)  # a long detour
    assert plan(g, (1, 0), (2, 3)) == [(1, 0, 3), (2, 2, 3)]
    assert plan(g, (2, 0), (1, 4)) == [(2, 0, 1), (1, 1, 4)]
    assert plan(g, (2, 0), (2, 3)) == [(2, 0, 1), (1, 1, 3), (2, 2, 3)]  # through the shared stretch
    with pytest.raises(ValueError, match="no taught path"):
        plan(g, (1, 4), (1, 0))
    with pytest.raises(ValueError, match="not a stored view"):
        plan(g, (9, 0), (1, 0))
    assert legs_of([(1, 0), (1, 1), (2, 5), (2, 6), (1, 9)]) == [(1, 0, 1), (2, 5, 6), (1, 9, 9)]


def test_resolve_route_names():
    mem, _ = route1()
    routes = {"L1": 1}
    assert resolve("L1", routes, mem) == (1, 9)
    assert resolve("L1:end", routes, mem) == (1, 9)
    assert resolve("L1:start", routes, mem) == (1, 0)
    assert resolve("L1:4", routes, mem) == (1, 4)
    for bad in ("L2", "L1:x", "L1:99"):
        with pytest.raises(ValueError):
            resolve(bad, routes, mem)


def test_occluder_side_tells_the_far_side_of_AB_from_L2s_approach():
    pair = route_pair("eval", 0, scenario="urban_changed")
    assert pair.occluder is not None
    u = (pair.B - pair.A) / np.linalg.norm(pair.B - pair.A)
    n = np.array([-u[1], u[0]])
    start_side = np.sign((pair.L2[0] - pair.A) @ n)
    mid = (pair.A + pair.B) / 2
    for sign, want in ((start_side, "approach"), (-start_side, "far")):
        pos = mid + sign * 0.75 * n
        moved = replace(pair, occluder=replace(pair.occluder, pos=(float(pos[0]), float(pos[1]))))
        assert moved.occluder_side() == want
    assert route_pair("eval", 0, scenario="country").occluder_side() is None
    # urban_changed parks the car on L2's approach side of AB, urban_blocked across AB from it, in
    # the same layout: the other obstacles and the textures are the urban scenario's
    for k in range(20):
        changed, blocked = (route_pair("eval", k, scenario=s) for s in ("urban_changed", "urban_blocked"))
        assert (changed.occluder_side(), blocked.occluder_side()) == ("approach", "far")
        urban = route_pair("eval", k, scenario="urban")
        assert changed.obstacles == blocked.obstacles == urban.obstacles
        assert changed.texture_seed == blocked.texture_seed == urban.texture_seed
