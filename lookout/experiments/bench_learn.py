"""``lookout bench learn``: learning speed per wall second. Each system gets the same wall budget
from launch on the same task, with the same network class; its greedy policy is scored after the
run, by one evaluator on the same held-out seeds, at fixed wall times.

Systems, each launched as its own process, the way its users launch it:

- ``lookout``: ``lookout train`` (router, learner, ``actor.num_actors`` actors over Zenoh) with the
  config's defaults (``run.env_steps=0``: no step limit, ``run.rerun=false``: no recording), stopped
  with SIGINT at the budget. The bench does not touch the learner: at every multiple of
  ``--checkpoint-every-s`` from launch it asks the learner's ``weights_latest`` queryable (what a
  restarting actor asks) for the current acting weights and stores them as ``t{seconds:04d}.pt``,
  with the wall time of the reply and the counters of the learner's latest stats (``run.stats_interval_s``
  old at most). The published weights trail the learner by < ``learner.publish_interval`` updates.
- ``torchrl_utd<K>``: :mod:`lookout.experiments.torchrl_dqn`, a TorchRL-native DQN
  (``MultiAsyncCollector``, ``EGreedyModule``, ``TensorDictPrioritizedReplayBuffer``, ``DQNLoss``,
  ``HardUpdate``) doing K updates per 64-frame batch; it writes its own snapshots at the same
  wall times.
- ``serial``: Lookout's serial mode (:func:`lookout.experiments.serial.run_serial`'s loop: the
  actors and the learner stepping in turn in one process over a ``LocalBus``), with a wall clock
  and the same snapshots; ``python -m lookout.experiments.bench_learn`` is that process.

A snapshot is due at every multiple of ``--checkpoint-every-s`` and at the budget; a system that
has no policy yet at a tick (start-up) gives none for it, and one that has none by the budget (or,
for ``lookout train``, whose actors have not stepped by then) gives its first one as a late last
point, at the wall time it came. Wall times are measured from
the launcher's ``time.time()`` just before the process starts.

After each run (so evaluation never takes CPU from training) every snapshot is scored by the
greedy return over ``--episodes`` episodes from seeds ``EVAL_SEED + i`` (``eval_policy``). The
random level (uniform random actions) and the expert level (the task's scripted
``expert_action``) are scored once on the same seeds; the threshold defaults to half-way between.
Time to threshold is the wall time of the **first snapshot whose return is at or above the
threshold** (no interpolation between snapshots: its resolution is ``--checkpoint-every-s``);
None when no snapshot reaches it. The best TorchRL configuration is the one with the lowest median
time to threshold over seeds (a run that never reaches it counts as infinitely slow; ties go to
the higher median final return). ``--load`` runs a CPU hog (a busy loop pinned to one core)
beside every run and stops it before evaluation.

Output JSON: ``levels`` (random, expert, threshold), ``runs[system][seed]`` (``curve`` [[wall_s,
return], ...], ``points`` with counters, ``time_to_threshold``, ``final_return``, ``env_steps``,
``updates``, ``samples_per_insert``), ``medians[system]``, ``best_torchrl``,
``ratio_lookout_best_peer`` (Lookout's median time to threshold over the best peer's). PNG:
the curves with the random, expert and threshold lines. Method: docs/learning-speed.md.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import signal
import statistics
import sys
import tempfile
import threading
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

SYSTEMS = ("lookout", "lookout_free", "lookout_held", "torchrl", "serial")
#: config beyond --set per system: lookout runs its defaults (the ratio held, learner.rate_limit=hold);
#: lookout_free never blocks its actors; lookout_held names the held ratio explicitly (the default
#: since 2026-12-15, kept so earlier commands still run)
SYSTEM_SETS: dict[str, tuple[str, ...]] = {
    "lookout_free": ("learner.rate_limit=none",),
    "lookout_held": ("learner.rate_limit=hold",),
}
LOOKOUT_SYSTEMS = ("lookout", "lookout_free", "lookout_held")
RUN_NAME = "benchlearn"
_SNAPSHOT = re.compile(r"^t(\d{4,})\.pt$")

#: a busy loop pinned to the last core this process may use: the --load CPU hog
HOG_CODE = "import os\nos.sched_setaffinity(0, {max(os.sched_getaffinity(0))})\nwhile True:\n    pass\n"


# --- pure parts ---


def snapshot_name(tick_s: int) -> str:
    from lookout.experiments.torchrl_dqn import snapshot_name as name

    return name(tick_s)


def snapshot_tick(name: str) -> int:
    """Seconds from launch of the tick a snapshot file was due at: ``t0015.pt`` -> 15."""
    m = _SNAPSHOT.match(name)
    if m is None:
        raise ValueError(f"not a snapshot name (t<seconds>.pt, 4 digits at least): {name!r}")
    return int(m.group(1))


def due_ticks(budget_s: float, every_s: float) -> list[float]:
    """Wall times from launch at which a snapshot is due: every multiple of ``every_s`` below the
    budget, then the budget itself."""
    if budget_s <= 0 or every_s <= 0:
        raise ValueError(f"budget and checkpoint period must be > 0 s, got {budget_s} and {every_s}")
    n = math.ceil(budget_s / every_s - 1e-9)
    return [k * every_s for k in range(1, n)] + [float(budget_s)]


def read_index(folder: str | Path) -> list[dict[str, Any]]:
    """The snapshot rows of a run folder (``index.jsonl``), in wall-time order, each checked
    against its file name and the file's presence."""
    folder = Path(folder)
    rows = [json.loads(line) for line in (folder / "index.jsonl").read_text().splitlines() if line.strip()]
    for r in rows:
        snapshot_tick(r["file"])  # a malformed name is a bug of the writer
        if not (folder / r["file"]).is_file():
            raise FileNotFoundError(f"{folder / r['file']} is in index.jsonl but missing")
        if r["wall_s"] < 0:
            raise ValueError(f"{r['file']}: negative wall time {r['wall_s']}")
    return sorted(rows, key=lambda r: r["wall_s"])


