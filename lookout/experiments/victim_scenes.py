"""``lookout eval victim-scenes``: why greedy and optimal-incomplete come close to optimal, per scene generator.

For each scene setting (``--variants``: victim.layout x victim.map_lag) on the same held-out seeds
it reports greedy and optimal-incomplete rs_dH beside what decides how much knowing the map
ahead is worth (medians over scenes; gains are those the planner uses):

    mapped_at_0     share of the scene's coverable gain that the RGB-D frames of position 0 map
    lead            gain-weighted mean of (position the full-map optimum covers a voxel - position
                    it was first mapped): how many positions ahead the map holds what the plan needs
    first_sight     share of the optimum's gain covered at the very position it is first mapped
                    (unknown to a decision made one position earlier, victim.map_lag = 1)
    positions_seen  gain-weighted mean number of path positions from which a voxel can be covered
                    (few: a missed view is not made up later)
    views_seen      the same over (position, viewpoint) pairs
    person_covered  share of the person voxels any thermal viewpoint sees (occlusion)
    optimum_share   optimum / all coverable gain (how much the budget of one view per position leaves)

No policy is trained: the learned rows come from ``lookout eval victim-search``.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from lookout.envs.victim import planner as P
from lookout.envs.victim.env import EVAL_SEED0
from lookout.envs.victim.scene import LAYOUTS
from lookout.envs.victim.world import scene_map_from_config
from lookout.experiments.eval_victim_search import map_baselines

STATS = ("mapped_at_0", "lead", "first_sight", "positions_seen", "views_seen", "person_covered", "optimum_share")


def scene_stats(m, g: np.ndarray, opt_seq: Sequence[int]) -> dict[str, float]:
    """The module docstring's statistics of one scene map, ``g`` its planner gains and ``opt_seq``
    the full-map optimum's viewpoints."""
    coverable = m.vis.any(axis=(0, 1))
    total = float(g[coverable].sum())
    covered_at = np.full(m.vis.shape[-1], -1)
    cov = np.zeros(m.vis.shape[-1], bool)
    for k, i in enumerate(opt_seq):
        new = m.vis[k, i] & ~cov
        covered_at[new] = k
        cov |= new
    sel = (covered_at >= 0) & (g > 0)
    gs = g > 0
    lead = covered_at[sel] - m.first_seen[sel]
    person = m.all_y > 0.5
    person_cov = np.zeros(len(m.all_y), bool)
    person_cov[m.relevant_in_all[coverable]] = True
    return {
        "mapped_at_0": float(g[coverable & (m.first_seen <= 0)].sum() / total) if total else float("nan"),
        "lead": float(np.average(lead, weights=g[sel])) if sel.any() else float("nan"),
        "first_sight": float(g[sel][lead <= 0].sum() / g[sel].sum()) if sel.any() else float("nan"),
        "positions_seen": float(np.average(m.vis.any(axis=1).sum(axis=0)[gs], weights=g[gs])) if gs.any() else 0.0,
        "views_seen": float(np.average(m.vis.sum(axis=(0, 1))[gs], weights=g[gs])) if gs.any() else 0.0,
        "person_covered": float((person & person_cov).sum() / max(1, person.sum())),
        "optimum_share": float(g[cov].sum() / total) if total else float("nan"),
    }


def evaluate(vc, scenes: int, models, optimal_time_s: float) -> dict:
    """Greedy / optimal-incomplete rs_dH and the statistics per scene for one VictimConfig."""
    start = vc.viewpoints // 2
    rows = []
    for j in range(scenes):
        m = scene_map_from_config(EVAL_SEED0 + j, vc, models)
        g = m.gain(vc.gain_target, vc.min_gain)
        vo, so = P.run_optimal(m.vis, g, m.reach, optimal_time_s, start=start)
        if vo <= 0:
            continue
        row = {name: P.sequence_gain(m.vis, g, seq) / vo for name, seq in map_baselines(m, g, vc, start).items()}
        row.update(scene_stats(m, g, so))
        rows.append(row)
    keys = ("greedy", "optimal_incomplete") + STATS
    return {
        "scenes": len(rows),
        "mean": {k: float(np.nanmean([r[k] for r in rows])) for k in keys},
        "median": {k: float(np.nanmedian([r[k] for r in rows])) for k in keys},
        "per_scene": rows,
    }


def main(argv: Sequence[str]) -> int:
    from lookout.flags import parse_config, setup_logging

    def extra(p):
        p.add_argument("--scenes", type=int, default=64, help="held-out scenes")
        p.add_argument(
            "--variants",
            default="strip:0,strip:1,maze:0,maze:1",
            help="comma-separated layout:map_lag settings to compare on the same seeds",
        )
        p.add_argument("--optimal-time-s", type=float, default=30.0, help="time limit of the full-path MILP")
        p.add_argument("--json", default="", help="write the results here")

    args, cfg = parse_config("eval victim-scenes", argv, extra)
    setup_logging("eval")
    import torch

    torch.set_num_threads(1)
    variants = []
    for v in args.variants.split(","):
        layout, _, lag = v.partition(":")
        if layout not in LAYOUTS or lag not in ("0", "1"):
            raise SystemExit(f"--variants: {v!r} is not layout:map_lag with layout in {LAYOUTS} and lag 0 or 1")
        variants.append((layout, int(lag)))
    out, t0 = {}, time.monotonic()
    for layout, lag in variants:
        vc = dataclasses.replace(cfg.victim, layout=layout, map_lag=lag)
        models = None
        if vc.gain_mode == "models":
            from lookout.envs.victim.segmentation import load_or_train

            models = load_or_train(vc.seg_model_path, layout)
        out[f"{layout}:{lag}"] = evaluate(vc, args.scenes, models, args.optimal_time_s)
    keys = ("greedy", "optimal_incomplete") + STATS
    print(
        f"victim scenes: N={cfg.victim.viewpoints}, K={cfg.victim.positions}, {args.scenes} held-out scenes, "
        f"gain_mode={cfg.victim.gain_mode} (rs_dH: mean; statistics: median) {time.monotonic() - t0:.0f} s"
    )
    print(f"{'layout:map_lag':16s}" + "".join(f"{k[:14]:>15s}" for k in keys))
    for name, r in out.items():
        vals = [r["mean"][k] if k in ("greedy", "optimal_incomplete") else r["median"][k] for k in keys]
        print(f"{name:16s}" + "".join(f"{v:15.3f}" for v in vals))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(
            json.dumps(
                {"viewpoints": cfg.victim.viewpoints, "positions": cfg.victim.positions, "variants": out}, indent=2
            )
        )
    return 0
