"""``lookout eval sdm-nav``: view-sequence navigation with a sparse distributed memory (Mendes,
Coimbra and Crisostomo) on held-out route pairs, in-process on the simulator.

Per scenario: the radius is calibrated on training layouts (same-place vs different-place view
distances). Then per held-out pair the scripted teacher drives L1 and L2 once; every method is
taught from those same two recordings and repeats L1 -> L2 (start of L1 to end of L2), L2 -> L1
and the same-path runs (L1 -> L1, L2 -> L2):

- ``sdm``: the memory with filtering, connection points and sequence-restricted reads;
- ``sdm_no_disambiguation``: the same memory and plan, reads over the whole memory;
- ``knn``: every taught frame stored (no filtering), exact nearest neighbour, same radius, same
  connection detection and restricted reads;
- ``single_sequence``: each route in a memory of its own, no connection points; cross-route goals
  have no plan (0 by construction, not run);
- ``odometry_replay``: privileged: pure pursuit on the true pose along the taught paths joined at
  the true A / B.

Success: ARRIVED within 0.3 m of the goal, no collision, within 2x the taught duration. In
``urban_changed`` and ``urban_blocked`` the car is added after teaching (on L2's approach side of
AB, or across AB from it); each pair also records that side (:meth:`RoutePair.occluder_side`) and
how much of each route's view the car covers (:func:`occluder_cover`), and the summary splits the
sdm's success by side. ``urban_blocked`` runs only when ``--scenarios`` names it. A separate
opposite-heading pair per held-out index counts how often its merge is (wrongly) connected.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lookout.config import Config
from lookout.deploy.view_memory import MOTIONS, ViewMemory
from lookout.deploy.view_nav import Navigator
from lookout.deploy.view_routes import Connection, RouteTeacher, build_graph, plan, resolve
from lookout.envs.routes import CHANGED, SCENARIOS, PurePursuit, RoutePair, RoutesEnv, motion_index, path_length

GOAL_TOLERANCE_M = 0.3
TIME_FACTOR = 2.0
CALIBRATION_PAIRS = 3
CALIBRATION_OFFSET_M = 0.1  # a repeat this far off the taught path still counts as the same place
#: urban_changed: a column of a view counts as covered by the occluder when the occluder moves its
#: mean grey level by more than this (views taught with and without it, at the same poses)
COVER_GREY = 10.0
DEFAULT_SCENARIOS = ("country", "urban", "urban_changed")
METHODS = ("sdm", "sdm_no_disambiguation", "knn", "single_sequence", "odometry_replay")


@dataclass
class Taught:
    """One teaching drive: views, motion labels, true poses, taught milliseconds."""

    views: list[np.ndarray] = field(default_factory=list)
    motions: list[str] = field(default_factory=list)
    poses: list[tuple[float, float, float]] = field(default_factory=list)
    stamps: list[int] = field(default_factory=list)

    @property
    def xy(self) -> np.ndarray:
        return np.array([(x, y) for x, y, _ in self.poses])


def drive_teacher(env: RoutesEnv, path: np.ndarray, cfg: Config, max_steps: int = 2000) -> Taught:
    """Pure pursuit along ``path`` from the robot's pose, commanding the motion alphabet: the
    label is the motion nearest the commanded yaw rate, and that motion is what the robot does."""
    pp = PurePursuit(path, cfg.sdm.speed_mps, max_rate=4 * cfg.sdm.turn_step_rps)
    out = Taught()
    dt = cfg.routes.control_period_s
    for k in range(max_steps):
        pose = env.sim.pose()
        v, w, done = pp(*pose)
        m = motion_index(w, cfg.sdm)
        out.views.append(env.view())
        out.motions.append(MOTIONS[m])
        out.poses.append(pose)
        out.stamps.append(int(round(k * dt * 1000)))
        if done:
            break
        env.sim.command_drive(v, env.rates[m])
        env.sim.step(dt)
    env.sim.stop_drive()
    return out


def teach(
    taught: dict[str, Taught],
    cfg: Config,
    radius: float,
    *,
    filtering: bool = True,
    detect: bool = True,
    exemplars: bool = False,
    spread: int | None = None,
    seqs: dict[str, int] | None = None,
) -> tuple[ViewMemory, list[Connection], dict[str, int], dict[str, RouteTeacher]]:
    sdm = cfg.sdm
    mem = ViewMemory(
        radius,
        min_locations=sdm.min_locations,
        alpha=sdm.alpha,
        spread=sdm.spread if spread is None else spread,
        seed=0,
        write_radius=radius * sdm.write_fraction if filtering else None,
    )
    routes = seqs or {name: k + 1 for k, name in enumerate(taught)}
    conns: list[Connection] = []
    teachers = {}
    for name, t in taught.items():
        rt = RouteTeacher.from_config(mem, routes[name], sdm, filtering=filtering, detect=detect, exemplars=exemplars)
        for v, m, s in zip(t.views, t.motions, t.stamps, strict=True):
            rt.observe(v, s, m)
        rt.finish()
        conns += rt.connections
        teachers[name] = rt
    return mem, conns, routes, teachers


@dataclass
class Run:
    success: bool
    state: str
    goal_error_m: float
    collided: bool
    time_s: float
    states: list[str]
    path: np.ndarray
    read_ms: list[float]


def navigate(
    env: RoutesEnv,
    nav: Navigator | None,
    goal: np.ndarray,
    max_time_s: float,
    cfg: Config,
    replay: np.ndarray | None = None,
) -> Run:
    """Drive from the current pose with ``nav`` (or pure pursuit along ``replay``) until it stops."""
    dt = cfg.routes.control_period_s
    t, states, path, read_ms = 0.0, [], [], []
    state, collided = "FOLLOWING", False
    pp = PurePursuit(replay, cfg.sdm.speed_mps, max_rate=4 * cfg.sdm.turn_step_rps) if replay is not None else None
    while t <= max_time_s:
        x, y, yaw = env.sim.pose()
        path.append((x, y))
        if pp is not None:
            v, w, done = pp(x, y, yaw)
            state = "ARRIVED" if done else "FOLLOWING"
        else:
            view = env.view()
            t0 = time.perf_counter()
            d = nav.step(view)  # type: ignore[union-attr]
            read_ms.append((time.perf_counter() - t0) * 1000)
            state, v, w = d.state, d.linear, d.angular
        if not states or states[-1] != state:
            states.append(state)
        if state in ("ARRIVED", "LOST"):
            break
        env.sim.command_drive(v, w)
        env.sim.step(dt)
        t += dt
        if env.collided():
            collided = True
            break
    env.sim.stop_drive()
    x, y, _ = env.sim.pose()
    err = float(math.hypot(x - goal[0], y - goal[1]))
    ok = state == "ARRIVED" and err <= GOAL_TOLERANCE_M and not collided and t <= max_time_s
    return Run(ok, state, err, collided, t, states, np.array(path), read_ms)


def occluder_cover(env: RoutesEnv, k: int, taught: dict[str, Taught], cfg: Config) -> dict[str, Any]:
    """Where the occluder stands (:meth:`RoutePair.occluder_side`) and the largest fraction of each
    route's view columns it covers (:data:`COVER_GREY`), from a second drive of the teacher with it."""
    out: dict[str, Any] = {}
    for name, t in taught.items():
        pair = env.build(k, name)
        env.add_occluder()
        seen = drive_teacher(env, pair.route(name), cfg)
        cover = [
            float((np.abs(a.astype(np.int16) - b).mean(axis=0) > COVER_GREY).mean())
            for a, b in zip(t.views, seen.views, strict=False)
        ]
        out[f"{name}_cover_max"] = round(max(cover), 3)
    out["side"] = pair.occluder_side()
    return out