def time_to_threshold(curve: Iterable[Sequence[float]], threshold: float) -> float | None:
    """Wall time of the first point (wall_s, return) whose return is >= ``threshold``, in wall
    order; None when none is. No interpolation: a policy is only known where it was saved."""
    for t, ret in sorted(curve, key=lambda p: p[0]):
        if ret >= threshold:
            return float(t)
    return None


def median_time(times: Iterable[float | None]) -> float | None:
    """Median over seeds with a never-reached (None) counted as infinitely slow; None when that
    median is itself never-reached."""
    vals = [math.inf if t is None else float(t) for t in times]
    if not vals:
        raise ValueError("median of no runs")
    m = statistics.median(vals)
    return None if math.isinf(m) else m


def best_config(medians: dict[str, dict[str, float | None]]) -> str:
    """The configuration with the lowest median time to threshold (None = never = slowest); ties
    (also all never) go to the higher median final return."""
    if not medians:
        raise ValueError("no configurations to choose from")

    def key(name: str):
        m = medians[name]
        t = m.get("time_to_threshold")
        final = m.get("final_return")
        return (math.inf if t is None else t, -(final if final is not None else -math.inf))

    return min(medians, key=key)


def system_names(systems: Sequence[str], utds: Sequence[int]) -> list[str]:
    """``lookout,torchrl,serial`` and ``--utd 1,4`` -> lookout, torchrl_utd1, torchrl_utd4, serial."""
    out: list[str] = []
    for s in systems:
        if s == "torchrl":
            if not utds:
                raise ValueError("--systems torchrl needs at least one --utd value")
            out += [f"torchrl_utd{k}" for k in utds]
        elif s in SYSTEMS:
            out.append(s)
        else:
            raise ValueError(f"unknown system {s!r}; known: {', '.join(SYSTEMS)}")
    return out


def int_list(text: str, what: str) -> list[int]:
    try:
        vals = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"{what}: comma-separated integers expected, got {text!r}") from None
    if not vals:
        raise ValueError(f"{what}: at least one value expected")
    return vals


