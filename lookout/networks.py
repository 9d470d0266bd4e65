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


def reach_cols(vc) -> int:
    """Viewpoint columns one head move spans (victim.max_step_deg over the viewpoint spacing; the
    spacing as envs/victim/scene.py's viewpoint_angles lays the N viewpoints over span_deg)."""
    n = max(int(vc.viewpoints), 2)
    spacing = 360.0 / n if vc.span_deg >= 360.0 else vc.span_deg / (n - 1)
    return max(1, int(vc.max_step_deg / spacing + 1e-6))


class GainQNetwork(nn.Module):
    """Guided Q for victim search (envs/victim/env.py's state planes, rows = positions ahead,
    columns = viewpoints): a gain sub-network g(x) (1x1 convs: per (position, viewpoint) RGB-D
    features, planes 0-3 -> predicted gain >= 0), then a fully convolutional Q sub-network
    q(g(x), X) over [g, coverage, angular distance, positions left]: three (3 x 2r+1) convs, then a
    (rows x 1) conv that scores each viewpoint column from its features and their max / mean over
    all columns -> N values (the same function at every viewpoint, which is what lets it generalise
    across scenes). r = ``reach_cols``, the columns one head move spans (max_step_deg over the
    viewpoint spacing: 1 at N=7, 2 at N=13, 4 at N=25), so each conv layer sees one move either side
    whatever N is; with 3x3 kernels at N=25 the whole torso saw less than one move.
    ``gain`` exposes g for its pretraining."""

    GAIN_IN, Q_IN = (0, 1, 2, 3), (3, 4, 5)

    def __init__(
        self,
        obs_shape: tuple[int, ...],
        num_actions: int,
        channels: tuple = (16, 32),
        hidden: int = 128,
        reach_cols: int = 1,
    ):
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
        r = max(1, int(reach_cols))
        k, pad = (3, 2 * r + 1), (1, r)
        self.q_torso = nn.Sequential(
            nn.Conv2d(1 + len(self.Q_IN), c1, k, padding=pad),
            nn.ReLU(),
            nn.Conv2d(c1, c2, k, padding=pad),
            nn.ReLU(),
            nn.Conv2d(c2, c2, k, padding=pad),
            nn.ReLU(),
        )
        # the head sees each column's features and, beside them, their max and mean over all columns:
        # the targets are relative to the best reachable plan (q'/q*), a global quantity that the
        # torso alone cannot see once the span exceeds its receptive field (+-3 moves)
        self.q_head = nn.Sequential(nn.Conv2d(3 * c2, hidden, (h, 1)), nn.ReLU(), nn.Conv2d(hidden, 1, 1))

    @classmethod
    def from_config(cls, cfg: Config, obs_shape: tuple[int, ...], num_actions: int) -> GainQNetwork:
        return cls(obs_shape, num_actions, tuple(cfg.net.channels), cfg.net.hidden, reach_cols(cfg.victim))

    def gain(self, obs: torch.Tensor) -> torch.Tensor:
        x = obs.float() / 255.0
        return self.g(x[:, list(self.GAIN_IN)])[:, 0]

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        x = obs.float() / 255.0
        g = self.g(x[:, list(self.GAIN_IN)])
        f = self.q_torso(torch.cat([g, x[:, list(self.Q_IN)]], dim=1))
        ctx = [f.amax(dim=3, keepdim=True).expand_as(f), f.mean(dim=3, keepdim=True).expand_as(f)]
        return self.q_head(torch.cat([f, *ctx], dim=1))[:, 0, 0]


