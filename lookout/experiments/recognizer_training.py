"""Teleoperation data, wrapper feature selection and the neural environment recognizer
(Choi, Lee and Won 2011).

- :func:`collect_teleop`: a scripted "teleoperator" drives the robot task at a fixed 0.3 m/s
  (line tracking; the teleoperator's own speed for obstacle avoidance) while its momentary
  angular velocity command is recorded every 0.1 s with the camera image's candidate features.
  Line tracking: the command is the line expert's continuous proportional law
  (:func:`lookout.envs.expert.line_offsets`) clipped to +-15 deg/s, scaled to [-1, 1]; the robot is driven
  with that command plus slowly varying noise (so the data also holds off-centre views and the
  command that recovers from them). Obstacle avoidance: :class:`lookout.envs.expert.VisualTeleop`, which
  steers by the camera image (free floor and depth), drives (with stretches of a random turn, for
  off-nominal views); the label is its continuous command in [-1, 1], a function of the current
  frame (the teleoperator keeps no memory), each frame also mirrored. (Before, the label was the
  privileged corridor planner's heading error to a point from the map, which is mostly not
  visible: the recognizer's 5 states then matched the planner's turn 61-63% of the time against
  60.5% for always guessing the commonest turn; then a teleoperator with 5 s of memory behind a
  60-degree camera: 64% against 60%.)
- :func:`subsets`: every subset of 1 to 4 of the 10 candidates (385).
- :func:`cv_errors`: k-fold cross-validated mean squared error of the recognizer for every
  subset; all subsets x folds are trained at once as one batched MLP (full-batch Adam).
- :func:`train_recognizer`: the recognizer (inputs -> tanh 10 -> tanh 5 -> tanh 1) on all the
  data for the chosen subset, as an :class:`lookout.envs.vision_nav.Recognizer`.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable

import numpy as np
import torch

from lookout.config import Config
from lookout.envs import vision_features as vf
from lookout.envs.vision_nav import BASE_TASK, Recognizer

HIDDEN = (10, 5)
TELEOP_PERIOD_S = 0.1


# --- teleoperation data ---


def _line_command(mask: np.ndarray, last: float) -> float:
    """The line expert's continuous yaw-rate command (deg/s, clipped to +-15) for a line mask."""
    from lookout.envs.expert import line_offsets
    from lookout.envs.spaces import LINE_ACTIONS_DEG_S

    near, far = line_offsets(mask)
    if near is None and far is None:
        return last
    near = far if near is None else near
    far = near if far is None else far
    top = max(LINE_ACTIONS_DEG_S)
    return float(np.clip(-(10.0 * near + 20.0 * far), -top, top))


def collect_teleop(
    cfg: Config,
    task: str,
    samples: int,
    seed: int = 0,
    noise_deg_s: float = 7.0,
    max_steps_per_episode: int | None = None,
    mirror: bool | None = None,
) -> tuple[np.ndarray, np.ndarray, dict]:
    """(candidates (N, 10, 10) float32, angular velocity labels (N,) in [-1, 1], info) from
    teleoperated episodes on training layouts (seeds seed, seed+1, ...), one sample per 0.1 s.

    Episodes stop at ``max_steps_per_episode`` samples (default 160 for lines, 100 for corridors:
    many short drives through many corridors generalize better than a few long ones; measured on
    30 held-out corridors through a 120-degree camera, a recognizer on 24000 frames from 240
    corridors explained 0.47 of the command's variance, on 6000 from 20 corridors 0.42). ``mirror``
    (default: corridors only) adds each frame flipped left-right with the negated label right after
    its episode's samples (so contiguous CV folds keep an image and its mirror together): the task
    is left-right symmetric, and the 24000 frames with their mirrors explained 0.63. ``samples``
    counts both."""
    base_task = BASE_TASK[task]
    line = base_task == "line_tracking"
    if max_steps_per_episode is None:
        max_steps_per_episode = 160 if line else 100
    mirror = (not line) if mirror is None else mirror
    from lookout.envs.expert import VisualTeleop
    from lookout.envs.spaces import LINE_ACTIONS_DEG_S, LINE_SPEED_MPS
    from lookout.envs.vision_nav import make_base_env

    env = make_base_env(task, cfg, **{"env.task": base_task, "nav.layout": "train"})
    base = env.unwrapped
    rng = np.random.default_rng([seed, 99])
    X: list[np.ndarray] = []
    y: list[float] = []
    episodes = 0
    top = max(LINE_ACTIONS_DEG_S)
    try:
        while len(X) < samples:
            env.reset(seed=seed + episodes)
            episodes += 1
            noise, cmd, teleop, stretch = 0.0, 0.0, VisualTeleop(), None
            ep_x: list[np.ndarray] = []
            ep_y: list[float] = []
            flipped: list[np.ndarray] = []
            room = samples - len(X)
            for _ in range(max_steps_per_episode):
                if line:
                    cmd = _line_command(base.line_mask(), cmd)
                    label = cmd / top
                    noise = 0.9 * noise + rng.normal(0.0, noise_deg_s * math.sqrt(1 - 0.81))
                    base.sim.command_drive(LINE_SPEED_MPS, math.radians(float(np.clip(cmd + noise, -top, top))))
                else:
                    a = teleop.act(env)
                    label = teleop.command(env)[0]
                    if stretch is None and rng.random() < 0.1:  # stretches of a random turn: off-nominal views
                        stretch = int(rng.choice([0, 2]))
                    if stretch is not None:
                        a = 3 * stretch + a % 3
                        stretch = None if rng.random() < 0.25 else stretch
                    base._apply(a)
                ep_x.append(vf.candidates(base.frame.rgb))
                ep_y.append(label)
                if mirror:
                    flipped.append(vf.candidates(np.ascontiguousarray(base.frame.rgb[:, ::-1])))
                base.sim.step(TELEOP_PERIOD_S)
                base._observe()
                _, terminated, _ = base._score()
                if terminated or len(ep_x) * (2 if mirror else 1) >= room:
                    break
            X += ep_x + flipped
            y += ep_y + ([-v for v in ep_y] if mirror else [])
    finally:
        env.close()
    X, y = X[:samples], y[:samples]
    return (
        np.stack(X).astype(np.float32),
        np.asarray(y, np.float32),
        {
            "episodes": episodes,
            "samples": len(X),
            "mirrored": bool(mirror),
            "samples_per_episode_max": max_steps_per_episode,
        },
    )


