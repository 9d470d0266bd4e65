"""The detector stand-in (proposals, PointNet classifier, detections), PointNet++ features and the
per-split pipeline, on tiny synthetic homes."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from lookout.envs.active_objects import detector as det
from lookout.envs.active_objects.views import MOVES, YAWS, HomeViews

torch.set_num_threads(1)

# distinct sizes per class, so a tiny network can tell them apart
SIZES = {0: (2.0, 1.6, 0.5), 2: (0.5, 0.5, 0.9), 3: (1.2, 0.8, 0.75), 6: (0.9, 0.35, 1.8)}


def _surface(box, n, rng):
    c, d = np.asarray(box[:3]), np.asarray(box[3:])
    u = rng.uniform(-0.5, 0.5, (n, 3))
    face = rng.integers(0, 5, n)  # no bottom face
    ax = np.where(face == 4, 2, face % 2)
    u[np.arange(n), ax] = np.where(face == 4, 0.5, np.where(face < 2, -0.5, 0.5))
    return (c + u * d).astype(np.float32)


def make_home(seed=0, home=1, nodes=4, n=384, classes=(0, 2, 3, 6), room=(6.0, 5.0, 2.5)) -> HomeViews:
    """A walled room with one box per class; a view = the points within 45 degrees of its yaw."""
    rng = np.random.default_rng(seed * 100 + home)
    w, depth, h = room
    placed: list[tuple] = []
    for c in classes:
        dx, dy, dz = SIZES[c]
        for _ in range(500):
            cx, cy = rng.uniform(dx / 2 + 0.3, w - dx / 2 - 0.3), rng.uniform(dy / 2 + 0.3, depth - dy / 2 - 0.3)
            if all(abs(cx - p[0]) > (dx + p[3]) / 2 + 0.5 or abs(cy - p[1]) > (dy + p[4]) / 2 + 0.5 for p in placed):
                break
        placed.append((cx, cy, dz / 2, dx, dy, dz))
    boxes = np.asarray(placed, np.float32)
    xy = rng.uniform([0.5, 0.5], [w - 0.5, depth - 0.5], (nodes, 2)).astype(np.float32)
    neigh = np.full((nodes, MOVES), -1, np.int32)
    pts, inst = [], []
    for g in range(nodes):
        for yaw in range(YAWS):
            cand = [_surface(b, 300, rng) for b in boxes]
            cid = [np.full(300, m) for m in range(len(boxes))]
            t, z = rng.uniform(0, 1, 300), rng.uniform(0, h, 300)
            walls = [np.c_[t * w, np.zeros(300), z], np.c_[t * w, np.full(300, depth), z]]
            walls += [np.c_[np.zeros(300), t * depth, z], np.c_[np.full(300, w), t * depth, z]]
            floor = np.c_[rng.uniform(0, w, 800), rng.uniform(0, depth, 800), np.zeros(800)]
            cand += [floor.astype(np.float32)] + [x.astype(np.float32) for x in walls]
            cid += [np.full(800 + 1200, -1)]
            p, i = np.concatenate(cand), np.concatenate(cid)
            rel = p[:, :2] - xy[g]
            ang = np.abs((np.arctan2(rel[:, 1], rel[:, 0]) - yaw * np.pi / 4 + np.pi) % (2 * np.pi) - np.pi)
            ok = np.flatnonzero((ang < np.pi / 4) & (np.hypot(*rel.T) < 4.5))
            pick = rng.choice(ok, n, replace=len(ok) < n)
            pts.append(p[pick])
            inst.append(i[pick])
    points = np.stack(pts).astype(np.float32)
    ids = np.stack(inst).astype(np.int16)
    vis = np.stack([np.bincount(i[i >= 0], minlength=len(boxes)) for i in ids]).astype(np.int32)
    return HomeViews(seed, home, 0.5, xy, neigh, boxes, np.asarray(classes, np.int64), points, ids, vis).validate()


def test_proposals_separate_distant_boxes_and_merge_one_box():
    rng = np.random.default_rng(0)
    a, b = (1.0, 1.0, 0.4, 0.8, 0.8, 0.8), (3.0, 1.0, 0.4, 0.8, 0.8, 0.8)
    floor = np.c_[rng.uniform(0, 4, 200), rng.uniform(0, 2, 200), np.zeros(200)]
    ceiling = np.c_[rng.uniform(0, 4, 50), rng.uniform(0, 2, 50), np.full(50, 2.5)]
    pts = np.concatenate([_surface(a, 300, rng), _surface(b, 300, rng), floor, ceiling]).astype(np.float32)
    lab = det.proposal_labels(pts)
    la, lb, rest = lab[:300], lab[300:600], lab[600:]
    assert (rest == -1).all(), "floor and ceiling points are no proposal"
    above = pts[:600, 2] >= 0.05  # the boxes' bottom edges go with the floor
    la, lb = la[above[:300]], lb[above[300:]]
    assert len(np.unique(la)) == 1 and la[0] >= 0, "one box's points are one proposal"
    assert len(np.unique(lb)) == 1 and lb[0] >= 0
    assert la[0] != lb[0], "two boxes 1.2 m apart are two proposals"
    # a big wall plane at x = 0 (6 m wide, 2 m tall) is removed
    t = rng.uniform(0, 1, (300, 2))
    wall = np.c_[np.zeros(300), t[:, 0] * 6, 0.1 + t[:, 1] * 2.0].astype(np.float32)
    lab2 = det.proposal_labels(np.concatenate([pts, wall]))
    assert (lab2[-300:] == -1).all()
    assert (lab2[:600] == lab[:600]).all()
    with pytest.raises(ValueError, match="points"):
        det.proposal_labels(np.zeros((10, 2)))


def test_labels_follow_the_majority_object():
    h = make_home(nodes=2)
    d = det.Detector()
    b = d._batch(d._refs([h]), train=True)
    assert len(b) > 0
    for k in range(len(b)):
        if b.label[k] != det.BACKGROUND:
            o = b.obj[k]
            assert h.classes[o] == b.label[k] and h.visible[b.view[k], o] >= 40
            # the residual target decodes back to the object's box
            box = det._apply_residual(b.target[k : k + 1], b.prop_box[k : k + 1], d.cfg.size_floor)[0]
            np.testing.assert_allclose(box, h.boxes[o], atol=1e-4)
    assert (b.label != det.BACKGROUND).sum() >= 4


def test_detector_fits_a_tiny_set_and_round_trips():
    homes = [make_home(home=k, nodes=3) for k in (1, 2)]
    d = det.Detector(det.DetectorConfig(seed=1))
    out = d.fit(homes, epochs=100)
    # not 1.0: a fragment of an object with under MIN_POINTS points in its view is background, the
    # same-looking fragment of a detectable one is not
    assert out["train_acc"] >= 0.8, out
    dets = d.detect_views([(homes[0], v) for v in range(homes[0].num_views)])
    assert len(dets) == homes[0].num_views
    for v in range(4):
        one = d.detect(homes[0].points[v])
        np.testing.assert_allclose(one.scores, dets[v].scores, atol=1e-5)
        assert one.probs.shape == (len(one), 11) and (one.scores >= d.cfg.min_score).all()
    # the views' detections find the objects: mAP@0.25 on the training views is high
    from lookout.envs.active_objects.map_eval import eval_arrays

    m, _ = eval_arrays(
        {v: (x.boxes, x.classes, x.scores) for v, x in enumerate(dets)},
        {v: homes[0].gt(v) for v in range(homes[0].num_views)},
        0.25,
    )
    assert m >= 0.6, m
    d2 = det.Detector.from_state_dict(d.state_dict())
    np.testing.assert_allclose(d2.detect(homes[0].points[0]).scores, dets[0].scores, atol=1e-6)
    # fine-tuning changes a copy only
    before = [p.clone() for p in d.net.parameters()]
    c = d.copy()
    c.finetune([(homes[1], 0), (homes[1], 1)], epochs=2)
    assert all(torch.equal(a, p) for a, p in zip(before, d.net.parameters(), strict=True))
    with pytest.raises(ValueError, match="out of range"):
        c.finetune([(homes[1], 999)], epochs=1)


def test_nms_per_class():
    boxes = np.array([[0, 0, 0, 1, 1, 1], [0.05, 0, 0, 1, 1, 1], [3, 0, 0, 1, 1, 1]], float)
    keep = det._nms(boxes, np.array([0.5, 0.9, 0.2]), 0.25)
    assert keep.tolist() == [1, 2]


# --- PointNet++ ----------------------------------------------------------------------------------


def test_fps_and_ball_query_hand_case():
    from lookout.envs.active_objects import pointnet2 as pn

    x = torch.tensor([[[0.0, 0, 0], [0.1, 0, 0], [5, 0, 0], [0, 3, 0], [5.1, 0, 0]]])
    assert pn._fps(x, 3)[0].tolist() == [0, 4, 3]  # farthest from 0 is 4, then the farthest from both
    idx = pn._ball(x, x[:, [0, 2]], 0.5, 3)[0]
    assert idx[0].tolist() == [0, 1, 0]  # 0 and 1 within 0.5 m of point 0, padded with the first
    assert idx[1].tolist() == [2, 4, 2]


def test_pointnet2_pretrain_and_encode_tiny():
    from lookout.envs.active_objects import pointnet2 as pn

    homes = [make_home(home=k, nodes=2) for k in (1, 2)]
    cfg = pn.PointNet2Config(points=128, centres1=16, k1=8, centres2=4, k2=4, epochs=2, batch=16)
    net, info = pn.pretrain(homes, cfg)
    assert info["views"] == 32 and np.isfinite(info["bit_acc"])
    f = pn.encode(net, homes[0])
    assert f.shape == (homes[0].num_views, cfg.feature_dim) and f.dtype == np.float32 and np.isfinite(f).all()
    # frozen and reproducible, also after a round trip through the state dict
    assert not any(p.requires_grad for p in net.parameters())
    np.testing.assert_allclose(pn.encode(pn.from_state_dict(pn.state_dict(net)), homes[0]), f, atol=1e-6)
    # the robot frame: a point 1 m ahead of node 0 along yaw 2 (90 degrees) is at x = 1, y = 0
    h = homes[0]
    p = h.points.copy()
    p[2, 0] = [h.nodes[0, 0], h.nodes[0, 1] + 1.0, 0.5]
    h2 = HomeViews(h.seed, h.home, h.grid_step, h.nodes, h.neighbors, h.boxes, h.classes, p, h.inst, h.visible)
    np.testing.assert_allclose(pn.ego_points(h2, 2)[0], [1.0, 0.0, 0.5], atol=1e-5)
    with pytest.raises(ValueError, match="points"):
        pn.view_inputs(h, [0], pn.PointNet2Config(points=10_000))


# --- the per-split pipeline ----------------------------------------------------------------------


@pytest.fixture
def tiny_pipeline(monkeypatch, tmp_path):
    from lookout.config import ActiveConfig
    from lookout.envs.active_objects import pipeline
    from lookout.envs.active_objects import pointnet2 as pn

    homes = {k: make_home(seed=3, home=k, nodes=2) for k in range(1, 8)}
    calls = []

    def load_or_build(seed, home, cache_dir=None, points_per_view=1024, grid_step=0.5):
        calls.append(home)
        return homes[home]

    def load_or_build_all(seed, cache_dir=None, **kw):
        return [load_or_build(seed, h, cache_dir, **kw) for h in range(1, 8)]

    monkeypatch.setattr(pipeline.dataset, "load_or_build", load_or_build)
    monkeypatch.setattr(pipeline.dataset, "load_or_build_all", load_or_build_all)
    monkeypatch.setattr(
        pipeline, "ENCODER", pn.PointNet2Config(points=128, centres1=16, k1=8, centres2=4, k2=4, epochs=1, batch=16)
    )
    monkeypatch.setattr(pipeline, "FIT_EPOCHS", 5)
    monkeypatch.setattr(pipeline, "_MEMO", {})
    cfg = ActiveConfig(dataset_seed=3, cache_dir=str(tmp_path), points_per_view=384)
    return pipeline, cfg, homes, tmp_path


def test_pipeline_builds_valid_tables_and_caches(tiny_pipeline):
    pipeline, cfg, homes, tmp = tiny_pipeline
    art = pipeline.prepare_split(cfg, 1)
    assert sorted(art.tables) == [5, 6, 7] and art.test == 7
    assert {"V1_fit_s", "V2_fit_s", "encoder_s"} <= set(art.info)
    hv, table = pipeline.load_home_and_table(cfg, 1, 7)
    assert hv is homes[7]
    table.validate()
    nv = hv.num_views
    assert table.features.shape == (nv, pipeline.ENCODER.feature_dim)
    np.testing.assert_array_equal(table.n_detectable, [len(hv.detectable(v)) for v in range(nv)])
    # the stored V_1 detections are what the cached V_1 detects
    v1 = pipeline.detector(cfg, 1, 1)
    d = v1.detect_views([(hv, 3)])[0]
    b, c, s = table.detections(1, 3)
    np.testing.assert_allclose(s, d.scores, atol=1e-5)
    np.testing.assert_array_equal(c, d.classes)
    # object_probs: a distribution for detectable objects held by a proposal, zeros elsewhere
    sums = table.object_probs.sum(axis=2)
    for v in range(nv):
        for o in range(len(hv.boxes)):
            if o not in hv.detectable(v):
                assert sums[v, o] == 0
    assert np.allclose(sums[sums > 0], 1.0, atol=1e-4) and (sums > 0).any()
    # a second prepare loads everything from the cache
    again = pipeline.prepare_split(cfg, 1)
    assert again.info == {"proposals_s": again.info["proposals_s"]}
    assert "split 1" in pipeline.prepare(type("Cfg", (), {"active": cfg})())
    # a corrupt table is rebuilt, never a crash
    art.tables[7].write_bytes(b"not an npz")
    hv2, t2 = pipeline.load_home_and_table(cfg, 1, 7)
    np.testing.assert_allclose(t2.features, table.features, atol=1e-6)
    # so is a corrupt detector, and (trained with the same seeds) it comes back the same
    art.detector1.write_bytes(b"garbage")
    again = pipeline.detector(cfg, 1, 1)
    np.testing.assert_allclose(again.detect_views([(hv, 3)])[0].scores, d.scores, atol=1e-5)
    with pytest.raises(ValueError, match="split"):
        pipeline.prepare_split(cfg, 9)


def test_finetune_and_eval(tiny_pipeline):
    pipeline, cfg, homes, _ = tiny_pipeline
    out = pipeline.finetune_and_eval(cfg, 1, [0, 1, 2, 2, 5], epochs=3, seed=1)
    assert out["collected_distinct"] == 4
    for k in ("mAP25", "mAP50", "mAP25_uncollected", "mAP50_uncollected", "pretrain_mAP25", "pretrain_mAP50"):
        assert 0.0 <= out[k] <= 100.0, (k, out)
    # nothing collected: V_1 itself
    none = pipeline.finetune_and_eval(cfg, 1, [], seed=1)
    assert none["mAP25"] == pytest.approx(none["pretrain_mAP25"])
    with pytest.raises(ValueError, match="collected"):
        pipeline.finetune_and_eval(cfg, 1, [10_000])
    # another home (a training home, as the oracle check uses): V_1 is scored on that home
    v1 = pipeline.detector(cfg, 1, 1)
    own = pipeline.finetune_and_eval(cfg, 1, [], home=5)
    assert (own["pretrain_mAP25"], own["pretrain_mAP50"]) == pytest.approx(
        pipeline.evaluate(v1, homes[5], range(homes[5].num_views))
    )
    assert (none["pretrain_mAP25"], none["pretrain_mAP50"]) == pytest.approx(
        pipeline.evaluate(v1, homes[7], range(homes[7].num_views))
    )


def test_eval_cells_give_the_same_records_in_any_order(tiny_pipeline, tmp_path):
    """``lookout eval active-objects --workers`` hands cells to processes in no fixed order: a
    cell's record (heuristics, oracle, fine-tuning, pretrain) must not depend on what ran before
    it in the same process."""
    from lookout.config import Config
    from lookout.experiments import eval_active_objects as E

    pipeline, acfg, _, _ = tiny_pipeline
    cfg = Config().replace(
        **{"env.task": "active_objects", "active.dataset_seed": 3, "active.cache_dir": acfg.cache_dir},
        **{"active.points_per_view": acfg.points_per_view, "active.episode_steps": 12},
    )
    forward = E.evaluate_cells(cfg, [(1, 0), (1, 1)], 10, tmp_path, learned=False, workers=1)
    pipeline._MEMO.clear()
    backward = E.evaluate_cells(cfg, [(1, 1), (1, 0)], 10, tmp_path, learned=False, workers=1)
    assert forward == backward[::-1]
    cells, train, paths = forward[0]
    assert set(cells) == {"pretrain", *E.HEURISTIC_NAMES, E.ORACLE} and train == {}
    assert all(len(p) == 13 for p in paths.values())  # the start and 12 steps
    assert len({tuple(c["start"]) for n, c in cells.items() if n != "pretrain"}) == 1  # one start per cell
