"""End to end: a short line-tracking training run -> lookout export -> lookout deploy --target-dir
-> the router and the pilot started from the installed unit files against the sim twin. The robot
drives along the line (odometry advances at the task's 0.3 m/s) and stops within the watchdog
timeout once the pilot is killed."""

from __future__ import annotations

import configparser
import json
import math
import shlex
import signal
import sys
import threading
import time
from pathlib import Path

import pytest

from lookout import cli, codec, keys
from lookout.config import RobotConfig
from lookout.messages import DriveState, PilotStatus
from lookout.procs import wait_for_endpoint
from lookout.transport import ZenohBus

from helpers import ANY_ENDPOINT, lookout_cmd, wait_until

RID = "e2e"


def unit_command(root: Path, name: str) -> tuple[list[str], dict[str, str], Path]:
    """(argv, environment, working dir) of an installed unit, with the robot's paths under ``root``
    and the robot's python replaced by this one."""
    cp = configparser.ConfigParser(strict=False, interpolation=None)
    cp.optionxform = str
    cp.read(root / "etc/systemd/system" / name)
    s = cp["Service"]
    python = s["ExecStart"].split()[0]

    def here(text: str) -> str:
        return text.replace("/opt/lookout", str(root / "opt/lookout")).replace(
            "/etc/lookout", str(root / "etc/lookout")
        )

    argv = [sys.executable if a == python else here(a) for a in shlex.split(s["ExecStart"])]
    env = {}
    for line in (root / "etc/systemd/system" / name).read_text().splitlines():
        if line.startswith("Environment="):
            k, _, v = line[len("Environment=") :].partition("=")
            env[k] = here(v)
    return argv, env, Path(here(s["WorkingDirectory"]))


