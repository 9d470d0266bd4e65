"""Mean average precision of 3D detections with axis-aligned IoU, as votenet's ``eval_det``.

Semantics (votenet ``utils/eval_det.py``, ``use_07_metric=False``):

- per class, the predictions of all views are sorted by score (descending; ties keep their input
  order, as ``np.argsort`` of the negated scores with a stable sort);
- a prediction is a true positive when the ground-truth box of the same view and class it
  overlaps most has not been matched yet and that overlap exceeds the threshold (votenet's
  ``ovmax > ovthresh``, strictly); otherwise (no ground truth, overlap too low, or best box taken)
  a false positive; every ground-truth box is matched at most once;
- AP = area under the precision-recall envelope (precision made monotone from the right, summed
  over the recall steps);
- classes without ground truth are skipped; a class with ground truth and no predictions has AP 0;
  mAP = the mean over the classes with ground truth (0.0, with an empty per-class dict, when no
  view has any ground truth).

Boxes are ``(cx, cy, cz, dx, dy, dz)``.
"""

from __future__ import annotations

from collections.abc import Hashable, Mapping, Sequence

import numpy as np


def _as_boxes(a, what: str) -> np.ndarray:
    a = np.asarray(a, np.float64)
    if a.ndim == 1:
        a = a[None]
    if a.ndim != 2 or a.shape[1] != 6:
        raise ValueError(f"{what} must be (n, 6) boxes (cx, cy, cz, dx, dy, dz), got shape {a.shape}")
    if not np.isfinite(a).all() or (a[:, 3:] < 0).any():
        raise ValueError(f"{what}: boxes must be finite with non-negative sizes")
    return a


def iou_matrix(a, b) -> np.ndarray:
    """(n, m) axis-aligned 3D IoU between boxes a (n, 6) and b (m, 6)."""
    a, b = _as_boxes(a, "a"), _as_boxes(b, "b")
    alo, ahi = a[:, None, :3] - a[:, None, 3:] / 2, a[:, None, :3] + a[:, None, 3:] / 2
    blo, bhi = b[None, :, :3] - b[None, :, 3:] / 2, b[None, :, :3] + b[None, :, 3:] / 2
    inter = np.clip(np.minimum(ahi, bhi) - np.maximum(alo, blo), 0.0, None).prod(axis=2)
    union = a[:, None, 3:].prod(axis=2) + b[None, :, 3:].prod(axis=2) - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def iou_3d(a, b) -> float:
    """Axis-aligned 3D IoU of two boxes (6,)."""
    return float(iou_matrix(np.asarray(a).reshape(1, 6), np.asarray(b).reshape(1, 6))[0, 0])


def voc_ap(rec: np.ndarray, prec: np.ndarray) -> float:
    """Area under the precision-recall envelope (VOC 2010+, votenet's ``use_07_metric=False``)."""
    mrec = np.concatenate(([0.0], rec, [1.0]))
    mpre = np.concatenate(([0.0], prec, [0.0]))
    mpre = np.maximum.accumulate(mpre[::-1])[::-1]
    i = np.flatnonzero(mrec[1:] != mrec[:-1])
    return float(np.sum((mrec[i + 1] - mrec[i]) * mpre[i + 1]))


def eval_det_cls(
    preds: Mapping[Hashable, Sequence[tuple[np.ndarray, float]]],
    gts: Mapping[Hashable, np.ndarray],
    iou_thr: float,
) -> float:
    """AP of one class: preds view -> [(box, score)], gts view -> (g, 6) boxes."""
    npos = sum(len(g) for g in gts.values())
    if npos == 0:
        raise ValueError("eval_det_cls needs at least one ground-truth box")
    views, scores, boxes = [], [], []
    for v, lst in preds.items():
        for box, score in lst:
            views.append(v)
            scores.append(float(score))
            boxes.append(box)
    if not views:
        return 0.0
    boxes_a = _as_boxes(np.asarray(boxes, np.float64).reshape(-1, 6), "predicted boxes")
    order = np.argsort(-np.asarray(scores), kind="stable")
    # IoU of every prediction with the ground truth of its own view, computed per view at once
    best_iou = np.full(len(views), -np.inf)
    best_j = np.zeros(len(views), np.int64)
    by_view: dict[Hashable, list[int]] = {}
    for i, v in enumerate(views):
        by_view.setdefault(v, []).append(i)
    for v, idx in by_view.items():
        g = gts.get(v)
        if g is None or len(g) == 0:
            continue
        ious = iou_matrix(boxes_a[idx], g)
        best_j[idx] = ious.argmax(axis=1)  # first of equal overlaps, as votenet's strict '>' scan
        best_iou[idx] = ious.max(axis=1)
    matched = {v: np.zeros(len(g), bool) for v, g in gts.items()}
    tp = np.zeros(len(views))
    for k, i in enumerate(order):
        if best_iou[i] > iou_thr and not matched[views[i]][best_j[i]]:
            tp[k] = 1.0
            matched[views[i]][best_j[i]] = True
    ctp = np.cumsum(tp)
    cfp = np.cumsum(1.0 - tp)
    rec = ctp / npos
    prec = ctp / np.maximum(ctp + cfp, np.finfo(np.float64).eps)
    return voc_ap(rec, prec)


def eval_det(
    preds: Mapping[Hashable, Sequence[tuple[int, np.ndarray, float]]],
    gts: Mapping[Hashable, Sequence[tuple[int, np.ndarray]]],
    iou_thr: float,
) -> tuple[float, dict[int, float]]:
    """(mAP, {class: AP}) over views: preds view -> [(cls, box6, score)], gts view -> [(cls, box6)]."""
    if not 0.0 <= iou_thr < 1.0:
        raise ValueError(f"iou_thr must be in [0, 1), got {iou_thr}")
    gt_c: dict[int, dict[Hashable, list]] = {}
    for v, lst in gts.items():
        for c, box in lst:
            gt_c.setdefault(int(c), {}).setdefault(v, []).append(np.asarray(box, np.float64).reshape(6))
    pred_c: dict[int, dict[Hashable, list]] = {}
    for v, lst in preds.items():
        for c, box, score in lst:
            pred_c.setdefault(int(c), {}).setdefault(v, []).append((np.asarray(box, np.float64).reshape(6), score))
    ap = {}
    for c in sorted(gt_c):
        g = {v: np.stack(b) for v, b in gt_c[c].items()}
        ap[c] = eval_det_cls(pred_c.get(c, {}), g, iou_thr)
    return (float(np.mean(list(ap.values()))) if ap else 0.0), ap


def eval_arrays(
    preds: Mapping[Hashable, tuple[np.ndarray, np.ndarray, np.ndarray]],
    gts: Mapping[Hashable, tuple[np.ndarray, np.ndarray]],
    iou_thr: float,
) -> tuple[float, dict[int, float]]:
    """:func:`eval_det` on arrays: preds view -> (boxes (K, 6), classes (K,), scores (K,)), gts view ->
    (boxes (G, 6), classes (G,))."""
    p = {v: list(zip(c.tolist(), b, s.tolist(), strict=True)) for v, (b, c, s) in preds.items()}
    g = {v: list(zip(c.tolist(), b, strict=True)) for v, (b, c) in gts.items()}
    return eval_det(p, g, iou_thr)
