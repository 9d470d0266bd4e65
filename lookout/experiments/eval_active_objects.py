"""``lookout eval active-objects``: Table II of "Active Visual Learning for Robots with Dueling Deep
Q-Networks and Transformer Encoders" on the generated homes (docs/active-objects.md).

Per Table I split and seed:

- the learned policies are trained on the split's two training homes in serial mode (the real
  :class:`~lookout.actors.loop.Actor` and :class:`~lookout.learner.loop.Learner` objects over an
  in-process bus, experiments/serial.py; algorithm ``active_dueling``):

      proposed            eqs. 3-6 reward, window + transformer, factored dueling head
      no_context          active.context=false (the current view only)
      no_dueling          active.dueling=false (a plain 72-way head)
      semantic_curiosity  active.reward=semantic_curiosity (Chaplot et al. 2020)
      divergency_3d       active.reward=divergency_3d (the stand-in for R3ED's 3D divergency)

- every learned policy (epsilon-greedy at ``EVAL_EPSILON``) and every heuristic (random, unidirectional, max_distance) collects
  for ``active.episode_steps`` steps in the split's test home from the same start node and yaw
  (drawn from the seed); V_1 is fine-tuned on the distinct views collected
  (pipeline.finetune_and_eval) and scored on the test home: mAP@0.25 / @0.5 over all its views
  and over the ones not collected. ``pretrain`` is V_1 without fine-tuning.

Writes the table (stdout), ``--json`` (``policies.<name>.mAP25|mAP50.{split1..4, mean, std}``,
distinct views, training stats, paired 95% bootstrap intervals over split x seed, the Table II
ordering checks) and ``--png`` (bars per policy and split, one test-home trajectory per policy).
"""

from __future__ import annotations

import argparse
import copy
import json
import logging
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from lookout.config import ActiveConfig

log = logging.getLogger(__name__)

HEURISTIC_NAMES = ("random", "unidirectional", "max_distance")
#: learned policy -> the config it trains with (everything else as given)
LEARNED: dict[str, dict] = {
    "proposed": {},
    "no_context": {"active.context": False},
    "no_dueling": {"active.dueling": False},
    "semantic_curiosity": {"active.reward": "semantic_curiosity"},
    "divergency_3d": {"active.reward": "divergency_3d"},
}
#: not the paper's: one-step greedy on the env's reward from ground truth (heuristics.RewardOracle)
ORACLE = "reward_oracle"
POLICIES = (
    "pretrain",
    "random",
    "unidirectional",
    "max_distance",
    "semantic_curiosity",
    "divergency_3d",
    "proposed",
    "no_context",
    "no_dueling",
    ORACLE,
)
METRICS = ("mAP25", "mAP50")
#: Table II of the paper, mAP@0.25 per split 1..4 (mAP@0.5 is printed only for pretrain / random / proposed)
PAPER_MAP25: dict[str, tuple[float, float, float, float]] = {
    "pretrain": (19.08, 18.91, 20.43, 19.57),
    "random": (42.78, 41.62, 43.12, 43.74),
    "unidirectional": (49.07, 48.19, 49.64, 48.69),
    "max_distance": (53.18, 54.76, 55.41, 55.27),
    "semantic_curiosity": (60.32, 59.48, 60.89, 61.73),
    "divergency_3d": (63.14, 62.79, 63.80, 63.94),
    "proposed": (67.12, 66.28, 66.63, 67.49),
    "no_context": (61.73, 59.65, 60.93, 61.57),
    "no_dueling": (65.27, 64.13, 65.19, 65.68),
}
PAPER_MAP50_PROPOSED = (30.03, 29.96, 31.45, 31.74)