# --- feature selection ---


def subsets(n: int = vf.NUM_CANDIDATES, max_size: int = 4) -> list[tuple[int, ...]]:
    """Every subset of 1..max_size of the 1-based candidates 1..n, smallest first."""
    return [s for k in range(1, max_size + 1) for s in itertools.combinations(range(1, n + 1), k)]


def _standardize(flat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    mean = flat.mean(axis=0)
    std = flat.std(axis=0)
    return mean.astype(np.float32), np.where(std < 1e-6, 1.0, std).astype(np.float32)


def _train_batched(
    x: torch.Tensor, y: torch.Tensor, train_mask: torch.Tensor, iters: int, lr: float, seed: int
) -> list[torch.Tensor]:
    """Train S x K MLPs at once. x (S, N, D) inputs per subset (zero-padded), y (N,), train_mask
    (K, N) 0/1 per fold. Returns [W1 (S,K,D,10), b1, W2, b2, W3, b3]."""
    g = torch.Generator().manual_seed(seed)
    S, N, D = x.shape
    K = train_mask.shape[0]
    sizes = (D,) + HIDDEN + (1,)
    params: list[torch.Tensor] = []
    for fan_in, fan_out in zip(sizes[:-1], sizes[1:]):
        bound = 1.0 / math.sqrt(fan_in)
        params.append(((torch.rand(S, K, fan_in, fan_out, generator=g) * 2 - 1) * bound).requires_grad_(True))
        params.append(torch.zeros(S, K, 1, fan_out, requires_grad=True))
    opt = torch.optim.Adam(params, lr=lr)
    w = train_mask / train_mask.sum(dim=1, keepdim=True)  # (K, N)
    for _ in range(iters):
        out = forward_batched(x, params)  # (S, K, N)
        loss = (((out - y) ** 2) * w).sum(dim=-1).sum()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    return [p.detach() for p in params]


def forward_batched(x: torch.Tensor, params: list[torch.Tensor]) -> torch.Tensor:
    h = torch.einsum("snd,skdh->sknh", x, params[0]) + params[1]
    h = torch.tanh(h)
    for i in range(2, len(params), 2):
        h = torch.tanh(h @ params[i] + params[i + 1])
    return h[..., 0]


def _inputs(cands: np.ndarray, subs: list[tuple[int, ...]], mean: np.ndarray, std: np.ndarray) -> torch.Tensor:
    """(S, N, 10 * max size) standardized inputs of each subset, zero-padded."""
    n = len(cands)
    width = max(len(s) for s in subs) * vf.BINS
    z = (cands.reshape(n, -1) - mean) / std
    z = z.reshape(n, vf.NUM_CANDIDATES, vf.BINS)
    out = np.zeros((len(subs), n, width), np.float32)
    for i, s in enumerate(subs):
        out[i, :, : len(s) * vf.BINS] = z[:, [k - 1 for k in s]].reshape(n, -1)
    return torch.from_numpy(out)


def cv_errors(
    cands: np.ndarray,
    labels: np.ndarray,
    subs: list[tuple[int, ...]],
    folds: int = 5,
    iters: int = 300,
    lr: float = 0.02,
    seed: int = 0,
    chunk: int = 128,
) -> np.ndarray:
    """k-fold cross-validated MSE of the recognizer for every subset (same folds for all)."""
    torch.set_num_threads(1)
    n = len(cands)
    mean, std = _standardize(cands.reshape(n, -1))
    # contiguous blocks, not a shuffle: samples 0.1 s apart are near-duplicates, so shuffled folds
    # would leak a held-out sample's neighbours into training
    fold_of = np.arange(n) * folds // n
    test = torch.from_numpy(np.stack([fold_of == k for k in range(folds)]).astype(np.float32))  # (K, N)
    y = torch.from_numpy(labels.astype(np.float32))
    errors = np.empty(len(subs))
    for lo in range(0, len(subs), chunk):
        part = subs[lo : lo + chunk]
        x = _inputs(cands, part, mean, std)
        params = _train_batched(x, y, 1.0 - test, iters, lr, seed + lo)
        with torch.no_grad():
            sq = (forward_batched(x, params) - y) ** 2  # (S, K, N)
            errors[lo : lo + len(part)] = ((sq * test).sum(dim=(1, 2)) / n).numpy()  # every sample held out once
    return errors


def ranking(subs: list[tuple[int, ...]], errors: np.ndarray) -> list[dict]:
    order = np.argsort(errors, kind="stable")
    return [
        {"subset": list(subs[i]), "names": [vf.candidate_name(k) for k in subs[i]], "cv_mse": float(errors[i])}
        for i in order
    ]


def train_recognizer(
    cands: np.ndarray,
    labels: np.ndarray,
    subset: tuple[int, ...],
    task: str,
    iters: int = 600,
    lr: float = 0.02,
    seed: int = 0,
    restarts: int = 4,
) -> tuple[Recognizer, float]:
    """The recognizer on all the data (best of ``restarts`` inits by training MSE), and its training MSE."""
    torch.set_num_threads(1)
    n = len(cands)
    flat = vf.select(cands, subset)
    mean, std = _standardize(flat)
    x = torch.from_numpy(((flat - mean) / std).astype(np.float32))[None]  # (1, N, D)
    y = torch.from_numpy(labels.astype(np.float32))
    best, best_mse = None, math.inf
    for r in range(restarts):
        params = _train_batched(x, y, torch.ones(1, n), iters, lr, seed + 1000 * r)
        with torch.no_grad():
            mse = float(((forward_batched(x, params) - y) ** 2).mean())
        if mse < best_mse:
            best, best_mse = params, mse
    assert best is not None
    weights = [p[0, 0].numpy().astype(np.float32) for p in best]
    weights = [w if i % 2 == 0 else w.reshape(-1) for i, w in enumerate(weights)]
    return Recognizer(tuple(subset), mean, std, weights, task), best_mse


def select_and_train(
    cfg: Config,
    task: str,
    samples: int,
    seed: int = 0,
    folds: int = 5,
    iters: int = 300,
    selection_samples: int = 0,
    log: Callable[[str], None] = print,
) -> tuple[Recognizer, dict]:
    """Teleop data -> 385-subset k-fold search -> recognizer on the best subset; returns it and a report.

    ``selection_samples`` > 0 runs the search on the first that many samples only (whole episodes
    and their mirrors, in order; the search's cost grows with the samples, 385 x ``folds`` MLPs),
    and trains the recognizer on all of them."""
    import time

    t0 = time.monotonic()
    cands, labels, info = collect_teleop(cfg, task, samples, seed)
    t1 = time.monotonic()
    log(f"{task}: {info['samples']} teleop samples from {info['episodes']} episodes ({t1 - t0:.0f} s)")
    subs = subsets()
    n_sel = min(len(cands), selection_samples) if selection_samples > 0 else len(cands)
    errors = cv_errors(cands[:n_sel], labels[:n_sel], subs, folds=folds, iters=iters, seed=seed)
    t2 = time.monotonic()
    rank = ranking(subs, errors)
    chosen = tuple(rank[0]["subset"])
    log(
        f"{task}: {len(subs)} subsets x {folds} folds on {n_sel} samples in {t2 - t1:.0f} s; best {chosen} "
        f"({', '.join(rank[0]['names'])}) cv mse {rank[0]['cv_mse']:.4f}"
    )
    rec, train_mse = train_recognizer(cands, labels, chosen, task, seed=seed)
    report = {
        "samples": info["samples"],
        "episodes": info["episodes"],
        "mirrored": info["mirrored"],
        "samples_per_episode_max": info["samples_per_episode_max"],
        "selection_samples": n_sel,
        "selection_label_var": float(labels[:n_sel].var()),
        "folds": folds,
        "subsets_searched": len(subs),
        "label_var": float(labels.var()),
        "chosen_subset": list(chosen),
        "chosen_names": rank[0]["names"],
        "chosen_cv_mse": rank[0]["cv_mse"],
        "recognizer_train_mse": train_mse,
        "ranking_top10": rank[:10],
        "best_single": next(r for r in rank if len(r["subset"]) == 1),
        "seconds": {"teleop": round(t1 - t0, 1), "selection": round(t2 - t1, 1)},
    }
    return rec, report
