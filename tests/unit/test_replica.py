"""``--id auto`` for replicas that share one command: LOOKOUT_ACTOR_ID, else the lowest id no live
process holds in the run dir (an flock per id), so two live actors never share an id, and the
id of a process that died, however it died, is free again."""

from __future__ import annotations

import argparse
import signal
import subprocess
import sys

import pytest

from lookout import replica


def test_parse_id():
    assert replica.parse_id("3") == 3 and replica.parse_id("auto") == "auto"
    for bad in ("-1", "x", "1.5"):
        with pytest.raises(argparse.ArgumentTypeError):
            replica.parse_id(bad)


def test_claims_are_distinct_and_released(tmp_path):
    a, b = replica.claim(tmp_path), replica.claim(tmp_path)
    assert (a.actor_id, b.actor_id) == (0, 1)
    assert sorted(p.name for p in (tmp_path / replica.IDS_DIR).iterdir()) == ["0.lock", "1.lock"]
    a.release()
    c = replica.claim(tmp_path)  # the lowest free one: a's
    assert c.actor_id == 0
    with pytest.raises(ValueError, match="all 2 actor ids"):
        replica.claim(tmp_path, limit=2)
    b.release()
    c.release()


def test_the_id_of_a_killed_process_is_free_again(tmp_path):
    held = replica.claim(tmp_path)  # id 0: held here
    child = subprocess.Popen(
        [
            sys.executable,
            "-c",
            f"from lookout import replica; c = replica.claim({str(tmp_path)!r}); print(c.actor_id, flush=True); input()",
        ],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert child.stdout.readline().strip() == "1"  # the child holds 1
        with pytest.raises(ValueError):
            replica.claim(tmp_path, limit=2)  # 0 and 1 both held
        child.send_signal(signal.SIGKILL)
        assert child.wait(timeout=20) == -signal.SIGKILL
        again = replica.claim(tmp_path, limit=2)  # the kernel dropped the dead child's lock
        assert again.actor_id == 1
        again.release()
    finally:
        if child.poll() is None:
            child.kill()
            child.wait(timeout=20)
        held.release()


def test_env_var_wins_and_errors_are_clear(tmp_path, monkeypatch):
    assert replica.resolve(4, tmp_path).actor_id == 4 and not (tmp_path / replica.IDS_DIR).exists()
    monkeypatch.setenv(replica.ACTOR_ID_ENV, "2")
    assert replica.resolve("auto", tmp_path).actor_id == 2
    monkeypatch.setenv(replica.ACTOR_ID_ENV, "two")
    with pytest.raises(ValueError, match=replica.ACTOR_ID_ENV):
        replica.resolve("auto", tmp_path)
    monkeypatch.delenv(replica.ACTOR_ID_ENV)
    with pytest.raises(ValueError, match="run.run_dir"):
        replica.resolve("auto", "")
    claim = replica.resolve("auto", tmp_path)
    assert claim.actor_id == 0 and claim.path == tmp_path / replica.IDS_DIR / "0.lock"
    claim.release()
