"""``lookout bench env``: env steps per second of each robot task, single process, default resolution.

Random actions; resets (a full world rebuild) are included in the timing, as an actor sees them.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np

from lookout.flags import parse_config


def _args(p) -> None:
    p.add_argument("--steps", type=int, default=300, help="env steps per task")
    p.add_argument("--tasks", default="line_tracking,obstacle_avoidance", help="comma-separated task names")
    p.add_argument(
        "--expert-episodes",
        type=int,
        default=0,
        help="also run the scripted experts on this many seeds per layout and print their completion rates",
    )


def bench_task(cfg, task: str, steps: int, seed: int = 0) -> tuple[float, int]:
    """(steps/s, episodes finished) over ``steps`` random-action steps."""
    from lookout.envs.registry import make_env

    env = make_env(cfg.replace(**{"env.task": task}))
    rng = np.random.default_rng(seed)
    try:
        env.reset(seed=seed)
        episodes = 0
        t = time.perf_counter()
        for _ in range(steps):
            _, _, term, trunc, _ = env.step(int(rng.integers(env.action_space.n)))
            if term or trunc:
                episodes += 1
                env.reset(seed=seed + episodes)
        return steps / (time.perf_counter() - t), episodes
    finally:
        env.close()


def main(argv: Sequence[str]) -> int:
    args, cfg = parse_config("bench env", argv, _args)
    import torch

    torch.set_num_threads(1)  # as in every actor (victim_search runs its segmentation CNNs per scene)
    print(
        f"resolution {cfg.env.width}x{cfg.env.height}, control period {cfg.nav.control_period_s} s, "
        f"physics {cfg.env.physics_hz:.0f} Hz, {args.steps} random steps per task, resets included"
    )
    for task in [t.strip() for t in args.tasks.split(",") if t.strip()]:
        sps, eps = bench_task(cfg, task, args.steps, cfg.run.seed)
        print(f"  {task:20s} {sps:8.1f} steps/s  ({eps} episodes)")
    if args.expert_episodes:
        from lookout.envs.expert import run_corridor_episode, run_episode
        from lookout.envs.registry import make_env

        for task, run in (("line_tracking", run_episode), ("obstacle_avoidance", run_corridor_episode)):
            for layout in ("train", "eval"):
                env = make_env(cfg.replace(**{"env.task": task, "nav.layout": layout}))
                done = [run(env, cfg.run.seed + s)[0] for s in range(args.expert_episodes)]
                env.close()
                print(f"  {task} expert ({layout} layouts): {sum(done)}/{len(done)} episodes reached the end")
    return 0