def _nearest(path: np.ndarray, point: np.ndarray) -> int:
    return int(np.argmin(np.linalg.norm(path - point, axis=1)))


def lateral_error(path: np.ndarray, taught: list[np.ndarray]) -> float:
    ref = np.concatenate(taught)
    return float(np.mean([np.min(np.linalg.norm(ref - q, axis=1)) for q in path])) if len(path) else math.nan


# --- radius calibration ---


def calibrate(cfg: Config, scenario: str, pairs: int = CALIBRATION_PAIRS) -> dict[str, Any]:
    """Same-place distances (the taught L1 vs a drive 0.1 m to either side of it) and
    different-place distances (views over 1 m apart) on training layouts; radius = the 90th
    percentile of same-place distances (a repeat that far off still reads in radius)."""
    c = cfg.replace(**{"routes.scenario": scenario, "routes.split": "train", "routes.changed": False})
    env = RoutesEnv(c)
    mem = ViewMemory(1.0, spread=0)
    same, diff = [], []
    rng = np.random.default_rng(0)
    try:
        for k in range(pairs):
            pair = env.build(k, "L1")
            base = drive_teacher(env, pair.L1, c)
            bxy = base.xy
            for off in (-CALIBRATION_OFFSET_M, CALIBRATION_OFFSET_M):
                d = np.gradient(pair.L1, axis=0)
                d /= np.linalg.norm(d, axis=1, keepdims=True)
                shifted = pair.L1 + off * np.stack([-d[:, 1], d[:, 0]], axis=1)
                env.build(k, pose=RoutePair.start_pose(shifted))
                run = drive_teacher(env, shifted, c)
                for v, (x, y, _) in zip(run.views, run.poses, strict=True):
                    j = _nearest(bxy, np.array([x, y]))
                    if abs(math.hypot(bxy[j, 0] - x, bxy[j, 1] - y) - abs(off)) < 0.05:
                        mem.addresses = base.views[j].reshape(1, -1)
                        same.append(float(mem.distances(v)[0]))
            n = len(base.views)
            for _ in range(400):
                i, j = rng.integers(0, n, 2)
                if np.linalg.norm(bxy[i] - bxy[j]) > 1.0:
                    mem.addresses = base.views[i].reshape(1, -1)
                    diff.append(float(mem.distances(base.views[j])[0]))
    finally:
        env.close()
    s, d = np.array(same), np.array(diff)
    radius = float(np.percentile(s, 90))
    return {
        "radius": round(radius, 2),
        "same_place": {"n": len(s), "p50": float(np.percentile(s, 50)), "p90": float(np.percentile(s, 90))},
        "different_place": {"n": len(d), "p5": float(np.percentile(d, 5)), "p50": float(np.percentile(d, 50))},
        "pairs": pairs,
        "offset_m": CALIBRATION_OFFSET_M,
    }