#: env steps per learned policy: about 25-35 s of serial training each on one loaded core, so a
#: ``--splits 1 --seeds 1`` run (5 policies) stays within 5 minutes on 2 cores. 5,000 steps at 20
#: per insert scored better on held-out home 6 (50.8 against 46.7), but took the full eval to
#: 1,920 s, past its 30 minutes (docs/active-objects.md, "Tried: 5,000 env steps")
TRAIN_STEPS = 2500
#: eq. 6 weights: the config's defaults, chosen on the training homes and frozen there (no test
#: home involved). lambda_k: train on split 1's home 5, greedy on held-out home 6; at 0.1 a new view
#: earns about 0.22 - 0.42 (agreement) < 0 on average while a repeated view earns 0, so the policy
#: learned to stay (1-21 distinct views of 100); 1 gave 62-70, 3 gave 4-10. lambda_e = 5 and
#: lambda_p = 0: the best of five weightings for the reward oracle's mAP on every split's training
#: homes (lookout.experiments.active_oracle_check); the agreement term lowered it at each
#: (docs/active-objects.md)
LAMBDAS = (ActiveConfig.lambda_k, ActiveConfig.lambda_e, ActiveConfig.lambda_p)
#: learner settings of the learned policies, chosen like the lambdas (train on split 1's home 5,
#: collect on held-out home 6; lookout.experiments.active_tuning): the config's 8 samples per
#: insert and a target copy every 200 updates give ~330 updates and 1.5 target copies in
#: TRAIN_STEPS; these ~1,280 and 25, and a few more distinct views (docs/active-objects.md)
LEARNER = {"learner.samples_per_insert": 32.0, "learner.target_update_interval": 50}
#: epsilon of a learned policy's collection in the test home. Chosen on held-out training home 6
#: (trained on home 5; lookout.experiments.active_tuning, 8 seeds, with map=True): with relative
#: yaws, greedy scored the best mAP@0.25 there (46.7, against 45.3 at 0.15). With absolute yaws
#: greedy repeated its own loops and 0.15 was best (68.9 distinct views against 46.6 greedy;
#: mAP 44.9 against 40.1), the eval's value until 2026-12-25 (docs/active-objects.md)
EVAL_EPSILON = 0.0


# --- pure parts (tested in tests/unit/test_eval_active_objects.py) ---


def parse_lambdas(text: str) -> tuple[float, float, float]:
    try:
        xs = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise ValueError(f"--lambdas must be three comma-separated numbers, got {text!r}") from None
    if len(xs) != 3 or not all(np.isfinite(x) and x >= 0 for x in xs):
        raise ValueError(f"--lambdas must be three finite non-negative numbers, got {text!r}")
    return xs  # type: ignore[return-value]


def lambda_settings(lambdas: Sequence[float]) -> dict[str, float]:
    """Config settings for an eq. 6 weighting (lambda_k, lambda_e, lambda_p)."""
    return dict(zip(("active.lambda_k", "active.lambda_e", "active.lambda_p"), lambdas, strict=True))


def parse_splits(text: str) -> list[int]:
    from lookout.envs.active_objects.views import SPLITS

    try:
        splits = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise ValueError(f"--splits must be comma-separated integers, got {text!r}") from None
    bad = [s for s in splits if s not in SPLITS]
    if not splits or bad or len(set(splits)) != len(splits):
        raise ValueError(f"--splits must name distinct splits of {sorted(SPLITS)}, got {text!r}")
    return splits


def bootstrap_interval(
    diffs: Sequence[float], resamples: int = 10_000, level: float = 0.95, seed: int = 0
) -> dict[str, float]:
    """Percentile bootstrap of the mean of paired differences (one per split x seed cell)."""
    d = np.asarray(list(diffs), np.float64)
    if d.ndim != 1 or len(d) == 0 or not np.isfinite(d).all():
        raise ValueError(f"need one or more finite differences, got {list(diffs)!r}")
    if not 0.0 < level < 1.0 or resamples < 1:
        raise ValueError(f"level must be in (0, 1) and resamples >= 1, got {level}, {resamples}")
    rng = np.random.default_rng(seed)
    means = d[rng.integers(len(d), size=(resamples, len(d)))].mean(axis=1)
    a = (1.0 - level) / 2.0
    return {
        "mean": float(d.mean()),
        "lo": float(np.quantile(means, a)),
        "hi": float(np.quantile(means, 1.0 - a)),
        "n": int(len(d)),
    }


