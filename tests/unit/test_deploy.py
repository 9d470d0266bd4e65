"""lookout deploy: --target-dir installs bundle, code, config and systemd units into a folder
standing in for the robot's root, --dry-run changes nothing, no secret goes along; sd_notify
reaches a NOTIFY_SOCKET; compose actor ids."""

from __future__ import annotations

import configparser
import os
import shutil
import socket
from pathlib import Path

import pytest
import torch

from lookout import config as config_mod
from lookout.deploy import bundle as B
from lookout.deploy import install
from lookout.deploy.systemd import Watchdog, sd_notify

from helpers import line_tracking_bundle, systemd_verify_problems

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def bundle(tmp_path_factory) -> Path:
    return line_tracking_bundle(tmp_path_factory.mktemp("b") / "bundle", 9)


def _units(root: Path) -> dict[str, configparser.ConfigParser]:
    out = {}
    for f in sorted((root / "etc/systemd/system").glob("*.service")):
        cp = configparser.ConfigParser(strict=False, interpolation=None)
        cp.optionxform = str  # keep key case
        cp.read_string(f.read_text())
        out[f.name] = cp
    return out


def test_target_dir_install(tmp_path, bundle, capsys):
    root = tmp_path / "robot"
    rc = install.main(
        [
            "--bundle",
            str(bundle),
            "--target-dir",
            str(root),
            "--robot-id",
            "rover7",
            "--user",
            "ops",
            "--set",
            "bridge.can_channel=can1",
        ]
    )
    assert rc == 0
    printed = capsys.readouterr().out
    # --- files where the robot expects them ---
    assert B.verify(root / "opt/lookout/current/bundle")["policy_version"] == 9
    assert (root / "opt/lookout/current").is_symlink()  # -> releases/<release>
    # the code in its installed layout, so PYTHONPATH=/opt/lookout/current/src imports lookout.<pkg>
    for pkg in ("", *install.RUNTIME_PACKAGES, "experiments"):
        assert (root / "opt/lookout/current/src/lookout" / pkg / "__init__.py").exists(), pkg
    assert (root / "opt/lookout/current/src/lookout/bridge/odrive_cansimple.dbc").exists()
    assert "torch==2.14.1" in (root / "opt/lookout/current/requirements.txt").read_text().split()
    assert not list((root / "opt/lookout/current/src").rglob("__pycache__"))
    cfg = config_mod.load(root / "etc/lookout/config.yaml", environ={})
    assert cfg.robot.robot_id == "rover7" and cfg.bridge.can_channel == "can1"
    assert cfg.transport.router_endpoint == "tcp/127.0.0.1:7447"  # the robot's own router, not training's
    assert cfg.env.task == "line_tracking"
    # --- units: restart policies, watchdog, the commands ---
    units = _units(root)
    assert set(units) == set(install.UNITS)
    for name, u in units.items():
        s = u["Service"]
        assert s["Restart"] == "on-failure" and s["User"] == "ops", name
        assert (
            s["Environment"] == "PYTHONUNBUFFERED=1" or "PYTHONPATH" in (root / "etc/systemd/system" / name).read_text()
        )
        argv = s["ExecStart"].split()
        if name == "lookout-bridge.service":  # under the status watchdog (the bridge does not notify)
            assert argv[:3] == ["/opt/lookout/venv/bin/python", "-m", "lookout.deploy.status_watchdog"]
            argv = argv[argv.index("--") + 1 :]
        assert argv[:3] == ["/opt/lookout/venv/bin/python", "-m", "lookout.cli"] and "--config" in argv
        assert argv[3] == name.split("-")[1].split(".")[0]  # lookout-<role>.service runs lookout <role>
    assert units["lookout-router.service"]["Service"]["Type"] == "simple"
    for name in ("lookout-pilot.service", "lookout-camera.service", "lookout-bridge.service"):
        s = units[name]["Service"]
        assert s["Type"] == "notify" and float(s["WatchdogSec"]) == cfg.deploy.watchdog_sec
    pilot = units["lookout-pilot.service"]["Service"]["ExecStart"].split()
    assert pilot[pilot.index("--bundle") + 1] == "/opt/lookout/current/bundle"
    assert pilot[pilot.index("--robot-id") + 1] == "rover7"
    # --- systemctl is printed, never run here ---
    assert "would run on the robot: sh -c 'sudo systemctl daemon-reload" in printed


