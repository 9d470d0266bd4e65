"""The active-objects spine as real processes on 127.0.0.1: `lookout train` (router, learner, two
actors over Zenoh) on the ActiveObjectsEnv with two synthetic 4 x 4 homes (tests/unit/
test_active_env.py's ``synthetic_home``) saved into tmp_path with HomeViews.save / ViewTable.save.
The learner trains the factored dueling transformer (algorithm active_dueling), the actors apply
its 72-way weights, and every transition is accepted.

Why not ``--task active_objects`` itself: that task's ``lookout prepare`` and
``pipeline.load_home_and_table`` build (or load) all seven rendered homes, the detectors V_1 / V_2
and the PointNet++ encoder of the split, minutes of work that no synthetic file can stand in for.
The env is reached instead through the registry's user-factory hook (``--task module:callable``),
a module written into tmp_path that loads the saved homes from ``active.cache_dir`` and builds the
same ``ActiveObjectsEnv(cfg, tables=...)`` the task's factory builds; ``learner.algorithm`` is named
because ``auto`` resolves from the task name (test_active_network checks that it resolves to
active_dueling for active_objects)."""

from __future__ import annotations

import collections
import json
import os
import textwrap
from pathlib import Path

import pytest

from lookout import codec, keys
from lookout.config import load
from lookout.messages import ActorStats, WeightsUpdate
from lookout.transport import Inbox, ZenohBus

from helpers import ANY_ENDPOINT, lookout_cmd, train_endpoint

pytestmark = pytest.mark.timeout(200)
RUN = "active"
MAX = 1 << 26
D_MODEL = 32
TRAIN_HOMES = (5, 6)  # split 1's

FACTORY = textwrap.dedent("""
    from pathlib import Path

    from lookout.envs.active_objects.env import ActiveObjectsEnv
    from lookout.envs.active_objects.views import SPLITS, HomeViews, ViewTable


    def make_env(cfg):
        d = Path(cfg.active.cache_dir)
        homes = SPLITS[cfg.active.split][1]
        tables = [(HomeViews.load(d / f"home{h}.npz"), ViewTable.load(d / f"table{h}.npz")) for h in homes]
        return ActiveObjectsEnv(cfg, tables=tables)
""")


def _synthetic_home():
    import importlib.util

    path = Path(__file__).resolve().parent.parent / "unit" / "test_active_env.py"
    spec = importlib.util.spec_from_file_location("_active_env_fixture", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.synthetic_home


def write_cache(cache: Path) -> None:
    synthetic_home = _synthetic_home()
    for home in TRAIN_HOMES:
        hv, table = synthetic_home(home)
        hv.save(cache / f"home{home}.npz")
        table.save(cache / f"table{home}.npz")


def test_active_objects_trains_through_the_real_processes(tmp_path, procs):
    cache = tmp_path / "cache"
    cache.mkdir()
    write_cache(cache)
    (tmp_path / "active_factory.py").write_text(FACTORY)
    pythonpath = os.pathsep.join(p for p in (str(tmp_path), os.environ.get("PYTHONPATH", "")) if p)
    sets = {
        "learner.algorithm": "active_dueling",
        "active.cache_dir": str(cache),
        "active.split": "1",
        "active.window": "3",
        "active.episode_steps": "20",
        "active.d_model": str(D_MODEL),
        "active.heads": "2",
        "active.layers": "1",
        "actor.envs_per_actor": "1",
        "actor.publish_batch": "16",
        "learner.learning_starts": "64",
        "learner.batch_size": "16",
        "learner.replay_capacity": "2000",
        "learner.min_updates": "10",  # the run ends on the learner's progress too, not on the actors' speed
        "run.stats_interval_s": "0.5",
        "run.rerun": "false",
    }
    train = procs.start(
        "train",
        lookout_cmd(
            "train",
            "--task",
            "active_factory:make_env",
            "--run-dir",
            str(tmp_path / "run"),
            "--router",
            ANY_ENDPOINT,
            "--run-name",
            RUN,
            "--env-steps",
            "800",
            "--seed",
            "0",
            "--actors",
            "2",
            *[x for k, v in sets.items() for x in ("--set", f"{k}={v}")],
        ),
        env={"PYTHONPATH": pythonpath},
    )
    run_dir = tmp_path / "run"
    bus = ZenohBus(train_endpoint(run_dir, train, 60), 20)
    try:
        weights_in, stats_in = Inbox(), Inbox()
        bus.subscribe(keys.weights(RUN), weights_in)
        bus.subscribe(keys.actor_stats(RUN), stats_in)
        rc = train.wait(timeout=150)  # the run's own end (env steps and min_updates), bounded
        assert rc == 0, procs.log("train")[-3000:]
        updates = [codec.decode(d, WeightsUpdate, max_bytes=MAX) for _, d in weights_in.drain()]
        stats = [codec.decode(d, ActorStats, max_bytes=MAX) for _, d in stats_in.drain()]
    finally:
        bus.close()

    run_cfg = load(run_dir / "config.yaml", environ={})
    assert (run_cfg.env.task, run_cfg.learner.algorithm) == ("active_factory:make_env", "active_dueling")
    # the learner broadcast the factored dueling transformer: its V head, its A_p / A_a scorers (one
    # output, shared over the 9 positions / 8 yaws; active.action_inputs) and the 72-way plain head
    assert updates and all(u.algorithm == "active_dueling" for u in updates)
    t = updates[-1].tensors
    assert t["value.2.weight"].shape == (1, D_MODEL)
    assert t["adv_p.2.weight"].shape == (1, D_MODEL) and t["adv_a.2.weight"].shape == (1, D_MODEL)
    assert t["adv_p.0.weight"].shape == (D_MODEL, D_MODEL + 9 + 3) and t["adv_a.0.weight"].shape == (
        D_MODEL,
        D_MODEL + 8 + 1,
    )
    assert t["plain.2.weight"].shape == (72, D_MODEL) and t["slot"].shape == (3, D_MODEL)
    # both actors loaded them (strict load_state_dict into their own FactoredDuelingTransformer)
    versions = collections.defaultdict(list)
    for st in stats:
        versions[st.actor_id].append(st.policy_version)
    assert set(versions) == {0, 1}, versions
    for vs in versions.values():
        assert max(vs) >= 0 and vs == sorted(vs), versions
    assert all(st.weights_rejected == 0 for st in stats)
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["transitions_rejected"] == 0 and summary["messages_rejected"] == 0, summary
    assert summary["transitions_accepted"] == summary["transitions_published"] > 0, summary
    assert summary["updates"] >= 10 and summary["policy_version"] >= 0, summary
