"""``lookout bench throughput``: env steps/s and learner updates/s of Lookout against the machine's
limits and against TorchRL's asynchronous multi-process collector, side by side.

Modes, each with N worker processes of ``actor.envs_per_actor`` envs and
``torch.set_num_threads(1)`` everywhere:

- ``limit_env``: N processes stepping the env with random actions (no policy, no transport);
- ``limit_policy``: the same plus the policy's batched forward pass per step;
- ``lookout``: ``lookout train`` (router, learner, N actors over Zenoh) with
  ``learner.rate_limit=none``: actors never wait, the learner samples at most
  ``learner.samples_per_insert`` per inserted transition (the spine's raw throughput);
- ``torchrl``: ``MultiAsyncCollector`` over the same env factory and network, feeding the same
  prioritized replay and the same loss in the main process at the same ratio and weight-sync
  period, each batch drawn on the loop's thread as TorchRL's DQN examples draw it;
- ``torchrl_prefetch``: the same loop with the replay drawing the next batch on a worker thread
  while the update runs (``learner.prefetch``, which Lookout's learner uses by default), so a gain
  of Lookout's learner from prefetching is not mistaken for one of distribution;
- ``lookout_held``: ``lookout`` with ``learner.rate_limit=hold`` at the samples per insert the
  ``torchrl`` mode measured in the same round (else ``learner.samples_per_insert``): the two
  systems compared at equal learning work per transition (``hold`` is Lookout's default).

Rounds alternate the modes (A B C D A B C D ...) and the figures are medians over rounds. A
scaling run measures ``lookout`` with 1, 2 and 4 actors. The JSON holds ``env_steps_per_s``,
``updates_per_s``, ``samples_per_insert`` (what the learner actually sampled per inserted transition),
``latency_ms_p50`` / ``latency_ms_p99``, ``bytes_per_transition``,
``cpu_percent``, ``peak_rss_mb`` per mode, ``ratio_lookout_torchrl``,
``ratio_lookout_limit_policy``, ``transitions_lost``, ``replay_bytes_per_transition``, ``rounds``
(every measurement) and ``scaling``.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import signal
import statistics
import tempfile
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from lookout.procs import wait_for

#: the lookout mode's actors never wait for the learner (rate_limit=hold is the default)
FREE = ["learner.rate_limit=none"]
MODES = ("limit_env", "limit_policy", "lookout", "torchrl", "torchrl_prefetch", "lookout_held")


# --- resource sampling ---


class Resources:
    """Samples CPU time and RSS of a process tree (the root and all its descendants)."""

    def __init__(self, root_pid: int, include_root: bool = True):
        import psutil

        self.psutil, self.root = psutil, psutil.Process(root_pid)
        self.include_root = include_root
        self.peak_rss = 0
        self._cpu: dict[int, float] = {}
        self._cpu0: dict[int, float] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _procs(self):
        try:
            procs = self.root.children(recursive=True)
        except self.psutil.NoSuchProcess:
            return []
        return ([self.root] if self.include_root else []) + procs

    def _sample(self) -> None:
        rss = 0
        for p in self._procs():
            try:
                t = p.cpu_times()
                self._cpu[p.pid] = t.user + t.system
                self._cpu0.setdefault(p.pid, t.user + t.system)
                rss += p.memory_info().rss
            except self.psutil.NoSuchProcess:
                pass
        self.peak_rss = max(self.peak_rss, rss)

    def _run(self) -> None:
        while not self._stop.wait(0.25):
            self._sample()

    def start(self) -> Resources:
        self._sample()
        self._t0 = time.monotonic()
        self._thread.start()
        return self

    def stop(self) -> dict[str, float]:
        self._sample()
        self._stop.set()
        self._thread.join()
        wall = time.monotonic() - self._t0
        cpu = sum(self._cpu[p] - self._cpu0[p] for p in self._cpu)
        return {"cpu_percent": 100.0 * cpu / wall, "peak_rss_mb": self.peak_rss / 2**20}


# --- limit modes: N processes, no transport ---


def _limit_worker(cfg_dict: dict, worker: int, use_policy: bool, counter, stop) -> None:
    import torch

    from lookout.config import from_dict
    from lookout.envs.registry import make_env
    from lookout.networks import build_policy

    torch.set_num_threads(1)
    cfg = from_dict(cfg_dict)
    envs = [make_env(cfg) for _ in range(cfg.actor.envs_per_actor)]
    obs = [e.reset(seed=worker * 100 + j)[0] for j, e in enumerate(envs)]
    n_actions = int(envs[0].action_space.n)
    policy = build_policy(cfg, tuple(obs[0].shape), n_actions).eval() if use_policy else None
    rng = np.random.default_rng(worker)
    while not stop.is_set():
        if policy is not None:
            with torch.no_grad():
                actions = policy(torch.from_numpy(np.stack(obs))).argmax(1).numpy()
        else:
            actions = rng.integers(0, n_actions, len(envs))
        for j, e in enumerate(envs):
            o, _, term, trunc, _ = e.step(int(actions[j]))
            obs[j] = e.reset()[0] if term or trunc else o
        with counter.get_lock():
            counter.value += len(envs)


def run_limit(cfg, n: int, use_policy: bool, warmup: float, seconds: float) -> dict[str, Any]:
    ctx = mp.get_context("spawn")
    stop = ctx.Event()
    counters = [ctx.Value("q", 0) for _ in range(n)]
    procs = [
        ctx.Process(target=_limit_worker, args=(cfg.to_dict(), k, use_policy, counters[k], stop), daemon=True)
        for k in range(n)
    ]
    for p in procs:
        p.start()
    try:
        wait_for(lambda: all(c.value > 0 for c in counters), 120, "limit workers to start")
        time.sleep(warmup)
        res = Resources(os.getpid(), include_root=False).start()
        s0, t0 = sum(c.value for c in counters), time.monotonic()
        time.sleep(seconds)
        s1, t1 = sum(c.value for c in counters), time.monotonic()
        out = {"env_steps_per_s": (s1 - s0) / (t1 - t0), "updates_per_s": 0.0} | res.stop()
    finally:
        stop.set()
        for p in procs:
            p.join(10)
            if p.is_alive():
                p.kill()
    return out


# --- lookout: the real processes ---


def run_lookout(cfg, n: int, warmup: float, seconds: float, overrides: list[str]) -> dict[str, Any]:
    from lookout import codec, keys
    from lookout.messages import LearnerStats
    from lookout.procs import ANY_ENDPOINT, ROUTER_ENDPOINT_FILE, Child, lookout_argv, wait_for_endpoint
    from lookout.transport import Latest, ZenohBus

    run_dir = Path(tempfile.mkdtemp(prefix="lookout-bench-"))
    cmd = lookout_argv(
        "train",
        "--run-dir",
        str(run_dir / "run"),
        "--router",
        ANY_ENDPOINT,
        "--actors",
        str(n),
        "--env-steps",
        "0",
        "--run-name",
        "bench",
        "--task",
        cfg.env.task,
        "--algorithm",
        cfg.learner.algorithm,
        "--set",
        "run.stats_interval_s=0.5",
        "--set",
        "run.rerun=false",
        "--set",
        "learner.checkpoint_interval_s=100000",
        *sum((["--set", o] for o in overrides), []),
    )
    train = Child("train", cmd, run_dir / "train.log").start()
    bus = None
    try:
        ep = wait_for_endpoint(run_dir / "run" / ROUTER_ENDPOINT_FILE, train, 60)
        bus = ZenohBus(ep, 30)
        latest = Latest()
        bus.subscribe(keys.learner_stats("bench"), latest)

        def stats() -> LearnerStats | None:
            item = latest.take()
            return None if item is None else codec.decode(item[1], LearnerStats, max_bytes=1 << 24)

        first: list[LearnerStats] = []
        wait_for(
            lambda: (s := stats()) is not None and s.env_steps > 0 and not first.append(s),
            180,
            "lookout actors to report",
        )
        time.sleep(warmup)
        res = Resources(train.pid).start()
        wait_for(lambda: (s := stats()) is not None and not first.append(s), 10, "learner stats")
        a, t0 = first[-1], time.monotonic()
        time.sleep(seconds)
        b: list[LearnerStats] = []
        wait_for(lambda: (s := stats()) is not None and not b.append(s), 10, "learner stats")
        z, t1 = b[-1], time.monotonic()
        usage = res.stop()
        accepted = z.transitions_accepted - a.transitions_accepted
        out = {
            "env_steps_per_s": (z.env_steps - a.env_steps) / (t1 - t0),
            "updates_per_s": (z.updates - a.updates) / (t1 - t0),
            "latency_ms_p50": z.latency_ms_p50,
            "latency_ms_p99": z.latency_ms_p99,
            "bytes_per_transition": (z.bytes_received - a.bytes_received) / max(accepted, 1),
            "samples_per_insert": (z.updates - a.updates) * cfg.learner.batch_size / max(accepted, 1),
        } | usage
    finally:
        if bus is not None:
            bus.close()
        train.send_signal(signal.SIGINT)  # Ctrl-C: the learner drains and writes summary.json
        if train.wait(120) is None:
            train.stop()
    summary = json.loads((run_dir / "run" / "summary.json").read_text())
    out["transitions_lost"] = summary["transitions_published"] - summary["transitions_accepted"] + summary["seq_gaps"]
    return out


# --- torchrl: MultiAsyncCollector feeding the same replay and loss ---


def _torchrl_env(cfg_dict: dict):
    from torchrl.envs import GymWrapper, SerialEnv, TransformedEnv

    from lookout.config import from_dict

    cfg = from_dict(cfg_dict)

    def one():
        from lookout.envs.registry import make_env

        return GymWrapper(make_env(cfg), categorical_action_encoding=True)

    return TransformedEnv(SerialEnv(cfg.actor.envs_per_actor, one), _Stamp())


def _stamp_transform_cls():
    import torch
    from torchrl.data import Unbounded
    from torchrl.envs import Transform

    class Stamp(Transform):
        """Writes time.time() at each step: collection time, for the collection-to-extend latency."""

        def _step(self, td, next_td):
            next_td.set("stamp", torch.full(next_td.batch_size, time.time(), dtype=torch.float64))
            return next_td

        def _reset(self, td, td_reset):
            td_reset.set("stamp", torch.full(td_reset.batch_size, time.time(), dtype=torch.float64))
            return td_reset

        def transform_observation_spec(self, spec):
            spec["stamp"] = Unbounded(shape=spec.shape, dtype=torch.float64)
            return spec

    return Stamp


def _Stamp():
    return _stamp_transform_cls()()


class _EpsGreedy(torch.nn.Module):
    """Epsilon-greedy over the acting network (module level: the collector's spawned workers unpickle it)."""

    def __init__(self, q: torch.nn.Module, n_actions: int, epsilon: float):
        super().__init__()
        self.q, self.n_actions, self.epsilon = q, n_actions, epsilon

    def forward(self, obs):
        with torch.no_grad():
            greedy = self.q(obs).argmax(-1)
        explore = torch.rand(greedy.shape) < self.epsilon
        return torch.where(explore, torch.randint(0, self.n_actions, greedy.shape), greedy)


def _torchrl_policy(cfg, obs_shape, n_actions, epsilon: float):
    from tensordict.nn import TensorDictModule

    from lookout.networks import build_policy

    q = build_policy(cfg, obs_shape, n_actions)
    return TensorDictModule(_EpsGreedy(q, n_actions, epsilon), in_keys=["observation"], out_keys=["action"])


def run_torchrl(cfg, n: int, warmup: float, seconds: float, prefetch: bool = False) -> dict[str, Any]:
    import functools

    import torch
    from torchrl.collectors import MultiAsyncCollector

    from lookout.envs.registry import env_spec
    from lookout.learner.losses import make_algorithm
    from lookout.learner.replay import Replay

    torch.set_num_threads(1)
    obs_shape, n_actions = env_spec(cfg)
    algo = make_algorithm(cfg, obs_shape, n_actions)
    policy = _torchrl_policy(cfg, obs_shape, n_actions, epsilon=0.1)
    policy.module.q.load_state_dict(algo.policy.state_dict())
    # the same replay class; collector data has no frame identity, so both frames are stored
    replay = Replay(cfg.learner, frame_capacity_factor=2.05, prefetch=prefetch)
    lc = cfg.learner
    make = functools.partial(_torchrl_env, cfg.to_dict())
    collector = MultiAsyncCollector(
        create_env_fn=[make] * n, policy=policy, total_frames=-1, frames_per_batch=cfg.actor.publish_batch
    )
    inserted = samples = updates = steps = 0
    latencies: list[float] = []
    t_start = time.monotonic()
    window: dict[str, Any] = {}
    res = None
    try:
        for td in collector:
            now = time.time()
            flat = td.reshape(-1)
            latencies.extend((now - flat["next", "stamp"]).tolist())
            b = flat.numel()
            replay.insert_pairs(
                flat["observation"],
                flat["next", "observation"],
                {
                    "action": flat["action"],
                    ("next", "reward"): flat["next", "reward"].view(-1),
                    ("next", "done"): flat["next", "done"].view(-1),
                    ("next", "terminated"): flat["next", "terminated"].view(-1),
                    "discount": torch.full((b,), lc.gamma),
                    "td_error": torch.ones(b),
                },
            )
            inserted += b
            steps += b
            while (
                len(replay) >= max(lc.learning_starts, lc.batch_size)
                and samples + lc.batch_size <= lc.samples_per_insert * inserted
            ):
                sample = replay.sample()
                _, td_error = algo.update(sample)
                replay.update_priority(sample, td_error)
                samples += lc.batch_size
                updates += 1
                if updates % lc.publish_interval == 0:
                    policy.module.q.load_state_dict(algo.policy.state_dict())
                    collector.update_policy_weights_()
            elapsed = time.monotonic() - t_start
            if not window and elapsed >= warmup:
                res = Resources(os.getpid()).start()
                window = {"t": time.monotonic(), "steps": steps, "updates": updates, "lat": len(latencies)}
            elif window and time.monotonic() - window["t"] >= seconds:
                dt = time.monotonic() - window["t"]
                lat = np.asarray(latencies[window["lat"] :]) * 1e3
                return {
                    "env_steps_per_s": (steps - window["steps"]) / dt,
                    "updates_per_s": (updates - window["updates"]) / dt,
                    "latency_ms_p50": float(np.percentile(lat, 50)),
                    "latency_ms_p99": float(np.percentile(lat, 99)),
                    "bytes_per_transition": None,
                    "transitions_lost": 0,
                    "samples_per_insert": (updates - window["updates"])
                    * lc.batch_size
                    / max(steps - window["steps"], 1),
                } | res.stop()
    finally:
        collector.shutdown()
        replay.close()
    raise RuntimeError("collector ended early")


def replay_bytes_per_transition(cfg) -> dict[str, float]:
    """Bytes the replay holds per transition slot at the configured capacity (storage is allocated
    for the full capacity on first insert), against one uint8 observation."""
    from lookout.envs.registry import env_spec
    from lookout.learner.replay import Replay
    from lookout.messages import TransitionBatch

    obs_shape, _ = env_spec(cfg)
    r = Replay(cfg.learner)
    b = 8
    r.insert(
        TransitionBatch(
            actor_id=0,
            incarnation=0,
            seq=0,
            policy_version=0,
            sent_at=0.0,
            frames=np.zeros((b + 1, *obs_shape), np.uint8),
            frame_ids=np.arange(b + 1),
            obs_id=np.arange(b),
            action=np.zeros(b, np.int64),
            next_obs_id=np.arange(1, b + 1),
            reward=np.zeros(b, np.float32),
            done=np.zeros(b, bool),
            terminated=np.zeros(b, bool),
            discount=np.ones(b, np.float32),
            priority=np.ones(b, np.float32),
        )
    )
    per = r.storage_bytes() / cfg.learner.replay_capacity
    obs_bytes = int(np.prod(obs_shape))
    return {"replay_bytes_per_transition": per, "obs_bytes": obs_bytes, "replay_ratio_to_one_obs": per / obs_bytes}


def main(argv: Sequence[str]) -> int:
    from lookout.flags import add_config_args, config_from_args

    p = argparse.ArgumentParser(prog="lookout bench throughput")
    p.add_argument("--workers", type=int, default=2, help="actor / worker processes (N)")
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--warmup", type=float, default=8.0, help="seconds before each measurement window")
    p.add_argument("--seconds", type=float, default=15.0, help="measurement window per mode and round")
    p.add_argument("--modes", default=",".join(MODES))
    p.add_argument("--scaling", default="1,2,4", help="actor counts for the lookout scaling run ('' = skip)")
    p.add_argument("--json", help="write the result here")
    add_config_args(p)
    p.set_defaults(task="seek")  # the spine's fast task unless --task names another
    args = p.parse_args(list(argv))
    cfg = config_from_args(args)
    import torch

    torch.set_num_threads(1)
    modes = args.modes.split(",")
    rounds: dict[str, list[dict]] = {m: [] for m in modes}
    for r in range(args.rounds):
        for m in modes:
            if m == "limit_env":
                out = run_limit(cfg, args.workers, False, args.warmup, args.seconds)
            elif m == "limit_policy":
                out = run_limit(cfg, args.workers, True, args.warmup, args.seconds)
            elif m == "lookout":
                out = run_lookout(cfg, args.workers, args.warmup, args.seconds, [*args.set, *FREE])
            elif m in ("torchrl", "torchrl_prefetch"):
                out = run_torchrl(cfg, args.workers, args.warmup, args.seconds, prefetch=m == "torchrl_prefetch")
            elif m == "lookout_held":
                peer = rounds.get("torchrl", [])[r:]
                ratio = (peer[0].get("samples_per_insert") if peer else None) or cfg.learner.samples_per_insert
                held = ["learner.rate_limit=hold", f"learner.samples_per_insert={ratio:.3f}"]
                out = run_lookout(cfg, args.workers, args.warmup, args.seconds, [*args.set, *held])
                out["held_ratio"] = ratio
            else:
                raise SystemExit(f"unknown mode {m!r}")
            rounds[m].append(out)
            print(
                f"round {r} {m:13s} env {out['env_steps_per_s']:8.1f}/s  updates {out['updates_per_s']:6.1f}/s  "
                f"cpu {out['cpu_percent']:5.0f}%  rss {out['peak_rss_mb']:7.0f} MB",
                flush=True,
            )

    def med(m: str, k: str):
        vals = [x[k] for x in rounds[m] if x.get(k) is not None]
        return statistics.median(vals) if vals else None

    fields = (
        "env_steps_per_s",
        "updates_per_s",
        "samples_per_insert",
        "latency_ms_p50",
        "latency_ms_p99",
        "bytes_per_transition",
        "cpu_percent",
        "peak_rss_mb",
    )
    result: dict[str, Any] = {f: {m: med(m, f) for m in modes} for f in fields}
    eps = result["env_steps_per_s"]
    result["ratio_lookout_torchrl"] = (
        eps["lookout"] / eps["torchrl"] if eps.get("lookout") and eps.get("torchrl") else None
    )
    ups = result["updates_per_s"]
    result["updates_ratio_lookout_held_torchrl"] = (
        ups["lookout_held"] / ups["torchrl"] if ups.get("lookout_held") and ups.get("torchrl") else None
    )
    result["updates_ratio_lookout_held_torchrl_prefetch"] = (
        ups["lookout_held"] / ups["torchrl_prefetch"]
        if ups.get("lookout_held") and ups.get("torchrl_prefetch")
        else None
    )
    result["ratio_lookout_limit_policy"] = (
        eps["lookout"] / eps["limit_policy"] if eps.get("lookout") and eps.get("limit_policy") else None
    )
    result["transitions_lost"] = sum(x.get("transitions_lost", 0) for m in modes for x in rounds[m])
    result |= replay_bytes_per_transition(cfg)
    result["workers"], result["envs_per_worker"], result["task"] = args.workers, cfg.actor.envs_per_actor, cfg.env.task
    result["rounds"] = rounds
    result["scaling"] = {}
    for k in [int(x) for x in args.scaling.split(",") if x]:
        out = run_lookout(cfg, k, args.warmup, args.seconds, [*args.set, *FREE])
        result["scaling"][str(k)] = out
        print(
            f"scaling lookout x{k}: env {out['env_steps_per_s']:8.1f}/s  updates {out['updates_per_s']:6.1f}/s  "
            f"lost {out['transitions_lost']}",
            flush=True,
        )
        result["transitions_lost"] += out["transitions_lost"]

    print("\nmode           env steps/s  updates/s  samples/insert  lat p50/p99 ms   B/transition  cpu %  peak RSS MB")
    for m in modes:
        lat = (
            "-"
            if result["latency_ms_p50"][m] is None
            else f"{result['latency_ms_p50'][m]:.1f}/{result['latency_ms_p99'][m]:.1f}"
        )
        bpt = "-" if result["bytes_per_transition"][m] is None else f"{result['bytes_per_transition'][m]:.0f}"
        spi = "-" if result["samples_per_insert"][m] is None else f"{result['samples_per_insert'][m]:.2f}"
        print(
            f"{m:14s} {result['env_steps_per_s'][m]:11.1f}  {result['updates_per_s'][m]:9.1f}  {spi:>14s}  {lat:>14s}  "
            f"{bpt:>12s}  {result['cpu_percent'][m]:5.0f}  {result['peak_rss_mb'][m]:11.0f}"
        )
    print(
        f"lookout/torchrl {result['ratio_lookout_torchrl']}  lookout/limit_policy {result['ratio_lookout_limit_policy']}"
        f"  transitions lost {result['transitions_lost']}  replay bytes/transition "
        f"{result['replay_bytes_per_transition']:.0f} = {result['replay_ratio_to_one_obs']:.2f} x one obs"
    )
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
    return 0
