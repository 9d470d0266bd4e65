"""The one place networks are defined. Actors and deploy import this module, so it imports
nothing heavier than torch.

:func:`build_policy` makes the *acting* network of an algorithm: obs (uint8, B x C x H x W) ->
Q-values (B x A). Its ``state_dict`` is what a WeightsUpdate carries, so learner and actors
build it the same way from the same config.
"""

from __future__ import annotations

import torch
from torch import nn

from lookout.config import Config, algorithm_of


class QNetwork(nn.Module):
    """Small conv torso + MLP head. Input uint8 frames; scaling to [0, 1] happens inside."""

    def __init__(self, obs_shape: tuple[int, ...], num_actions: int, channels: tuple = (16, 32), hidden: int = 128):
        super().__init__()
        c, h, w = obs_shape
        layers: list[nn.Module] = []
        cin = c
        for i, cout in enumerate(channels):
            k, s = (5, 2) if i == 0 else (3, 2)
            layers += [nn.Conv2d(cin, cout, k, s, padding=k // 2), nn.ReLU()]
            cin = cout
        self.torso = nn.Sequential(*layers, nn.Flatten())
        with torch.no_grad():
            n = self.torso(torch.zeros(1, c, h, w)).shape[1]
        self.head = nn.Sequential(nn.Linear(n, hidden), nn.ReLU(), nn.Linear(hidden, num_actions))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.head(self.torso(obs.float() / 255.0))


class TwinQ(nn.Module):
    """Two independent Q-networks (trimmed / clipped double Q). The output is their mean: a Q
    estimate on the same scale as one network's (initial priorities, Q-bias), whose argmax is the
    greedy action on Q^P + Q^U."""

    def __init__(self, obs_shape: tuple[int, ...], num_actions: int, channels: tuple = (16, 32), hidden: int = 128):
        super().__init__()
        self.q1 = QNetwork(obs_shape, num_actions, channels, hidden)
        self.q2 = QNetwork(obs_shape, num_actions, channels, hidden)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return 0.5 * (self.q1(obs) + self.q2(obs))


class TabularQ(nn.Module):
    """A Q-table (tabular_q, Choi, Lee and Won 2011): obs uint8 (B, C, 1, 1) holds C discrete state
    indices (vision tasks); the row is their mixed-radix index over ``state_dims``. The table (one
    parameter, ``q``: (prod(state_dims), A)) is what a WeightsUpdate carries."""

    radix: torch.Tensor  # buffers, registered in __init__
    high: torch.Tensor

    def __init__(self, state_dims: tuple[int, ...], num_actions: int):
        super().__init__()
        self.state_dims = tuple(int(d) for d in state_dims)
        n = 1
        for d in self.state_dims:
            n *= d
        self.q = nn.Parameter(torch.zeros(n, num_actions), requires_grad=False)
        radix = [1] * len(self.state_dims)
        for i in range(len(self.state_dims) - 2, -1, -1):
            radix[i] = radix[i + 1] * self.state_dims[i + 1]
        self.register_buffer("radix", torch.tensor(radix, dtype=torch.long), persistent=False)
        self.register_buffer("high", torch.tensor(self.state_dims, dtype=torch.long) - 1, persistent=False)

    @classmethod
    def from_config(cls, cfg: Config, obs_shape: tuple[int, ...], num_actions: int) -> TabularQ:
        v = cfg.vision
        dims = {1: (v.line_states,), 2: (v.visual_states, v.speed_states)}.get(obs_shape[0])
        if dims is None or tuple(obs_shape[1:]) != (1, 1):
            raise ValueError(f"tabular_q needs a (1|2, 1, 1) state observation (a vision task), got {obs_shape}")
        return cls(dims, num_actions)

    def rows(self, obs: torch.Tensor) -> torch.Tensor:
        """(B, C, 1, 1) state indices -> (B,) table rows (indices clipped into the table)."""
        s = obs.reshape(obs.shape[0], -1).long().clamp(min=0)
        return (torch.minimum(s, self.high) * self.radix).sum(dim=1)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.q[self.rows(obs)]


class GainQNetwork(nn.Module):
    """Guided Q for victim search (envs/victim/env.py's state planes, rows = positions ahead,
    columns = viewpoints): a gain sub-network g(x) (1x1 convs: per (position, viewpoint) RGB-D
    features, planes 0-3 -> predicted gain >= 0), then a fully convolutional Q sub-network
    q(g(x), X) over [g, coverage, angular distance, positions left]: 3x3 convs, then a (rows x 1)
    conv that scores each viewpoint column from its features and their max / mean over all
    columns -> N values (the same function at every viewpoint, which is what lets it generalise
    across scenes). ``gain`` exposes g for its pretraining."""

    GAIN_IN, Q_IN = (0, 1, 2, 3), (3, 4, 5)

    def __init__(self, obs_shape: tuple[int, ...], num_actions: int, channels: tuple = (16, 32), hidden: int = 128):
        super().__init__()
        c, h, w = obs_shape
        if c < 6 or w != num_actions:
            raise ValueError(
                f"GainQNetwork needs the 6 victim-search planes with one column per action, got {obs_shape}"
            )
        self.g = nn.Sequential(
            nn.Conv2d(len(self.GAIN_IN), 16, 1),
            nn.ReLU(),
            nn.Conv2d(16, 16, 1),
            nn.ReLU(),
            nn.Conv2d(16, 1, 1),
            nn.Softplus(),
        )
        c1, c2 = (tuple(channels) + (32,))[:2]
        self.q_torso = nn.Sequential(
            nn.Conv2d(1 + len(self.Q_IN), c1, 3, padding=1),
            nn.ReLU(),
            nn.Conv2d(c1, c2, 3, padding=1),
            nn.ReLU(),
            nn.Conv2d(c2, c2, 3, padding=1),
            nn.ReLU(),
        )
        # the head sees each column's features and, beside them, their max and mean over all columns:
        # the targets are relative to the best reachable plan (q'/q*), a global quantity that a
        # stack of 3x3 convs alone cannot see once N exceeds its receptive field (+-3 columns)
        self.q_head = nn.Sequential(nn.Conv2d(3 * c2, hidden, (h, 1)), nn.ReLU(), nn.Conv2d(hidden, 1, 1))

    def gain(self, obs: torch.Tensor) -> torch.Tensor:
        x = obs.float() / 255.0
        return self.g(x[:, list(self.GAIN_IN)])[:, 0]

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        x = obs.float() / 255.0
        g = self.g(x[:, list(self.GAIN_IN)])
        f = self.q_torso(torch.cat([g, x[:, list(self.Q_IN)]], dim=1))
        ctx = [f.amax(dim=3, keepdim=True).expand_as(f), f.mean(dim=3, keepdim=True).expand_as(f)]
        return self.q_head(torch.cat([f, *ctx], dim=1))[:, 0, 0]


#: algorithm -> acting network class
POLICY_OF: dict[str, type[nn.Module]] = {
    "dqn": QNetwork,
    "double_dqn": QNetwork,
    "clipped_double_q": TwinQ,
    "trimmed": TwinQ,
    "tabular_q": TabularQ,
    "guided_q": GainQNetwork,
}


def build_policy(cfg: Config, obs_shape: tuple[int, ...], num_actions: int) -> nn.Module:
    name = algorithm_of(cfg)
    try:
        cls = POLICY_OF[name]
    except KeyError:
        raise ValueError(
            f"no acting network registered for algorithm {name!r}; known: {', '.join(sorted(POLICY_OF))}"
        ) from None
    if hasattr(cls, "from_config"):  # networks whose shape comes from more than obs/actions (TabularQ)
        return cls.from_config(cfg, obs_shape, num_actions)
    return cls(obs_shape, num_actions, tuple(cfg.net.channels), cfg.net.hidden)
