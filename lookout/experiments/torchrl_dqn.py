"""The TorchRL-native DQN that ``lookout bench learn`` runs against Lookout: written the way
TorchRL's own DQN examples (``sota-implementations/dqn``) are, with TorchRL's pieces only.

- ``MultiAsyncCollector`` over ``actor.num_actors`` workers, each a ``SerialEnv`` of
  ``actor.envs_per_actor`` envs from Lookout's env factory (``make_env`` in ``GymWrapper``, the
  same inner env as ``bench throughput``'s torchrl mode), ``frames_per_batch`` frames per batch,
  ``MultiStep`` post-processing with ``actor.n_step`` (TorchRL's own n-step returns, as Lookout's
  actors form n-step returns);
- ``QValueActor`` over **the same network class as Lookout's** (``lookout.networks.build_policy``),
  then ``EGreedyModule`` exploration annealed linearly over ``--eps-anneal-frames``;
- ``TensorDictPrioritizedReplayBuffer`` (``LazyTensorStorage``, ``learner.priority_alpha`` /
  ``priority_beta``, ``learner.replay_capacity``), ``DQNLoss(delay_value=True, double_dqn=True)``
  with Lookout's Huber loss, ``HardUpdate`` every ``learner.target_update_interval`` updates,
  ``Adam(learner.lr)``, gradient norm clipped at ``learner.max_grad_norm``, ``learner.gamma``;
- ``--utd`` updates per collected batch, once ``learner.learning_starts`` frames were collected
  (collected by the collector's ``init_random_frames``, uniformly random actions).

Launched as its own process::

    python -m lookout.experiments.torchrl_dqn --budget-s 150 --out DIR --utd 1 --seed 0 \
        [--checkpoint-every-s 15] [--launched-at UNIX_TIME] [--task seek] [--set k=v ...]

Wall time counts from ``--launched-at`` (the launcher's ``time.time()`` just before it started
this process; default: this process's start), so interpreter and import time count as they do
for ``lookout train``. At every multiple of ``--checkpoint-every-s`` (checked after each collected
batch) the Q-network's ``state_dict`` goes to ``DIR/t{seconds:04d}.pt``, and a row (file, wall_s,
env_steps, updates, samples, inserted) to ``DIR/index.jsonl``; at the budget one last snapshot is
written (at the first batch at or after it) and the process stops. ``DIR/summary.json`` holds the
totals. Evaluation is left to the caller, after the run, so it never takes CPU from training.
"""

from __future__ import annotations

import argparse
import functools
import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any


def snapshot_name(tick_s: int) -> str:
    """File name of the snapshot due at ``tick_s`` seconds from launch."""
    if tick_s < 0:
        raise ValueError(f"snapshot time must be >= 0 s, got {tick_s}")
    return f"t{tick_s:04d}.pt"


def _env(cfg_dict: dict):
    """One collector worker's envs: ``SerialEnv`` of ``actor.envs_per_actor`` Lookout envs, with
    TorchRL's episode-return and step counters (as its examples add them)."""
    from torchrl.envs import GymWrapper, RewardSum, SerialEnv, StepCounter, TransformedEnv

    from lookout.config import from_dict

    cfg = from_dict(cfg_dict)

    def one():
        import torch

        from lookout.envs.registry import make_env

        torch.set_num_threads(1)
        return GymWrapper(make_env(cfg), categorical_action_encoding=True)

    env = TransformedEnv(SerialEnv(cfg.actor.envs_per_actor, one))
    env.append_transform(RewardSum())
    env.append_transform(StepCounter())
    return env


