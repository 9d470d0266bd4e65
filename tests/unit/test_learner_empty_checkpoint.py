"""A learner that checkpoints before any transition arrived (it started before its actors, as under
compose): TorchRL refuses to dump a non-initialized storage, so the empty replay is written as a
marker; the checkpoint loads back and the resumed run trains."""

import json

import pytest
from test_replay import batch
from test_replay import cfg as replay_cfg
from test_serial import small_cfg

from lookout import checkpoint
from lookout.experiments.serial import run_serial
from lookout.learner.loop import Learner
from lookout.learner.replay import EMPTY_MARKER, Replay
from lookout.transport import LocalBus


def test_empty_replay_saves_and_loads(tmp_path):
    r = Replay(replay_cfg())
    r.save(tmp_path / "replay")  # raised "Cannot save a non-initialized storage." before
    assert (tmp_path / "replay" / EMPTY_MARKER).exists()
    r2 = Replay(replay_cfg())
    r2.load(tmp_path / "replay")
    assert len(r2) == 0 and r2.frames is None
    r2.insert(batch(0, [0, 1], [1, 2]))
    assert len(r2) == 2
    r2.save(tmp_path / "again")  # a filled replay dumps as before
    assert not (tmp_path / "again" / EMPTY_MARKER).exists()


@pytest.mark.timeout(120)
def test_learner_checkpoints_before_any_transition_and_resumes(tmp_path):
    cfg = small_cfg(tmp_path)
    first = Learner(cfg, LocalBus())
    path = first.save_checkpoint()  # no actor has published yet
    first.metrics.close()
    assert checkpoint.latest(cfg.run.run_dir) == path and (path / "replay" / EMPTY_MARKER).exists()

    resumed = run_serial(cfg.replace(**{"run.resume": True}))
    assert resumed.resumed_from == path
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert s["env_steps"] >= 600 and s["updates"] > 0
    assert s["transitions_published"] == s["transitions_accepted"] == len(resumed.replay) > 0
