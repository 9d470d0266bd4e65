"""The coverage planners against brute force on small random instances, and the motion
constraint in every baseline policy."""

from __future__ import annotations

import numpy as np
import pytest

from lookout.envs.victim import planner as P
from lookout.envs.victim.scene import reachable, viewpoint_angles

pytestmark = pytest.mark.timeout(60)


def instance(seed: int, K: int = 4, N: int = 5, M: int = 40, step_deg: float = 45.0):
    rng = np.random.default_rng(seed)
    vis = rng.random((K, N, M)) < 0.15
    gain = np.where(rng.random(M) < 0.8, rng.exponential(1.0, M), 0.0)
    reach = reachable(viewpoint_angles(N, 180.0), step_deg)  # 45 deg spacing: neighbours only
    return vis, gain, reach


@pytest.mark.parametrize("seed", range(6))
def test_milp_and_enumeration_match_brute_force(seed):
    vis, gain, reach = instance(seed)
    rng = np.random.default_rng(100 + seed)
    covered = rng.random(vis.shape[-1]) < 0.2
    for k, prev, H in [(0, None, 3), (1, 2, 3), (2, 0, 2), (0, 4, 4)]:
        bf, bf_seq = P.plan_brute_force(vis, gain, covered, k, prev, reach, H)
        mv, m_seq = P.plan_milp(vis, gain, covered, k, prev, reach, H)
        ev, e_seq, per_first = P.plan_enumerate(vis, gain, covered, k, prev, reach, H)
        assert mv == pytest.approx(bf, abs=1e-6) and ev == pytest.approx(bf, abs=1e-9)
        for seq in (m_seq, e_seq):
            assert P.plan_value(vis[k : k + H], gain, covered, seq) == pytest.approx(bf, abs=1e-6)
            assert P.respects_motion(seq, reach) and (prev is None or reach[prev, seq[0]])
        assert per_first.max() == pytest.approx(bf)
        for u in range(vis.shape[1]):  # q'(u) = best plan starting with u
            if prev is not None and not reach[prev, u]:
                assert per_first[u] == -np.inf
            else:
                best_u = max(
                    P.plan_value(vis[k : k + H], gain, covered, s) for s in _seqs(vis.shape[1], H, reach) if s[0] == u
                )
                assert per_first[u] == pytest.approx(best_u)


def _seqs(N, H, reach):
    import itertools

    return [s for s in itertools.product(range(N), repeat=H) if all(reach[a, b] for a, b in zip(s, s[1:]))]


def test_count_sequences():
    reach = reachable(viewpoint_angles(5, 180.0), 45.0)
    assert P.count_sequences(5, reach, None, 3) == len(_seqs(5, 3, reach))
    assert P.count_sequences(5, reach, 0, 3) == sum(1 for s in _seqs(5, 3, reach) if reach[0, s[0]])


def test_nothing_to_gain_gives_a_feasible_plan():
    vis, gain, reach = instance(0)
    v, seq = P.plan_milp(vis, np.zeros_like(gain), np.zeros(vis.shape[-1], bool), 0, 1, reach, 3)
    assert v == 0.0 and len(seq) == 3 and P.respects_motion([1] + seq, reach)


@pytest.mark.parametrize("seed", range(3))
def test_every_baseline_respects_the_motion_constraint_and_optimal_bounds_them(seed):
    vis, gain, reach = instance(seed, K=5, N=7, M=60, step_deg=30.0)
    opt, opt_seq = P.run_optimal(vis, gain, reach)
    bf, _ = P.plan_brute_force(vis, gain, np.zeros(vis.shape[-1], bool), 0, None, reach, 5)
    assert opt == pytest.approx(bf, abs=1e-6)
    first_seen = np.random.default_rng(seed).integers(0, 5, vis.shape[-1])
    astar, _, proved = P.run_astar(vis, gain, reach, max_nodes=100_000)
    assert proved and P.sequence_gain(vis, gain, astar) == pytest.approx(opt, abs=1e-6)
    limited, n, _ = P.run_astar(vis, gain, reach, max_nodes=3)
    assert n <= 3 and len(limited) == 5
    for seq in (
        opt_seq,
        P.run_greedy(vis, gain, reach),
        P.run_optimal_incomplete(vis, gain, reach, first_seen, 3),
        astar,
        limited,
    ):
        assert len(seq) == 5 and P.respects_motion(seq, reach)
        assert P.sequence_gain(vis, gain, seq) <= opt + 1e-6
    # from a given head viewpoint (the env starts at the middle one)
    for seq in (
        P.run_optimal(vis, gain, reach, start=0)[1],
        P.run_greedy(vis, gain, reach, start=0),
        P.run_optimal_incomplete(vis, gain, reach, first_seen, 3, start=0),
        P.run_astar(vis, gain, reach, 100_000, start=0)[0],
    ):
        assert reach[0, seq[0]] and P.respects_motion(seq, reach)
    assert P.sequence_gain(vis, gain, P.run_astar(vis, gain, reach, 100_000, start=0)[0]) == pytest.approx(
        P.run_optimal(vis, gain, reach, start=0)[0]
    )


def test_enumeration_matches_the_milp_over_many_groups():
    """Hundreds of voxel groups (many bytes of the packed coverage), N = 9, horizon 4."""
    rng = np.random.default_rng(7)
    K, N, M = 5, 9, 600
    vis = rng.random((K, N, M)) < 0.05
    gain = rng.exponential(1.0, M)
    reach = reachable(viewpoint_angles(N, 180.0), 45.0)
    covered = rng.random(M) < 0.1
    for k, prev in ((0, 4), (1, 0)):
        ev, e_seq, per_first = P.plan_enumerate(vis, gain, covered, k, prev, reach, 4)
        mv, _ = P.plan_milp(vis, gain, covered, k, prev, reach, 4)
        assert len(P._groups(vis[k : k + 4], gain, covered)[1]) > 100
        assert ev == pytest.approx(mv, rel=1e-6)
        assert P.plan_value(vis[k : k + 4], gain, covered, e_seq) == pytest.approx(ev)
        assert per_first.max() == pytest.approx(ev) and P.respects_motion([prev] + e_seq, reach)


def test_greedy_and_optimal_incomplete_plan_only_on_what_is_mapped():
    """A voxel first mapped from position 1 is unknown to the decision for position 1 under
    map_lag 1 (the paper's Algorithm 1), known under map_lag 0."""
    vis = np.zeros((2, 3, 2), bool)
    vis[0, 1, 0] = True  # voxel 0: small, mapped at 0, seen from position 0 straight ahead
    vis[1, 2, 1] = True  # voxel 1: large, mapped only at 1, seen from position 1 at viewpoint 2
    vis[1, 0, 0] = True
    gain, first_seen = np.array([1.0, 5.0]), np.array([0, 1])
    reach = reachable(viewpoint_angles(3, 180.0), 180.0)  # any viewpoint from any
    assert P.known_upto(0, 2, 1) == 0 and P.known_upto(1, 2, 1) == 0 and P.known_upto(1, 2, 0) == 1
    assert P.run_greedy(vis, gain, reach, 1, first_seen, lag=0) == [1, 2]
    assert P.run_greedy(vis, gain, reach, 1, first_seen, lag=1)[1] != 2
    assert P.run_optimal_incomplete(vis, gain, reach, first_seen, 2, start=1, lag=0)[1] == 2
    assert P.run_optimal_incomplete(vis, gain, reach, first_seen, 2, start=1, lag=1)[1] != 2
