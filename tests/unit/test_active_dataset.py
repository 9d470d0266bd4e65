"""The generated homes and their views (envs/active_objects/homes.py, dataset.py): small sizes
(128 points per view, small images) so one home builds in a few seconds."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from lookout.envs.active_objects import dataset
from lookout.envs.active_objects.homes import GAP, MIN_OBJECTS, ROBOT_RADIUS, generate_home
from lookout.envs.active_objects.views import CLASSES, HOMES, MOVES, YAWS, HomeViews

SMALL = {"points_per_view": 128, "width": 48, "height": 36}


@pytest.fixture(scope="module")
def hv() -> HomeViews:
    return dataset.build_home_views(0, 1, grid_step=0.5, **SMALL)


def _arrays(h: HomeViews) -> dict[str, np.ndarray]:
    return {f.name: np.asarray(getattr(h, f.name)) for f in dataclasses.fields(h)}


def _foot(box: np.ndarray) -> tuple[float, float, float, float]:
    cx, cy, _, dx, dy, _ = (float(v) for v in box)
    return cx - dx / 2, cy - dy / 2, cx + dx / 2, cy + dy / 2


def test_specs_deterministic_per_seed():
    assert generate_home(3, 2) == generate_home(3, 2)
    assert generate_home(3, 2) != generate_home(4, 2)
    assert generate_home(3, 2) != generate_home(3, 3)


def test_specs_classes_counts_and_no_overlap():
    seen = set()
    for h in range(1, HOMES + 1):
        spec = generate_home(0, h)
        assert len(spec.furniture) >= MIN_OBJECTS
        seen |= {f.name for f in spec.furniture}
        feet = [_foot(b) for b in spec.boxes]
        for x0, y0, x1, y1 in feet:
            assert 0 <= x0 < x1 <= spec.width and 0 <= y0 < y1 <= spec.depth
        for i, a in enumerate(feet):
            for b in feet[i + 1 :]:
                apart = a[2] + GAP - 1e-9 <= b[0] or b[2] + GAP - 1e-9 <= a[0]
                apart |= a[3] + GAP - 1e-9 <= b[1] or b[3] + GAP - 1e-9 <= a[1]
                assert apart, f"home {h}: furniture footprints {a} and {b} overlap"
        for f in spec.furniture:  # every part inside its piece's box
            lo = np.asarray(f.box[:3]) - np.asarray(f.box[3:]) / 2 - 1e-6
            hi = np.asarray(f.box[:3]) + np.asarray(f.box[3:]) / 2 + 1e-6
            for p in f.parts:
                c, s = np.asarray(p.center), np.asarray(p.size) / 2
                assert (c - s >= lo).all() and (c + s <= hi).all(), f"home {h}: a {f.name} part leaves its box"
    assert len(seen) >= 10, seen


def test_homes_differ_in_style():
    a, b = generate_home(0, 1), generate_home(0, 2)
    assert a.style != b.style
    bed = CLASSES.index("bed")
    sa = sorted(a.boxes[a.classes == bed][0, 3:5])
    sb = sorted(b.boxes[b.classes == bed][0, 3:5])
    assert max(abs(x - y) for x, y in zip(sa, sb)) > 0.05


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="home"):
        generate_home(0, 8)
    with pytest.raises(ValueError, match="seed"):
        generate_home(-1, 1)
    with pytest.raises(ValueError, match="points_per_view"):
        dataset.build_home_views(0, 1, points_per_view=0)
    with pytest.raises(ValueError, match="grid_step"):
        dataset.build_home_views(0, 1, grid_step=0.0)


def test_views_deterministic_per_seed():
    coarse = dict(SMALL, grid_step=1.0)
    a, b = dataset.build_home_views(2, 3, **coarse), dataset.build_home_views(2, 3, **coarse)
    for name, arr in _arrays(a).items():
        assert arr.dtype == _arrays(b)[name].dtype and arr.tobytes() == _arrays(b)[name].tobytes(), name
    c = dataset.build_home_views(5, 3, **coarse)
    assert c.boxes.shape != a.boxes.shape or not np.array_equal(c.boxes, a.boxes)


def test_shapes_and_dtypes(hv):
    hv.validate()
    g, m = hv.num_nodes, len(hv.boxes)
    assert g >= 60 and hv.num_views == g * YAWS
    assert hv.points.shape == (g * YAWS, 128, 3) and hv.points.dtype == np.float32
    assert hv.inst.dtype == np.int16 and hv.visible.dtype == np.int32 and hv.visible.shape == (g * YAWS, m)
    assert hv.neighbors.dtype == np.int32 and hv.nodes.dtype == np.float32
    assert hv.boxes.dtype == np.float32 and hv.classes.dtype == np.int64
    assert hv.footprint is not None and hv.footprint.dtype == np.uint8 and hv.footprint.any()


def test_neighbors_symmetric_and_one_step(hv):
    for i in range(hv.num_nodes):
        for d in range(MOVES):
            j = int(hv.neighbors[i, d])
            if j < 0:
                continue
            assert hv.neighbors[j, (d + 4) % MOVES] == i
            step = hv.grid_step * np.array([round(math.cos(d * math.pi / 4)), round(math.sin(d * math.pi / 4))])
            np.testing.assert_allclose(hv.nodes[j] - hv.nodes[i], step, atol=1e-4)
    assert (hv.neighbors >= 0).sum(axis=1).min() >= 1  # one connected piece: no isolated node


def test_every_node_disk_is_free(hv):
    spec = generate_home(hv.seed, hv.home)
    for box in list(spec.walls) + [f.box for f in spec.furniture]:
        x0, y0, x1, y1 = _foot(np.asarray(box))
        dx = np.maximum(np.maximum(x0 - hv.nodes[:, 0], hv.nodes[:, 0] - x1), 0)
        dy = np.maximum(np.maximum(y0 - hv.nodes[:, 1], hv.nodes[:, 1] - y1), 0)
        assert (np.hypot(dx, dy) >= ROBOT_RADIUS - 1e-4).all()
    assert (hv.nodes[:, 0] > ROBOT_RADIUS).all() and (hv.nodes[:, 0] < spec.width - ROBOT_RADIUS).all()


def test_points_of_an_object_lie_in_its_box(hv):
    seen = 0
    for m, box in enumerate(hv.boxes):
        pts = hv.points[hv.inst == m]
        seen += len(pts) > 0
        if len(pts):
            assert (np.abs(pts - box[:3]) <= box[3:] / 2 + 0.01).all(), CLASSES[hv.classes[m]]
    assert seen >= len(hv.boxes) - 1  # nearly every piece is seen from somewhere
    assert (hv.inst == -1).any()  # floor and walls are in the clouds too


def test_points_within_range_of_the_camera(hv):
    eyes = np.repeat(np.c_[hv.nodes, np.full(hv.num_nodes, dataset.CAMERA_HEIGHT)], YAWS, axis=0)
    dist = np.linalg.norm(hv.points - eyes[:, None, :], axis=2)
    assert dist.max() <= dataset.MAX_RANGE + 1e-3


def test_visible_counts_the_instance_ids(hv):
    m = len(hv.boxes)
    for v in range(hv.num_views):
        ids = hv.inst[v][hv.inst[v] >= 0].astype(np.int64)
        np.testing.assert_array_equal(hv.visible[v], np.bincount(ids, minlength=m))
    assert hv.visible.max() > 0


def test_save_load_round_trip(hv, tmp_path):
    path = tmp_path / "h.npz"
    hv.save(path)
    back = HomeViews.load(path)
    for name, arr in _arrays(hv).items():
        np.testing.assert_array_equal(_arrays(back)[name], arr, err_msg=name)


def test_load_or_build_caches_and_rebuilds_bad_files(hv, tmp_path, monkeypatch):
    calls = []

    def fake_build(seed, home, points_per_view, grid_step):
        calls.append((seed, home))
        return hv

    monkeypatch.setattr(dataset, "build_home_views", fake_build)
    first = dataset.load_or_build(0, 1, tmp_path, points_per_view=128, grid_step=0.5)
    path = dataset.home_path(tmp_path, 0, 1, 128, 0.5)
    assert path.exists() and calls == [(0, 1)] and first is hv
    again = dataset.load_or_build(0, 1, tmp_path, points_per_view=128, grid_step=0.5)
    assert calls == [(0, 1)] and np.array_equal(again.points, hv.points)
    path.write_bytes(b"not an npz")
    dataset.load_or_build(0, 1, tmp_path, points_per_view=128, grid_step=0.5)
    assert calls == [(0, 1), (0, 1)]
    assert "s0_h1_n128_g0.5" in path.name
    assert dataset.default_cache_dir(tmp_path) == tmp_path
    assert dataset.default_cache_dir("").name == "active_objects"


def test_fps_batch_matches_single_and_ignores_padding():
    rng = np.random.default_rng(0)
    a, b = rng.random((300, 3)), rng.random((200, 3))
    padded = np.concatenate([b, np.repeat(b[:1], 100, axis=0)])
    got = dataset.fps_batch(np.stack([a, padded]), 64)
    np.testing.assert_array_equal(got[0], dataset.fps(a, 64))
    np.testing.assert_array_equal(got[1], dataset.fps(b, 64))
    assert len(set(got[1].tolist())) == 64 and got[1].max() < 200
    # farthest-point: the first picks are the two ends of a line
    line = np.c_[np.linspace(0, 1, 50), np.zeros(50), np.zeros(50)]
    assert dataset.fps(line, 2).tolist() == [0, 49]
    with pytest.raises(ValueError, match="cannot pick"):
        dataset.fps(line, 51)


def test_few_valid_pixels_are_repeated_to_the_point_count():
    pts = np.arange(30, dtype=np.float64).reshape(10, 3)
    idx = dataset._pool(10, 16, np.random.default_rng(0))
    assert len(idx) == 16 and set(idx.tolist()) == set(range(10))
    ((v, out, ids),) = dataset._sample([(7, pts[idx], np.arange(10)[idx])], 16)
    assert v == 7 and out.shape == (16, 3) and out.dtype == np.float32 and ids.dtype == np.int16
