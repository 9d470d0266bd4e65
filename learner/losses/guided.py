"""Guided Q-learning (Petricek et al., Algorithm 2), distributed: the actors' privileged planner
supplies per-action targets at s_t (``guide``: relative targets q'(u') / q*, see
envs/victim/env.py) and the learner regresses every action's value to them,

    L = sum_b w_b [has_guide_b] mean_u huber(Q(s_b, u), guide_b,u)

(w_b the prioritized replay's importance weights). New priorities: the mean |error| over actions.

Guided + trimmed (``guided.trimmed_mix``): rows without a planner target get the trimmed-Q TD
target (learner/losses/trimmed.py) with the online network as Q^P and the hard-copied target
network as Q^U, y = r + gamma^k (1 - terminated) min(Q^U(s', a*_C), max_a Q^P(s', a)). Without
it, such rows are skipped.

Staged training (the paper's schedule, as config): the gain sub-network g(x) of
``GainQNetwork`` is pretrained supervised (``pretrain_gain``: per-cell dH or the KL estimate,
saved to a file) and loaded from ``guided.gain_net_path``; it is then frozen for the first
``guided.freeze_gain_updates`` updates while q(g(x), X) learns, and fine-tuned with it after.
"""

from __future__ import annotations

import copy

import torch
from torch import nn

from lookout.config import Config
from lookout.learner.losses.base import Algorithm, adam, unpack
from lookout.learner.losses.trimmed import trimmed_target
from lookout.networks import build_policy


def guided_loss(
    q_all: torch.Tensor, guide: torch.Tensor, has_guide: torch.Tensor, weight: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """(loss summed over the batch / B, per-row mean |Q - guide| over actions; 0 where no guide)."""
    per = nn.functional.smooth_l1_loss(q_all, guide, reduction="none").mean(dim=1)
    mask = has_guide.float()
    loss = (weight * mask * per).sum() / max(q_all.shape[0], 1)
    err = (q_all.detach() - guide).abs().mean(dim=1) * mask
    return loss, err


class GuidedQ(Algorithm):
    name = "guided_q"

    def __init__(self, cfg: Config, obs_shape: tuple[int, ...], num_actions: int):
        super().__init__(cfg, obs_shape, num_actions)
        self.gc = cfg.guided
        self.policy = build_policy(cfg, obs_shape, num_actions)
        if self.gc.gain_net_path:
            self.policy.g.load_state_dict(torch.load(self.gc.gain_net_path, weights_only=True))
        self.target = copy.deepcopy(self.policy).requires_grad_(False)
        self.optim = adam(self.policy.parameters(), cfg.learner.lr)
        self.candidates = min(max(int(cfg.trimmed.candidates), 1), num_actions)

    def _set_gain_frozen(self) -> bool:
        frozen = self.updates < self.gc.freeze_gain_updates
        for p in self.policy.g.parameters():
            p.requires_grad_(not frozen)
        return frozen

    def update(self, batch) -> tuple[dict[str, float], torch.Tensor]:
        obs, action, reward, next_obs, not_terminal, discount, weight = unpack(batch)
        B = obs.shape[0]
        guide = batch.get("guide", None)
        has = batch.get("has_guide", None)
        guide = torch.zeros(B, self.num_actions, device=obs.device) if guide is None else guide.float()
        has = torch.zeros(B, dtype=torch.bool, device=obs.device) if has is None else has.bool().view(-1)
        frozen = self._set_gain_frozen()
        q_all = self.policy(obs)
        loss, err = guided_loss(q_all, guide, has, weight)
        td_rows = ~has
        metrics = {}
        if self.gc.trimmed_mix and bool(td_rows.any()):
            with torch.no_grad():
                y = trimmed_target(
                    reward, discount, not_terminal, self.policy(next_obs), self.target(next_obs), self.candidates
                )
            q_sa = q_all.gather(1, action.unsqueeze(1)).squeeze(1)
            td = nn.functional.smooth_l1_loss(q_sa, y, reduction="none")
            loss = loss + (weight * td_rows.float() * td).sum() / B
            err = torch.where(td_rows, (y - q_sa.detach()).abs(), err)
            metrics["td_rows"] = float(td_rows.float().mean())
        self.optimize(loss)
        metrics.update(
            loss=float(loss.detach()),
            q_mean=float(q_all.detach().mean()),
            guided_rows=float(has.float().mean()),
            gain_frozen=float(frozen),
        )
        return metrics, err


def pretrain_gain(
    net: nn.Module, obs: torch.Tensor, cell_gain: torch.Tensor, steps: int = 300, lr: float = 3e-3, seed: int = 0
) -> float:
    """Supervised stage 1: fit ``net.gain(obs)`` (B, R, N) to per-cell gains (B, R, N) (dH or KL of
    the uncovered voxels each (position, viewpoint) sees, scaled like the state planes). Returns the
    final mean squared error."""
    gen = torch.Generator().manual_seed(seed)
    opt = torch.optim.Adam(net.g.parameters(), lr=lr)
    loss = torch.tensor(0.0)
    for _ in range(steps):
        i = torch.randint(0, obs.shape[0], (min(64, obs.shape[0]),), generator=gen)
        loss = nn.functional.mse_loss(net.gain(obs[i]), cell_gain[i])
        opt.zero_grad()
        loss.backward()
        opt.step()
    return float(loss.detach())
