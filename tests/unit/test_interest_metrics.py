"""The AUC-OP port (wang-chen/SubT evaluation.py) against a hand-computed example, and the frame metrics."""

from __future__ import annotations

import numpy as np
import pytest

from lookout.experiments.interest_metrics import (
    auc_op,
    best_threshold,
    frame_prf,
    mem_percent,
    paper_metrics,
)


def test_auc_op_equals_a_hand_computed_example():
    scores = np.array([0.1, 0.9, 0.2, 0.3])
    gt = np.array([2])
    # tol 0: window lengths N = 1, 2, 3, 4 (resolution 4). N=1: the window is frame 2 alone -> detected;
    # N >= 2: frame 1 (0.9) is the window's top score and frame 2 (0.2) is not >= it -> missed.
    # curve [1 (N=0 counts as detected), 1, 0, 0, 0] -> area 0.4
    curves, area = auc_op(gt, scores, deltas=(1,), resolution=4, tol=0)
    assert curves[0].tolist() == [1, 1, 0, 0, 0]
    assert area[0] == pytest.approx(0.4)
    # tol 1: frame 1 is within +-1 of frame 2 and scores the top -> detected at every N
    _, area = auc_op(gt, scores, deltas=(1,), resolution=4, tol=1)
    assert area[0] == pytest.approx(1.0)
    # delta 2, tol 0: K = 2, the second-highest of the window is 0.2 (frame 2 itself) -> detected
    curves, area = auc_op(gt, scores, deltas=(2,), resolution=4, tol=0)
    assert curves[0].tolist() == [1, 1, 1, 1, 1]


def test_auc_op_two_objects():
    scores = np.array([0.5, 0.1, 0.8, 0.2, 0.3, 0.9])
    gt = np.array([2, 4])
    # resolution 2, tol 0, delta 1: N = 3 and 6.
    # N=3: obj 2: window frames 0..2 = [.5,.1,.8], K = 1 -> .8 >= .8 detected; obj 4: frames 2..4 hold 2 gt
    #      frames -> K = 2, second of [.8,.3,.2] is .3 -> .3 >= .3 detected.
    # N=6: obj 2: frames 0..2, K = 1 -> detected; obj 4: frames 0..4, K = 2 -> second of [.8,.5,.3,.2,.1]
    #      is .5 -> .3 missed. Curve [1, 1, 0.5] -> area 2.5 / 3
    curves, area = auc_op(gt, scores, deltas=(1,), resolution=2, tol=0)
    assert curves[0].tolist() == [1, 1, 0.5]
    assert area[0] == pytest.approx(2.5 / 3)


def test_frame_metrics_and_the_papers_formulas():
    gt = np.array([0, 1, 1, 0, 0, 1], dtype=bool)
    s = np.array([0.1, 0.9, 0.4, 0.8, 0.0, 0.7])
    m = frame_prf(gt, s, 0.5)
    assert (m["precision"], m["recall"]) == (pytest.approx(2 / 3), pytest.approx(2 / 3))
    assert mem_percent(gt, s, 0.5) == pytest.approx(100 * (1 - 1 / 3))
    p = paper_metrics(gt, s, 0.5)
    assert p["eq14_precision"] == pytest.approx(2 / 6)
    assert p["eq15_recall"] == pytest.approx(float(np.corrcoef(s, gt.astype(float))[0, 1]))
    assert p["eq17_mem_test"] == pytest.approx(1 / (3 * 100))
    assert frame_prf(gt, s, best_threshold(gt, s))["f1"] >= m["f1"]


def test_onset_peaks_tell_which_events_rise_above_the_tunnels_97th_percentile():
    from lookout.experiments.eval_interestingness import onset_peaks

    scores = np.zeros(200)
    scores[50:53] = 1.0  # event 0: a peak inside its first 10 frames
    scores[120] = 1.0  # after event 1's first 10 frames (onset 100): too late
    scores[180:185] = 0.5  # with these 9 of 200 frames above 0 the 97th percentile is 0.5: a peak must beat it
    out = onset_peaks(scores, np.array([48, 100, -1, 178]), ["drill", "door", "person", "door"])
    assert out == {"drill": [True], "door": [False, False]}  # person never visible; the 0.5 span ties the bar
