"""Metrics of the interestingness eval (lookout eval interestingness).

- :func:`auc_op`: the anchor's real-time precision and its area (AUC-OP), a port of wang-chen/SubT's
  ``evaluation.py`` (``detected`` / ``evaluate``): for each ground-truth interesting frame and causal
  window length N, the frame is detected if a frame within +-tau scores >= the K-th highest score of
  the window, K = max(min_object, int(delta * #ground-truth frames in the window)); the curve over
  N = L/resolution ... L, its mean (with the point N = 0, which counts as detected) the area.
- :func:`frame_prf`, :func:`best_threshold`: frame-level precision, recall and F1 at a threshold, and the
  best-F1 threshold (in lookout/interest.py: the robot process calibrates its flag with them).
- :func:`paper_metrics`: Ali et al.'s eqs. 14-17, computed literally as printed (docs/interestingness.md
  says why they are not a precision, a recall and a memorability in the usual sense).
"""

from __future__ import annotations

import math

import numpy as np

from lookout.interest import best_threshold, frame_prf

__all__ = ["auc_op", "best_threshold", "frame_prf", "mem_percent", "paired_interval", "paper_metrics"]


def _detected(result: np.ndarray, n: int, k: int, obj: int, length: int, tol: int) -> bool:
    window = np.sort(result[max(0, obj - n + 1) : obj + 1])[::-1]
    return bool(
        window.shape[0] < k or (result[max(0, obj - tol) : min(obj + tol + 1, length)] >= window[k - 1]).sum() > 0
    )


def auc_op(
    gt: np.ndarray, scores: np.ndarray, deltas=(1, 2, 4), *, min_object: int = 1, resolution: int = 100, tol: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """(curves (len(deltas), resolution + 1), areas (len(deltas),)) for ground-truth frame indices
    ``gt`` and one score per frame. No ground-truth frame: curves of NaN."""
    source = np.asarray(gt, dtype=int)
    result = np.asarray(scores, dtype=float)
    length = result.shape[0]
    if source.size == 0:
        nan = np.full((len(deltas), resolution + 1), np.nan)
        return nan, nan.mean(axis=1)
    frames = np.zeros(length, dtype=int)
    frames[source] = 1
    curves = []
    for delta in deltas:
        acc = np.ones(resolution + 1)
        for idx in range(1, resolution + 1):
            n = idx * length // resolution
            hits = 0
            for obj in source:
                k = max(min_object, int(frames[max(0, obj - n + 1) : obj + 1].sum() * delta))
                hits += _detected(result, n, k, int(obj), length, tol)
            acc[idx] = hits / source.size
        curves.append(acc)
    c = np.stack(curves)
    return c, c.mean(axis=1)


def paper_metrics(gt_mask: np.ndarray, scores: np.ndarray, threshold: float) -> dict[str, float]:
    """Ali et al. eqs. 14-17 as printed. eq. 14 divides the correctly predicted interesting frames by
    *all* frames; eq. 15 is Pearson's correlation of scores and ground truth; eq. 16 the harmonic mean
    of those two; eq. 17 the missed interesting frames over (received - withdrawn) x 100, with
    received = ground-truth interesting frames and nothing withdrawn."""
    s = np.asarray(scores, dtype=float)
    g = np.asarray(gt_mask, dtype=float)
    flag = s >= threshold
    tp = float((flag & (g > 0)).sum())
    eq14 = tp / len(s)
    sd, gd = s - s.mean(), g - g.mean()
    den = math.sqrt(float((sd**2).sum()) * float((gd**2).sum()))
    eq15 = float((sd * gd).sum() / den) if den else 0.0
    eq16 = 2 * eq14 * eq15 / (eq14 + eq15) if eq14 + eq15 else 0.0
    missed = float(((~flag) & (g > 0)).sum())
    eq17 = missed / (g.sum() * 100) if g.sum() else float("nan")
    return {"eq14_precision": eq14, "eq15_recall": eq15, "eq16_f_measure": eq16, "eq17_mem_test": eq17}


def mem_percent(gt_mask: np.ndarray, scores: np.ndarray, threshold: float) -> float:
    """100 * (1 - missed / interest-1 frames): the column compared with the paper's Table 2."""
    g = np.asarray(gt_mask, dtype=bool)
    if not g.any():
        return float("nan")
    missed = float((g & (np.asarray(scores) < threshold)).sum())
    return 100.0 * (1.0 - missed / g.sum())


def paired_interval(a, b, level: float = 0.95) -> dict[str, float]:
    """Mean of the paired differences a - b and its two-sided t interval (NaNs dropped)."""
    from scipy import stats

    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    d = d[np.isfinite(d)]
    if d.size < 2:
        return {
            "mean": float(d.mean()) if d.size else float("nan"),
            "low": float("nan"),
            "high": float("nan"),
            "n": int(d.size),
        }
    half = float(stats.t.ppf(0.5 + level / 2, d.size - 1) * d.std(ddof=1) / math.sqrt(d.size))
    return {"mean": float(d.mean()), "low": float(d.mean()) - half, "high": float(d.mean()) + half, "n": int(d.size)}
