"""Tabular Q-learning (Watkins; the learner of Choi, Lee and Won 2011) through the learner loop.

The "network" is :class:`lookout.networks.TabularQ`: a (states x actions) table that the
learner publishes as weights like any other policy. Each sampled transition is applied in order
with the one-step rule

    Q(s, a) <- Q(s, a) + alpha (r + gamma^k (1 - terminated) max_a' Q(s', a') - Q(s, a))

(alpha = ``tabular.lr``, or falling linearly from it to ``tabular.lr_final`` over
``tabular.lr_decay_updates`` updates; k = 1 with ``actor.n_step=1``, the paper's setting). The
transitions come from the learner's prioritized replay rather than straight from the robot, so
every transition can be applied more than once (``learner.samples_per_insert``); the replay's
importance weights are not used (the update is the plain tabular rule on whatever sample is
drawn), and the new priorities are the |TD errors| before each sample's own update.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from lookout.config import Config
from lookout.learner.losses.base import Algorithm, unpack
from lookout.networks import build_policy


def q_update(
    q: np.ndarray,
    s: np.ndarray,
    a: np.ndarray,
    r: np.ndarray,
    discount: np.ndarray,
    not_terminal: np.ndarray,
    s2: np.ndarray,
    alpha: float,
) -> np.ndarray:
    """Apply the tabular rule to ``q`` (rows x actions, in place) sample by sample, in order;
    returns the TD errors (each before its own update, after the earlier samples')."""
    td = np.empty(len(s), dtype=np.float64)
    for i in range(len(s)):
        target = r[i] + discount[i] * not_terminal[i] * q[s2[i]].max()
        td[i] = target - q[s[i], a[i]]
        q[s[i], a[i]] += alpha * td[i]
    return td


class TabularQLearning(Algorithm):
    name = "tabular_q"

    def __init__(self, cfg: Config, obs_shape: tuple[int, ...], num_actions: int):
        super().__init__(cfg, obs_shape, num_actions)
        self.policy = build_policy(cfg, obs_shape, num_actions)
        tc = cfg.tabular
        self.alpha0, self.alpha_final, self.decay_updates = float(tc.lr), float(tc.lr_final), int(tc.lr_decay_updates)
        for name, v in (("lr", self.alpha0), ("lr_final", self.alpha_final)):
            if not 0.0 < v <= 1.0:
                raise ValueError(f"tabular.{name} must be in (0, 1], got {v}")
        if self.decay_updates < 0:
            raise ValueError(f"tabular.lr_decay_updates must be >= 0, got {self.decay_updates}")

    @property
    def alpha(self) -> float:
        """The learning rate of the next update."""
        if self.decay_updates == 0:
            return self.alpha0
        f = min(1.0, self.updates / self.decay_updates)
        return self.alpha0 + f * (self.alpha_final - self.alpha0)

    def update(self, batch) -> tuple[dict[str, float], torch.Tensor]:
        obs, action, reward, next_obs, not_terminal, discount, _ = unpack(batch)
        alpha = self.alpha
        with torch.no_grad():
            s, s2 = self.policy.rows(obs).numpy(), self.policy.rows(next_obs).numpy()
            q = self.policy.q.data.numpy()  # shares memory with the parameter: updated in place
            td = q_update(
                q,
                s,
                action.numpy(),
                reward.double().numpy(),
                discount.double().numpy(),
                not_terminal.double().numpy(),
                s2,
                alpha,
            )
        self.updates += 1
        q_sa = q[s, action.numpy()]
        return (
            {"loss": float(np.mean(td**2)), "q_mean": float(q_sa.mean())},
            torch.from_numpy(np.abs(td).astype(np.float32)),
        )

    def state_dict(self) -> dict[str, Any]:
        return {"policy": self.policy.state_dict(), "updates": self.updates}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.policy.load_state_dict(state["policy"])
        self.updates = int(state["updates"])
