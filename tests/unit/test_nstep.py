import numpy as np
import pytest

from lookout import keys
from lookout.actors.nstep import NStep, apex_epsilons


def obs(i):
    return np.full((1, 2, 2), i, np.uint8)


def test_three_step_returns_by_hand():
    g = 0.5
    ns = NStep(3, g)
    assert ns.push(obs(0), 0, 1.0, obs(1), False, False) == []
    assert ns.push(obs(1), 1, 2.0, obs(2), False, False) == []
    (t,) = ns.push(obs(2), 2, 4.0, obs(3), False, False)
    assert t.reward == pytest.approx(1 + 0.5 * 2 + 0.25 * 4)
    assert t.discount == pytest.approx(0.125) and t.action == 0
    assert t.observation[0, 0, 0] == 0 and t.next_observation[0, 0, 0] == 3 and not t.done
    (t,) = ns.push(obs(3), 0, 8.0, obs(4), False, False)
    assert t.reward == pytest.approx(2 + 0.5 * 4 + 0.25 * 8) and t.observation[0, 0, 0] == 1


def test_episode_end_flushes_shorter_horizons_and_masks_termination():
    g = 0.9
    ns = NStep(3, g)
    ns.push(obs(0), 0, 1.0, obs(1), False, False)
    out = ns.push(obs(1), 1, 1.0, obs(2), True, False)
    assert [round(t.reward, 6) for t in out] == [round(1 + g, 6), 1.0]
    assert [round(t.discount, 6) for t in out] == [round(g**2, 6), round(g, 6)]
    assert all(t.terminated and t.done for t in out)
    # truncation: done but not terminated (the learner bootstraps)
    ns.push(obs(5), 2, 0.0, obs(6), False, False)
    out = ns.push(obs(6), 2, 1.0, obs(7), False, True)
    assert len(out) == 2 and all(t.done and not t.terminated for t in out)
    assert ns.push(obs(8), 0, 1.0, obs(9), False, False) == []  # window was cleared


def test_apex_epsilons():
    e = apex_epsilons(8, 0.4, 7.0)
    assert e[0] == pytest.approx(0.4) and e[-1] == pytest.approx(0.4**8)
    assert np.all(np.diff(e) < 0)
    assert apex_epsilons(1, 0.4, 7.0)[0] == pytest.approx(0.4)


def test_keys_reject_bad_names():
    assert keys.transitions("r1", 3) == "lookout/r1/transitions/3"
    assert keys.transitions("r1") == "lookout/r1/transitions/*"
    for bad in ("a/b", "x y", "", "**"):
        with pytest.raises(ValueError):
            keys.weights(bad)


def test_guide_of_the_first_state_travels_with_the_transition():
    ns = NStep(2, 0.9)
    g0, g1 = np.array([0.5, 1.0], np.float32), np.array([0.2, 0.1], np.float32)
    ns.push(obs(0), 1, 1.0, obs(1), False, False, g0)
    (t,) = ns.push(obs(1), 0, 1.0, obs(2), False, False, g1)
    assert t.guide is g0
    (t,) = ns.push(obs(2), 0, 1.0, obs(3), False, False, None)
    assert t.guide is g1
