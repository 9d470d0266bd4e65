"""``lookout bench bias``: estimation bias of tabular Q, Double Q, Clipped Double Q and trimmed Q
(AC-CDQ) on the noisy 3x3 grid world (van Hasselt 2010; used again by Jiang et al. 2021).

The grid: start in the bottom-left corner, goal in the top-right corner, 4 moves (a move into a
wall stays put). Every step outside the goal pays -6 or +4 with probability 1/2 (mean -1); any
action in the goal pays -30 or +40 (mean +5), ends the episode (terminal update) and restarts
at the start. gamma = 0.95, epsilon = 1/sqrt(n(s)), learning rate 1/n(s,a)^0.8.

Measured per method, over many independent runs stepped together:

- reward: mean reward per step over the last ``min(1000, steps)`` steps;
- bias: max_a Qbar(start, a) - V*(start) after the last step, Qbar the mean of a method's
  estimators, V* the exact optimum from value iteration on the expected rewards
  (V*(start) = 5 gamma^4 - sum_{i<4} gamma^i ~= 0.363 on the 3x3 grid).

Each comes with its standard error over runs (``reward_se``, ``bias_se``).

``--action-copies K`` repeats each move K times (|A| = 4K, the same MDP with redundant actions),
which makes the max-operator bias larger and spreads the sweep over C = 1..4K.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lookout.experiments.tabular_estimators import METHODS, TabularLearner

MOVES = ((-1, 0), (1, 0), (0, -1), (0, 1))  # up, down, left, right


@dataclass
class NoisyGrid:
    """R copies of the grid world, stepped together. States are row * cols + col."""

    rows: int = 3
    cols: int = 3
    action_copies: int = 1
    step_rewards: tuple[float, float] = (-6.0, 4.0)
    goal_rewards: tuple[float, float] = (-30.0, 40.0)

    @property
    def states(self) -> int:
        return self.rows * self.cols

    @property
    def actions(self) -> int:
        return 4 * self.action_copies

    @property
    def start(self) -> int:
        return (self.rows - 1) * self.cols

    @property
    def goal(self) -> int:
        return self.cols - 1

    def move(self, s: np.ndarray, a: np.ndarray) -> np.ndarray:
        dr = np.array([m[0] for m in MOVES])[a % 4]
        dc = np.array([m[1] for m in MOVES])[a % 4]
        row = np.clip(s // self.cols + dr, 0, self.rows - 1)
        col = np.clip(s % self.cols + dc, 0, self.cols - 1)
        return row * self.cols + col

    def step(self, s: np.ndarray, a: np.ndarray, rng: np.random.Generator):
        """(reward, next state, terminal) for each run."""
        at_goal = s == self.goal
        coin = rng.random(s.shape) < 0.5
        r = np.where(at_goal, np.where(coin, *self.goal_rewards), np.where(coin, *self.step_rewards))
        s2 = np.where(at_goal, self.start, self.move(s, a))
        return r, s2, at_goal.astype(np.float64)

    def optimal_values(self, gamma: float, tol: float = 1e-12) -> np.ndarray:
        """V* by value iteration on the expected rewards (the goal is terminal)."""
        step_r, goal_r = float(np.mean(self.step_rewards)), float(np.mean(self.goal_rewards))
        s = np.arange(self.states)
        nxt = np.stack([self.move(s, np.full_like(s, a)) for a in range(4)], axis=1)  # (S, 4)
        v = np.zeros(self.states)
        while True:
            new = (step_r + gamma * v[nxt]).max(axis=1)
            new[self.goal] = goal_r
            if np.abs(new - v).max() < tol:
                return new
            v = new


def run_method(
    env: NoisyGrid,
    method: str,
    runs: int,
    steps: int,
    seed: int,
    candidates: int = 2,
    gamma: float = 0.95,
    lr_exp: float = 0.8,
    tail: int = 1000,
) -> dict[str, float]:
    """Train ``runs`` independent learners for ``steps`` steps; reward and bias as in the module doc."""
    rng = np.random.default_rng(seed)
    agent = TabularLearner(method, runs, env.states, env.actions, gamma, lr_exp, candidates)
    v_star = env.optimal_values(gamma)[env.start]
    s = np.full(runs, env.start)
    tail = min(tail, steps)
    reward_sum = np.zeros(runs)
    for t in range(steps):
        a = agent.act(s, rng)
        r, s2, terminal = env.step(s, a, rng)
        p = rng.integers(0, 2, runs)
        agent.update(s, a, r, s2, terminal, p)
        if t >= steps - tail:
            reward_sum += r
        s = s2
    bias = agent.values(np.full(runs, env.start)).max(axis=1) - v_star
    reward = reward_sum / tail

    def se(x: np.ndarray) -> float:
        return float(x.std(ddof=1) / np.sqrt(runs)) if runs > 1 else 0.0

    return {"reward": float(reward.mean()), "bias": float(bias.mean()), "reward_se": se(reward), "bias_se": se(bias)}


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="lookout bench bias", description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", help="write the results here")
    ap.add_argument("--runs", type=int, default=1000, help="independent runs per method")
    ap.add_argument("--steps", type=int, default=10_000, help="environment steps per run")
    ap.add_argument(
        "--seed",
        type=int,
        default=0,
        help="base seed of every method's random draws (what --seed means everywhere: the base seed)",
    )
    ap.add_argument("--candidates", type=int, default=2, help="C of the trimmed method in the method table")
    ap.add_argument("--action-copies", type=int, default=1, help="repeat each of the 4 moves K times (|A| = 4K)")
    args = ap.parse_args(None if argv is None else list(argv))
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # the bench itself is numpy only
        pass

    env = NoisyGrid(action_copies=args.action_copies)
    gamma = 0.95
    v_star = float(env.optimal_values(gamma)[env.start])
    t0 = time.perf_counter()
    common = dict(runs=args.runs, steps=args.steps, seed=args.seed, gamma=gamma)
    methods = {m: run_method(env, m, candidates=args.candidates, **common) for m in METHODS}
    sweep = {str(c): run_method(env, "trimmed", candidates=c, **common) for c in range(1, env.actions + 1)}
    elapsed = time.perf_counter() - t0

    print(
        f"noisy {env.rows}x{env.cols} grid, |A| = {env.actions}, V*(start) = {v_star:.4f}, "
        f"{args.runs} runs x {args.steps} steps, seed {args.seed} ({elapsed:.0f} s)"
    )
    print(f"{'method':>22s} {'reward/step':>12s} {'+-se':>7s} {'bias':>9s} {'+-se':>7s}")
    for name, res in methods.items():
        label = f"trimmed (C={args.candidates})" if name == "trimmed" else name
        print(f"{label:>22s} {res['reward']:12.4f} {res['reward_se']:7.4f} {res['bias']:9.4f} {res['bias_se']:7.4f}")
    for c, res in sweep.items():
        print(
            f"{'trimmed C=' + c:>22s} {res['reward']:12.4f} {res['reward_se']:7.4f} {res['bias']:9.4f} {res['bias_se']:7.4f}"
        )

    if args.json:
        out = {
            "methods": methods,
            "sweep_c": sweep,
            "runs": args.runs,
            "steps": args.steps,
            "seed": args.seed,
            "actions": env.actions,
            "candidates": args.candidates,
            "v_star_start": v_star,
            "gamma": gamma,
            "elapsed_s": elapsed,
        }
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
