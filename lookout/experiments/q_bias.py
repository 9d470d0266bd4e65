"""Estimated Q at the start state against the measured discounted Monte-Carlo return.

For the deep comparison of DQN / Double DQN / clipped double / trimmed Q: roll a trained acting
network out greedily (or epsilon-greedily) from ``env.reset(seed=seed + i)`` and compare

    Qhat(s_0) = max_a Q(s_0, a)        (TwinQ: the mean (q1 + q2) / 2, as in the tabular bench)
    G_0       = sum_t gamma^t r_t      over the rollout

bias = mean_i (Qhat(s_0^i) - G_0^i). The learner bootstraps through truncation (it masks only
``terminated``), so Q estimates an infinite-horizon value; ``horizon`` lets the rollout run past
the env's own time limit (``ignore_truncation=True``) until gamma^horizon is negligible,
otherwise G_0 is cut at truncation and the bias reads high by up to gamma^T max|Q|.
Wiring into the real actor/learner runs is the learner loop's job; this is the measurement.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import nn


def q_values(policy: nn.Module, obs: torch.Tensor) -> torch.Tensor:
    """Q estimates (B, A) of an acting network (TwinQ already outputs the twins' mean)."""
    return policy(obs)


@torch.no_grad()
def estimate_q_bias(
    policy: nn.Module,
    env: Any,
    episodes: int = 10,
    gamma: float = 0.95,
    horizon: int | None = None,
    ignore_truncation: bool = False,
    seed: int = 0,
    epsilon: float = 0.0,
) -> dict[str, float]:
    """Mean Qhat(s_0), mean G_0, their difference (with its standard error) over ``episodes``."""
    rng = np.random.default_rng(seed)
    q0s, returns, cut = [], [], 0
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        q = q_values(policy, torch.as_tensor(np.asarray(obs)).unsqueeze(0))[0]
        q0s.append(float(q.max()))
        g, disc, t = 0.0, 1.0, 0
        while horizon is None or t < horizon:
            if rng.random() < epsilon:
                a = int(rng.integers(0, q.shape[0]))
            else:
                a = int(q.argmax())
            obs, r, terminated, truncated, _ = env.step(a)
            g += disc * float(r)
            disc *= gamma
            t += 1
            if terminated or (truncated and not ignore_truncation):
                cut += int(bool(truncated) and not terminated)
                break
            q = q_values(policy, torch.as_tensor(np.asarray(obs)).unsqueeze(0))[0]
        returns.append(g)
    diff = np.asarray(q0s) - np.asarray(returns)
    return {
        "q_start": float(np.mean(q0s)),
        "mc_return": float(np.mean(returns)),
        "bias": float(diff.mean()),
        "bias_se": float(diff.std(ddof=1) / np.sqrt(episodes)) if episodes > 1 else 0.0,
        "truncated_fraction": cut / episodes,
        "episodes": episodes,
    }
