"""The pure parts of ``lookout bench learn``: when a curve crosses the threshold, medians over seeds
with runs that never do, the best peer configuration, snapshot names and wall-time rows."""

from __future__ import annotations

import json
import math

import pytest
import torch

from lookout.experiments import BENCHES
from lookout.experiments.bench_learn import (
    best_config,
    due_ticks,
    int_list,
    median_time,
    read_index,
    snapshot_name,
    snapshot_tick,
    summarize,
    system_names,
    time_to_threshold,
)


def test_bench_is_registered():
    assert BENCHES["learn"][0] == "lookout.experiments.bench_learn:main"


# --- time to threshold: the first snapshot at or above it, no interpolation ---


def test_first_point_at_or_above_threshold():
    curve = [[15.0, 2.0], [30.0, 9.0], [45.0, 10.75], [60.0, 14.0]]
    assert time_to_threshold(curve, 10.75) == 45.0  # "at" counts
    assert time_to_threshold(curve, 10.0) == 45.0  # not interpolated between 30 s and 45 s
    assert time_to_threshold(curve, 1.0) == 15.0


def test_never_reached_is_none():
    assert time_to_threshold([[15.0, 2.0], [30.0, 3.0]], 10.0) is None
    assert time_to_threshold([], 10.0) is None


def test_a_later_dip_does_not_undo_a_crossing_and_order_is_by_wall_time():
    assert time_to_threshold([[45.0, 4.0], [15.0, 3.0], [30.0, 12.0]], 10.0) == 30.0


# --- medians and the best configuration ---


def test_median_counts_never_as_slowest():
    assert median_time([30.0, None, 60.0]) == 60.0
    assert median_time([30.0, None, None]) is None
    assert median_time([20.0, 40.0]) == 30.0
    with pytest.raises(ValueError):
        median_time([])


def test_best_config_lowest_median_time_then_final_return():
    m = {
        "torchrl_utd1": {"time_to_threshold": 90.0, "final_return": 9.0},
        "torchrl_utd2": {"time_to_threshold": 60.0, "final_return": 7.0},
        "torchrl_utd4": {"time_to_threshold": None, "final_return": 12.0},
    }
    assert best_config(m) == "torchrl_utd2"
    m["torchrl_utd1"]["time_to_threshold"] = 60.0
    assert best_config(m) == "torchrl_utd1"  # tie on time: the higher final return
    never = {
        "a": {"time_to_threshold": None, "final_return": 3.0},
        "b": {"time_to_threshold": None, "final_return": 5.0},
    }
    assert best_config(never) == "b"
    with pytest.raises(ValueError):
        best_config({})


def test_summarize_ratio_against_the_best_peer():
    runs = {
        "lookout": {"0": {"curve": [[15.0, 12.0]]}, "1": {"curve": [[15.0, 5.0], [30.0, 11.0]]}},
        "torchrl_utd1": {"0": {"curve": [[15.0, 1.0], [90.0, 11.0]]}, "1": {"curve": [[15.0, 1.0]]}},
        "torchrl_utd4": {"0": {"curve": [[60.0, 11.0]]}, "1": {"curve": [[60.0, 10.0], [75.0, 10.5]]}},
    }
    s = summarize(runs, 10.5)
    assert runs["lookout"]["1"]["time_to_threshold"] == 30.0
    assert runs["torchrl_utd4"]["1"]["final_return"] == 10.5
    assert s["medians"]["lookout"]["time_to_threshold"] == 22.5
    assert s["medians"]["torchrl_utd1"]["time_to_threshold"] is None  # [90, never]: median never
    assert s["best_torchrl"] == "torchrl_utd4"
    assert s["medians"]["torchrl_utd4"]["time_to_threshold"] == 67.5
    assert s["ratio_lookout_best_peer"] == pytest.approx(22.5 / 67.5)
    assert s["medians"]["lookout"]["seeds_reaching_threshold"] == 2


def test_summarize_without_a_crossing_has_no_ratio():
    s = summarize({"lookout": {"0": {"curve": [[15.0, 1.0]]}}, "torchrl_utd1": {"0": {"curve": [[15.0, 2.0]]}}}, 5.0)
    assert s["ratio_lookout_best_peer"] is None
    assert s["best_torchrl"] == "torchrl_utd1"


