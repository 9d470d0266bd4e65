"""Can any policy trained on eq. 6 beat max distance in these homes? The check behind
docs/active-objects.md, "Is eq. 6 the objective here": the one-step reward oracle
(``heuristics.RewardOracle``, ground truth, the best a one-step-greedy policy on the reward can do)
at several eq. 6 weightings, against max distance and random, on every split's two *training*
homes (no test home is involved). As in the eval, V_1 of the split is fine-tuned on the distinct
views collected in the home and scored on all of that home's views. Each argument is one
weighting ``lambda_k,lambda_e,lambda_p``::

    python -m lookout.experiments.active_oracle_check --seeds 3 1,1,1 1,20,1 0.2,1,1 1,5,0 0.1,20,0

Prints one line per home, start and policy, then per policy the mean mAP@0.25 / @0.5 and the
paired difference to max distance with a 95 % bootstrap interval over the home x start cells.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

BASELINES = ("max_distance", "random")


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="python -m lookout.experiments.active_oracle_check", description=__doc__)
    p.add_argument("lambdas", nargs="+", help="eq. 6 weightings lambda_k,lambda_e,lambda_p")
    p.add_argument("--seeds", type=int, default=3, help="starts per training home")
    p.add_argument("--splits", default="1,2,3,4", help="Table I splits whose training homes are used")
    args = p.parse_args(argv)

    import torch

    from lookout.config import Config
    from lookout.envs.active_objects import pipeline
    from lookout.envs.active_objects.env import ActiveObjectsEnv
    from lookout.envs.active_objects.heuristics import RewardOracle, bind, make_heuristic
    from lookout.envs.active_objects.views import SPLITS, YAWS
    from lookout.experiments.eval_active_objects import bootstrap_interval, lambda_settings, parse_lambdas, parse_splits

    try:
        weightings = [parse_lambdas(t) for t in args.lambdas]
        splits = parse_splits(args.splits)
    except ValueError as e:
        p.error(str(e))
    if args.seeds < 1:
        p.error("--seeds must be >= 1")
    torch.set_num_threads(1)
    base = Config().replace(**{"env.task": "active_objects", "learner.algorithm": "active_dueling"})
    policies = {name: None for name in BASELINES} | {f"oracle {','.join(f'{x:g}' for x in w)}": w for w in weightings}
    scores: dict[str, list[tuple[float, float]]] = {name: [] for name in policies}
    t0 = time.perf_counter()
    for split in splits:
        for home in SPLITS[split][1]:
            cfg = base.replace(**{"active.split": split, "active.home": home})
            hv, tab = pipeline.load_home_and_table(cfg.active, split, home)
            for seed in range(args.seeds):
                rng = np.random.default_rng([split, home, seed])
                start = {"node": int(rng.integers(hv.num_nodes)), "yaw": int(rng.integers(YAWS))}
                for name, w in policies.items():
                    env = ActiveObjectsEnv(cfg if w is None else cfg.replace(**lambda_settings(w)), tables=[(hv, tab)])
                    policy = RewardOracle(env.reward_fn) if w is not None else make_heuristic(name)
                    views = env.run_episode(bind(policy, np.random.default_rng([split, seed, 3])), seed, start)
                    r = pipeline.finetune_and_eval(cfg.active, split, views, seed=seed, home=home)
                    m = (r["mAP25"], r["mAP50"])
                    scores[name].append(m)
                    print(
                        f"split {split} home {home} start {seed} {name}: mAP@0.25 {m[0]:.2f} mAP@0.5 {m[1]:.2f} "
                        f"views {r['collected_distinct']} ({time.perf_counter() - t0:.0f} s)",
                        flush=True,
                    )
    ref = np.asarray(scores["max_distance"])
    print(f"means over {len(ref)} training-home x start cells:")
    for name, rows in scores.items():
        s = np.asarray(rows)
        line = f"{name:24s} mAP@0.25 {s[:, 0].mean():6.2f}  mAP@0.5 {s[:, 1].mean():6.2f}"
        if name != "max_distance":
            for k, metric in enumerate(("@0.25", "@0.5")):
                ci = bootstrap_interval(s[:, k] - ref[:, k])
                line += f" | {metric} - max_distance {ci['mean']:+.2f} [{ci['lo']:+.2f}, {ci['hi']:+.2f}]"
        print(line, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
