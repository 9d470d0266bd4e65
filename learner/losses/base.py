"""The algorithm interface the learner loop trains through.

An algorithm owns its networks, targets and optimizers. ``policy`` is the acting network
(``lookout.networks.build_policy``): its state_dict is broadcast to actors. ``update`` takes one
prioritized batch (a TensorDict with TorchRL keys: ``observation``, ``action``,
``("next", "observation" | "reward" | "done" | "terminated")``, ``discount`` = gamma^k, and the
sampler's importance weights under ``_weight``) and returns scalar metrics and the new
priorities (|TD error|, shape B).
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase
from torch import nn

from lookout.config import Config


def adam(params, lr: float) -> torch.optim.Adam:
    """Adam with the fused kernel: one pass over all parameters instead of a dozen small ops per
    tensor (about 12 % of a seek update on one core, ``lookout bench learner``)."""
    return torch.optim.Adam(params, lr=lr, fused=True)


class Algorithm:
    name: str = "base"
    policy: nn.Module

    def __init__(self, cfg: Config, obs_shape: tuple[int, ...], num_actions: int):
        self.cfg = cfg
        self.obs_shape = obs_shape
        self.num_actions = num_actions
        self.updates = 0
        self.device = torch.device("cpu")

    def to(self, device: torch.device) -> Algorithm:
        """Move every network this algorithm holds (policy, targets, twins) to ``device``; the
        optimizers keep their parameters (``Module.to`` moves them in place)."""
        self.device = device
        if device.type != "cpu":
            for value in vars(self).values():
                if isinstance(value, nn.Module):
                    value.to(device)
        return self

    def update(self, batch: TensorDictBase) -> tuple[dict[str, float], torch.Tensor]:
        raise NotImplementedError

    def optimize(self, loss: torch.Tensor) -> None:
        """One gradient step of ``self.optim`` on ``loss`` (norm-clipped), then count the update and
        hard-copy ``self.policy`` into ``self.target`` every ``learner.target_update_interval``."""
        self.optim.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.policy.parameters(), self.cfg.learner.max_grad_norm, foreach=True)
        self.optim.step()
        self.updates += 1
        if self.updates % self.cfg.learner.target_update_interval == 0:
            self.target.load_state_dict(self.policy.state_dict())

    # --- checkpoint (default: one acting network, its target copy and one optimizer) ---
    def state_dict(self) -> dict[str, Any]:
        return {
            "policy": self.policy.state_dict(),
            "target": self.target.state_dict(),
            "optim": self.optim.state_dict(),
            "updates": self.updates,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.policy.load_state_dict(state["policy"])
        self.target.load_state_dict(state["target"])
        self.optim.load_state_dict(state["optim"])
        self.updates = int(state["updates"])


def unpack(batch: TensorDictBase) -> tuple[torch.Tensor, ...]:
    """(obs, action, reward, next_obs, not_terminal, discount, is_weight) from a replay batch."""
    obs = batch["observation"]
    action = batch["action"].long().view(-1)
    reward = batch["next", "reward"].float().view(-1)
    next_obs = batch["next", "observation"]
    not_terminal = 1.0 - batch["next", "terminated"].float().view(-1)
    discount = batch["discount"].float().view(-1)
    weight = batch.get("_weight", None)
    weight = torch.ones_like(reward) if weight is None else weight.float().view(-1)
    return obs, action, reward, next_obs, not_terminal, discount, weight


def weighted_huber(pred: torch.Tensor, target: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    return (weight * nn.functional.smooth_l1_loss(pred, target, reduction="none")).mean()
