"""``lookout bench learner``: updates per second of one learner on one core, and where an update's
time goes (sample from the prioritized replay and gather the frames, the loss's forward and
backward passes and optimizer step, the priority write-back).

The learner is the real one (``lookout.learner.loop.Learner`` over an in-process bus), its replay
filled by a real seek actor; the process is pinned to one core with ``torch.set_num_threads(1)``.
Variants run interleaved, round after round, and the figures are medians over rounds:

- ``fused``: the learner as it is (fused Adam, foreach gradient clipping, the next batch drawn on
  a worker thread while the update runs: ``learner.prefetch``);
- ``no_prefetch``: the same, each batch drawn on the learner's thread when its update starts;
- ``unfused``: no prefetch, and PyTorch's default per-tensor Adam and clipping (the learner before
  the fused optimizer), to measure what each change buys with the same command.

``--cores`` picks the cores the process may run on: one core (the default) shows what a change
saves in CPU time; two show what the prefetch thread overlaps.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

VARIANTS = ("fused", "no_prefetch", "unfused")
#: config overrides per variant
VARIANT_SET = {"fused": [], "no_prefetch": ["learner.prefetch=false"], "unfused": ["learner.prefetch=false"]}


def _learner(overrides: list[str], transitions: int):
    from lookout.actors.loop import Actor
    from lookout.config import load
    from lookout.learner.loop import Learner
    from lookout.transport import LocalBus

    run_dir = tempfile.mkdtemp(prefix="lookout-bench-learner-")
    # the fill below calls learner.receive() only, which grants no credit: the actor runs free
    sets = ["env.task=seek", f"run.run_dir={run_dir}", "run.rerun=false", "learner.rate_limit=none", *overrides]
    cfg = load(None, sets, environ={})
    bus = LocalBus()
    learner, actor = Learner(cfg, bus), Actor(cfg, 0, bus)
    while learner.c.transitions_accepted < transitions:
        actor.step()
        learner.receive()
    for env in actor.envs:
        env.close()
    return learner


def _unfuse(learner) -> None:
    """Default Adam (a loop of small ops per tensor) and per-tensor clipping, state carried over."""
    import torch

    algo = learner.algo
    old = algo.optim
    algo.optim = torch.optim.Adam(algo.policy.parameters(), lr=learner.cfg.learner.lr)
    algo.optim.load_state_dict(old.state_dict())
    for group in algo.optim.param_groups:
        group["fused"] = None
    clip = torch.nn.utils.clip_grad_norm_

    def per_tensor(params, max_norm, foreach=None):
        return clip(params, max_norm, foreach=False)

    torch.nn.utils.clip_grad_norm_ = per_tensor  # this process only: the bench's own variant


def _time(fn, n: int) -> float:
    t = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t) / n


def measure(learner, updates: int) -> dict[str, float]:
    per_update = _time(learner.learn, updates)
    sample = learner.replay.sample()
    sample_s = _time(learner.replay.sample, updates)
    update_s = _time(lambda: learner.algo.update(sample), updates)
    _, td = learner.algo.update(sample)
    prio_s = _time(lambda: learner.replay.update_priority(sample, td), updates)
    return {
        "updates_per_s": 1.0 / per_update,
        "ms_per_update": per_update * 1e3,
        "ms_sample": sample_s * 1e3,
        "ms_loss_step": update_s * 1e3,
        "ms_priority": prio_s * 1e3,
    }


def _variant_main(variant: str, args: argparse.Namespace, out: Path) -> None:
    import torch

    torch.set_num_threads(1)
    os.sched_setaffinity(0, {int(c) for c in args.cores.split(",")})
    learner = _learner([*args.set, *VARIANT_SET[variant]], args.transitions)
    if variant == "unfused":
        _unfuse(learner)
    for _ in range(20):  # warm up allocator and kernels
        learner.learn()
    out.write_text(json.dumps(measure(learner, args.updates)))


def main(argv: Sequence[str]) -> int:
    p = argparse.ArgumentParser(prog="lookout bench learner")
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--updates", type=int, default=200, help="updates timed per variant and round")
    p.add_argument("--transitions", type=int, default=5000, help="transitions in replay before timing")
    p.add_argument("--variants", default=",".join(VARIANTS))
    p.add_argument("--cores", default="0", help="the CPU cores every variant is pinned to (comma-separated)")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE")
    p.add_argument("--json", help="write the result here")
    p.add_argument("--variant", help=argparse.SUPPRESS)  # internal: one measurement in a fresh process
    p.add_argument("--out", help=argparse.SUPPRESS)
    args = p.parse_args(list(argv))
    if args.variant:
        _variant_main(args.variant, args, Path(args.out))
        return 0

    import subprocess
    import sys

    variants = args.variants.split(",")
    unknown = set(variants) - set(VARIANTS)
    if unknown:
        raise SystemExit(f"lookout bench learner: unknown variants {sorted(unknown)}; known: {', '.join(VARIANTS)}")
    rounds: dict[str, list[dict[str, float]]] = {v: [] for v in variants}
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.rounds):
            for v in variants:  # each in a fresh process: one variant's patching never leaks into another
                out = Path(tmp) / f"{v}-{r}.json"
                cmd = [sys.executable, "-m", "lookout.experiments.bench_learner", "--variant", v, "--out", str(out)]
                cmd += [
                    "--updates",
                    str(args.updates),
                    "--transitions",
                    str(args.transitions),
                    "--cores",
                    args.cores,
                ]
                cmd += [x for o in args.set for x in ("--set", o)]
                subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                rounds[v].append(json.loads(out.read_text()))
                print(f"round {r} {v:11s} {rounds[v][-1]['updates_per_s']:6.1f} updates/s", flush=True)
    result: dict[str, Any] = {
        v: {k: statistics.median(x[k] for x in rounds[v]) for k in rounds[v][0]} for v in variants
    }
    result["rounds"] = rounds
    for v in ("no_prefetch", "unfused"):
        if "fused" in result and v in result:
            result[f"speedup_fused_over_{v}"] = result["fused"]["updates_per_s"] / result[v]["updates_per_s"]
    result["cores"] = args.cores
    print("\nvariant      updates/s  ms/update  sample  loss+step  priority")
    for v in variants:
        m = result[v]
        print(
            f"{v:11s} {m['updates_per_s']:10.1f} {m['ms_per_update']:10.2f} {m['ms_sample']:7.2f} "
            f"{m['ms_loss_step']:10.2f} {m['ms_priority']:9.2f}"
        )
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    import sys

    raise SystemExit(main(sys.argv[1:]))
