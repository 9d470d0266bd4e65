"""Coverage planning for the thermal viewpoints: the MILP planner and the baselines.

A plan picks one viewpoint u_r at each of the next H positions r = k, .., k+H-1. With vis[r, i]
the voxels viewpoint i sees from position r, g >= 0 the per-voxel gain and ``covered`` the
voxels already measured, its value is the gain of the union of the newly seen voxels.

MILP (Petricek et al.): variables u in {0,1}^(H x N) and v in [0,1]^G,

    max  w^T v
    s.t. A u >= v        (a voxel group counts only when a chosen viewpoint sees it)
         B u  = 1        (one viewpoint per position)
         C u <= 0        (motion: u[r+1, j] <= sum_{i reaches j} u[r, i])
         u[k, i] = 0 for i not reachable from the current viewpoint

The motion rows are the neighbour form of the pairwise u[r,i] + u[r+1,j] <= 1 (i, j not
neighbours): with B u = 1 both admit the same binary u, and the neighbour form has the tighter LP
relaxation. Voxels with the same visibility column over the horizon are merged into one group
whose weight w is their summed gain (exact: they are covered together or not at all). Solved by
HiGHS through ``scipy.optimize.milp``.

Baselines: greedy (best reachable viewpoint now), optimal-incomplete (the MILP re-planned at each
position on the map seen so far), A* with an expanded-node limit (admissible heuristic: the sum
over the remaining positions of the best single viewpoint's remaining gain), brute force (tests).
"""

from __future__ import annotations

import heapq
import itertools
from collections.abc import Sequence

import numpy as np
from scipy import sparse
from scipy.optimize import LinearConstraint, milp

#: solver 'auto' enumerates when at most this many sequences are feasible (N = 25, horizon 6: 0.5 M)
MAX_ENUMERATE = 1_000_000