def summarise(cells: dict[str, dict[tuple[int, int], dict]], splits: Sequence[int]) -> dict[str, dict]:
    """``cells[policy][(split, seed)]`` = one collection's result -> ``policies`` of the JSON:
    per metric ``split<N>`` (mean over seeds), ``mean`` and ``std`` over every split x seed cell."""
    out: dict[str, dict] = {}
    for name, per in cells.items():
        entry: dict = {}
        for m in (*METRICS, "mAP25_uncollected", "mAP50_uncollected", "distinct_views"):
            vals = {k: r[m] for k, r in per.items() if m in r}
            if not vals:
                continue
            row = {f"split{s}": float(np.mean([v for (sp, _), v in vals.items() if sp == s])) for s in splits}
            xs = np.asarray(list(vals.values()), np.float64)
            row.update(mean=float(xs.mean()), std=float(xs.std()), n=int(len(xs)))
            entry[m] = row
        out[name] = entry
    return out


def paired(cells: dict[str, dict[tuple[int, int], dict]], a: str, b: str | Sequence[str], metric: str) -> list[float]:
    """Per split x seed cell: a - b, or a - the best of several (per cell) when b is a sequence."""
    bs = [b] if isinstance(b, str) else list(b)
    keys = sorted(set(cells[a]).intersection(*(cells[x] for x in bs)))
    return [cells[a][k][metric] - max(cells[x][k][metric] for x in bs) for k in keys]


def intervals(cells: dict[str, dict[tuple[int, int], dict]]) -> dict[str, dict]:
    """The two paired 95% bootstrap intervals the issue asks for, on both metrics."""
    out: dict[str, dict] = {}
    for metric in METRICS:
        if all(p in cells and cells[p] for p in ("proposed", *HEURISTIC_NAMES)):
            out[f"proposed_minus_best_heuristic.{metric}"] = bootstrap_interval(
                paired(cells, "proposed", HEURISTIC_NAMES, metric)
            )
        if all(p in cells and cells[p] for p in (ORACLE, *HEURISTIC_NAMES)):
            out[f"{ORACLE}_minus_best_heuristic.{metric}"] = bootstrap_interval(
                paired(cells, ORACLE, HEURISTIC_NAMES, metric)
            )
        if all(p in cells and cells[p] for p in ("proposed", "no_context")):
            out[f"proposed_minus_no_context.{metric}"] = bootstrap_interval(
                paired(cells, "proposed", "no_context", metric)
            )
    return out


def _chain(policies: dict, names: Sequence[str], metric: str) -> bool | None:
    if not all(n in policies and metric in policies[n] for n in names):
        return None
    means = [policies[n][metric]["mean"] for n in names]
    return bool(all(x < y for x, y in zip(means, means[1:], strict=False)))


def ordering_checks(policies: dict, ci: dict) -> dict[str, bool | None]:
    """The "Done when" checks of issue 16 (None where a policy or interval is missing)."""
    checks: dict[str, bool | None] = {}
    for metric in METRICS:
        checks[f"main_ordering.{metric}"] = _chain(
            policies, ("pretrain", "random", "unidirectional", "max_distance", "proposed"), metric
        )
    k = "proposed_minus_best_heuristic.mAP25"
    checks["proposed_minus_best_heuristic>=2.0_and_ci_above_0"] = (
        bool(ci[k]["mean"] >= 2.0 and ci[k]["lo"] > 0.0) if k in ci else None
    )
    checks["ablations.mAP25"] = _chain(policies, ("no_context", "no_dueling", "proposed"), "mAP25")
    k = "proposed_minus_no_context.mAP25"
    checks["proposed_minus_no_context>=1.0"] = bool(ci[k]["mean"] >= 1.0) if k in ci else None
    checks["learned_baselines.mAP25"] = _chain(
        policies, ("max_distance", "semantic_curiosity", "divergency_3d", "proposed"), "mAP25"
    )
    return checks


