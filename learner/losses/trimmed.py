"""Trimmed Q-learning (action candidate based clipped double Q, AC-CDQ; Jiang, Xie and Yang,
AAAI 2021 — the "trimmed Q" of Ali et al. 2023) and clipped double Q, deep and n-step.

Two Q-networks q1, q2 (``lookout.networks.TwinQ``; the acting network is greedy on q1 + q2).
Each update picks one at random to train, P, and the other is U:

    N^C   = top-C actions of Q^U(s', .)
    a*_C  = argmax_{a in N^C} Q^P(s', a)
    y     = r + gamma^k (1 - terminated) min( Q^U(s', a*_C), max_a Q^P(s', a) )        (trimmed)
    y     = r + gamma^k (1 - terminated) min( Q^U(s', a*),   Q^P(s', a*) ),
            a* = argmax_a Q^P(s', a)                                        (clipped double Q)

r is the k-step return the actor formed and gamma^k the batch's ``discount``. With C = |A|,
a*_C = a* and max_a Q^P = Q^P(s', a*), so trimmed equals clipped double Q exactly.

``trimmed.use_target``: the s' values come from hard-copied target twins (copied every
``target_update_interval`` updates) when true, else from the online twins without gradient
(the AC-CDDQN paper's setting). Only Q^P's network and optimizer step; the new priorities are
Q^P's |y - Q^P(s, a)| (before its step, like ``double_dqn``).
"""

from __future__ import annotations

import copy
from typing import Any

import torch

from lookout.config import Config
from lookout.learner.losses.base import Algorithm, adam, unpack, weighted_huber
from lookout.networks import build_policy


def clipped_double_q_target(reward, discount, not_terminal, next_qp, next_qu):
    """y = r + gamma^k (1 - terminated) min(Q^U(s', a*), Q^P(s', a*)), a* = argmax Q^P(s')."""
    a_star = next_qp.argmax(dim=1, keepdim=True)
    v = torch.minimum(next_qu.gather(1, a_star), next_qp.gather(1, a_star)).squeeze(1)
    return reward + discount * not_terminal * v


def trimmed_target(reward, discount, not_terminal, next_qp, next_qu, candidates: int):
    """y = r + gamma^k (1 - terminated) min(Q^U(s', a*_C), max_a Q^P(s', a)), a*_C the best
    under Q^P of the top-``candidates`` actions of Q^U(s')."""
    num_actions = next_qp.shape[1]
    if not 1 <= candidates <= num_actions:
        raise ValueError(f"candidates must be in [1, {num_actions}], got {candidates}")
    top = next_qu.topk(candidates, dim=1).indices
    in_set = torch.zeros_like(next_qp, dtype=torch.bool).scatter_(1, top, True)
    a_c = torch.where(in_set, next_qp, torch.full_like(next_qp, -torch.inf)).argmax(dim=1, keepdim=True)
    v = torch.minimum(next_qu.gather(1, a_c).squeeze(1), next_qp.max(dim=1).values)
    return reward + discount * not_terminal * v


class TrimmedQ(Algorithm):
    name = "trimmed"

    def __init__(self, cfg: Config, obs_shape: tuple[int, ...], num_actions: int):
        super().__init__(cfg, obs_shape, num_actions)
        self.candidates = self._candidates(cfg, num_actions)
        self.policy = build_policy(cfg, obs_shape, num_actions)  # TwinQ
        self.use_target = bool(cfg.trimmed.use_target)
        self.target = copy.deepcopy(self.policy).requires_grad_(False) if self.use_target else None
        self.optims = [adam(net.parameters(), cfg.learner.lr) for net in self.nets(self.policy)]
        self.gen = torch.Generator().manual_seed(cfg.run.seed)

    @staticmethod
    def _candidates(cfg: Config, num_actions: int) -> int:
        c = int(cfg.trimmed.candidates)
        if not 1 <= c <= num_actions:
            raise ValueError(f"trimmed.candidates must be in [1, {num_actions}], got {c}")
        return c

    @staticmethod
    def nets(twin) -> tuple[torch.nn.Module, torch.nn.Module]:
        return twin.q1, twin.q2

    def target_value(self, reward, discount, not_terminal, next_qp, next_qu) -> torch.Tensor:
        return trimmed_target(reward, discount, not_terminal, next_qp, next_qu, self.candidates)

    def update(self, batch) -> tuple[dict[str, float], torch.Tensor]:
        obs, action, reward, next_obs, not_terminal, discount, weight = unpack(batch)
        p = int(torch.randint(0, 2, (), generator=self.gen))
        online = self.nets(self.policy)
        boot = self.nets(self.target) if self.use_target else online
        with torch.no_grad():
            next_qp, next_qu = boot[p](next_obs), boot[1 - p](next_obs)
            y = self.target_value(reward, discount, not_terminal, next_qp, next_qu)
        q = online[p](obs).gather(1, action.unsqueeze(1)).squeeze(1)
        loss = weighted_huber(q, y, weight)
        optim = self.optims[p]
        optim.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(online[p].parameters(), self.cfg.learner.max_grad_norm, foreach=True)
        optim.step()
        self.updates += 1
        if self.use_target and self.updates % self.cfg.learner.target_update_interval == 0:
            self.target.load_state_dict(self.policy.state_dict())
        td = (y - q.detach()).abs()
        metrics = {
            "loss": float(loss.detach()),
            "q_mean": float(q.detach().mean()),
            "target_mean": float(y.mean()),
            "updated_net": float(p),
        }
        return metrics, td

    def state_dict(self) -> dict[str, Any]:
        return {
            "policy": self.policy.state_dict(),
            "target": None if self.target is None else self.target.state_dict(),
            "optims": [o.state_dict() for o in self.optims],
            "updates": self.updates,
            "rng": self.gen.get_state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.policy.load_state_dict(state["policy"])
        if self.target is not None:
            self.target.load_state_dict(state["target"] if state.get("target") is not None else state["policy"])
        for o, s in zip(self.optims, state["optims"]):
            o.load_state_dict(s)
        self.updates = int(state["updates"])
        if "rng" in state:
            self.gen.set_state(state["rng"])


class ClippedDoubleQ(TrimmedQ):
    """Clipped double Q with the same twins, random P and targets; its own target function
    (``clipped_double_q_target``), which trimmed with C = |A| must reproduce."""

    name = "clipped_double_q"

    @staticmethod
    def _candidates(cfg: Config, num_actions: int) -> int:
        return num_actions

    def target_value(self, reward, discount, not_terminal, next_qp, next_qu) -> torch.Tensor:
        return clipped_double_q_target(reward, discount, not_terminal, next_qp, next_qu)
