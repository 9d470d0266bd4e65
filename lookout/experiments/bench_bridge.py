"""``lookout bench bridge``: command-to-frame latency at 100 Hz, watchdog stop time, frames lost at
1 kHz, over python-can's virtual bus with the emulated axes and a real Zenoh router.

Everything but the router runs in this one process (the virtual bus is in-process): the pilot's
Zenoh client, the bridge loop, the emulator and a spy on the bus that timestamps every frame.
Each command carries a unique speed, so its frame is found on the bus by value; the acceleration
limit is lifted for the bench so a frame carries the commanded value at once.
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
import time
from collections.abc import Sequence

from lookout.bridge.testing import Rig
from lookout.procs import Group, start_router
from lookout.transport import ZenohBus

TAU = 2 * math.pi


def _percentile(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, max(0, math.ceil(q / 100 * len(s)) - 1))]


def _left_frames(rig: Rig, since: float) -> list[tuple[float, float]]:
    """(timestamp, wheel rad/s) of left-wheel velocity frames after ``since``."""
    return [(t, s["Input_Vel"] * TAU) for t, s in rig.sent("left", "Set_Input_Vel", since)]


def _paced(n: int, rate_hz: float, send) -> list[float]:  # type: ignore[no-untyped-def]
    """Call ``send(i)`` n times at ``rate_hz``; returns the wall time of each call."""
    stamps = []
    start = time.perf_counter()
    for i in range(n):
        due = start + i / rate_hz
        while (lag := due - time.perf_counter()) > 0:
            time.sleep(min(lag, 0.0005) if lag < 0.002 else lag - 0.001)
        stamps.append(time.time())
        send(i)
    return stamps


def _match(frames: list[tuple[float, float]], values: list[float], stamps: list[float]) -> list[float | None]:
    """For each command i (value, stamp), the time of the first frame after its stamp carrying it."""
    first: dict[int, float] = {}
    step = values[1] - values[0] if len(values) > 1 else 1.0
    for t, v in frames:
        i = round((v - values[0]) / step)
        if 0 <= i < len(values) and abs(values[i] - v) < step / 4 and i not in first and t >= stamps[i]:
            first[i] = t
    return [first.get(i) for i in range(len(values))]


def main(argv: Sequence[str]) -> int:
    p = argparse.ArgumentParser(prog="lookout bench bridge")
    p.add_argument("--json", help="also write the figures here")
    p.add_argument("--duration", type=float, default=30.0, help="seconds of the 1 kHz run")
    p.add_argument("--latency-commands", type=int, default=1000, help="commands of the 100 Hz latency run")
    args = p.parse_args(list(argv))

    procs = Group(tempfile.mkdtemp(prefix="lookout-bench-bridge-"))
    rig = None
    try:
        _, endpoint = start_router(procs)
        zb, client = ZenohBus(endpoint, timeout_s=20), ZenohBus(endpoint, timeout_s=20)
        rig = Rig({"robot.max_wheel_accel_rps2": 1e6}, zbus=zb, client=client)
        rig.activate()
        r = rig.cfg.robot
        # --- 100 Hz: command-to-frame latency ---
        n = args.latency_commands
        lin = [0.1 + 0.5 * i / n for i in range(n)]
        wheel = [v / r.wheel_radius_m for v in lin]
        t0 = time.time()
        stamps = _paced(n, 100.0, lambda i: rig.drive(lin[i]))
        time.sleep(0.05)
        hits = _match(_left_frames(rig, t0), wheel, stamps)
        lat = [(h - s) * 1e3 for h, s in zip(hits, stamps) if h is not None]
        # --- watchdog: last command -> zero-velocity frame ---
        time.sleep(r.watchdog_timeout_s + 0.2)
        zeros = [t for t, v in _left_frames(rig, stamps[-1]) if v == 0.0]
        watchdog_stop_ms = (zeros[0] - stamps[-1]) * 1e3 if zeros else float("nan")
        # --- 1 kHz for the duration: frames lost ---
        n2 = int(args.duration * 1000)
        lin2 = [-0.9 + 1.8 * i / n2 for i in range(n2)]
        wheel2 = [v / r.wheel_radius_m for v in lin2]
        sent0 = rig.bridge.counters.frames_sent
        t1 = time.time()
        stamps2 = _paced(n2, 1000.0, lambda i: rig.drive(lin2[i]))
        rig.wait(lambda: rig.bridge.counters.commands.accepted >= n + n2, timeout=10, what="the last commands")
        time.sleep(0.1)
        frames_sent = rig.bridge.counters.frames_sent - sent0
        hits2 = _match(_left_frames(rig, t1), wheel2, stamps2)
        lost = sum(h is None for h in hits2)
        achieved = n2 / (stamps2[-1] - stamps2[0]) if n2 > 1 else 0.0
        fig = {
            "latency_ms_p50": round(_percentile(lat, 50), 3) if lat else None,
            "latency_ms_p99": round(_percentile(lat, 99), 3) if lat else None,
            "latency_commands": n,
            "latency_matched": len(lat),
            "watchdog_timeout_ms": round(r.watchdog_timeout_s * 1e3, 3),
            "watchdog_stop_ms": round(watchdog_stop_ms, 3),
            "control_period_ms": rig.cfg.bridge.control_period_s * 1e3,
            "commands_1khz": n2,
            "achieved_rate_hz": round(achieved, 1),
            "duration_s": args.duration,
            "frames_sent": frames_sent,
            "frames_lost": lost,
            "commands_rejected": rig.bridge.counters.commands.rejected,
        }
    finally:
        if rig is not None:
            rig.close()
            rig.zbus.close()
            rig.client.close()
        procs.close()
    print("bridge bench (virtual CAN, emulated axes, Zenoh router on loopback, one process):")
    for k, v in fig.items():
        print(f"  {k:22s} {v}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(fig, f, indent=2)
    return 0