def summarize(runs: dict[str, dict[str, dict]], threshold: float) -> dict[str, Any]:
    """Per-run time to threshold (in place), medians per system, the best TorchRL configuration
    and Lookout's ratio to it."""
    medians: dict[str, dict[str, float | None]] = {}
    for system, by_seed in runs.items():
        for r in by_seed.values():
            r["time_to_threshold"] = time_to_threshold(r["curve"], threshold)
            r["final_return"] = r["curve"][-1][1] if r["curve"] else None
        finals = [r["final_return"] for r in by_seed.values() if r["final_return"] is not None]
        medians[system] = {
            "time_to_threshold": median_time(r["time_to_threshold"] for r in by_seed.values()),
            "final_return": statistics.median(finals) if finals else None,
            "seeds_reaching_threshold": sum(r["time_to_threshold"] is not None for r in by_seed.values()),
            "seeds": len(by_seed),
        }
    peers = {k: v for k, v in medians.items() if k.startswith("torchrl_")}
    best = best_config(peers) if peers else None
    ratios: dict[str, float | None] = {}
    for ours in LOOKOUT_SYSTEMS:
        if best is not None and ours in medians:
            a, b = medians[ours]["time_to_threshold"], medians[best]["time_to_threshold"]
            ratios[ours] = a / b if a is not None and b is not None else None
    return {
        "medians": medians,
        "best_torchrl": best,
        "ratio_lookout_best_peer": ratios.get("lookout"),
        "ratio_lookout_free_best_peer": ratios.get("lookout_free"),
        "ratio_lookout_held_best_peer": ratios.get("lookout_held"),
    }


# --- levels and evaluation ---


def levels(cfg, episodes: int, seed: int) -> dict[str, float | None]:
    """Mean return of uniformly random actions and of the task's scripted expert on the
    evaluation seeds (expert None when the task has no ``expert_action``)."""
    import numpy as np

    from lookout.envs.registry import env_spec, make_env
    from lookout.experiments.eval_policy import episode_returns

    _, n_actions = env_spec(cfg)
    rng = np.random.default_rng(seed)
    rand = episode_returns(cfg, lambda _obs: int(rng.integers(n_actions)), episodes, seed)
    env = make_env(cfg)
    expert = getattr(env.unwrapped, "expert_action", None)
    out = []
    try:
        if expert is not None:
            for i in range(episodes):
                env.reset(seed=seed + i)
                total, done = 0.0, False
                while not done:
                    _, r, terminated, truncated, _ = env.step(int(expert()))
                    total += float(r)
                    done = terminated or truncated
                out.append(total)
    finally:
        env.close()
    return {"random": float(np.mean(rand)), "expert": float(np.mean(out)) if out else None}


def evaluate_run(cfg, folder: Path, episodes: int, seed: int) -> list[dict[str, Any]]:
    """Each snapshot of a run folder with its greedy return (same seeds for all)."""
    import numpy as np
    import torch

    from lookout.envs.registry import env_spec
    from lookout.experiments.eval_policy import episode_returns
    from lookout.networks import build_policy

    torch.set_num_threads(1)
    obs_shape, n_actions = env_spec(cfg)
    points = []
    for row in read_index(folder):
        policy = build_policy(cfg, obs_shape, n_actions)
        policy.load_state_dict(torch.load(folder / row["file"], map_location="cpu", weights_only=True))
        policy.eval()

        def greedy(obs, policy=policy) -> int:
            with torch.no_grad():
                return int(policy(torch.from_numpy(obs).unsqueeze(0)).argmax(dim=1))

        points.append(row | {"return": float(np.mean(episode_returns(cfg, greedy, episodes, seed)))})
    return points


# --- the systems ---


def _sleep_until(t: float) -> None:
    while (dt := t - time.time()) > 0:
        time.sleep(min(dt, 0.5))


