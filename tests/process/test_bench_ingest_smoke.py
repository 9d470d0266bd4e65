"""lookout bench ingest, one tiny run as real processes: a recorded actor's batches replayed by two
synthetic actors through a router into ``lookout learner``, which accepts them all (re-stamped
seq and frame ids pass its checks), rejects none and loses none."""

from __future__ import annotations

import json

import psutil
import pytest

from helpers import lookout_cmd, wait_until

pytestmark = [pytest.mark.timeout(150), pytest.mark.slow]


def test_two_synthetic_actors_feed_a_learner(procs, tmp_path):
    out, work = tmp_path / "ingest.json", tmp_path / "work"
    bench = procs.start(
        "bench",
        lookout_cmd(
            "bench",
            "ingest",
            "--k",
            "2",
            "--rates",
            "500",
            "--window-s",
            "3",
            "--warmup-s",
            "1",
            "--profile-s",
            "0",
            "--record-batches",
            "20",  # shorter than the run: the generators go round the recording, frame ids shifted
            "--workdir",
            str(work),
            "--json",
            str(out),
        ),
    )
    wait_until(lambda: bench.poll() is not None, 120, lambda: "the bench to finish:\n" + bench.log()[-3000:])
    assert bench.returncode == 0, bench.log()[-3000:]
    result = json.loads(out.read_text())
    (row,) = result["rows"]
    assert row["k"] == 2 and row["target_per_s"] == 500
    assert row["accepted_per_s"] > 0, row
    assert row["rejected"] == 0 and row["messages_rejected"] == 0, row
    assert row["seq_gaps"] == 0, row
    assert result["lost_after_drain"] == {"2": 0}
    # the batches it replayed went round the recording at least once
    assert row["replay_size"] > 20 * result["recording"]["transitions_per_batch"], row
    # the bench stopped what it started: no learner, router or synthetic actor outlives it
    left = [
        p.info["cmdline"] for p in psutil.process_iter(["cmdline"]) if str(work) in " ".join(p.info["cmdline"] or [])
    ]
    assert not left, left
