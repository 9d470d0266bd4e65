"""mAP as votenet's eval_det (VOC AP, axis-aligned 3D IoU) on hand examples."""

from __future__ import annotations

import numpy as np
import pytest

from lookout.envs.active_objects.map_eval import eval_arrays, eval_det, iou_3d, iou_matrix, voc_ap


def test_iou_hand_cases():
    a = np.array([0, 0, 0, 2, 2, 2.0])
    assert iou_3d(a, a) == pytest.approx(1.0)
    # shifted by half its width along x: intersection 1*2*2 = 4, union 8 + 8 - 4 = 12
    assert iou_3d(a, [1, 0, 0, 2, 2, 2]) == pytest.approx(4 / 12)
    # touching faces and far apart: no overlap
    assert iou_3d(a, [2, 0, 0, 2, 2, 2]) == 0.0
    assert iou_3d(a, [10, 10, 10, 1, 1, 1]) == 0.0
    # a box inside another: inner volume / outer volume
    assert iou_3d(a, [0, 0, 0, 1, 1, 1]) == pytest.approx(1 / 8)
    # offsets on all three axes: (1.5 * 1.5 * 1.5) / (16 - 3.375)
    assert iou_3d(a, [0.5, 0.5, 0.5, 2, 2, 2]) == pytest.approx(3.375 / (16 - 3.375))
    m = iou_matrix(np.stack([a, a + [1, 0, 0, 0, 0, 0]]), np.stack([a, [10, 0, 0, 1, 1, 1]]))
    assert m.shape == (2, 2)
    np.testing.assert_allclose(m, [[1.0, 0.0], [4 / 12, 0.0]])
    assert iou_3d(a, [0, 0, 0, 0, 0, 0]) == 0.0  # a degenerate box overlaps nothing
    with pytest.raises(ValueError, match="boxes"):
        iou_matrix(np.zeros((2, 5)), np.zeros((1, 6)))


def test_voc_ap_envelope():
    # recall 1/3, 1/3, 2/3, 2/3 with precision 1, 1/2, 2/3, 1/2 -> 1/3 * 1 + 1/3 * 2/3
    rec = np.array([1, 1, 2, 2]) / 3
    prec = np.array([1, 1 / 2, 2 / 3, 1 / 2])
    assert voc_ap(rec, prec) == pytest.approx(5 / 9)


def test_eval_det_hand_example():
    box = lambda x: (x, 0.0, 0.5, 1.0, 1.0, 1.0)  # noqa: E731
    # 3 ground-truth chairs (class 2): two in view "a", one in view "b"
    gts = {"a": [(2, box(0)), (2, box(5))], "b": [(2, box(0))]}
    preds = {
        "a": [
            (2, box(0.05), 0.9),  # TP (IoU 0.905 with a/0)
            (2, box(0.1), 0.6),  # FP: a/0 is already taken
        ],
        "b": [
            (2, box(3.0), 0.8),  # FP: no overlap
            (2, box(0.0), 0.7),  # TP
        ],
    }
    # sorted by score: TP, FP, TP, FP -> recall 1/3 1/3 2/3 2/3, precision 1 1/2 2/3 1/2 -> AP 5/9
    m, ap = eval_det(preds, gts, 0.25)
    assert ap == {2: pytest.approx(5 / 9)}
    assert m == pytest.approx(5 / 9)
    # at 0.5 nothing changes: the matched pairs overlap 0.905 and 1.0
    assert eval_det(preds, gts, 0.5)[0] == pytest.approx(5 / 9)
    # at IoU 0.95 the 0.05-shifted box misses: FP, FP, TP(b), FP(a/0 with 0.1 shift, IoU 0.818) -> 1/3 * 1/3
    assert eval_det(preds, gts, 0.95)[0] == pytest.approx(1 / 9)


def test_eval_det_classes_skipped_and_missing():
    box = (0.0, 0.0, 0.5, 1.0, 1.0, 1.0)
    # class 0 perfect, class 1 has ground truth but no prediction (AP 0), class 5 only predictions (skipped)
    gts = {0: [(0, box), (1, box)]}
    preds = {0: [(0, box, 0.5), (5, box, 0.9)], 1: [(5, box, 0.9)]}
    m, ap = eval_det(preds, gts, 0.25)
    assert ap == {0: pytest.approx(1.0), 1: 0.0}
    assert m == pytest.approx(0.5)
    assert eval_det(preds, {}, 0.25) == (0.0, {})
    # a wrong class in the right place is a false positive of its own class, not a match
    m, ap = eval_det({0: [(1, box, 0.9)]}, {0: [(0, box)]}, 0.25)
    assert ap == {0: 0.0} and m == 0.0
    with pytest.raises(ValueError, match="iou_thr"):
        eval_det(preds, gts, 1.5)


def test_eval_det_per_view_matching_and_arrays():
    box = np.array([0.0, 0.0, 0.5, 1.0, 1.0, 1.0])
    # the same box in two views are two objects: a prediction in view 1 cannot match view 0's ground truth
    gts = {0: (box[None], np.array([3])), 1: (np.zeros((0, 6)), np.zeros(0, np.int64))}
    preds = {1: (box[None], np.array([3]), np.array([0.9])), 0: (box[None], np.array([3]), np.array([0.5]))}
    m, ap = eval_arrays(preds, gts, 0.25)
    # FP (view 1) then TP -> recall 0, 1; precision 0, 1/2 -> AP 1/2
    assert ap == {3: pytest.approx(0.5)}
    assert m == pytest.approx(0.5)