def table(r: dict) -> str:
    splits = r["splits"]
    head = " ".join(f"{'s' + str(s):>6s}" for s in splits)
    lines = [
        f"mAP@0.25 / mAP@0.5 on the test home, {r['seeds']} seed(s) per split; paper = Table II mAP@0.25",
        f"{'policy':20s} {head} {'mean':>6s} {'std':>5s} | {head} {'mean':>6s} | {'views':>5s} | paper {head}",
    ]
    for name in POLICIES:
        p = r["policies"].get(name)
        if not p:
            continue
        m25 = " ".join(f"{p['mAP25'][f'split{s}']:6.2f}" for s in splits)
        m50 = " ".join(f"{p['mAP50'][f'split{s}']:6.2f}" for s in splits)
        views = f"{p['distinct_views']['mean']:5.1f}" if "distinct_views" in p else f"{'-':>5s}"
        paper = " ".join(f"{PAPER_MAP25[name][s - 1]:6.2f}" if name in PAPER_MAP25 else f"{'-':>6s}" for s in splits)
        lines.append(
            f"{name:20s} {m25} {p['mAP25']['mean']:6.2f} {p['mAP25']['std']:5.2f} | {m50} "
            f"{p['mAP50']['mean']:6.2f} | {views} | paper {paper}"
        )
    for k, v in r["intervals"].items():
        lines.append(f"{k}: {v['mean']:+.2f} [{v['lo']:+.2f}, {v['hi']:+.2f}] (n={v['n']})")
    for k, v in r["checks"].items():
        lines.append(f"check {k}: {v}")
    return "\n".join(lines)


# --- the parts that run ---


def train_policy(cfg, settings: dict, split: int, seed: int, env_steps: int, run_dir: Path, home: int = 0):
    """Train one learned policy in serial mode on the split's training homes (``home`` 0: all of
    them), with config ``settings`` on top of ``cfg``; (network, stats)."""
    import torch

    from lookout.experiments.serial import run_serial

    c = copy.deepcopy(cfg).replace(
        **{
            "env.task": "active_objects",
            "active.split": split,
            "active.home": home,
            "run.seed": seed,
            "run.env_steps": env_steps,
            "run.run_dir": str(run_dir),
            "run.rerun": False,
            **settings,
        }
    )
    torch.manual_seed(seed)
    t0 = time.perf_counter()
    learner = run_serial(c, learner_steps_per_iteration=8)
    seconds = time.perf_counter() - t0
    stats = {
        "env_steps": int(learner.env_steps()),
        "updates": int(learner.c.updates),
        "seconds": round(seconds, 1),
        "final_return_mean": float(np.mean(learner.recent_returns)) if learner.recent_returns else None,
    }
    log.info("split %d home %d seed %d %s: %s", split, home, seed, settings, stats)
    return learner.algo.policy.eval(), stats