def run_lookout(
    out: Path,
    seed: int,
    budget_s: float,
    every_s: float,
    sets: Sequence[str],
    late_s: float = 120.0,
    query_s: float = 2.0,
) -> dict[str, Any]:
    """``lookout train`` for ``budget_s`` wall seconds; snapshots from ``weights_latest`` (module
    docstring); SIGINT at the budget (the learner drains, checkpoints and writes its summary)."""
    import torch

    from lookout import codec, keys
    from lookout.config import load
    from lookout.messages import LearnerStats, WeightsUpdate
    from lookout.procs import ANY_ENDPOINT, ROUTER_ENDPOINT_FILE, Child, lookout_argv, wait_for_endpoint
    from lookout.transport import Latest, ZenohBus

    out.mkdir(parents=True, exist_ok=True)
    run_dir = out / "run"
    cmd = lookout_argv(
        "train",
        "--run-dir",
        str(run_dir),
        "--router",
        ANY_ENDPOINT,
        "--run-name",
        RUN_NAME,
        "--env-steps",
        "0",
        "--seed",
        str(seed),
        "--set",
        "run.rerun=false",
        *[x for s in sets for x in ("--set", s)],
    )
    cfg = load(None, [*sets, f"run.seed={seed}"])
    train = Child("train", cmd, out / "train.log")
    launched = time.time()
    train.start()
    bus = None
    last: list[LearnerStats] = []
    index = (out / "index.jsonl").open("w")
    try:
        ep = wait_for_endpoint(run_dir / ROUTER_ENDPOINT_FILE, train, budget_s + late_s)
        bus = ZenohBus(ep, cfg.transport.connect_timeout_s)
        latest = Latest()
        bus.subscribe(keys.learner_stats(RUN_NAME), latest)

        def stats() -> LearnerStats | None:
            item = latest.take()
            if item is not None:
                last.append(codec.decode(item[1], LearnerStats, max_bytes=cfg.transport.max_stats_bytes))
            return last[-1] if last else None

        def weights() -> tuple[float, WeightsUpdate] | None:
            """(wall time of the reply, the weights), or None while no learner answers."""
            got: list[tuple[float, bytes]] = []
            done = threading.Event()

            def on_reply(_key: str, data: bytes) -> None:
                got.append((time.time() - launched, data))
                done.set()

            # with no learner yet the query just gets no reply; a loopback reply of ~1 MB takes ms
            bus.request(keys.weights_latest(RUN_NAME), on_reply, timeout_s=query_s)
            done.wait(query_s)
            if not got:
                return None
            return got[0][0], codec.decode(got[0][1], WeightsUpdate, max_bytes=cfg.transport.max_weights_bytes)

        def snapshot(tick: float) -> bool:
            reply = weights()
            if reply is None:
                return False
            wall, w = reply
            s = stats()
            name = snapshot_name(int(round(tick)))
            torch.save({k: torch.from_numpy(v.copy()) for k, v in w.tensors.items()}, out / name)
            row = {
                "file": name,
                "wall_s": round(wall, 3),
                "policy_version": w.version,
                "env_steps": s.env_steps if s else 0,
                "updates": s.updates if s else 0,
                "samples": (s.updates if s else 0) * cfg.learner.batch_size,
                "inserted": s.transitions_accepted if s else 0,
            }
            index.write(json.dumps(row) + "\n")
            index.flush()
            return True

        ticks = due_ticks(budget_s, every_s)
        for tick in ticks[:-1]:
            if time.time() - launched > tick + every_s:
                continue  # start-up took past this tick and the next
            _sleep_until(launched + tick)
            snapshot(tick)
        _sleep_until(launched + budget_s)
        deadline = time.time() + late_s

        def stepped() -> bool:
            s = stats()
            return s is not None and s.env_steps > 0

        # a start-up that took the whole budget (a loaded machine, a tiny budget) makes the last point
        # late, as the peer's first batch does: the system is scored once its actors have stepped and
        # its learner answers, never as an untouched start
        while not (stepped() and snapshot(budget_s)):
            if time.time() > deadline or train.poll() is not None:
                raise RuntimeError(
                    f"lookout train gave no stepped weights by {budget_s + late_s:.0f} s; log {train.log_path}"
                )
            time.sleep(0.5)
        stats()
    finally:
        index.close()
        if bus is not None:
            bus.close()
        train.send_signal(signal.SIGINT)
        if train.wait(120) is None:
            train.stop()
    summary = json.loads((run_dir / "summary.json").read_text()) if (run_dir / "summary.json").exists() else {}
    _drop_replay_checkpoints(run_dir)
    s = last[-1] if last else None
    return {
        "env_steps": s.env_steps if s else None,
        "updates": s.updates if s else None,
        "samples_per_insert": s.updates * cfg.learner.batch_size / max(s.transitions_accepted, 1) if s else None,
        "after_stop": {k: summary.get(k) for k in ("env_steps", "updates", "transitions_accepted", "wall_seconds")},
    }


