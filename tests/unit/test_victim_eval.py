"""lookout eval victim-scenes and victim-search's baseline half, on tiny ground-truth settings."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytestmark = pytest.mark.timeout(300)

TINY = ["--set", "victim.gain_mode=ground_truth", "--set", "victim.positions=6", "--set", "victim.horizon=3"]


def test_paired_interval_by_hand():
    from lookout.experiments.eval_victim_search import paired

    r = paired([0.5, 0.7, 0.9], [0.4, 0.5, 0.6])  # differences 0.1, 0.2, 0.3
    assert r["mean"] == pytest.approx(0.2) and r["n"] == 3
    assert r["hi"] - r["mean"] == pytest.approx(4.302653 * 0.1 / np.sqrt(3), rel=1e-5)  # t(0.975, 2)
    assert np.isnan(paired([1.0], [0.0])["mean"])


def test_victim_scenes_compares_the_generators_on_the_same_seeds(tmp_path, capsys):
    from lookout.experiments.victim_scenes import STATS, main

    out = tmp_path / "scenes.json"
    assert main(["--scenes", "2", "--variants", "maze:1,strip:0", "--json", str(out), *TINY]) == 0
    r = json.loads(out.read_text())["variants"]
    assert set(r) == {"maze:1", "strip:0"}
    for v in r.values():
        assert v["scenes"] >= 1
        assert 0 <= v["mean"]["greedy"] <= 1 + 1e-9 and 0 <= v["mean"]["optimal_incomplete"] <= 1 + 1e-9
        assert set(STATS) <= set(v["median"])
    assert "maze:1" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="layout:map_lag"):
        main(["--variants", "city:1", *TINY])


def test_eval_victim_search_baselines_respect_the_lag(tmp_path):
    from lookout.experiments.eval_victim_search import main

    out = tmp_path / "vs.json"
    args = ["--scenes", "2", "--no-learned", "--astar-nodes", "200", "--discretizations", "13", *TINY]
    assert main([*args, "--json", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["settings"]["layout"] == "maze" and r["settings"]["map_lag"] == 1
    assert r["rs_dH"]["optimal"]["mean"] == pytest.approx(1.0)
    assert len(r["per_scene_rs_dH"]["greedy"]) == 2