# --- one pair ---


def evaluate_pair(cfg: Config, scenario: str, k: int, radius: float) -> dict[str, Any]:
    base = cfg.replace(
        **{"routes.scenario": scenario, "routes.split": "eval", "routes.changed": False, "routes.heading": "same"}
    )
    env = RoutesEnv(base)
    out: dict[str, Any] = {"pair": k}
    try:
        taught: dict[str, Taught] = {}
        pair = None
        for name in ("L1", "L2"):
            pair = env.build(k, name)
            taught[name] = drive_teacher(env, pair.route(name), base)
        assert pair is not None
        paths = {n: t.xy for n, t in taught.items()}
        goals = {n: paths[n][-1] for n in paths}
        mem, conns, routes, teachers = teach(taught, base, radius)
        knn_mem, knn_conns, _, _ = teach(taught, base, radius, filtering=False, exemplars=True, spread=0)
        singles = {n: teach({n: taught[n]}, base, radius, detect=False, seqs={n: routes[n]})[0] for n in taught}
        views = sum(len(t.views) for t in taught.values())
        out["memory"] = {
            "views_taught": views,
            "views_stored": mem.writes,
            "hard_locations": len(mem),
            "bytes": mem.nbytes,
            "knn_views": len(knn_mem),
        }
        # connection points against the ground truth (L2's taught pose at the frame that found them)
        cp: dict[str, Any] = {}
        for kind, true in (("A", pair.A), ("B", pair.B)):
            found = [c for c in conns if c.kind == kind]
            cp[f"detected_{kind}"] = bool(found)
            cp[f"error_{kind}_m"] = float(np.linalg.norm(paths["L2"][found[0].frame] - true)) if found else None
        out["connection_points"] = cp
        if scenario in CHANGED:
            out["occluder"] = occluder_cover(env, k, taught, base)
        # taught durations along the true routes
        v = base.sdm.speed_mps
        iB1, iB2 = _nearest(pair.L1, pair.B), _nearest(pair.L2, pair.B)
        iA1, iA2 = _nearest(pair.L1, pair.A), _nearest(pair.L2, pair.A)
        cases = {
            "L1_to_L2": (
                "L1",
                "L2",
                (path_length(pair.L1[: iB1 + 1]) + path_length(pair.L2[iB2:])) / v,
                np.concatenate([pair.L1[: iB1 + 1], pair.L2[iB2 + 1 :]]),
            ),
            "L2_to_L1": (
                "L2",
                "L1",
                (path_length(pair.L2[: iA2 + 1]) + path_length(pair.L1[iA1:])) / v,
                np.concatenate([pair.L2[: iA2 + 1], pair.L1[iA1 + 1 :]]),
            ),
            "L1_same": ("L1", "L1", path_length(pair.L1) / v, pair.L1),
            "L2_same": ("L2", "L2", path_length(pair.L2) / v, pair.L2),
        }
        results: dict[str, dict[str, Any]] = {m: {} for m in METHODS}
        read_ms: list[float] = []
        lateral: list[float] = []
        drives: dict[str, np.ndarray] = {}
        for case, (start, goal, taught_s, true_path) in cases.items():
            for method in METHODS:
                if method == "single_sequence" and start != goal:
                    results[method][case] = {"success": False, "state": "NO_PLAN"}  # by construction
                    continue
                m_mem, m_conns = {"knn": (knn_mem, knn_conns)}.get(method, (mem, conns))
                if method == "single_sequence":
                    m_mem, m_conns = singles[start], []
                nav = None
                if method != "odometry_replay":
                    try:
                        legs = plan(
                            build_graph(m_mem, m_conns),
                            resolve(f"{start}:start", routes, m_mem),
                            resolve(f"{goal}:end", routes, m_mem),
                        )
                    except ValueError as e:
                        results[method][case] = {"success": False, "state": "NO_PLAN", "reason": str(e)}
                        continue
                    nav = Navigator(
                        m_mem, legs, base.sdm, restrict=method != "sdm_no_disambiguation", fov_deg=base.routes.fov_deg
                    )
                env.build(k, start)
                if scenario in CHANGED:
                    env.add_occluder()
                run = navigate(
                    env,
                    nav,
                    goals[goal],
                    TIME_FACTOR * taught_s,
                    base,
                    replay=true_path if method == "odometry_replay" else None,
                )
                results[method][case] = {
                    "success": run.success,
                    "state": run.state,
                    "goal_error_m": round(run.goal_error_m, 3),
                    "collided": run.collided,
                    "time_s": round(run.time_s, 1),
                    "taught_s": round(taught_s, 1),
                    "states": run.states,
                }
                if method == "sdm":
                    read_ms += run.read_ms
                    drives[case] = run.path
                    if run.success:
                        lateral.append(lateral_error(run.path, list(paths.values())))
        out["runs"] = results
        out["read_ms"] = read_ms
        out["lateral_error_m"] = lateral
        out["plot"] = {
            "L1": paths["L1"].tolist(),
            "L2": paths["L2"].tolist(),
            "A": pair.A.tolist(),
            "B": pair.B.tolist(),
            "drives": {c: p.tolist() for c, p in drives.items()},
            "found": {c.kind: paths["L2"][c.frame].tolist() for c in conns},
        }
        # the opposite-heading pair of the same index
        opp = base.replace(**{"routes.heading": "opposite"})
        env_o = RoutesEnv(opp)
        try:
            t_o = {}
            for name in ("L1", "L2"):
                po = env_o.build(k, name)
                t_o[name] = drive_teacher(env_o, po.route(name), opp)
            _, conns_o, _, _ = teach(t_o, opp, radius)
            out["opposite_connected"] = any(c.kind == "A" for c in conns_o)
        finally:
            env_o.close()
    finally:
        env.close()
    return out