# --- snapshots and their wall times ---


def test_snapshot_names_round_trip():
    assert snapshot_name(15) == "t0015.pt"
    assert snapshot_tick("t0015.pt") == 15
    assert snapshot_tick(snapshot_name(12345)) == 12345
    for bad in ("t15.pt", "ckpt-000000100", "t0015.pt.tmp", "x0015.pt"):
        with pytest.raises(ValueError):
            snapshot_tick(bad)
    with pytest.raises(ValueError):
        snapshot_name(-1)


def test_due_ticks_end_at_the_budget():
    assert due_ticks(150, 15) == [15, 30, 45, 60, 75, 90, 105, 120, 135, 150.0]
    assert due_ticks(12, 5) == [5, 10, 12.0]
    assert due_ticks(3, 5) == [3.0]
    for budget, every in ((0, 5), (10, 0), (-1, 5)):
        with pytest.raises(ValueError):
            due_ticks(budget, every)


def test_read_index_maps_each_snapshot_to_its_wall_time(tmp_path):
    rows = [
        {"file": "t0010.pt", "wall_s": 10.2, "env_steps": 900, "updates": 40},
        {"file": "t0005.pt", "wall_s": 6.1, "env_steps": 300, "updates": 0},
    ]
    for r in rows:
        torch.save({}, tmp_path / r["file"])
    (tmp_path / "index.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    got = read_index(tmp_path)
    assert [(r["file"], r["wall_s"]) for r in got] == [("t0005.pt", 6.1), ("t0010.pt", 10.2)]


def test_read_index_rejects_a_missing_file_or_bad_name(tmp_path):
    (tmp_path / "index.jsonl").write_text(json.dumps({"file": "t0005.pt", "wall_s": 5.0}) + "\n")
    with pytest.raises(FileNotFoundError):
        read_index(tmp_path)
    (tmp_path / "index.jsonl").write_text(json.dumps({"file": "ckpt-1", "wall_s": 5.0}) + "\n")
    with pytest.raises(ValueError):
        read_index(tmp_path)


# --- arguments ---


def test_system_names_expand_the_peer_per_update_ratio():
    assert system_names(["lookout", "torchrl", "serial"], [1, 4]) == [
        "lookout",
        "torchrl_utd1",
        "torchrl_utd4",
        "serial",
    ]
    with pytest.raises(ValueError, match="unknown system"):
        system_names(["lookout", "reverb"], [1])
    with pytest.raises(ValueError):
        system_names(["torchrl"], [])


def test_int_list():
    assert int_list("0,1,2", "--seeds") == [0, 1, 2]
    with pytest.raises(ValueError, match="--seeds"):
        int_list("0,x", "--seeds")
    with pytest.raises(ValueError):
        int_list("", "--utd")


def test_torchrl_snapshot_names_are_the_same_rule():
    from lookout.experiments import torchrl_dqn

    assert torchrl_dqn.snapshot_name(30) == snapshot_name(30)
    assert not math.isnan(snapshot_tick(torchrl_dqn.snapshot_name(0)))


# --- the evaluator on a snapshot folder (tiny) ---


def test_evaluate_run_scores_every_snapshot_and_levels_are_in_range(tmp_path):
    from lookout.config import load
    from lookout.envs.registry import env_spec
    from lookout.experiments.bench_learn import evaluate_run, levels
    from lookout.networks import build_policy

    cfg = load(None, ["env.task=seek"])
    obs_shape, n = env_spec(cfg)
    torch.manual_seed(0)
    rows = []
    for t in (4, 8):
        torch.save(build_policy(cfg, obs_shape, n).state_dict(), tmp_path / snapshot_name(t))
        rows.append({"file": snapshot_name(t), "wall_s": t + 0.5, "env_steps": 10 * t, "updates": t})
    (tmp_path / "index.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    points = evaluate_run(cfg, tmp_path, episodes=1, seed=1_000_000)
    assert [p["file"] for p in points] == ["t0004.pt", "t0008.pt"]
    assert all(0.0 <= p["return"] <= 24.0 for p in points)  # seek: reward 1 per step, 24 steps
    lv = levels(cfg, episodes=1, seed=1_000_000)
    assert 0.0 <= lv["random"] <= 24.0
    assert 0.0 < lv["expert"] <= 24.0