def collect(env, act, seed: int, start: tuple[int, int]) -> dict:
    views = env.run_episode(act, seed=seed, options={"node": start[0], "yaw": start[1]})
    home = env.state().home
    nodes = [int(v) // 8 for v in views]
    return {"views": views, "nodes": nodes, "clamped": int(env.clamped), "home": int(home.home)}


def evaluate_cell(
    cfg, split: int, seed: int, train_steps: int, tmp: Path, learned: bool = True
) -> tuple[dict[str, dict], dict[str, dict], dict[str, list[int]]]:
    """One split x seed cell: {policy: its record}, {learned policy: training stats}, {policy: the
    test-home nodes it visited}. It reads only its arguments and the prepared split, and every
    random stream in it is seeded from (split, seed), so a cell gives the same record in any
    process and in any order (what ``--workers`` relies on)."""
    from lookout.envs.active_objects import pipeline
    from lookout.envs.active_objects.env import ActiveObjectsEnv, epsilon_greedy
    from lookout.envs.active_objects.heuristics import RewardOracle, bind, make_heuristic
    from lookout.envs.active_objects.views import SPLITS, YAWS

    test = SPLITS[split][2]
    test_cfg = cfg.replace(**{"active.split": split, "active.home": test})
    hv, tab = pipeline.load_home_and_table(test_cfg.active, split, test)
    rng = np.random.default_rng([split, seed])
    start = (int(rng.integers(hv.num_nodes)), int(rng.integers(YAWS)))
    runs: dict[str, dict] = {}
    for name in HEURISTIC_NAMES:
        env = ActiveObjectsEnv(test_cfg, tables=[(hv, tab)])
        runs[name] = collect(env, bind(make_heuristic(name), np.random.default_rng([split, seed, 1])), seed, start)
    env = ActiveObjectsEnv(test_cfg, tables=[(hv, tab)])
    runs[ORACLE] = collect(env, bind(RewardOracle(env.reward_fn), np.random.default_rng([split, seed, 3])), seed, start)
    train: dict[str, dict] = {}
    for name in LEARNED if learned else ():
        net, train[name] = train_policy(
            cfg, {**LEARNER, **LEARNED[name]}, split, seed, train_steps, tmp / f"s{split}-{seed}-{name}"
        )
        # the learned policy reads the env it was trained with (window, context) in the test home
        env = ActiveObjectsEnv(test_cfg.replace(**LEARNED[name]), tables=[(hv, tab)])
        act = epsilon_greedy(net, EVAL_EPSILON, np.random.default_rng([split, seed, 2]))
        runs[name] = collect(env, act, seed, start)
    cells: dict[str, dict] = {}
    for name, run in runs.items():
        r = pipeline.finetune_and_eval(cfg.active, split, run["views"], seed=seed)
        cells[name] = {
            **{k: r[k] for k in ("mAP25", "mAP50", "mAP25_uncollected", "mAP50_uncollected")},
            "distinct_views": r["collected_distinct"],
            "clamped": run["clamped"],
            "start": list(start),
        }
        log.info("split %d seed %d %s: %s", split, seed, name, cells[name])
    cells["pretrain"] = {"mAP25": r["pretrain_mAP25"], "mAP50": r["pretrain_mAP50"]}
    return cells, train, {name: run["nodes"] for name, run in runs.items()}


def _worker_setup() -> None:
    import torch

    from lookout.flags import setup_logging

    setup_logging("eval")
    torch.set_num_threads(1)


def evaluate_cells(
    cfg, cells: Sequence[tuple[int, int]], train_steps: int, tmp: Path, learned: bool, workers: int
) -> list[tuple[dict, dict, dict]]:
    """:func:`evaluate_cell` for every (split, seed), in that order; ``workers`` > 1 runs them in
    that many spawned processes (one torch thread each). A cell that fails raises here."""
    if workers <= 1 or len(cells) <= 1:
        return [evaluate_cell(cfg, s, k, train_steps, tmp, learned) for s, k in cells]
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    ctx = multiprocessing.get_context("spawn")  # torch and fork do not mix
    with ProcessPoolExecutor(min(workers, len(cells)), mp_context=ctx, initializer=_worker_setup) as pool:
        futures = [pool.submit(evaluate_cell, cfg, s, k, train_steps, tmp, learned) for s, k in cells]
        return [f.result() for f in futures]


def plot(r: dict, path: str, homes: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [n for n in POLICIES if r["policies"].get(n)]  # --no-learned leaves the learned ones empty
    splits = r["splits"]
    traj = r["trajectories"]
    ncols = max(1, len(traj["paths"]))
    fig = plt.figure(figsize=(max(10, 2.2 * ncols), 8))
    gs = fig.add_gridspec(2, ncols)
    for row, metric in enumerate(METRICS):
        ax = fig.add_subplot(gs[0, : max(1, ncols // 2)] if row == 0 else gs[0, max(1, ncols // 2) :])
        w = 0.8 / len(splits)
        for j, s in enumerate(splits):
            ys = [r["policies"][n][metric][f"split{s}"] for n in names]
            ax.bar(np.arange(len(names)) + j * w, ys, width=w, label=f"split {s}")
        ax.set_xticks(np.arange(len(names)) + 0.4 - w / 2)
        ax.set_xticklabels(names, rotation=40, ha="right", fontsize=7)
        ax.set_ylabel(f"{metric} (%)")
        ax.legend(fontsize=7)
    hv = homes[traj["home"]]
    for j, (name, nodes) in enumerate(traj["paths"].items()):
        ax = fig.add_subplot(gs[1, j])
        if hv.footprint is not None:
            x0, y0, cell = hv.footprint_origin
            h, w_ = hv.footprint.shape
            ax.imshow(hv.footprint, origin="lower", cmap="Greys", extent=(x0, x0 + w_ * cell, y0, y0 + h * cell))
        ax.scatter(hv.nodes[:, 0], hv.nodes[:, 1], s=3, c="lightgray")
        xy = hv.nodes[np.asarray(nodes)]
        ax.plot(xy[:, 0], xy[:, 1], "-", lw=1, color="tab:red")
        ax.plot(xy[0, 0], xy[0, 1], "go", ms=4)
        ax.set_title(f"{name}\n{len(set(nodes))} nodes", fontsize=7)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle(f"active objects: test-home mAP per policy and split; trajectories in home {traj['home']}")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv: Sequence[str]) -> int:
    from lookout.flags import parse_config, setup_logging

    def extra(p: argparse.ArgumentParser) -> None:
        p.add_argument("--splits", default="1,2,3,4", help="Table I splits to run, comma-separated")
        p.add_argument("--seeds", type=int, default=3, help="seeds per split (training and start pose)")
        p.add_argument("--json", default="", help="write the results here")
        p.add_argument("--png", default="", help="write the plot here ('' = next to --json)")
        p.add_argument("--train-steps", type=int, default=TRAIN_STEPS, help="env steps of each learned policy")
        p.add_argument(
            "--workers",
            type=int,
            default=2,
            help="processes that run split x seed cells side by side (1: in this process); results do not depend on it",
        )
        p.add_argument(
            "--no-learned",
            action="store_true",
            help="pretrain, the heuristics and the reward oracle only (no training)",
        )
        p.add_argument(
            "--lambdas",
            default=",".join(str(x) for x in LAMBDAS),
            help="lambda_k,lambda_e,lambda_p of eq. 6 for the proposed reward and its ablations (frozen choice)",
        )

    args, cfg = parse_config("eval active-objects", argv, extra)
    setup_logging("eval")
    import torch

    from lookout.envs.active_objects import pipeline
    from lookout.envs.active_objects.views import SPLITS

    torch.set_num_threads(1)
    splits = parse_splits(args.splits)
    if args.seeds < 1 or args.train_steps < 1 or args.workers < 1:
        raise ValueError(
            f"--seeds, --train-steps and --workers must be >= 1, got {args.seeds}, {args.train_steps}, {args.workers}"
        )
    lambdas = parse_lambdas(args.lambdas)
    cfg = cfg.replace(
        **{
            "env.task": "active_objects",
            "actor.num_actors": 1,
            "learner.algorithm": "active_dueling",
            **lambda_settings(lambdas),
        }
    )
    if cfg.learner.learning_starts >= args.train_steps:
        cfg = cfg.replace(**{"learner.learning_starts": max(1, args.train_steps // 5)})
    t0 = time.monotonic()
    for split in splits:  # loads what lookout prepare built (builds what is missing), before any worker reads it
        pipeline.prepare_split(cfg.active, split)
    order = [(s, k) for s in splits for k in range(args.seeds)]
    cells: dict[str, dict] = {p: {} for p in POLICIES}
    train: dict[str, dict] = {p: {} for p in LEARNED}
    with tempfile.TemporaryDirectory(prefix="active-eval-") as tmp:
        results = evaluate_cells(cfg, order, args.train_steps, Path(tmp), not args.no_learned, args.workers)
    for (split, seed), (c, t, _) in zip(order, results, strict=True):
        for p, rec in c.items():
            cells[p][(split, seed)] = rec
        for p, st in t.items():
            train[p][f"{split}-{seed}"] = st
    traj = {"home": SPLITS[order[0][0]][2], "paths": results[0][2]}  # the first split's seed 0
    policies = summarise(cells, splits)
    ci = intervals(cells)
    r = {
        "splits": splits,
        "seeds": args.seeds,
        "train_steps": args.train_steps,
        "config": {k: getattr(cfg.active, k) for k in ("window", "lambda_k", "lambda_e", "lambda_p", "episode_steps")}
        | {"learning_starts": cfg.learner.learning_starts, "eval_epsilon": EVAL_EPSILON}
        | {k.split(".")[1]: v for k, v in LEARNER.items()},
        "policies": policies,
        "training": train,
        "intervals": ci,
        "checks": ordering_checks(policies, ci),
        "cells": {p: {f"{s}-{k}": v for (s, k), v in per.items()} for p, per in cells.items()},
        "trajectories": traj,
        "seconds": round(time.monotonic() - t0, 1),
        "workers": args.workers,
    }
    print(table(r))
    print(f"({r['seconds']:.0f} s)")
    if args.json:
        Path(args.json).write_text(json.dumps(r, indent=1))
    png = args.png or (str(Path(args.json).with_suffix(".png")) if args.json else "")
    if png:
        home = pipeline.load_home(cfg.active, traj["home"])
        plot(r, png, {traj["home"]: home})
    return 0
