"""``lookout bench learn`` end to end with tiny budgets: ``lookout train`` and the TorchRL-native
peer each run, their snapshots are scored after the run, and the JSON holds a curve per system."""

from __future__ import annotations

import json

import pytest

from helpers import lookout_cmd


@pytest.mark.slow
@pytest.mark.timeout(170)
def test_bench_learn_runs_both_systems(procs, tmp_path):
    out, png = tmp_path / "learn.json", tmp_path / "learn.png"
    # in the test's process group: the bench and everything it starts are killed even on a timeout
    bench = procs.start(
        "bench",
        lookout_cmd(
            "bench", "learn", "--seeds", "0", "--budget-s", "12", "--checkpoint-every-s", "4",
            "--episodes", "2", "--systems", "lookout,torchrl", "--utd", "1",
            "--work-dir", str(tmp_path / "work"), "--json", str(out), "--png", str(png),
        ),
    )  # fmt: skip
    assert bench.wait(150) == 0, procs.log("bench")[-4000:]
    res = json.loads(out.read_text())
    assert set(res["runs"]) == {"lookout", "torchrl_utd1"}
    lv = res["levels"]
    assert lv["threshold"] == pytest.approx((lv["random"] + lv["expert"]) / 2)
    for system, by_seed in res["runs"].items():
        run = by_seed["0"]
        assert len(run["curve"]) >= 1, system
        walls = [t for t, _ in run["curve"]]
        assert walls == sorted(walls) and walls[0] > 0
        assert walls[-1] >= 12.0  # the last snapshot is at (or, late, after) the budget
        assert all(0.0 <= r <= 24.0 for _, r in run["curve"])  # seek: at most 1 per step, 24 steps
        assert run["final_return"] == run["curve"][-1][1]
        assert run["env_steps"] > 0 and run["updates"] >= 0 and run["samples_per_insert"] is not None
    assert res["best_torchrl"] == "torchrl_utd1"
    assert png.stat().st_size > 0