def _drop_replay_checkpoints(run_dir: Path) -> None:
    """The learner's own checkpoints (replay included, hundreds of MB each) are not what the bench
    scores; they go once the run is over."""
    import shutil

    shutil.rmtree(run_dir / "checkpoints", ignore_errors=True)


def _task(sets: Sequence[str]) -> str:
    from lookout.config import load

    return load(None, list(sets)).env.task


def _run_child(name: str, argv: list[str], out: Path, budget_s: float, late_s: float) -> None:
    from lookout.procs import Child

    out.mkdir(parents=True, exist_ok=True)
    child = Child(name, [*argv, "--launched-at", repr(time.time())], out / f"{name}.log").start()
    try:
        rc = child.wait(budget_s + late_s)
    finally:
        child.stop()
    if rc != 0:
        raise RuntimeError(
            f"{name} exited with {rc} (None: still running after {budget_s + late_s:.0f} s); log:\n"
            + child.log()[-3000:]
        )


def run_torchrl(
    out: Path, seed: int, budget_s: float, every_s: float, utd: int, sets: Sequence[str], late_s: float = 120.0
) -> dict[str, Any]:
    argv = [
        sys.executable,
        "-m",
        "lookout.experiments.torchrl_dqn",
        "--budget-s",
        str(budget_s),
        "--out",
        str(out),
        "--utd",
        str(utd),
        "--seed",
        str(seed),
        "--checkpoint-every-s",
        str(every_s),
        *[x for s in sets for x in ("--set", s)],
        "--task",  # after --set: the peer's own --task default would win over a --set env.task
        _task(sets),
    ]
    _run_child(f"torchrl_utd{utd}", argv, out, budget_s, late_s)
    s = json.loads((out / "summary.json").read_text())
    return {k: s[k] for k in ("env_steps", "updates", "samples_per_insert")}


def run_serial_process(
    out: Path, seed: int, budget_s: float, every_s: float, sets: Sequence[str], late_s: float = 120.0
) -> dict[str, Any]:
    argv = [
        sys.executable,
        "-m",
        "lookout.experiments.bench_learn",
        "--budget-s",
        str(budget_s),
        "--out",
        str(out),
        "--seed",
        str(seed),
        "--checkpoint-every-s",
        str(every_s),
        *[x for s in sets for x in ("--set", s)],
        "--task",
        _task(sets),
    ]
    _run_child("serial", argv, out, budget_s, late_s)
    s = json.loads((out / "summary.json").read_text())
    return {k: s[k] for k in ("env_steps", "updates", "samples_per_insert")}