class FactoredDuelingTransformer(nn.Module):
    """Active object exploration (envs/active_objects): a sliding window of per-view tokens ->
    72 Q-values ``a = a_p * 8 + a_a`` (9 position actions: 8 moves + stay, x 8 camera yaws).

    Observation uint8 (B, 1, k, T), one row per window slot, oldest first, newest last. Columns
    (:data:`COLS` gives the offsets): F quantised view features (``z = (q - 128) / 32``), pose x
    and y (0..255 over the home's extent), the yaw one-hot (8 columns, 0 / 255), a slot-valid
    byte (early in an episode the window is not full), the 9 position-feasibility bytes of that
    view's node (stay is always feasible), and what had been collected when the view was taken:
    per position action the fraction of its target node's 8 views already collected (0..255), and
    per yaw whether the view at this node is (0 / 255). So T = F + 37. The reward pays only for
    views not collected before, so without the last 17 the state would not tell a new view from a
    repeat (docs/active-objects.md, "Env").

    Encoder (eq. 1): token = Linear(features) + Linear(pose, yaw, feasibility, collected) + a learned
    embedding of the slot's age (0 = newest, so a window that is not full yet sees the same
    embeddings as a shorter one), then ``nn.TransformerEncoder`` with the invalid slots masked
    out; the newest token's output is the state. ``context=False`` (ablation w/o context): the
    newest token alone through an MLP, no window. Head (eq. 2, ``dueling=True``):
    ``Q = V + (A_p - mean A_p) + (A_a - mean A_a)``, three FC branches; the mean over A_p runs over
    the feasible positions of the newest view (the paper's N_p counts the feasible set).
    ``dueling=False`` (ablation w/o dueling): a plain 72-way head on the same encoder.
    ``action_inputs=True`` (the default): A_p is one MLP applied to each position, fed the state,
    the position's one-hot, its collected share, its frontier bytes and its feasibility; A_a one MLP
    per yaw, fed the state, its one-hot and its collected bit (the same rule is learned once for
    all directions); False: one FC output per action.

    Infeasible moves: the env executes them as stay, so Q(s, (a_p, a_a)) of an infeasible a_p is
    Q(s, (stay, a_a)) minus :data:`INFEASIBLE_MARGIN`. Not a large negative constant: actors form
    priorities from Q(s, a) of the action they took, epsilon-greedy picks infeasible actions, and
    the loss gathers them; aliasing keeps those values true (the clamped move's value), while the
    margin keeps greedy from ever choosing an infeasible index. No data-dependent Python control
    flow: traces and scripts (deploy/export.py) like the other networks.
    """

    __constants__ = ["YAWS", "POSITIONS", "FEATURE_ZERO", "FEATURE_STEP", "INFEASIBLE_MARGIN"]
    YAWS = 8
    POSITIONS = 9  # 8 moves + stay (the last)
    EXTRA_COLS = 46  # x, y, 8 yaw one-hot, valid, 9 feasibility, 9 + 8 collected, 9 frontier
    FEATURE_ZERO = 128.0
    FEATURE_STEP = 1.0 / 32.0  # z in [-4, 3.97] at 1/32 resolution
    INFEASIBLE_MARGIN = 1e-3

    @staticmethod
    def cols(feature_dim: int) -> dict[str, int]:
        """Column offsets of one token row for ``feature_dim`` features."""
        f = int(feature_dim)
        return {
            "features": 0,
            "x": f,
            "y": f + 1,
            "yaw": f + 2,
            "valid": f + 10,
            "feasible": f + 11,
            "seen": f + 20,  # 9 position actions, then 8 yaws
            "frontier": f + 37,  # 9 position actions: moves from the target to the nearest node with nothing collected
            "width": f + 46,
        }

    def __init__(
        self,
        obs_shape: tuple[int, ...],
        num_actions: int = 72,
        feature_dim: int | None = None,
        window: int | None = None,
        d_model: int = 128,
        heads: int = 4,
        layers: int = 2,
        context: bool = True,
        dueling: bool = True,
        action_inputs: bool = True,
    ):
        super().__init__()
        if len(obs_shape) != 3 or obs_shape[0] != 1:
            raise ValueError(f"FactoredDuelingTransformer needs a (1, k, T) token frame, got {tuple(obs_shape)}")
        _, k, t = (int(x) for x in obs_shape)
        f = t - self.EXTRA_COLS
        if f < 1:
            raise ValueError(f"token width {t} leaves no feature columns (needs F + {self.EXTRA_COLS})")
        if feature_dim is not None and feature_dim != f:
            raise ValueError(f"feature_dim {feature_dim} does not match the token width {t} (F = {f})")
        if window is not None and window != k:
            raise ValueError(f"window {window} does not match the observation's {k} slots")
        if num_actions != self.POSITIONS * self.YAWS:
            raise ValueError(
                f"FactoredDuelingTransformer has {self.POSITIONS * self.YAWS} joint actions, got {num_actions}"
            )
        if d_model % heads:
            raise ValueError(f"d_model {d_model} is not a multiple of heads {heads}")
        self.feature_dim, self.window, self.d_model = f, k, int(d_model)
        self.context, self.dueling, self.action_inputs = bool(context), bool(dueling), bool(action_inputs)
        c = self.cols(f)
        self.c_pose, self.c_valid, self.c_feasible, self.c_seen = c["x"], c["valid"], c["feasible"], c["seen"]
        self.c_width = c["width"]
        self.feature_in = nn.Linear(f, d_model)
        self.pose_in = nn.Linear(2 + self.YAWS + 3 * self.POSITIONS + self.YAWS, d_model)
        self.slot = nn.Parameter(torch.randn(k, d_model) * 0.02)  # row i: a token i steps older than the newest
        layer = nn.TransformerEncoderLayer(d_model, heads, dim_feedforward=2 * d_model, dropout=0.0, batch_first=True)
        # nested tensors off: the fast path would change the padded rows' outputs between train and eval
        self.encoder = nn.TransformerEncoder(layer, max(int(layers), 1), enable_nested_tensor=False)
        self.mlp = nn.Sequential(nn.Linear(d_model, d_model), nn.ReLU(), nn.Linear(d_model, d_model), nn.ReLU())
        self.value = nn.Sequential(nn.Linear(d_model, d_model), nn.ReLU(), nn.Linear(d_model, 1))
        if self.action_inputs:  # one scorer per factor, fed the state and the action's own bytes
            self.adv_p = nn.Sequential(
                nn.Linear(d_model + self.POSITIONS + 3, d_model), nn.ReLU(), nn.Linear(d_model, 1)
            )
            self.adv_a = nn.Sequential(nn.Linear(d_model + self.YAWS + 1, d_model), nn.ReLU(), nn.Linear(d_model, 1))
        else:
            self.adv_p = nn.Sequential(nn.Linear(d_model, d_model), nn.ReLU(), nn.Linear(d_model, self.POSITIONS))
            self.adv_a = nn.Sequential(nn.Linear(d_model, d_model), nn.ReLU(), nn.Linear(d_model, self.YAWS))
        self.plain = nn.Sequential(nn.Linear(d_model, d_model), nn.ReLU(), nn.Linear(d_model, num_actions))

    @classmethod
    def from_config(cls, cfg: Config, obs_shape: tuple[int, ...], num_actions: int) -> FactoredDuelingTransformer:
        a = cfg.active
        return cls(
            obs_shape,
            num_actions,
            window=a.window,
            d_model=a.d_model,
            heads=a.heads,
            layers=a.layers,
            context=a.context,
            dueling=a.dueling,
            action_inputs=a.action_inputs,
        )

    def decode(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """uint8 (B, 1, k, T) -> (features z (B, k, F), pose + feasible + collected (B, k, 36) in [0, 1], valid (B, k) bool,
        feasible positions of the newest view (B, 9) bool, stay always True)."""
        x = obs[:, 0].to(torch.float32)
        feats = (x[:, :, : self.feature_dim] - self.FEATURE_ZERO) * self.FEATURE_STEP
        pose = x[:, :, self.c_pose : self.c_valid] / 255.0
        pose = torch.cat([pose, x[:, :, self.c_feasible : self.c_width] / 255.0], dim=2)
        valid = x[:, :, self.c_valid] > 127.0
        feasible = x[:, -1, self.c_feasible : self.c_feasible + self.POSITIONS] > 127.0
        stay = torch.zeros_like(feasible)
        stay[:, self.POSITIONS - 1] = True
        return feats, pose, valid, feasible | stay

    def collected(self, obs: torch.Tensor) -> torch.Tensor:
        """The newest token's collected and frontier bytes (9 position shares, 8 yaws, 9 frontier distances)
        in [0, 1], (B, 26)."""
        return obs[:, 0, -1, self.c_seen : self.c_width].to(torch.float32) / 255.0

    def encode(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(state (B, d_model) of the newest token, feasible positions (B, 9))."""
        feats, pose, valid, feasible = self.decode(obs)
        tokens = self.feature_in(feats) + self.pose_in(pose)
        if self.context:
            tokens = tokens + self.slot.flip(0).unsqueeze(0)  # row i of the window is k-1-i steps old
            # the newest slot always attends to itself: a row of masked keys only would give NaN
            pad = torch.cat([~valid[:, :-1], torch.zeros_like(valid[:, -1:])], dim=1)
            h = self.encoder(tokens, src_key_padding_mask=pad)[:, -1]
        else:
            h = self.mlp(tokens[:, -1])
        return h, feasible

    def factored(
        self, h: torch.Tensor, feasible: torch.Tensor, seen: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Eq. 2's branches: (V (B, 1), A_p centred over the feasible positions (B, 9), A_a centred (B, 8));
        ``seen``: :meth:`collected` (read only with action_inputs)."""
        fz = feasible.to(h.dtype)
        if self.action_inputs:
            b = h.shape[0]
            hp = h.unsqueeze(1).expand(b, self.POSITIONS, h.shape[1])
            p, y = self.POSITIONS, self.YAWS
            eye_p = torch.eye(p, dtype=h.dtype, device=h.device).expand(b, p, p)
            ip = torch.cat([hp, eye_p, seen[:, :p, None], seen[:, p + y :, None], fz[:, :, None]], dim=2)
            ha = h.unsqueeze(1).expand(b, self.YAWS, h.shape[1])
            eye_a = torch.eye(y, dtype=h.dtype, device=h.device).expand(b, y, y)
            ia = torch.cat([ha, eye_a, seen[:, p : p + y, None]], dim=2)
            ap, aa = self.adv_p(ip).squeeze(2), self.adv_a(ia).squeeze(2)
        else:
            ap, aa = self.adv_p(h), self.adv_a(h)
        ap = ap - (ap * fz).sum(dim=1, keepdim=True) / fz.sum(dim=1, keepdim=True)
        return self.value(h), ap, aa - aa.mean(dim=1, keepdim=True)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        h, feasible = self.encode(obs)
        b = h.shape[0]
        if self.dueling:
            v, ap, aa = self.factored(h, feasible, self.collected(obs))
            q = (v.unsqueeze(2) + ap.unsqueeze(2) + aa.unsqueeze(1)).reshape(b, -1)
        else:
            q = self.plain(h)
        q = q.reshape(b, self.POSITIONS, self.YAWS)
        stay = q[:, self.POSITIONS - 1 :].expand_as(q) - self.INFEASIBLE_MARGIN
        q = torch.where(feasible.unsqueeze(2), q, stay)
        return q.reshape(b, self.POSITIONS * self.YAWS)


#: algorithm -> acting network class
POLICY_OF: dict[str, type[nn.Module]] = {
    "dqn": QNetwork,
    "double_dqn": QNetwork,
    "clipped_double_q": TwinQ,
    "trimmed": TwinQ,
    "tabular_q": TabularQ,
    "guided_q": GainQNetwork,
    "active_dueling": FactoredDuelingTransformer,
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
