"""``lookout eval seek-episodes``: which seek episodes a greedy policy loses against the scripted
expert, and why.

The expert turns toward the target by its true bearing, even while the target is out of view:
privileged information. The best policy without it ("scan", written here with the same
privileged bearing only to know when the target is *in view*) pans one fixed way until the target
enters the field of view, then centres it. Each episode is split into its search phase (target out
of view) and its centring phase, and the greedy policy's search is checked for reversals (a
pan one way right after a pan the other way while the target is still out of view): a memoryless
policy whose out-of-view views all look alike can only search by a fixed direction, so a reversal
is a policy that goes back to a view it came from.

``--weights F`` scores one acting-network state_dict (e.g. a ``lookout bench learn`` snapshot);
``--run-dir D`` the newest checkpoint of a run.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from lookout.config import Config, load
from lookout.envs.registry import make_env
from lookout.experiments.eval_policy import EVAL_SEED

PAN_LEFT, STAY, PAN_RIGHT = 0, 1, 2


def rollout(cfg: Config, choose: Callable[[np.ndarray, Any], int], episodes: int, seed: int) -> list[dict[str, Any]]:
    """Per episode: return, whether the target starts in view, steps until it is first in view and
    first centred, and reversals while it is out of view."""
    env = make_env(cfg)
    seek = env.unwrapped
    half = math.radians(cfg.env.fov_deg) / 2
    rows = []
    try:
        for i in range(episodes):
            obs, _ = env.reset(seed=seed + i)
            ret, t, done, last_pan = 0.0, 0, False, None
            first_view = 0 if abs(seek.bearing_error()) < half else None
            first_centre, reversals, stays_out = None, 0, 0
            while not done:
                out_of_view = abs(seek.bearing_error()) >= half
                a = choose(obs, seek)
                if out_of_view:
                    if a == STAY:
                        stays_out += 1
                    elif last_pan is not None and a != last_pan:
                        reversals += 1
                if a != STAY:
                    last_pan = a
                obs, r, terminated, truncated, _ = env.step(a)
                t += 1
                ret += float(r)
                if first_view is None and abs(seek.bearing_error()) < half:
                    first_view = t
                if first_centre is None and r > 0:
                    first_centre = t
                done = terminated or truncated
            rows.append(
                {
                    "episode": i,
                    "return": ret,
                    "starts_in_view": first_view == 0,
                    "steps_to_view": first_view,
                    "steps_to_centre": first_centre,
                    "reversals_out_of_view": reversals,
                    "stays_out_of_view": stays_out,
                }
            )
    finally:
        env.close()
    return rows


def scan_policy(direction: int, half_fov: float) -> Callable[[np.ndarray, Any], int]:
    def choose(_obs: np.ndarray, seek: Any) -> int:
        return seek.expert_action() if abs(seek.bearing_error()) < half_fov else direction

    return choose


def greedy_policy(net: torch.nn.Module) -> Callable[[np.ndarray, Any], int]:
    def choose(obs: np.ndarray, _seek: Any) -> int:
        with torch.no_grad():
            return int(net(torch.from_numpy(obs).unsqueeze(0)).argmax(dim=1))

    return choose


def summary(rows: list[dict[str, Any]]) -> dict[str, Any]:
    out_rows = [r for r in rows if not r["starts_in_view"]]
    mean = lambda xs: float(np.mean(xs)) if xs else None  # noqa: E731
    return {
        "return_mean": mean([r["return"] for r in rows]),
        "return_in_view_starts": mean([r["return"] for r in rows if r["starts_in_view"]]),
        "return_out_of_view_starts": mean([r["return"] for r in out_rows]),
        "never_centred": sum(r["steps_to_centre"] is None for r in rows),
        "episodes_with_reversals": sum(r["reversals_out_of_view"] > 0 for r in rows),
        "reversals_out_of_view": sum(r["reversals_out_of_view"] for r in rows),
        "stays_out_of_view": sum(r["stays_out_of_view"] for r in rows),
    }


def main(argv: Sequence[str]) -> int:
    p = argparse.ArgumentParser(prog="lookout eval seek-episodes")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--weights", help="a state_dict of the acting network (e.g. a bench learn snapshot)")
    src.add_argument("--run-dir", help="the newest checkpoint of this run")
    p.add_argument("--episodes", type=int, default=30)
    p.add_argument("--eval-seed", type=int, default=EVAL_SEED)
    p.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE")
    p.add_argument("--json", help="write per-episode rows and summaries here")
    a = p.parse_args(list(argv))
    torch.set_num_threads(1)
    cfg = load(None, ["env.task=seek", *a.set])
    half = math.radians(cfg.env.fov_deg) / 2
    policies: dict[str, Callable[[np.ndarray, Any], int]] = {
        "expert": lambda _obs, seek: seek.expert_action(),
        "scan_right": scan_policy(PAN_RIGHT, half),
        "scan_left": scan_policy(PAN_LEFT, half),
    }
    if a.run_dir:
        from lookout import checkpoint

        cfg, net, _, _ = checkpoint.load_policy(a.run_dir)
        policies["greedy"] = greedy_policy(net.eval())
    elif a.weights:
        from lookout.envs.registry import env_spec
        from lookout.networks import build_policy

        net = build_policy(cfg, *env_spec(cfg))
        net.load_state_dict(torch.load(a.weights, map_location="cpu", weights_only=True))
        policies["greedy"] = greedy_policy(net.eval())
    result: dict[str, Any] = {}
    for name, choose in policies.items():
        rows = rollout(cfg, choose, a.episodes, a.eval_seed)
        result[name] = {"summary": summary(rows), "episodes": rows}
        s = result[name]["summary"]
        print(
            f"{name:10s} return {s['return_mean']:5.2f} (in-view starts {s['return_in_view_starts']}, "
            f"out-of-view {s['return_out_of_view_starts']:.2f})  never centred {s['never_centred']}  "
            f"reversals {s['reversals_out_of_view']} in {s['episodes_with_reversals']} episodes  "
            f"stays out of view {s['stays_out_of_view']}",
            flush=True,
        )
    if a.json:
        Path(a.json).write_text(json.dumps(result, indent=2))
    return 0
