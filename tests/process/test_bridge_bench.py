"""``lookout bench bridge`` end to end, shortened: it runs and writes the documented figures."""

from __future__ import annotations

import json

import pytest

from helpers import lookout_cmd


@pytest.mark.timeout(90)
def test_bridge_bench_writes_its_figures(procs, tmp_path):
    out = tmp_path / "bench.json"
    # in the test's process group: the bench and the router it starts are killed even on a timeout
    bench = procs.start(
        "bench", lookout_cmd("bench", "bridge", "--duration", "1", "--latency-commands", "100", "--json", str(out))
    )
    assert bench.wait(80) == 0, procs.log("bench")[-3000:]
    fig = json.loads(out.read_text())
    for key in (
        "latency_ms_p50",
        "latency_ms_p99",
        "watchdog_timeout_ms",
        "watchdog_stop_ms",
        "frames_sent",
        "frames_lost",
    ):
        assert key in fig
    # how fast is the bench's to say (docs/bridge.md); the test checks what it measured is sane
    assert 0 < fig["latency_ms_p50"] <= fig["latency_ms_p99"]
    assert fig["watchdog_timeout_ms"] == 250.0
    # the watchdog never fires early, and it does fire (a loose bound: a loaded machine is slow)
    assert 250.0 <= fig["watchdog_stop_ms"] < 250.0 + 1000.0
    assert fig["frames_sent"] >= 2000 and fig["frames_lost"] == 0
