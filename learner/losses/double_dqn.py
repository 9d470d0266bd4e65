"""DQN and Double DQN (van Hasselt et al. 2016) with a hard-copied target network, n-step targets
and prioritized-replay importance weights."""

from __future__ import annotations

import copy

import torch

from lookout.config import Config
from lookout.learner.losses.base import Algorithm, adam, unpack, weighted_huber
from lookout.networks import build_policy


def dqn_target(reward, discount, not_terminal, next_q_target, next_q_online=None):
    """y = r + gamma^k (1 - terminated) Q_target(s', a*), a* = argmax Q_online(s') (Double DQN) or
    argmax Q_target(s') (DQN, when next_q_online is None)."""
    chooser = next_q_target if next_q_online is None else next_q_online
    a_star = chooser.argmax(dim=1, keepdim=True)
    return reward + discount * not_terminal * next_q_target.gather(1, a_star).squeeze(1)


class DoubleDQN(Algorithm):
    name = "double_dqn"
    double = True

    def __init__(self, cfg: Config, obs_shape: tuple[int, ...], num_actions: int):
        super().__init__(cfg, obs_shape, num_actions)
        self.policy = build_policy(cfg, obs_shape, num_actions)
        self.target = copy.deepcopy(self.policy).requires_grad_(False)
        self.optim = adam(self.policy.parameters(), cfg.learner.lr)

    def update(self, batch) -> tuple[dict[str, float], torch.Tensor]:
        obs, action, reward, next_obs, not_terminal, discount, weight = unpack(batch)
        with torch.no_grad():
            next_q_target = self.target(next_obs)
            next_q_online = self.policy(next_obs) if self.double else None
            y = dqn_target(reward, discount, not_terminal, next_q_target, next_q_online)
        q = self.policy(obs).gather(1, action.unsqueeze(1)).squeeze(1)
        loss = weighted_huber(q, y, weight)
        self.optimize(loss)
        td = (y - q.detach()).abs()
        return {"loss": float(loss.detach()), "q_mean": float(q.detach().mean())}, td


class DQN(DoubleDQN):
    name = "dqn"
    double = False