def summarise(scenario: str, calib: dict[str, Any], pairs: list[dict[str, Any]]) -> dict[str, Any]:
    def frac(vals: list[bool]) -> float | None:
        return round(float(np.mean(vals)), 3) if vals else None

    success = {}
    for m in METHODS:
        success[m] = {
            "L1_to_L2": frac([p["runs"][m]["L1_to_L2"]["success"] for p in pairs]),
            "L2_to_L1": frac([p["runs"][m]["L2_to_L1"]["success"] for p in pairs]),
            "same_path": frac([p["runs"][m][c]["success"] for p in pairs for c in ("L1_same", "L2_same")]),
        }
    cps = [p["connection_points"] for p in pairs]
    errs = {k: [c[f"error_{k}_m"] for c in cps if c[f"error_{k}_m"] is not None] for k in "AB"}
    reads = np.concatenate([np.array(p["read_ms"]) for p in pairs]) if pairs else np.zeros(0)
    lat = [x for p in pairs for x in p["lateral_error_m"]]
    mem = {k: int(np.mean([p["memory"][k] for p in pairs])) for k in pairs[0]["memory"]} if pairs else {}
    extra: dict[str, Any] = {}
    if pairs and "occluder" in pairs[0]:
        extra["by_occluder_side"] = {
            side: {
                "pairs": len(ps),
                "L2_cover_max": round(float(np.mean([p["occluder"]["L2_cover_max"] for p in ps])), 3),
                "L1_cover_max": round(float(np.mean([p["occluder"]["L1_cover_max"] for p in ps])), 3),
                "sdm": {
                    c: frac([p["runs"]["sdm"][c]["success"] for p in ps])
                    for c in ("L1_to_L2", "L2_to_L1", "L1_same", "L2_same")
                },
            }
            for side in ("approach", "far")
            if (ps := [p for p in pairs if p["occluder"]["side"] == side])
        }
    return {
        "pairs": len(pairs),
        "radius": calib["radius"],
        "calibration": calib,
        "success": success,
        "connection_points": {
            "detected_A": frac([c["detected_A"] for c in cps]),
            "detected_B": frac([c["detected_B"] for c in cps]),
            "error_A_m": round(float(np.mean(errs["A"])), 3) if errs["A"] else None,
            "error_B_m": round(float(np.mean(errs["B"])), 3) if errs["B"] else None,
        },
        "lateral_error_m": round(float(np.mean(lat)), 3) if lat else None,
        "memory": {**mem, "note": "mean per pair (L1 + L2)"},
        "opposite_heading": {"connections_detected": frac([p["opposite_connected"] for p in pairs])},
        "read_ms": {
            "p50": round(float(np.percentile(reads, 50)), 3) if reads.size else None,
            "p99": round(float(np.percentile(reads, 99)), 3) if reads.size else None,
        },
        **extra,
    }


