"""``lookout deploy --host H --user U --bundle B``: put the policy on the robot.

Ships the bundle, the code and the robot's config over ssh/rsync, installs systemd units for a
local Zenoh router, the bridge, the camera and the pilot, and starts them. ``--dry-run`` prints
every step and does nothing; ``--target-dir DIR`` performs the same install into DIR standing in
for the robot's root (DIR/opt/lookout/..., DIR/etc/lookout/config.yaml,
DIR/etc/systemd/system/*.service) and only prints the commands it would run on the robot
(venv, systemctl) — it never runs systemctl on this host.

No secret goes along: the robot's config is the bundle's (credential-like fields blanked) with the
robot overrides, and everything staged is scanned for credential-like environment values first.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.metadata
import shlex
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from lookout import config as config_mod
from lookout.config import Config, TransportConfig
from lookout.deploy import bundle as B
from lookout.deploy.systemd import Unit, render

#: the runtime packages that install inside ``lookout`` (pyproject's package-dir)
RUNTIME_PACKAGES = ("actors", "learner", "envs", "bridge", "deploy")
REQUIREMENTS = "requirements.txt"
CONFIG_PATH = "/etc/lookout/config.yaml"
UNIT_DIR = "/etc/systemd/system"
UNITS = ("lookout-router.service", "lookout-bridge.service", "lookout-camera.service", "lookout-pilot.service")


@dataclass
class Step:
    """One step of the install: a command on this host (argv) or a local action (fn)."""

    what: str
    argv: list[str] | None = None
    fn: Callable[[], None] | None = None
    only_print: bool = False  # target-dir mode: what would run on the robot

    def show(self) -> str:
        how = shlex.join(self.argv) if self.argv else ""
        tag = "would run on the robot: " if self.only_print else ""
        return f"{self.what}" + (f"\n    {tag}{how}" if how else "")


@dataclass
class Plan:
    files: dict[str, Path] = field(default_factory=dict)  # robot path -> local source (file or folder)
    steps: list[Step] = field(default_factory=list)


def robot_config(bundle: Path, overrides: list[str], base: str | Path | None = None) -> Config:
    """The bundle's config (or ``base``) with the robot's overrides (``--set`` and the shortcuts, e.g.
    ``--robot-id``); the router endpoint is the robot's local one unless overridden (a training config
    points at the training router)."""
    sets = [f"transport.router_endpoint={TransportConfig().router_endpoint}"]
    cfg = config_mod.load(base or bundle / B.CONFIG, sets + overrides)
    clean, _ = B.scrub_config(cfg.to_dict())
    return config_mod.from_dict(clean).validate()


def units(cfg: Config, user: str) -> dict[str, str]:
    """unit file name -> text."""
    dc, rid = cfg.deploy, cfg.robot.robot_id
    py, conf = dc.python, ["--config", CONFIG_PATH]
    cli = [py, "-m", "lookout.cli"]
    router = "lookout-router.service"
    specs = [
        Unit(router, "Lookout Zenoh router (robot-local)", [*cli, "router", *conf], notify=False),
        # the bridge does not notify: deploy.status_watchdog pets systemd's watchdog while its status is fresh
        Unit(
            "lookout-bridge.service",
            "Lookout bridge: robot topics <-> CAN",
            [
                py,
                "-m",
                "lookout.deploy.status_watchdog",
                *conf,
                "--robot-id",
                rid,
                "--",
                *cli,
                "bridge",
                *conf,
                "--robot-id",
                rid,
            ],
            notify=True,
            after=(router,),
        ),
        Unit(
            "lookout-camera.service",
            "Lookout camera publisher",
            [*cli, "camera", *conf, "--robot-id", rid, "--device", shlex.quote(dc.camera_device)],
            notify=True,
            after=(router,),
        ),
        Unit(
            "lookout-pilot.service",
            "Lookout pilot: the exported policy",
            [*cli, "pilot", *conf, "--robot-id", rid, "--bundle", f"{dc.install_root}/bundle"],
            notify=True,
            after=(router, "lookout-bridge.service", "lookout-camera.service"),
        ),
    ]
    return {
        u.name: render(
            u, user=user, workdir=dc.install_root, pythonpath=f"{dc.install_root}/src", watchdog_sec=dc.watchdog_sec
        )
        for u in specs
    }


def stage(bundle: Path, cfg: Config, user: str, staging: Path) -> dict[str, Path]:
    """Write config and units into ``staging``; robot path -> local source for everything to ship."""
    install = cfg.deploy.install_root
    (staging / "units").mkdir(parents=True)
    (staging / "config.yaml").write_text(cfg.to_yaml())
    for name, text in units(cfg, user).items():
        (staging / "units" / name).write_text(text)
    (staging / REQUIREMENTS).write_text("\n".join(requirements()) + "\n")
    files: dict[str, Path] = {
        f"{install}/bundle": bundle,
        CONFIG_PATH: staging / "config.yaml",
        f"{install}/src/lookout": stage_code(staging / "src"),
        f"{install}/{REQUIREMENTS}": staging / REQUIREMENTS,
    }
    for name in UNITS:
        files[f"{UNIT_DIR}/{name}"] = staging / "units" / name
    return files


def stage_code(dst: Path) -> Path:
    """The ``lookout`` package in its installed layout (``lookout/``, ``lookout/actors/``, ...),
    copied from wherever this process imports it: a checkout, whose runtime folders sit beside
    ``lookout/`` and join it only through pyproject's package-dir, or an installed wheel."""
    import lookout

    root_src, root = Path(lookout.__file__).resolve().parent, dst / "lookout"
    _copy(root_src, root)
    for name in RUNTIME_PACKAGES:
        src = Path(importlib.import_module(f"lookout.{name}").__file__).resolve().parent
        if src != root_src / name:
            _copy(src, root / name)
    return root