def test_dry_run_changes_nothing_and_prints_every_step(tmp_path, bundle, capsys):
    root = tmp_path / "robot"
    assert install.main(["--bundle", str(bundle), "--target-dir", str(root), "--dry-run"]) == 0
    assert not root.exists()
    capsys.readouterr()
    assert install.main(["--bundle", str(bundle), "--host", "robot-host", "--user", "ops", "--dry-run"]) == 0
    out = capsys.readouterr().out
    steps = [line for line in out.splitlines() if line.startswith("[")]
    # mkdir, bundle, config, code, requirements, units (into the release), venv, switch, start
    assert len(steps) == 1 + 5 + 3
    assert "rsync -az --mkpath --delete" in out and "ops@robot-host:/opt/lookout/releases/" in out
    assert "/units/" in out and "mv -T current.new current" in out
    assert "sudo systemctl enable" in out


def test_no_secret_goes_to_the_robot(tmp_path, bundle, monkeypatch, capsys):
    secret = "s3cr3t-deploy-value"
    monkeypatch.setenv("ROBOT_DB_PASSWORD", secret)
    root = tmp_path / "robot"
    assert (
        install.main(
            ["--bundle", str(bundle), "--target-dir", str(root), "--set", f"bridge.can_channel=can0?token={secret}"]
        )
        == 0
    )
    for f in root.rglob("*"):
        if f.is_file():
            assert secret.encode() not in f.read_bytes(), f
    assert config_mod.load(root / "etc/lookout/config.yaml", environ={}).bridge.can_channel == ""  # blanked
    # a bundle that carries a credential-like env value is refused before anything is copied
    bad = tmp_path / "bad"
    shutil.copytree(bundle, bad)
    (bad / "extra.txt").write_text(secret)
    root2 = tmp_path / "robot2"
    assert install.main(["--bundle", str(bad), "--target-dir", str(root2)]) == 3
    assert not root2.exists()


def test_sd_notify_reaches_the_notify_socket(tmp_path, monkeypatch):
    path = str(tmp_path / "notify.sock")
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as srv:
        srv.bind(path)
        srv.settimeout(2)
        monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
        assert sd_notify("READY=1") is False  # not under systemd: a no-op
        monkeypatch.setenv("NOTIFY_SOCKET", path)
        monkeypatch.setenv("WATCHDOG_USEC", "2000000")
        wd = Watchdog()
        assert wd.interval == pytest.approx(1.0)
        wd.ready("up")
        assert srv.recv(256) == b"READY=1\nSTATUS=up"
        wd()
        wd()  # within the interval: sent once
        assert srv.recv(256) == b"WATCHDOG=1"
        srv.settimeout(0.2)
        with pytest.raises(socket.timeout):
            srv.recv(256)


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed")
def test_units_pass_systemd_analyze_verify(tmp_path, bundle):
    root = tmp_path / "robot"
    assert install.main(["--bundle", str(bundle), "--target-dir", str(root)]) == 0
    units = sorted(str(p) for p in (root / "etc/systemd/system").glob("*.service"))
    problems = systemd_verify_problems(units)
    assert not problems, problems


def _fake_tools(bin_dir: Path, log: Path, fail_on: str = "") -> None:
    """ssh and rsync stand-ins that record their argv (and fail when it contains ``fail_on``)."""
    bin_dir.mkdir()
    for tool in ("ssh", "rsync"):
        script = bin_dir / tool
        script.write_text(
            f'#!/bin/sh\necho {tool} "$@" >> {log}\n'
            + (f'case "$*" in *{fail_on}*) exit 7;; esac\n' if fail_on else "")
            + "exit 0\n"
        )
        script.chmod(0o755)


def test_remote_deploy_runs_each_step_in_order_and_stops_at_a_failure(tmp_path, bundle, monkeypatch, capsys):
    log = tmp_path / "calls.log"
    _fake_tools(tmp_path / "bin", log)
    monkeypatch.setenv("PATH", f"{tmp_path / 'bin'}:{os.environ['PATH']}")
    assert install.main(["--bundle", str(bundle), "--host", "robot-host", "--user", "ops"]) == 0
    calls = log.read_text().splitlines()
    assert calls[0].startswith("ssh -o BatchMode=yes ops@robot-host sudo mkdir -p /opt/lookout")
    # bundle, config, the code, its requirements, the units (into the release), then switch and start
    assert sum(c.startswith("rsync ") for c in calls) == 5
    assert "pip install" in calls[-3] and "mv -T current.new current" in calls[-2]
    assert "systemctl restart" in calls[-1]
    # a failing step stops the deploy with its exit code: nothing is started
    log.unlink()
    shutil.rmtree(tmp_path / "bin")
    _fake_tools(tmp_path / "bin", log, fail_on="/src/lookout/")
    assert install.main(["--bundle", str(bundle), "--host", "robot-host", "--user", "ops"]) == 7
    assert "failed with exit code 7" in capsys.readouterr().out
    assert not any("systemctl" in c or "mv -T" in c for c in log.read_text().splitlines())