def plot(path: str | Path, per_scenario: dict[str, list[dict[str, Any]]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [s for s in per_scenario if per_scenario[s]]
    fig, axes = plt.subplots(1, len(names), figsize=(5 * len(names), 5), squeeze=False)
    for ax, s in zip(axes[0], names, strict=True):
        p = per_scenario[s][0]["plot"]
        ax.plot(*np.array(p["L1"]).T, "b-", lw=3, alpha=0.35, label="taught L1")
        ax.plot(*np.array(p["L2"]).T, "k-", lw=3, alpha=0.35, label="taught L2")
        for case, col in (("L1_to_L2", "r"), ("L2_to_L1", "g")):
            if case in p["drives"] and p["drives"][case]:
                ax.plot(*np.array(p["drives"][case]).T, col + "-", lw=1, label=f"sdm {case}")
        for k in "AB":
            ax.plot(*p[k], "ko", ms=8, mfc="none")
            ax.annotate(k, p[k], textcoords="offset points", xytext=(5, 5))
            if k in p["found"]:
                ax.plot(*p["found"][k], "mx", ms=8)
        ax.set_title(f"{s}, eval pair {per_scenario[s][0]['pair']} (x: detected A/B)")
        ax.set_aspect("equal")
        ax.set_xlim(-4, 4)
        ax.set_ylim(-4, 4)
        ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv: Sequence[str]) -> int:
    from lookout.flags import parse_config, setup_logging

    def extra(p: argparse.ArgumentParser) -> None:
        p.add_argument("--pairs", type=int, default=20, help="held-out pairs per scenario")
        p.add_argument("--first-pair", type=int, default=0, help="index of the first held-out pair")
        p.add_argument(
            "--scenarios", default=",".join(DEFAULT_SCENARIOS), help="comma-separated, of: " + ", ".join(SCENARIOS)
        )
        p.add_argument("--json", help="write the results here")
        p.add_argument("--png", help="write taught and driven paths of each scenario's first pair here")

    args, cfg = parse_config("eval sdm-nav", argv, extra, description=__doc__.splitlines()[0])
    setup_logging("eval-sdm-nav")
    scenarios = [s.strip() for s in args.scenarios.split(",") if s.strip()]
    for s in scenarios:
        if s not in SCENARIOS:
            raise SystemExit(f"unknown scenario {s!r}; known: {', '.join(SCENARIOS)}")
    t0 = time.monotonic()
    report: dict[str, Any] = {"command": "lookout eval sdm-nav " + " ".join(argv), "scenarios": {}}
    per: dict[str, list[dict[str, Any]]] = {}
    for s in scenarios:
        calib = calibrate(cfg, "urban" if s in CHANGED else s) if not cfg.sdm.radius else {"radius": cfg.sdm.radius}
        print(f"[{time.monotonic() - t0:6.0f}s] {s}: radius {calib['radius']}", flush=True)
        per[s] = []
        for k in range(args.first_pair, args.first_pair + args.pairs):
            r = evaluate_pair(cfg, s, k, calib["radius"])
            per[s].append(r)
            ok = {
                m: "".join(
                    "1" if r["runs"][m][c]["success"] else "0" for c in ("L1_to_L2", "L2_to_L1", "L1_same", "L2_same")
                )
                for m in METHODS
            }
            print(
                f"[{time.monotonic() - t0:6.0f}s] {s} pair {k}: A {r['connection_points']['detected_A']} "
                f"B {r['connection_points']['detected_B']} opp {r['opposite_connected']} {ok}",
                flush=True,
            )
        report["scenarios"][s] = summarise(s, calib, per[s])
    report["seconds"] = round(time.monotonic() - t0, 1)
    text = json.dumps(report, indent=1)
    print(text)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(text + "\n")
        Path(args.json).with_suffix(".pairs.json").write_text(
            json.dumps(
                {s: [{k: v for k, v in p.items() if k not in ("plot", "read_ms")} for p in ps] for s, ps in per.items()}
            )
            + "\n"
        )
    if args.png:
        plot(args.png, per)
    return 0