def requirements() -> list[str]:
    """The run-time requirements of the installed ``lookout`` distribution (no extras)."""
    reqs = importlib.metadata.requires("lookout") or []
    return [r for r in reqs if "extra ==" not in r]


def _copy(src: Path, dst: Path) -> None:
    if src.is_dir():
        if dst.exists():
            shutil.rmtree(dst)
        shutil.copytree(src, dst, ignore=shutil.ignore_patterns("__pycache__", "*.pyc", ".*"))
    else:
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(src, dst)


def plan(bundle: Path, cfg: Config, user: str, staging: Path, host: str | None, target_dir: Path | None) -> Plan:
    install = cfg.deploy.install_root
    files = stage(bundle, cfg, user, staging)
    names = list(UNITS)
    venv = str(Path(cfg.deploy.python).parent.parent)
    remote_setup = (
        f"test -x {shlex.quote(cfg.deploy.python)} || python3 -m venv {shlex.quote(venv)}; "
        f"{shlex.quote(cfg.deploy.python)} -m pip install --quiet -r {shlex.quote(f'{install}/{REQUIREMENTS}')}"
    )
    start = f"sudo systemctl daemon-reload && sudo systemctl enable {' '.join(names)} && sudo systemctl restart {' '.join(names)}"
    p = Plan(files=files)
    if target_dir is not None:
        for robot_path, src in files.items():
            dst = target_dir / robot_path.lstrip("/")
            p.steps.append(Step(f"install {src} -> {dst}", fn=lambda s=src, d=dst: _copy(s, d)))
        p.steps.append(Step("python environment", ["sh", "-c", remote_setup], only_print=True))
        p.steps.append(Step("start the units", ["sh", "-c", start], only_print=True))
        return p
    dest = f"{user}@{host}"
    ssh = ["ssh", "-o", "BatchMode=yes", dest]
    p.steps.append(
        Step(
            "make the install folders",
            [*ssh, f"sudo mkdir -p {install} /etc/lookout && sudo chown {shlex.quote(user)} {install}"],
        )
    )
    for robot_path, src in files.items():
        srcs = f"{src}/" if src.is_dir() else str(src)
        sudo = [] if robot_path.startswith(install) else ["--rsync-path=sudo rsync"]
        excl = ["--exclude=__pycache__", "--exclude=*.pyc"] if src.is_dir() else []
        p.steps.append(
            Step(
                f"ship {src.name} -> {robot_path}",
                [
                    "rsync",
                    "-az",
                    "--mkpath",
                    "--delete",
                    *excl,
                    *sudo,
                    srcs,
                    f"{dest}:{robot_path}{'/' if src.is_dir() else ''}",
                ],
            )
        )
    p.steps.append(Step("python environment", [*ssh, remote_setup]))
    p.steps.append(Step("start the units", [*ssh, start]))
    return p


def run(p: Plan, dry_run: bool, out=None) -> int:
    out = out or sys.stdout
    for i, step in enumerate(p.steps, 1):
        print(f"[{i}/{len(p.steps)}] {step.show()}", file=out, flush=True)
        if dry_run or step.only_print:
            continue
        if step.fn is not None:
            step.fn()
        elif step.argv is not None:
            rc = subprocess.run(step.argv).returncode
            if rc != 0:
                print(f"lookout deploy: step {i} failed with exit code {rc}", file=out)
                return rc
    return 0


def main(argv: Sequence[str]) -> int:
    from lookout.flags import add_config_args, overrides_from_args

    p = argparse.ArgumentParser(
        prog="lookout deploy",
        description=__doc__.splitlines()[0]
        + " The config flags (--set, --robot-id, ...) override the bundle's config (or --config).",
    )
    p.add_argument("--host", help="the robot's hostname (ssh)")
    p.add_argument("--user", default="lookout", help="ssh user on the robot; the units run as this user")
    p.add_argument("--bundle", required=True, help="bundle folder written by lookout export")
    p.add_argument("--target-dir", help="install into this folder standing in for the robot's root")
    p.add_argument("--dry-run", action="store_true", help="print every step, do nothing")
    add_config_args(p)
    a = p.parse_args(list(argv))
    if not a.target_dir and not a.host:
        p.error("--host is required (or --target-dir for a local install)")
    bundle = Path(a.bundle)
    try:
        manifest = B.verify(bundle)
        cfg = robot_config(bundle, overrides_from_args(a), a.config)
    except (ValueError, config_mod.ConfigError) as e:
        print(f"lookout deploy: {e}", file=sys.stderr)
        return 2
    target = Path(a.target_dir).resolve() if a.target_dir else None
    print(
        f"deploy {manifest['task']} policy v{manifest['policy_version']} to "
        f"{target if target else f'{a.user}@{a.host}'} as robot {cfg.robot.robot_id}"
        + (" (dry run)" if a.dry_run else "")
    )
    with tempfile.TemporaryDirectory(prefix="lookout-deploy-") as tmp:
        the_plan = plan(bundle, cfg, a.user, Path(tmp), a.host, target)
        try:  # nothing credential-like leaves this host
            for src in the_plan.files.values():
                B.assert_no_secrets(src)
        except B.SecretError as e:
            print(f"lookout deploy: refused: {e}", file=sys.stderr)
            return 3
        return run(the_plan, a.dry_run)