def serial_main(argv: Sequence[str]) -> int:
    """The serial system's process: run_serial's loop (actors, then the learner, in turn, one
    LocalBus) with a wall clock and snapshots at the due ticks."""
    import torch

    from lookout.actors.loop import Actor
    from lookout.flags import add_config_args, config_from_args
    from lookout.learner.loop import Learner
    from lookout.transport import LocalBus

    started = time.time()
    p = argparse.ArgumentParser(prog="python -m lookout.experiments.bench_learn")
    p.add_argument("--budget-s", type=float, required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--checkpoint-every-s", type=float, default=15.0)
    p.add_argument("--launched-at", type=float, default=None)
    add_config_args(p)
    p.set_defaults(task="seek")
    a = p.parse_args(list(argv))
    launched = started if a.launched_at is None else a.launched_at
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = config_from_args(a)
    cfg.run.run_dir, cfg.run.env_steps, cfg.run.rerun = str(out / "run"), 0, False
    torch.set_num_threads(1)
    bus = LocalBus()
    learner = Learner(cfg, bus)
    actors = [Actor(cfg, k, bus) for k in range(cfg.actor.num_actors)]
    learner.run_complete = False
    ticks = due_ticks(a.budget_s, a.checkpoint_every_s)
    index = (out / "index.jsonl").open("w")

    def counters() -> tuple[int, int, int]:
        return sum(x.env_steps for x in actors), learner.c.updates, learner.c.transitions_accepted

    def save(tick: float) -> None:
        name = snapshot_name(int(round(tick)))
        torch.save(learner.algo.policy.state_dict(), out / name)
        steps, updates, inserted = counters()
        row = {
            "file": name,
            "wall_s": round(time.time() - launched, 3),
            "env_steps": steps,
            "updates": updates,
            "samples": updates * cfg.learner.batch_size,
            "inserted": inserted,
        }
        index.write(json.dumps(row) + "\n")
        index.flush()

    k = 0
    while True:
        for x in actors:
            x.step()
        learner.step()
        elapsed = time.time() - launched
        if elapsed >= ticks[-1]:
            save(ticks[-1])
            break
        if elapsed >= ticks[k]:
            while k + 1 < len(ticks) - 1 and elapsed >= ticks[k + 1]:
                k += 1  # one snapshot for ticks that passed together, at the last of them
            save(ticks[k])
            k += 1
    index.close()
    steps, updates, inserted = counters()
    for x in actors:
        x.close()
    learner.finish(drain_timeout_s=1.0)
    _drop_replay_checkpoints(out / "run")
    summary = {
        "env_steps": steps,
        "updates": updates,
        "samples_per_insert": updates * cfg.learner.batch_size / max(inserted, 1),
        "wall_s": round(time.time() - launched, 3),
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return 0


class Hog:
    """``--load``: a busy loop pinned to one core beside a run, stopped after it."""

    def __init__(self, log_dir: Path):
        from lookout.procs import Child

        self.child = Child("hog", [sys.executable, "-c", HOG_CODE], log_dir / "hog.log")

    def __enter__(self) -> Hog:
        self.child.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.child.stop(grace=1.0)


# --- plot ---


def plot(result: dict[str, Any], path: str | Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 5))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    styles = ["-", "--", ":", "-."]
    for i, (system, by_seed) in enumerate(result["runs"].items()):
        for j, (seed, r) in enumerate(by_seed.items()):
            if not r["curve"]:
                continue
            t, y = zip(*r["curve"])
            ax.plot(
                t,
                y,
                styles[j % len(styles)],
                color=colors[i % len(colors)],
                marker="o",
                ms=3,
                label=f"{system} seed {seed}",
            )
    lv = result["levels"]
    ax.axhline(lv["random"], color="grey", lw=1, label=f"random {lv['random']:.1f}")
    if lv["expert"] is not None:
        ax.axhline(lv["expert"], color="black", lw=1, label=f"expert {lv['expert']:.1f}")
    ax.axhline(lv["threshold"], color="red", lw=1, ls="--", label=f"threshold {lv['threshold']:.1f}")
    ax.set_xlabel("wall seconds from launch")
    ax.set_ylabel(f"greedy return ({result['episodes']} held-out episodes)")
    ax.set_title(f"{result['task']}: learning speed per wall second" + (" (under load)" if result["load"] else ""))
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# --- main ---


def main(argv: Sequence[str]) -> int:
    from lookout.config import load
    from lookout.experiments.eval_policy import EVAL_SEED

    p = argparse.ArgumentParser(prog="lookout bench learn", description=__doc__.split("\n")[0])
    p.add_argument("--seeds", default="0,1,2", help="training seeds (run.seed / --seed of the peer)")
    p.add_argument("--budget-s", type=float, default=150.0, help="wall seconds from launch per run")
    p.add_argument("--checkpoint-every-s", type=float, default=15.0, help="snapshot period, wall seconds")
    p.add_argument("--utd", default="1,4", help="TorchRL updates per 64-frame batch, one configuration each")
    p.add_argument("--systems", default="lookout,lookout_free,torchrl,serial", help=f"from {','.join(SYSTEMS)}")
    p.add_argument("--episodes", type=int, default=30, help="held-out evaluation episodes per snapshot")
    p.add_argument("--eval-seed", type=int, default=EVAL_SEED)
    p.add_argument("--threshold", type=float, default=None, help="default: (random + expert) / 2")
    p.add_argument("--load", action="store_true", help="a CPU hog on one core beside every run")
    p.add_argument("--task", default="seek")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE", help="config for all systems")
    p.add_argument("--work-dir", help="snapshots and logs (default: a new temporary folder)")
    p.add_argument("--json", help="write the result here")
    p.add_argument("--png", help="draw the curves here")
    a = p.parse_args(list(argv))
    try:
        seeds = int_list(a.seeds, "--seeds")
        names = system_names([s.strip() for s in a.systems.split(",") if s.strip()], int_list(a.utd, "--utd"))
        due_ticks(a.budget_s, a.checkpoint_every_s)
        if min(int_list(a.utd, "--utd")) < 1:
            raise ValueError(f"--utd: updates per batch must be >= 1, got {a.utd}")
        if a.episodes < 1:
            raise ValueError(f"--episodes must be >= 1, got {a.episodes}")
    except ValueError as e:
        p.error(str(e))
    sets = [f"env.task={a.task}", *a.set]
    cfg = load(None, sets)
    work = Path(a.work_dir or tempfile.mkdtemp(prefix="lookout-bench-learn-"))
    work.mkdir(parents=True, exist_ok=True)

    lv = levels(cfg, a.episodes, a.eval_seed)
    if a.threshold is None and lv["expert"] is None:
        p.error(f"task {a.task} has no scripted expert_action: pass --threshold")
    threshold = a.threshold if a.threshold is not None else (lv["random"] + lv["expert"]) / 2
    lv["threshold"] = threshold
    print(f"levels on {a.episodes} held-out episodes: {lv}", flush=True)

    runs: dict[str, dict[str, dict]] = {n: {} for n in names}
    for seed in seeds:
        for name in names:
            out = work / f"{name}-seed{seed}"
            t0 = time.time()
            hog = Hog(out) if a.load else None
            if hog is not None:
                hog.__enter__()
            try:
                if name in LOOKOUT_SYSTEMS:
                    info = run_lookout(out, seed, a.budget_s, a.checkpoint_every_s, [*sets, *SYSTEM_SETS.get(name, ())])
                elif name == "serial":
                    info = run_serial_process(out, seed, a.budget_s, a.checkpoint_every_s, sets)
                else:
                    utd = int(name.removeprefix("torchrl_utd"))
                    info = run_torchrl(out, seed, a.budget_s, a.checkpoint_every_s, utd, sets)
            finally:
                if hog is not None:
                    hog.__exit__(None, None, None)
            points = evaluate_run(cfg, out, a.episodes, a.eval_seed)
            runs[name][str(seed)] = info | {
                "curve": [[p_["wall_s"], p_["return"]] for p_ in points],
                "points": points,
                "folder": str(out),
            }
            curve = " ".join(f"{t:.0f}s:{r:.1f}" for t, r in runs[name][str(seed)]["curve"])
            print(
                f"{name:14s} seed {seed}: {curve} | env {info['env_steps']} updates {info['updates']} "
                f"samples/insert {info['samples_per_insert'] and round(info['samples_per_insert'], 2)} "
                f"({time.time() - t0:.0f} s with evaluation)",
                flush=True,
            )

    result: dict[str, Any] = {
        "task": a.task,
        "budget_s": a.budget_s,
        "checkpoint_every_s": a.checkpoint_every_s,
        "episodes": a.episodes,
        "eval_seed": a.eval_seed,
        "seeds": seeds,
        "load": a.load,
        "cpus": len(os.sched_getaffinity(0)),
        "sets": a.set,
        "levels": lv,
        "time_to_threshold_rule": "first snapshot at or above the threshold (no interpolation)",
        "runs": runs,
    }
    result |= summarize(runs, threshold)
    print("\nsystem          median time to threshold  median final return  seeds reaching")
    for name, m in result["medians"].items():
        t = "never" if m["time_to_threshold"] is None else f"{m['time_to_threshold']:.1f} s"
        f = "-" if m["final_return"] is None else f"{m['final_return']:.2f}"
        print(f"{name:14s}  {t:>24s}  {f:>19s}  {m['seeds_reaching_threshold']}/{m['seeds']}")
    print(
        f"best torchrl {result['best_torchrl']}  ratio lookout/best peer {result['ratio_lookout_best_peer']}"
        f"  lookout_free/best peer {result['ratio_lookout_free_best_peer']}"
    )
    if a.json:
        Path(a.json).write_text(json.dumps(result, indent=2))
    if a.png:
        plot(result, a.png)
    return 0


if __name__ == "__main__":
    sys.exit(serial_main(sys.argv[1:]))
