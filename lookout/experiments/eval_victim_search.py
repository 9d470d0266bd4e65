"""``lookout eval victim-search``: the comparison of viewpoint policies (Petricek et al.).

On held-out scenes (seeds EVAL_SEED0 + j, never used for training) it reports
rs_dH = achieved sum of dH / optimal sum of dH (mean +- std over scenes) for

    greedy              best reachable viewpoint now
    q_policy            Double DQN with prioritized replay (learner.algorithm=double_dqn)
    gq_policy[F]        guided Q (learner.algorithm=guided_q), feature sets F = dH, dH+D, dH+D+dH_cog
    *_rgbd (--rgbd)     Q and GQ whose state holds S_theta's entropy instead of the map's gain
                        (victim.state_gain=rgbd: what a robot without labels knows)
    optimal_incomplete  the planner re-planned at every position on the map seen so far
    astar               A* with an expanded-node limit (--astar-nodes)
    optimal             the MILP over the whole path on the full map (= 1.0 by definition)

and the average precision of the final voxel segmentation (S_psi where the thermal camera looked,
S_theta elsewhere) for RGB-D only, each policy, and complete thermal coverage. The learned
policies are trained here first, in serial mode (the real actor and learner loops over an
in-process bus, learner/serial.py), on a pool of training scenes. Greedy vs optimal is also
reported for other discretizations (--discretizations).

Writes the table (stdout), ``--json`` and ``--png``.
"""

from __future__ import annotations

import argparse
import copy
import json
import logging
import math
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from lookout.envs.victim import planner as P
from lookout.envs.victim.env import EVAL_SEED0, FEATURE_SETS, VictimSearchEnv
from lookout.envs.victim.gain import average_precision
from lookout.envs.victim.world import scene_map_from_config

log = logging.getLogger(__name__)


def final_ap(m, covered: np.ndarray) -> float:
    """AP of the final segmentation: S_psi on thermally covered voxels, S_theta elsewhere."""
    score = m.all_p_theta.copy()
    idx = m.relevant_in_all[covered]
    score[idx] = m.all_p_psi[idx]
    return average_precision(score, m.all_y)


def covered_of(m, seq: Sequence[int]) -> np.ndarray:
    cov = np.zeros(m.vis.shape[-1], bool)
    for k, i in enumerate(seq):
        cov |= m.vis[k, i]
    return cov


