"""``lookout bench qbias``: deep over/under-estimation of DQN, Double DQN, clipped double Q and
trimmed Q, each trained through the real router / learner / actor processes on a robot task.

For every algorithm it runs ``lookout train`` (same task, seed, env steps, actors), then rolls the
trained acting network out greedily from held-out start states and compares the estimated
Qhat(s_0) = max_a Q(s_0, a) with the measured discounted Monte-Carlo return G_0
(``learner/q_bias.py``); the learning curve (episode return against env steps) comes from the
run's metrics.jsonl. Prints a table and writes JSON (and a PNG when matplotlib is installed).
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence
from pathlib import Path

ALGORITHMS = ("dqn", "double_dqn", "clipped_double_q", "trimmed")


def train(run_dir: Path, algorithm: str, flags: Sequence[str]) -> float:
    from lookout.procs import ANY_ENDPOINT, Child, lookout_argv

    # port 0: the router takes a port the kernel gives it (lookout.procs)
    # the config flags given to the bench, forwarded: the child's own shortcuts come after them and win
    cmd = lookout_argv("train", *flags, "--run-dir", str(run_dir), "--algorithm", algorithm, "--router", ANY_ENDPOINT)
    t0 = time.monotonic()
    with Child(f"train-{algorithm}", cmd, run_dir.parent / f"train-{algorithm}.log") as proc:
        rc = proc.wait(timeout=3600)
    if rc != 0:
        raise RuntimeError(f"training {algorithm} failed ({rc}): {proc.log()[-2000:]}")
    return time.monotonic() - t0


def curve(run_dir: Path) -> list[tuple[int, float]]:
    """(env steps, mean episode return) per metrics row that saw finished episodes."""
    rows = [json.loads(x) for x in (run_dir / "metrics.jsonl").read_text().splitlines() if x.strip()]
    return [(r["charts/env_steps"], r["charts/return_mean"]) for r in rows if r["charts/return_mean"] is not None]


def measure(run_dir: Path, episodes: int, horizon: int) -> dict:
    import torch

    from lookout.envs.registry import make_env
    from lookout.experiments.eval_policy import EVAL_SEED, load_policy
    from lookout.experiments.q_bias import estimate_q_bias

    torch.set_num_threads(1)
    cfg, policy, version = load_policy(run_dir)
    env = make_env(cfg)
    try:
        res = estimate_q_bias(
            policy,
            env,
            episodes=episodes,
            gamma=cfg.learner.gamma,
            horizon=horizon,
            ignore_truncation=True,
            seed=EVAL_SEED,
        )
    finally:
        env.close()
    summary = json.loads((run_dir / "summary.json").read_text())
    res.update(
        updates=summary["updates"],
        env_steps=summary["env_steps"],
        policy_version=version,
        final_return_mean=summary["final_return_mean"],
        curve=curve(run_dir),
    )
    return res


def plot(result: dict, path: Path) -> bool:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return False
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4))
    names = list(result["methods"])
    for name in names:
        xs, ys = zip(*result["methods"][name]["curve"]) if result["methods"][name]["curve"] else ((), ())
        a.plot(xs, ys, label=name)
    a.set_xlabel("env steps")
    a.set_ylabel("episode return (actors, with exploration)")
    a.legend()
    qs = [result["methods"][n]["q_start"] for n in names]
    gs = [result["methods"][n]["mc_return"] for n in names]
    x = range(len(names))
    b.bar([i - 0.2 for i in x], qs, 0.4, label="estimated Q(s0)")
    b.bar([i + 0.2 for i in x], gs, 0.4, label="discounted MC return")
    b.set_xticks(list(x), names, rotation=15)
    b.legend()
    fig.tight_layout()
    fig.savefig(path)
    return True


def main(argv: Sequence[str]) -> int:
    from lookout.flags import add_config_args, config_from_args, forward_argv

    p = argparse.ArgumentParser(
        prog="lookout bench qbias",
        description="The config flags (--task, --env-steps, --set, ...) go to every training run.",
    )
    p.add_argument("--episodes", type=int, default=20, help="held-out start states for Q vs MC return")
    p.add_argument("--horizon", type=int, default=100, help="MC rollout steps (past truncation; gamma^h ~ 0)")
    p.add_argument("--algorithms", default=",".join(ALGORITHMS))
    p.add_argument("--out-dir", default="runs/qbias")
    p.add_argument("--json", help="write the result here")
    p.add_argument("--png", help="write the learning curves and Q-vs-return bars here")
    add_config_args(p)
    p.set_defaults(task="line_tracking", env_steps=15_000, actors=2)
    args = p.parse_args(list(argv))
    cfg = config_from_args(args)  # a bad override fails here, not in the first training run
    flags = forward_argv(args)
    out = Path(args.out_dir) / time.strftime("%Y%m%d-%H%M%S")
    result: dict = {
        "task": cfg.env.task,
        "env_steps": cfg.run.env_steps,
        "actors": cfg.actor.num_actors,
        "seed": cfg.run.seed,
        "episodes": args.episodes,
        "methods": {},
    }
    for algo in args.algorithms.split(","):
        run_dir = out / algo
        wall = train(run_dir, algo, flags)
        result["methods"][algo] = measure(run_dir, args.episodes, args.horizon) | {"wall_s": round(wall, 1)}
        m = result["methods"][algo]
        print(
            f"{algo:18s} Q(s0) {m['q_start']:8.3f}  MC {m['mc_return']:8.3f}  bias {m['bias']:+8.3f} "
            f"+- {m['bias_se']:.3f}  updates {m['updates']:6d}  return {m['final_return_mean']}",
            flush=True,
        )
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
    if args.png and not plot(result, Path(args.png)):
        print("matplotlib is not installed: no PNG written")
    return 0