def train(
    cfg,
    out: Path,
    budget_s: float,
    utd: int,
    seed: int,
    every_s: float,
    launched_at: float,
    frames_per_batch: int = 64,
    eps_init: float = 1.0,
    eps_end: float = 0.05,
    eps_anneal_frames: int = 20_000,
) -> dict[str, Any]:
    import torch
    from tensordict.nn import TensorDictSequential
    from torchrl.collectors import MultiAsyncCollector
    from torchrl.data import Composite, LazyTensorStorage, TensorDictPrioritizedReplayBuffer
    from torchrl.data.postprocs import MultiStep
    from torchrl.modules import EGreedyModule, QValueActor
    from torchrl.objectives import DQNLoss, HardUpdate

    from lookout.networks import build_policy

    if utd < 1:
        raise ValueError(f"--utd must be >= 1 update per collected batch, got {utd}")
    if budget_s <= 0 or every_s <= 0:
        raise ValueError(f"--budget-s and --checkpoint-every-s must be > 0, got {budget_s} and {every_s}")
    torch.set_num_threads(1)
    torch.manual_seed(seed)
    out.mkdir(parents=True, exist_ok=True)
    lc = cfg.learner
    make = functools.partial(_env, cfg.to_dict())

    proof = make()
    action_spec = proof.action_spec
    obs_shape = tuple(proof.observation_spec["observation"].shape[1:])  # past the SerialEnv dim
    n_actions = int(action_spec.space.n)
    proof.close(raise_if_closed=False)  # a SerialEnv whose workers never started

    q = build_policy(cfg, obs_shape, n_actions)
    model = QValueActor(module=q, spec=Composite(action=action_spec[0]), in_keys=["observation"])
    greedy = EGreedyModule(
        spec=action_spec[0], eps_init=eps_init, eps_end=eps_end, annealing_num_steps=eps_anneal_frames
    )
    explore = TensorDictSequential(model, greedy)

    collector = MultiAsyncCollector(
        create_env_fn=[make] * cfg.actor.num_actors,
        policy=explore,
        frames_per_batch=frames_per_batch,
        total_frames=-1,
        init_random_frames=lc.learning_starts,
        postproc=MultiStep(gamma=lc.gamma, n_steps=cfg.actor.n_step) if cfg.actor.n_step > 1 else None,
    )
    collector.set_seed(seed)
    replay = TensorDictPrioritizedReplayBuffer(
        alpha=lc.priority_alpha,
        beta=lc.priority_beta,
        storage=LazyTensorStorage(lc.replay_capacity),
        batch_size=lc.batch_size,
    )
    loss = DQNLoss(model, loss_function="smooth_l1", delay_value=True, double_dqn=True, action_space=action_spec[0])
    loss.make_value_estimator(gamma=lc.gamma)
    target = HardUpdate(loss, value_network_update_interval=lc.target_update_interval)
    optim = torch.optim.Adam(loss.parameters(), lr=lc.lr)

    frames = updates = 0
    next_tick = every_s
    index = (out / "index.jsonl").open("w")

    def save(tick_s: float) -> None:
        name = snapshot_name(int(round(tick_s)))
        torch.save(q.state_dict(), out / name)
        row = {
            "file": name,
            "wall_s": round(time.time() - launched_at, 3),
            "env_steps": frames,
            "updates": updates,
            "samples": updates * lc.batch_size,
            "inserted": frames,
        }
        index.write(json.dumps(row) + "\n")
        index.flush()

    try:
        for data in collector:
            data = data.reshape(-1)
            replay.extend(data)
            frames += data.numel()
            greedy.step(data.numel())
            if frames >= lc.learning_starts:
                for _ in range(utd):
                    sample = replay.sample()
                    loss_td = loss(sample)
                    optim.zero_grad()
                    loss_td["loss"].backward()
                    torch.nn.utils.clip_grad_norm_(loss.parameters(), lc.max_grad_norm)
                    optim.step()
                    target.step()
                    replay.update_tensordict_priority(sample)
                    updates += 1
                collector.update_policy_weights_()
            elapsed = time.time() - launched_at
            if elapsed >= budget_s:
                save(budget_s)
                break
            if elapsed >= next_tick:
                # a batch that came after several ticks (start-up) leaves one snapshot, at the last
                passed = int(elapsed // every_s)
                save(passed * every_s)
                next_tick = (passed + 1) * every_s
    finally:
        index.close()
        collector.shutdown()
    summary = {
        "env_steps": frames,
        "updates": updates,
        "samples_per_insert": updates * lc.batch_size / max(frames, 1),
        "wall_s": round(time.time() - launched_at, 3),
        "utd": utd,
        "frames_per_batch": frames_per_batch,
        "seed": seed,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def main(argv: Sequence[str]) -> int:
    from lookout.flags import add_config_args, config_from_args

    started = time.time()
    p = argparse.ArgumentParser(prog="python -m lookout.experiments.torchrl_dqn", description=__doc__.split("\n")[0])
    p.add_argument("--budget-s", type=float, required=True, help="wall seconds from launch, then stop")
    p.add_argument("--out", required=True, help="folder for t{seconds:04d}.pt snapshots, index.jsonl, summary.json")
    p.add_argument("--utd", type=int, default=1, help="updates per collected batch")
    p.add_argument("--checkpoint-every-s", type=float, default=15.0)
    p.add_argument("--launched-at", type=float, default=None, help="time.time() at launch (default: now)")
    p.add_argument("--frames-per-batch", type=int, default=64)
    p.add_argument("--eps-init", type=float, default=1.0)
    p.add_argument("--eps-end", type=float, default=0.05)
    p.add_argument("--eps-anneal-frames", type=int, default=20_000)
    add_config_args(p)
    p.set_defaults(task="seek")
    a = p.parse_args(list(argv))
    cfg = config_from_args(a)
    s = train(
        cfg,
        Path(a.out),
        a.budget_s,
        a.utd,
        cfg.run.seed,
        a.checkpoint_every_s,
        started if a.launched_at is None else a.launched_at,
        a.frames_per_batch,
        a.eps_init,
        a.eps_end,
        a.eps_anneal_frames,
    )
    print(json.dumps(s), flush=True)
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main(sys.argv[1:]))