def train_policy(cfg, algorithm: str, features: str, env_steps: int, run_dir: Path, extra: dict | None = None):
    """Train one policy in serial mode; returns its acting network."""
    import torch

    from lookout.experiments.serial import run_serial

    c = copy.deepcopy(cfg)
    c = c.replace(
        **{
            "learner.algorithm": algorithm,
            "victim.features": features,
            "run.env_steps": env_steps,
            "run.run_dir": str(run_dir),
            "run.rerun": False,
            "env.task": "victim_search",
            "victim.guide": algorithm == "guided_q",
            "learner.learning_starts": min(500, env_steps // 4),
            "learner.samples_per_insert": 32.0,
            # guided Q: follow the planner with p decaying 1 -> 0 over 80% of training (the paper's schedule)
            "actor.follow_expert_start": 1.0 if algorithm == "guided_q" else 0.0,
            "actor.follow_expert_steps": max(1, int(0.8 * env_steps)),
            **(extra or {}),
        }
    )
    torch.manual_seed(cfg.run.seed)
    learner = run_serial(c, learner_steps_per_iteration=8)
    log.info("%s [%s]: %d env steps, %d updates", algorithm, features, learner.env_steps(), learner.c.updates)
    return learner.algo.policy.eval()


def pretrain_gain_net(cfg, path: Path, episodes: int = 48, steps: int = 600) -> float:
    """Stage 1 of the paper's schedule: fit g(x) of GainQNetwork to per-cell gains (dH, or KL with
    victim.gain_target=kl) on random-viewpoint rollouts in the training scenes; saves g's weights."""
    import torch

    from lookout.learner.losses.guided import pretrain_gain
    from lookout.networks import GainQNetwork

    vc = copy.deepcopy(cfg.victim)
    vc.guide, vc.features = False, "dH+D+dH_cog"
    env = VictimSearchEnv(vc)
    rng = np.random.default_rng(cfg.run.seed)
    obs, target = [], []
    for _e in range(episodes):
        o, _ = env.reset(seed=int(rng.integers(0, 1 << 30)))
        for _ in range(vc.positions):
            obs.append(o)
            target.append(env.cell_gains())
            o, _, term, _, _ = env.step(int(rng.integers(0, vc.viewpoints)))
            if term:
                break
    net = GainQNetwork.from_config(cfg, env.observation_space.shape, vc.viewpoints)
    mse = pretrain_gain(net, torch.from_numpy(np.stack(obs)), torch.from_numpy(np.stack(target)).float(), steps=steps)
    torch.save(net.g.state_dict(), path)
    log.info("gain sub-network pretrained on %d states: mse %.4f", len(obs), mse)
    return mse


def map_baselines(m, g: np.ndarray, vc, start: int) -> dict[str, list[int]]:
    """Greedy and optimal-incomplete viewpoints on scene map ``m``: both plan on what is mapped
    when each decision is made (victim.map_lag)."""
    return {
        "greedy": P.run_greedy(m.vis, g, m.reach, start=start, first_seen=m.first_seen, lag=vc.map_lag),
        "optimal_incomplete": P.run_optimal_incomplete(
            m.vis, g, m.reach, m.first_seen, vc.horizon, start=start, lag=vc.map_lag
        ),
    }


def run_policy(net, vc, m) -> tuple[list[int], int]:
    """Greedy (argmax) rollout of a network on a scene map (actions clamped as in training):
    (viewpoints taken, how many argmax actions the motion constraint clamped)."""
    import torch

    env = VictimSearchEnv(vc)
    obs, _ = env.load_map(m)
    clamped = 0
    with torch.no_grad():
        for _ in range(vc.positions):
            a = int(net(torch.from_numpy(obs[None])).argmax(dim=1))
            obs, _, term, _, info = env.step(a)
            clamped += int(info["viewpoint"] != a)
            if term:
                break
    return env.seq, clamped


def paired(a: Sequence[float], b: Sequence[float]) -> dict:
    """Mean of a - b over the scenes both have, with its 95% t-interval (paired: same scenes)."""
    from scipy import stats as st

    d = np.asarray(a, np.float64) - np.asarray(b, np.float64)
    d = d[np.isfinite(d)]
    if len(d) < 2:
        return {"mean": float("nan"), "lo": float("nan"), "hi": float("nan"), "n": len(d)}
    half = float(st.t.ppf(0.975, len(d) - 1) * d.std(ddof=1) / np.sqrt(len(d)))
    return {"mean": float(d.mean()), "lo": float(d.mean() - half), "hi": float(d.mean() + half), "n": len(d)}


def stats(xs) -> dict:
    xs = np.asarray([x for x in xs if np.isfinite(x)], dtype=np.float64)
    return {"mean": float(xs.mean()) if len(xs) else float("nan"), "std": float(xs.std()) if len(xs) else float("nan")}


def main(argv: Sequence[str]) -> int:
    from lookout.flags import parse_config, setup_logging

    def extra(p: argparse.ArgumentParser) -> None:
        p.add_argument("--scenes", type=int, default=64, help="held-out scenes")
        p.add_argument("--json", default="", help="write the results here")
        p.add_argument("--png", default="", help="write the bar plot here ('' = next to --json)")
        p.add_argument("--train-steps", type=int, default=6000, help="env steps of each learned policy")
        p.add_argument("--train-scenes", type=int, default=192, help="training scene pool (victim.scene_pool)")
        p.add_argument("--features", default=",".join(FEATURE_SETS), help="GQ feature sets to train and compare")
        p.add_argument("--astar-nodes", type=int, default=0, help="A* node limit (0 = victim.astar_max_nodes)")
        p.add_argument("--optimal-time-s", type=float, default=120.0, help="time limit of the full-path MILP")
        p.add_argument("--discretizations", default="7,13,25", help="N for the greedy-vs-optimal check")
        p.add_argument("--no-learned", action="store_true", help="skip training the Q and GQ policies")
        p.add_argument(
            "--trimmed-compare",
            type=float,
            default=0.0,
            help="also train GQ with victim.guide_prob=P, without and with trimmed-Q TD rows (0 = skip)",
        )
        p.add_argument("--no-q", action="store_true", help="do not train the Q-policy (double DQN)")
        p.add_argument("--only-trimmed-compare", action="store_true", help="train only that pair of policies")
        p.add_argument(
            "--rgbd", action="store_true", help="also train Q and GQ on the RGB-D-only state (victim.state_gain=rgbd)"
        )
        p.add_argument(
            "--freeze-gain-updates", type=int, default=300, help="GQ: updates with the pretrained g(x) frozen"
        )

    args, cfg = parse_config("eval victim-search", argv, extra)
    setup_logging("eval")
    import torch

    torch.set_num_threads(1)
    vc = cfg.victim
    cfg = cfg.replace(**{"env.task": "victim_search", "victim.scene_pool": args.train_scenes, "actor.num_actors": 1})
    vc = cfg.victim
    models = None
    if vc.gain_mode == "models":
        from lookout.envs.victim.segmentation import load_or_train

        models = load_or_train(vc.seg_model_path, vc.layout)
    t0 = time.monotonic()
    astar_nodes = args.astar_nodes or vc.astar_max_nodes
    start = vc.viewpoints // 2

    # --- held-out scenes and the baselines ---
    maps = [scene_map_from_config(EVAL_SEED0 + j, vc, models) for j in range(args.scenes)]
    rs: dict[str, list[float]] = {k: [] for k in ("greedy", "optimal_incomplete", "astar", "optimal")}
    ap: dict[str, list[float]] = {
        k: [] for k in ("rgbd_only", "greedy", "optimal_incomplete", "astar", "optimal", "complete_thermal")
    }
    opt_val, gaps, astar_proved = [], [], 0
    for j, m in enumerate(maps):
        g = m.gain(vc.gain_target, vc.min_gain)
        vo, so = P.run_optimal(m.vis, g, m.reach, args.optimal_time_s, start=start)
        gaps.append(P.plan_milp.last_gap)
        opt_val.append(vo)
        seqs = {**map_baselines(m, g, vc, start), "optimal": so}
        sa, _, proved = P.run_astar(m.vis, g, m.reach, astar_nodes, start=start)
        astar_proved += int(proved)
        seqs["astar"] = sa
        for name, seq in seqs.items():
            assert P.respects_motion([start] + list(seq), m.reach), name
            rs[name].append(P.sequence_gain(m.vis, g, seq) / vo if vo > 0 else float("nan"))
            ap[name].append(final_ap(m, covered_of(m, seq)))
        ap["rgbd_only"].append(final_ap(m, np.zeros(m.vis.shape[-1], bool)))
        ap["complete_thermal"].append(final_ap(m, m.vis.any(axis=(0, 1))))
        log.info(
            "scene %d/%d: optimal %.2f (gap %.3f), greedy %.3f, OI %.3f, A* %.3f",
            j + 1,
            len(maps),
            vo,
            gaps[-1],
            rs["greedy"][-1],
            rs["optimal_incomplete"][-1],
            rs["astar"][-1],
        )

    # --- learned policies ---
    learned: dict[str, dict] = {}
    pretrain_mse: dict[str, float] = {}
    if not args.no_learned:
        with tempfile.TemporaryDirectory(prefix="victim-eval-") as tmp:
            todo = [("q_policy", "double_dqn", "dH+D+dH_cog", {})] + [
                (f"gq_policy[{f}]", "guided_q", f, {}) for f in args.features.split(",") if f
            ]
            if args.rgbd:  # the same two learners when the state's gain plane is RGB-D only (S_theta entropy)
                todo += [
                    ("q_policy_rgbd", "double_dqn", "dH+D+dH_cog", {"victim.state_gain": "rgbd"}),
                    ("gq_policy_rgbd[dH+D+dH_cog]", "guided_q", "dH+D+dH_cog", {"victim.state_gain": "rgbd"}),
                ]
            if args.trimmed_compare > 0:  # guided vs guided + trimmed when only a fraction of states has a target
                p = args.trimmed_compare
                todo += [
                    (f"gq_partial[p={p}]", "guided_q", "dH+D+dH_cog", {"victim.guide_prob": p}),
                    (
                        f"gq_trimmed[p={p}]",
                        "guided_q",
                        "dH+D+dH_cog",
                        {"victim.guide_prob": p, "guided.trimmed_mix": True},
                    ),
                ]
            if args.only_trimmed_compare:
                todo = todo[-2:]
            if args.no_q:
                todo = [t for t in todo if t[0] != "q_policy"]
            for name, algo, feats, extra in todo:
                t1 = time.monotonic()
                mode = extra.get("victim.state_gain", vc.state_gain)
                gain_net = Path(tmp) / f"gain_net_{mode}.pt"
                if mode not in pretrain_mse:  # stage 1, once per state encoding
                    pretrain_mse[mode] = pretrain_gain_net(cfg.replace(**{"victim.state_gain": mode}), gain_net)
                extra = {
                    "guided.gain_net_path": str(gain_net),
                    "guided.freeze_gain_updates": args.freeze_gain_updates,
                    **extra,
                }
                net = train_policy(cfg, algo, feats, args.train_steps, Path(tmp) / f"run{len(learned)}", extra)
                vcf = copy.deepcopy(vc)
                vcf.features, vcf.guide, vcf.state_gain = feats, False, mode
                r, a, clamped = [], [], 0
                for m in maps:
                    g = m.gain(vc.gain_target, vc.min_gain)
                    seq, c = run_policy(net, vcf, m)
                    clamped += c
                    assert P.respects_motion([start] + seq, m.reach), name
                    r.append(P.sequence_gain(m.vis, g, seq))
                    a.append(final_ap(m, covered_of(m, seq)))
                r = [x / v if v > 0 else float("nan") for x, v in zip(r, opt_val)]
                learned[name] = {
                    "rs": r,
                    "ap": a,
                    "train_s": time.monotonic() - t1,
                    "features": feats,
                    "state_gain": mode,
                    "clamped_fraction": clamped / (len(maps) * vc.positions),
                }
                log.info("%s: rs_dH %.3f (%.0f s)", name, np.nanmean(r), learned[name]["train_s"])

    # --- discretizations: greedy vs optimal for other N ---
    disc = {}
    for n in [int(x) for x in args.discretizations.split(",") if x]:
        if n == vc.viewpoints:
            disc[n] = stats(rs["greedy"])
            continue
        v2 = copy.deepcopy(vc)
        v2.viewpoints = n
        vals = []
        for j in range(min(args.scenes, 8)):
            m = scene_map_from_config(EVAL_SEED0 + j, v2, models)
            g = m.gain(vc.gain_target, vc.min_gain)
            vo = P.run_optimal(m.vis, g, m.reach, args.optimal_time_s, start=n // 2)[0]
            vals.append(P.sequence_gain(m.vis, g, map_baselines(m, g, v2, n // 2)["greedy"]) / vo)
        disc[n] = stats(vals)

    # --- report ---
    out_rs = {k: stats(v) for k, v in rs.items()}
    out_ap = {k: stats(v) for k, v in ap.items()}
    gq = {k: v for k, v in learned.items() if k.startswith("gq_policy[")}  # the map-gain state's feature sets
    for k, v in learned.items():
        out_rs[k] = stats(v["rs"])
        out_ap[k] = stats(v["ap"])
    per_scene = {**rs, **{k: v["rs"] for k, v in learned.items()}}
    pairs = {}
    if gq:
        best = max(gq, key=lambda k: out_rs[k]["mean"])
        out_rs["gq_policy"] = dict(out_rs[best], features=gq[best]["features"])
        out_ap["gq_policy"] = out_ap[best]
        for other in ("greedy", "q_policy", "optimal_incomplete"):
            if other in per_scene:
                pairs[f"gq_policy - {other}"] = paired(per_scene[best], per_scene[other])
    result = {
        "rs_dH": out_rs,
        "ap": out_ap,
        "scenes": len(maps),
        "settings": {
            "viewpoints": vc.viewpoints,
            "positions": vc.positions,
            "horizon": vc.horizon,
            "max_step_deg": vc.max_step_deg,
            "gain_mode": vc.gain_mode,
            "gain_target": vc.gain_target,
            "min_gain": vc.min_gain,
            "astar_max_nodes": astar_nodes,
            "astar_proved": astar_proved,
            "optimal_max_gap": float(max(gaps) if gaps else 0.0),
            "train_steps": args.train_steps,
            "train_scenes": args.train_scenes,
            "gain_pretrain_mse": pretrain_mse,
            "state_gain": vc.state_gain,
            "layout": vc.layout,
            "map_lag": vc.map_lag,
            "freeze_gain_updates": args.freeze_gain_updates,
            "wall_s": time.monotonic() - t0,
        },
        "greedy_by_viewpoints": {str(k): v for k, v in disc.items()},
        "paired": pairs,
        # argmax actions the motion constraint clamped (the net ranked an unreachable viewpoint first)
        "clamped_fraction": {k: v["clamped_fraction"] for k, v in learned.items()},
        "per_scene_rs_dH": per_scene,
    }
    print(table(result))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result, indent=2))
    png = args.png or (str(Path(args.json).with_suffix(".png")) if args.json else "")
    if png:
        plot(result, png)
    return 0


PAPER = {
    "greedy": 0.66,
    "q_policy": 0.72,
    "gq_policy": "0.81-0.88",
    "optimal_incomplete": 0.85,
    "astar": 0.94,
    "optimal": 1.0,
}


def table(r: dict) -> str:
    lines = [
        f"victim search: {r['scenes']} held-out scenes, N={r['settings']['viewpoints']}, "
        f"K={r['settings']['positions']}, gain_mode={r['settings']['gain_mode']}, "
        f"layout={r['settings'].get('layout', 'strip')}, map_lag={r['settings'].get('map_lag', 0)}",
        f"{'policy':28s} {'rs_dH':>15s} {'AP':>15s}  paper rs_dH",
    ]
    for k, v in r["rs_dH"].items():
        a = r["ap"].get(k, {"mean": math.nan, "std": math.nan})
        lines.append(
            f"{k:28s} {v['mean']:7.3f} ± {v['std']:5.3f} {a['mean']:7.3f} ± {a['std']:5.3f}  {PAPER.get(k, '')}"
        )
    for k in ("rgbd_only", "complete_thermal"):
        a = r["ap"][k]
        lines.append(f"{k:28s} {'':>15s} {a['mean']:7.3f} ± {a['std']:5.3f}")
    for k, v in r.get("paired", {}).items():
        lines.append(f"paired {k}: {v['mean']:+.3f} (95% CI {v['lo']:+.3f} .. {v['hi']:+.3f}, {v['n']} scenes)")
    lines.append(
        "greedy rs_dH by N: "
        + ", ".join(f"N={k}: {v['mean']:.3f} ± {v['std']:.3f}" for k, v in r["greedy_by_viewpoints"].items())
    )
    return "\n".join(lines)


def plot(r: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [k for k in r["rs_dH"] if k != "gq_policy"]
    means = [r["rs_dH"][k]["mean"] for k in names]
    stds = [r["rs_dH"][k]["std"] for k in names]
    fig, ax = plt.subplots(figsize=(9, 4))
    ax.bar(range(len(names)), means, yerr=stds, capsize=3, color="tab:blue")
    ax.set_xticks(range(len(names)))
    ax.set_xticklabels(names, rotation=30, ha="right", fontsize=8)
    ax.set_ylabel("rs_dH (achieved / optimal)")
    ax.set_ylim(0, 1.1)
    ax.set_title(f"victim search, {r['scenes']} held-out scenes")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
