"""The held-out check that chose the active-objects eval's learner settings and eval epsilon
(docs/active-objects.md, "Learner settings"): train on split 1's training home 5, then collect
on its other training home 6 from 4 fixed starts at epsilon 0 / 0.05 / 0.15. No test home is
involved. Each argument is one setting, ``key=value`` pairs joined by ``;`` (``steps``, ``seeds``,
``eps`` and ``map`` are this script's own; the rest are config keys)::

    python -m lookout.experiments.active_tuning "" "learner.samples_per_insert=32.0;learner.target_update_interval=50"

``map=True`` also fine-tunes V_1 on each collection and scores it on home 6 (mAP@0.25, what the
eval scores in the test home, ~4 s per collection), and counts the distinct objects seen and the
nodes visited; ``eps`` takes a tuple of epsilons (default ``EPSILONS``).
"""

from __future__ import annotations

import ast
import sys

import numpy as np

EPSILONS = (0.0, 0.05, 0.15)


def parse_setting(text: str) -> dict:
    out: dict = {}
    for item in filter(None, text.split(";")):
        key, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"setting {item!r} is not key=value")
        out[key.strip()] = ast.literal_eval(value.strip())
    return out


def main(argv: list[str]) -> int:
    from pathlib import Path

    import torch

    from lookout.config import Config
    from lookout.envs.active_objects import pipeline
    from lookout.envs.active_objects.env import ActiveObjectsEnv, epsilon_greedy
    from lookout.envs.active_objects.heuristics import bind, make_heuristic
    from lookout.envs.active_objects.views import YAWS
    from lookout.experiments.eval_active_objects import train_policy

    torch.set_num_threads(1)
    base = Config().replace(
        **{"env.task": "active_objects", "actor.num_actors": 1, "learner.algorithm": "active_dueling"}
    )
    hv, tab = pipeline.load_home_and_table(base.active, 1, 6)
    rng = np.random.default_rng(9)
    starts = [(int(rng.integers(hv.num_nodes)), int(rng.integers(8))) for _ in range(4)]

    def score(cfg, act, with_map: bool) -> list[float]:
        """Mean distinct views and return over the 4 starts in home 6 (with ``with_map``: also the
        distinct objects seen, the distinct nodes visited and the fine-tuned detector's mAP@0.25 on
        home 6)."""
        out = []
        for i, (node, yaw) in enumerate(starts):
            env = ActiveObjectsEnv(cfg.replace(**{"active.home": 6}), tables=[(hv, tab)])
            views = env.run_episode(act, seed=i, options={"node": node, "yaw": yaw})
            row = [len(set(views)), env.state().ret]
            if with_map:
                seen = set().union(*(hv.detectable(v).tolist() for v in set(views)))
                r = pipeline.finetune_and_eval(cfg.active, 1, views, seed=i, home=6)
                row += [len(seen), len({v // YAWS for v in views}), r["mAP25"]]
            out.append(row)
        return np.mean(out, axis=0).tolist()

    def line(m, epsilons, with_map: bool) -> str:
        k = 5 if with_map else 2
        cols = []
        for i, e in enumerate(epsilons):
            d, r, *rest = m[k * i : k * i + k]
            extra = f" objects {rest[0]:.2f} nodes {rest[1]:.1f} mAP25 {rest[2]:.2f}" if with_map else ""
            cols.append(f"eps {e}: distinct {d:.1f} return {r:.1f}{extra}")
        return " | ".join(cols)

    with_map = any(parse_setting(t).get("map", False) for t in argv)
    for name in ("max_distance", "random"):
        m = score(base, bind(make_heuristic(name), np.random.default_rng(0)), with_map)
        print(f"{name}: {line(m, ('-',), with_map)}", flush=True)
    for text in argv:
        kv = parse_setting(text)
        steps, seeds = int(kv.pop("steps", 2500)), int(kv.pop("seeds", 3))
        epsilons, with_map = tuple(kv.pop("eps", EPSILONS)), bool(kv.pop("map", False))
        rows = []
        for seed in range(seeds):
            cfg = base.replace(**kv)
            net, st = train_policy(base, kv, 1, seed, steps, Path(f"runs/active-tuning/{seed}"), home=5)
            row = [st["updates"], st["seconds"]]
            for eps in epsilons:
                row += score(cfg, epsilon_greedy(net, eps, np.random.default_rng(seed)), with_map)
            rows.append(row)
            print(f"  seed {seed}: {line(row[2:], epsilons, with_map)}", flush=True)
        m = np.mean(rows, axis=0)
        print(
            f"{text or 'defaults'}: {steps} steps, updates {m[0]:.0f}, {m[1]:.1f} s | {line(m[2:], epsilons, with_map)}",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