@pytest.mark.slow
@pytest.mark.timeout(150)
def test_train_export_install_pilot_drives_the_sim_twin(procs, tmp_path):
    # --- a short training run on line tracking ---
    run_dir, bundle, root = tmp_path / "run", tmp_path / "bundle", tmp_path / "robot"
    train = procs.start(
        "train",
        lookout_cmd(
            "train",
            "--task",
            "line_tracking",
            "--env-steps",
            "1500",
            "--actors",
            "1",
            "--run-dir",
            str(run_dir),
            "--router",
            ANY_ENDPOINT,
            "--set",
            "actor.envs_per_actor=2",
            "--set",
            "learner.learning_starts=256",
            "--set",
            "learner.min_updates=20",  # ends on progress, not on the actor's speed next to the learner
            "--set",
            "learner.batch_size=32",
            "--set",
            "learner.samples_per_insert=2",
            "--set",
            "run.rerun=false",
            "--set",
            "actor.frame_interval_s=0",
        ),
    )
    assert train.wait(100) == 0, procs.log("train")[-3000:]
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["env_steps"] >= 1500 and summary["updates"] > 0, summary

    # --- export and install ---
    # (the CLI entry points, called in this process: the test already paid for importing torch)
    assert cli.main(["export", "--run-dir", str(run_dir), "--out", str(bundle)]) == 0
    manifest = json.loads((bundle / "manifest.json").read_text())
    assert manifest["policy_version"] == summary["policy_version"] and manifest["task"] == "line_tracking"
    assert cli.main(["deploy", "--bundle", str(bundle), "--target-dir", str(root), "--robot-id", RID]) == 0

    # --- the robot: router and pilot from the installed units, the sim twin as the hardware ---
    argv, env, cwd = unit_command(root, "lookout-router.service")
    ready = tmp_path / "router.endpoint"  # the installed router, on port 0, reports its port (lookout.procs)
    router = procs.start("router", [*argv, "--router", ANY_ENDPOINT, "--ready-file", str(ready)], env=env, cwd=cwd)
    ep = wait_for_endpoint(ready, router, 20)
    procs.start(
        "sim",
        lookout_cmd(
            "sim", "--robot-id", RID, "--router", ep, "--config", str(root / "etc/lookout/config.yaml"), "--seed", "5"
        ),
    )
    bus = ZenohBus(ep, timeout_s=20)
    lock = threading.Lock()
    states: list[DriveState] = []
    status: list[PilotStatus] = []

    def on_state(_k: str, data: bytes) -> None:
        with lock:
            states.append(codec.decode(data, DriveState, max_bytes=1 << 16))

    def on_status(_k: str, data: bytes) -> None:
        with lock:
            status.append(codec.decode(data, PilotStatus, max_bytes=1 << 16))

    try:
        bus.subscribe(keys.robot_state_drive(RID), on_state)
        bus.subscribe(keys.robot_pilot_status(RID), on_status)
        wait_until(lambda: len(states) > 5, 45, lambda: "the sim twin's drive state: " + procs.log("sim")[-2000:])
        argv, env, cwd = unit_command(root, "lookout-pilot.service")
        pilot = procs.start("pilot", [*argv, "--router", ep], env=env, cwd=cwd)
        wait_until(
            lambda: status and status[-1].state == "COMMANDING",
            40,
            lambda: "the pilot to command: " + procs.log("pilot")[-2000:],
        )
        # it runs the installed code, not this checkout
        installed = (root / "opt/lookout/current/src/lookout/deploy").resolve()  # the release `current` names
        assert f"code {installed})" in procs.log("pilot"), procs.log("pilot")[:1000]

        # --- it drives along the line: forward at the task's speed, odometry advancing (over 4 s of
        # the twin's state stamps, waited for, not slept) ---
        with lock:
            s0 = states[-1]

        def latest() -> DriveState | None:
            with lock:
                return states[-1] if states[-1].stamp >= s0.stamp + 4.0 else None

        s1 = wait_until(latest, 30, "4 s of the twin's drive state")
        with lock:
            recent = [s for s in states if s1.stamp - 1.0 < s.stamp <= s1.stamp]
        travelled = math.hypot(s1.x - s0.x, s1.y - s0.y)
        print(
            f"pilot drove {travelled:.2f} m in {s1.stamp - s0.stamp:.1f} s, "
            f"{status[-1].decisions} decisions, {status[-1].commands_sent} commands"
        )
        assert travelled > 0.6, (s0, s1)  # 0.3 m/s x 4 s = 1.2 m
        assert all(abs(s.linear - 0.3) < 0.06 for s in recent), recent
        assert status[-1].state == "COMMANDING" and status[-1].policy_version == manifest["policy_version"]

        # --- the pilot dies (no goodbye command): the twin's watchdog stops the robot ---
        killed = time.time()
        pilot.signal_group(signal.SIGKILL)
        pilot.wait(10)

        def after_kill() -> list[DriveState] | None:  # 1.5 s of the twin's state after the kill
            with lock:
                after = [s for s in states if s.stamp > killed]
            return after if after and after[-1].stamp >= killed + 1.5 else None

        after = wait_until(after_kill, 20, "1.5 s of drive state after the kill")
        # stopped = from the first sample on which the robot stays below 5 cm/s (the abrupt stop rocks
        # the body for a moment) and the odometry stands still
        moving = [i for i, s in enumerate(after) if abs(s.linear) >= 0.05]
        first_still = after[moving[-1] + 1 if moving else 0]
        took = first_still.stamp - killed
        print(
            f"drive stopped {took * 1000:.0f} ms after the pilot was killed "
            f"(watchdog {RobotConfig().watchdog_timeout_s * 1000:.0f} ms)"
        )
        assert took <= RobotConfig().watchdog_timeout_s + 0.4, [round(s.linear, 3) for s in after]
        tail = [s for s in after if s.stamp > after[-1].stamp - 0.5]
        assert math.hypot(tail[-1].x - tail[0].x, tail[-1].y - tail[0].y) < 0.01, tail
    finally:
        bus.close()