def _groups(vis_h: np.ndarray, gain: np.ndarray, covered: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(P (G, H*N) bool visibility of each group, w (G,) summed gain) of the uncovered voxels
    with gain > 0 seen from the horizon."""
    flat = vis_h.reshape(-1, vis_h.shape[-1])  # (H*N, M)
    keep = (~covered) & (gain > 0) & flat.any(axis=0)
    if not keep.any():
        return np.zeros((0, flat.shape[0]), bool), np.zeros(0)
    cols = flat[:, keep].T
    packed = np.packbits(cols, axis=1)
    _, first, inv = np.unique(packed, axis=0, return_index=True, return_inverse=True)
    w = np.bincount(inv.reshape(-1), weights=gain[keep], minlength=len(first))
    return cols[first], w


def plan_milp(
    vis: np.ndarray,
    gain: np.ndarray,
    covered: np.ndarray,
    k: int,
    prev: int | None,
    reach: np.ndarray,
    horizon: int,
    time_limit_s: float | None = None,
) -> tuple[float, list[int]]:
    """Best value and viewpoints over positions k .. k+H-1 (H clipped to the path's end).

    vis (K, N, M) bool, gain (M,) >= 0, covered (M,) bool, prev the viewpoint at position k-1
    (None: any first viewpoint), reach (N, N) the motion constraint.
    """
    K, N, _ = vis.shape
    H = min(horizon, K - k)
    if H <= 0:
        return 0.0, []
    P, w = _groups(vis[k : k + H], gain, covered)
    G, nu = len(w), H * N
    if G == 0:  # nothing left to gain: any feasible sequence (stay put when allowed)
        seq, cur = [], prev
        for _ in range(H):
            cur = cur if cur is not None else N // 2
            seq.append(cur)
        return 0.0, seq
    c = np.concatenate([np.zeros(nu), -w])
    rows = []
    # A u - v >= 0
    a = sparse.hstack([sparse.csr_matrix(P.astype(float)), -sparse.identity(G, format="csr")])
    rows.append(LinearConstraint(a, 0, np.inf))
    # B u = 1
    b = sparse.kron(sparse.identity(H), np.ones((1, N)))
    rows.append(LinearConstraint(sparse.hstack([b, sparse.csr_matrix((H, G))]), 1, 1))
    # C u <= 0: u[r+1, j] - sum_{i reaches j} u[r, i] <= 0
    if H > 1:
        blk = sparse.hstack([-sparse.csr_matrix(reach.T.astype(float)), sparse.identity(N)])  # (N, 2N)
        cm = sparse.lil_matrix(((H - 1) * N, nu + G))
        for r in range(H - 1):
            cm[r * N : (r + 1) * N, r * N : (r + 2) * N] = blk
        rows.append(LinearConstraint(cm.tocsr(), -np.inf, 0))
    ub = np.ones(nu + G)
    if prev is not None:
        ub[:N] = reach[prev].astype(float)
    integrality = np.concatenate([np.ones(nu), np.zeros(G)])
    options = {"disp": False, "mip_rel_gap": 1e-7}
    if time_limit_s:
        options["time_limit"] = float(time_limit_s)
    res = milp(c, integrality=integrality, bounds=(np.zeros(nu + G), ub), constraints=rows, options=options)
    plan_milp.last_gap = float(getattr(res, "mip_gap", 0.0) or 0.0) if res.status != 0 else 0.0
    if res.x is None:
        raise RuntimeError(f"MILP failed: {res.message}")
    u = res.x[:nu].reshape(H, N)
    seq = [int(np.argmax(u[r])) for r in range(H)]
    return plan_value(vis[k : k + H], gain, covered, seq), seq


def count_sequences(N: int, reach: np.ndarray, prev: int | None, H: int) -> int:
    """Number of feasible viewpoint sequences of length H (to choose the solver)."""
    n = reach[prev].astype(np.int64) if prev is not None else np.ones(N, np.int64)
    for _ in range(H - 1):
        n = reach.T.astype(np.int64) @ n
    return int(n.sum()) if H > 0 else 1


def plan_enumerate(
    vis: np.ndarray, gain: np.ndarray, covered: np.ndarray, k: int, prev: int | None, reach: np.ndarray, horizon: int
) -> tuple[float, list[int], np.ndarray]:
    """Exact optimum by vectorized enumeration of every feasible sequence (over voxel groups).

    Also returns the best value of the plans that start with each first viewpoint (-inf where
    that viewpoint is not reachable): q'(u') for every action at once, as guided Q needs.

    The coverage of each partial sequence is a bit set over the groups (one byte per 8), so a
    level costs one gather and one OR per sequence and byte, and a value is the sum of one table
    lookup per byte (the summed weight of that byte's set bits): 0.5 M sequences over 130 groups
    (N = 25, horizon 6) in a fraction of a second, where bool rows took seconds.
    """
    K, N, _ = vis.shape
    H = min(horizon, K - k)
    first_ok = reach[prev] if prev is not None else np.ones(N, bool)
    if H <= 0:
        return 0.0, [], np.where(first_ok, 0.0, -np.inf)
    Pm, w = _groups(vis[k : k + H], gain, covered)
    G = len(w)
    nbytes = max(1, -(-G // 8))
    views = np.zeros((H, N, nbytes), np.uint8)
    if G:
        views[:] = np.packbits(Pm.T.reshape(H, N, G), axis=-1)
    # table[b, v] = summed weight of the groups whose bits are set in byte value v at byte b
    bits = np.unpackbits(np.arange(256, dtype=np.uint8)[:, None], axis=1).astype(np.float64)  # (256, 8), MSB first
    wpad = np.zeros(nbytes * 8)
    wpad[:G] = w
    table = wpad.reshape(nbytes, 8) @ bits.T  # (nbytes, 256)
    last = np.flatnonzero(first_ok)  # (n,) last viewpoint of each partial sequence
    first = last.copy()
    cov = views[0, last]
    parents: list[tuple[np.ndarray, np.ndarray]] = []
    for r in range(1, H):
        node, j = np.nonzero(reach[last])
        cov = cov[node] | views[r, j]
        first, last = first[node], j
        parents.append((node, j))
    values = np.zeros(len(cov))
    for b in range(nbytes):  # one byte at a time: no (sequences x bytes) float temporary
        values += table[b, cov[:, b]]
    best = int(np.argmax(values))
    seq, i = [], best
    for node, j in reversed(parents):  # backtrack the best sequence through the levels
        seq.append(int(j[i]))
        i = int(node[i])
    seq.append(int(np.flatnonzero(first_ok)[i]))
    per_first = np.full(N, -np.inf)
    np.maximum.at(per_first, first, values)
    return float(values[best]), seq[::-1], per_first


def plan(
    vis: np.ndarray,
    gain: np.ndarray,
    covered: np.ndarray,
    k: int,
    prev: int | None,
    reach: np.ndarray,
    horizon: int,
    solver: str = "auto",
    max_enumerate: int = MAX_ENUMERATE,
) -> tuple[float, list[int]]:
    """The optimum over the horizon with the chosen exact solver: 'milp', 'enumerate', or 'auto'
    (enumeration when at most ``max_enumerate`` sequences are feasible, else the MILP)."""
    H = min(horizon, vis.shape[0] - k)
    if solver == "enumerate" or (solver == "auto" and count_sequences(vis.shape[1], reach, prev, H) <= max_enumerate):
        v, seq, _ = plan_enumerate(vis, gain, covered, k, prev, reach, horizon)
        return v, seq
    return plan_milp(vis, gain, covered, k, prev, reach, horizon)


def plan_value(vis_h: np.ndarray, gain: np.ndarray, covered: np.ndarray, seq: Sequence[int]) -> float:
    """Gain of the voxels newly covered by viewpoints ``seq`` at consecutive positions of vis_h."""
    seen = np.zeros(vis_h.shape[-1], bool)
    for r, i in enumerate(seq):
        seen |= vis_h[r, i]
    return float(gain[seen & ~covered].sum())


def plan_brute_force(
    vis: np.ndarray, gain: np.ndarray, covered: np.ndarray, k: int, prev: int | None, reach: np.ndarray, horizon: int
) -> tuple[float, list[int]]:
    """Exhaustive search over every feasible sequence (small instances, tests)."""
    K, N, _ = vis.shape
    H = min(horizon, K - k)
    best, best_seq = -1.0, []
    for seq in itertools.product(range(N), repeat=H):
        if prev is not None and not reach[prev, seq[0]]:
            continue
        if any(not reach[a, b] for a, b in zip(seq, seq[1:])):
            continue
        v = plan_value(vis[k : k + H], gain, covered, seq)
        if v > best + 1e-12:
            best, best_seq = v, list(seq)
    return best, best_seq


# --- policies over a whole path (baselines); each returns the viewpoint sequence ---


def known_upto(k: int, K: int, lag: int) -> int:
    """The last path position whose RGB-D frames the decision for position k has seen: k - lag
    (victim.map_lag; 1 = the paper's Algorithm 1, which picks position k's viewpoint while moving
    there from k - 1), never before position 0, whose frames come before any decision."""
    return max(min(k, K - 1) - lag, 0)


def run_greedy(
    vis: np.ndarray,
    gain: np.ndarray,
    reach: np.ndarray,
    start: int | None = None,
    first_seen: np.ndarray | None = None,
    lag: int = 0,
) -> list[int]:
    """The best reachable viewpoint now, on the voxels mapped by then (``first_seen`` with
    ``lag``, see :func:`known_upto`; None: every voxel). ``start``: the head's viewpoint before
    position 0 (None: any first viewpoint)."""
    K, N, M = vis.shape
    covered, prev, seq = np.zeros(M, bool), start, []
    for k in range(K):
        known = gain if first_seen is None else np.where(first_seen <= known_upto(k, K, lag), gain, 0.0)
        gains = (vis[k] & ~covered) @ known
        if prev is not None:
            gains = np.where(reach[prev], gains, -np.inf)
        i = int(np.argmax(gains))
        covered |= vis[k, i]
        seq.append(i)
        prev = i
    return seq


def run_optimal_incomplete(
    vis: np.ndarray,
    gain: np.ndarray,
    reach: np.ndarray,
    first_seen: np.ndarray,
    horizon: int,
    start: int | None = None,
    lag: int = 0,
) -> list[int]:
    """Re-plan at every position with the MILP on the voxels mapped by then (:func:`known_upto`)."""
    K, N, M = vis.shape
    covered, prev, seq = np.zeros(M, bool), start, []
    for k in range(K):
        known = np.where(first_seen <= known_upto(k, K, lag), gain, 0.0)
        _, seq_k = plan(vis, known, covered, k, prev, reach, horizon)
        i = seq_k[0]
        covered |= vis[k, i]
        seq.append(i)
        prev = i
    return seq


def run_optimal(
    vis: np.ndarray, gain: np.ndarray, reach: np.ndarray, time_limit_s: float | None = None, start: int | None = None
) -> tuple[float, list[int]]:
    """The MILP over the whole path on the full map (the reference of rs_dH); with a time limit
    the best plan found by then (``plan_milp.last_gap`` holds HiGHS's relative gap)."""
    return plan_milp(vis, gain, np.zeros(vis.shape[-1], bool), 0, start, reach, vis.shape[0], time_limit_s)


def run_astar(
    vis: np.ndarray, gain: np.ndarray, reach: np.ndarray, max_nodes: int = 100_000, start: int | None = None
) -> tuple[list[int], int, bool]:
    """A* (maximising) over viewpoint sequences on the full map, at most ``max_nodes`` expansions.

    Returns (sequence, nodes expanded, proved optimal). On reaching the limit, the 32 best frontier
    nodes are completed greedily and the best of those and of the complete plans found is kept.
    """
    K, N, _ = vis.shape
    # voxels with the same visibility over the whole path merged into weighted groups (exact: a
    # group is covered exactly when each of its voxels is); ~8x fewer columns than voxels
    P, w = _groups(vis, gain, np.zeros(vis.shape[-1], bool))
    vis, gain = np.ascontiguousarray(P.T.reshape(K, N, len(w))), w
    M = len(w)
    per_view = vis.astype(np.float64) * gain  # (K, N, M)
    rem0 = per_view.sum(axis=2)  # (K, N) remaining gain of each viewpoint

    def h(rem: np.ndarray, k_next: int) -> float:
        return float(rem[k_next:].max(axis=1).sum()) if k_next < K else 0.0

    counter = itertools.count()
    # node: (-f, tie, g, k_next, seq, covered packed); a node's remaining gains are recomputed when
    # it is expanded, so the frontier holds ~M/8 bytes per node
    root = (-h(rem0, 0), next(counter), 0.0, 0, (), np.packbits(np.zeros(M, bool)))
    heap = [root]
    expanded, best_done, best_seq = 0, -1.0, None
    while heap and expanded < max_nodes:
        negf, _, g, k, seq, cpk = heapq.heappop(heap)
        if k == K:
            return list(seq), expanded, True  # first complete node popped is optimal (admissible h)
        expanded += 1
        covered = np.unpackbits(cpk, count=M).astype(bool)
        prev = seq[-1] if seq else start
        kids = np.arange(N) if prev is None else np.flatnonzero(reach[prev])
        new = vis[k, kids] & ~covered  # (c, M) newly covered by each child
        g2 = g + new.astype(np.float64) @ gain  # (c,)
        if k + 1 < K:  # h of each child: best remaining gain per later position, after its view
            later = per_view[k + 1 :]  # (R, N, M), R = K - k - 1
            rem = later @ ~covered  # (R, N)
            taken = (later.reshape(-1, M) @ new.T.astype(np.float64)).reshape(*rem.shape, len(kids))
            h2 = (rem[:, :, None] - taken).max(axis=1).sum(axis=0)
        else:
            h2 = np.zeros(len(kids))
        for c, i in enumerate(kids):
            s2 = seq + (int(i),)
            if k + 1 == K and g2[c] > best_done:
                best_done, best_seq = float(g2[c]), list(s2)
            heapq.heappush(
                heap, (-(g2[c] + h2[c]), next(counter), float(g2[c]), k + 1, s2, np.packbits(covered | new[c]))
            )
    # limit reached: complete the best frontier nodes (by f) greedily, keep the best plan
    for _, _, g, k, seq, cpk in heapq.nsmallest(32, heap):
        covered = np.unpackbits(cpk, count=M).astype(bool)
        seq, prev = list(seq), (seq[-1] if seq else start)
        for kk in range(k, K):
            gains = (vis[kk] & ~covered) @ gain
            if prev is not None:
                gains = np.where(reach[prev], gains, -np.inf)
            i = int(np.argmax(gains))
            g += float(gain[vis[kk, i] & ~covered].sum())
            covered |= vis[kk, i]
            seq.append(i)
            prev = i
        if best_seq is None or g > best_done:
            best_done, best_seq = g, seq
    return best_seq, expanded, False


def sequence_gain(vis: np.ndarray, gain: np.ndarray, seq: Sequence[int]) -> float:
    """Total gain of a whole-path viewpoint sequence."""
    return plan_value(vis, gain, np.zeros(vis.shape[-1], bool), seq)


def respects_motion(seq: Sequence[int], reach: np.ndarray) -> bool:
    return all(reach[a, b] for a, b in zip(seq, seq[1:]))
