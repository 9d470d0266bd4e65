"""Greedy evaluation of a checkpoint against a uniformly random policy on the same seeds.

``lookout evaluate --run-dir D [--episodes 20] [--eval-seed S] [--json FILE]`` prints and writes
``{"greedy_return_mean", "greedy_return_std", "random_return_mean", "random_return_std",
"episodes", "policy_version", "seed"}``. Evaluation seeds (1_000_000 + i) are disjoint from the
training seeds.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch

from lookout import checkpoint
from lookout.config import Config
from lookout.envs.registry import make_env

EVAL_SEED = 1_000_000


def episode_returns(
    cfg: Config, choose: Callable[[np.ndarray], int], episodes: int, seed: int = EVAL_SEED
) -> list[float]:
    env = make_env(cfg)
    out = []
    try:
        for i in range(episodes):
            obs, _ = env.reset(seed=seed + i)
            total, done = 0.0, False
            while not done:
                obs, r, terminated, truncated, _ = env.step(choose(obs))
                total += float(r)
                done = terminated or truncated
            out.append(total)
    finally:
        env.close()
    return out


def load_policy(run_dir: str | Path) -> tuple[Config, torch.nn.Module, int]:
    """(config, greedy acting network, policy version) of a run's newest checkpoint."""
    cfg, policy, state, _ = checkpoint.load_policy(run_dir)
    return cfg, policy, int(state["counters"]["policy_version"])


def evaluate(run_dir: str | Path, episodes: int = 20, seed: int = EVAL_SEED) -> dict[str, float]:
    torch.set_num_threads(1)
    cfg, policy, version = load_policy(run_dir)
    rng = np.random.default_rng(seed)

    def greedy(obs: np.ndarray) -> int:
        with torch.no_grad():
            return int(policy(torch.from_numpy(obs).unsqueeze(0)).argmax(dim=1))

    env = make_env(cfg)
    n_actions = int(env.action_space.n)
    env.close()
    g = episode_returns(cfg, greedy, episodes, seed)
    r = episode_returns(cfg, lambda _obs: int(rng.integers(n_actions)), episodes, seed)
    return {
        "greedy_return_mean": float(np.mean(g)),
        "greedy_return_std": float(np.std(g)),
        "random_return_mean": float(np.mean(r)),
        "random_return_std": float(np.std(r)),
        "episodes": episodes,
        "policy_version": version,
        "seed": seed,
    }


def main(argv: Sequence[str]) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="lookout evaluate")
    p.add_argument("--run-dir", required=True)
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument(
        "--eval-seed",
        type=int,
        default=EVAL_SEED,
        help="episode i starts from seed S + i (default 1000000: disjoint from training's run.seed-derived seeds)",
    )
    p.add_argument("--json", help="also write the result here")
    a = p.parse_args(list(argv))
    result = evaluate(a.run_dir, a.episodes, a.eval_seed)
    print(json.dumps(result, indent=2))
    if a.json:
        Path(a.json).write_text(json.dumps(result, indent=2))
    return 0
