"""``lookout deploy --host H --user U --bundle B``: put the policy on the robot.

Ships the bundle, the code, the robot's config and its systemd units (a local Zenoh router, the
bridge, the camera, the pilot) over ssh/rsync into a new release folder, switches the ``current``
symlink to it with one atomic rename, installs the units and starts them. The units reach
everything through ``current``, so a transfer that fails stops before the switch and the robot
keeps running the release it had. Robot layout (``RELEASE``: ``<UTC time>-v<policy version>``)::

    /opt/lookout/releases/RELEASE/   bundle/, src/lookout/, config.yaml, requirements.txt, units/
    /opt/lookout/current             -> releases/RELEASE (relative symlink; the newest --keep kept)
    /opt/lookout/venv/               the units' python, shared by the releases
    /etc/lookout/config.yaml         -> ../../opt/lookout/current/config.yaml
    /etc/lookout/secrets/            --secrets only: the robot's credentials (0700, files 0600)
    /etc/systemd/system/lookout-*.service

``--secrets DIR`` (a ``lookout secrets init`` dir) ships only the robot identities' certificates
(:func:`lookout.auth.robot_mount_files`: never ``ca.key``, no operator, learner or actor key) and
sets the robot's ``security.secrets_dir``, so every unit speaks mutual TLS; without it the robot
runs without authentication and its router stays on loopback. ``--dry-run`` prints every step
and does nothing; ``--target-dir DIR`` performs the same install into DIR standing in for the
robot's root and only prints the commands it would run on the robot (venv, systemctl);
``--remote-root DIR`` puts every robot path under DIR on the host (a stand-in root reached over
real ssh, as in tests/process/test_deploy_ssh.py).

No other secret goes along: the robot's config is the bundle's (credential-like fields blanked)
with the robot overrides, and everything staged outside the credentials is scanned for
credential-like environment values, for the secrets dir's keys and for PEM private keys first.
"""

from __future__ import annotations

import argparse
import datetime
import importlib
import importlib.metadata
import os
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from lookout import auth
from lookout import config as config_mod
from lookout.config import Config, TransportConfig
from lookout.deploy import bundle as B
from lookout.deploy.systemd import Unit, render

#: the runtime packages that install inside ``lookout`` (pyproject's package-dir)
RUNTIME_PACKAGES = ("actors", "learner", "envs", "bridge", "deploy")
REQUIREMENTS = "requirements.txt"
CONFIG_PATH = "/etc/lookout/config.yaml"
SECRETS_PATH = "/etc/lookout/secrets"
UNIT_DIR = "/etc/systemd/system"
UNITS = ("lookout-router.service", "lookout-bridge.service", "lookout-camera.service", "lookout-pilot.service")
RELEASES = "releases"
CURRENT = "current"
KEEP = 3  # releases kept on the robot (the current one always): a quick way back by hand
_RELEASE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,99}$")
_PRIVATE_KEY = re.compile(rb"-----BEGIN [A-Z ]*PRIVATE KEY-----")


@dataclass
class Step:
    """One step of the install: a command on this host (argv) or a local action (fn)."""

    what: str
    argv: list[str] | None = None
    fn: Callable[[], None] | None = None
    only_print: bool = False  # target-dir mode, --no-start, --skip-python: what would run on the robot

    def show(self) -> str:
        how = shlex.join(self.argv) if self.argv else ""
        tag = "would run on the robot: " if self.only_print else ""
        return f"{self.what}" + (f"\n    {tag}{how}" if how else "")


@dataclass
class Plan:
    files: dict[str, Path] = field(default_factory=dict)  # robot path -> local source (file or folder)
    secrets: Path | None = None  # the staged robot credentials (-> SECRETS_PATH), the one place keys may be
    release: str = ""
    steps: list[Step] = field(default_factory=list)


@dataclass
class Options:
    """Where and how to install (the flags of ``lookout deploy`` beyond bundle and config)."""

    user: str = "lookout"
    host: str | None = None
    target_dir: Path | None = None
    remote_root: str = ""  # every robot path goes under this folder on the host
    sudo: bool = True
    ssh_port: int | None = None
    ssh_key: str = ""
    ssh_options: list[str] = field(default_factory=list)
    rsync_path: str = ""  # the rsync program on the robot
    secrets: Path | None = None
    skip_python: bool = False
    start: bool = True
    keep: int = KEEP
    release: str = ""

    def ssh_argv(self) -> list[str]:
        """ssh and its options, without the destination."""
        argv = ["ssh", "-o", "BatchMode=yes"]
        if self.ssh_port is not None:
            argv += ["-p", str(self.ssh_port)]
        if self.ssh_key:
            argv += ["-i", self.ssh_key, "-o", "IdentitiesOnly=yes"]
        for o in self.ssh_options:
            argv += ["-o", o]
        return argv


def robot_config(bundle: Path, overrides: list[str], base: str | Path | None = None, secrets: bool = False) -> Config:
    """The bundle's config (or ``base``) with the robot's overrides (``--set`` and the shortcuts, e.g.
    ``--robot-id``); the router endpoint is the robot's local one unless overridden (a training config
    points at the training router). Each unit presents its command's own identity; with ``secrets``
    they take their certificates from :data:`SECRETS_PATH` (set after the scrub, which blanks any
    ``secrets_dir`` a config brings along)."""
    sets = [f"transport.router_endpoint={TransportConfig().router_endpoint}"]
    cfg = config_mod.load(base or bundle / B.CONFIG, sets + overrides)
    clean, _ = B.scrub_config(cfg.to_dict())
    clean["security"]["secrets_dir"] = SECRETS_PATH if secrets else ""
    clean["security"]["identity"] = ""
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
            [*cli, "pilot", *conf, "--robot-id", rid, "--bundle", f"{dc.install_root}/{CURRENT}/bundle"],
            notify=True,
            after=(router, "lookout-bridge.service", "lookout-camera.service"),
        ),
    ]
    return {
        u.name: render(
            u,
            user=user,
            workdir=dc.install_root,
            pythonpath=f"{dc.install_root}/{CURRENT}/src",
            watchdog_sec=dc.watchdog_sec,
        )
        for u in specs
    }


def release_name(policy_version: int, now: datetime.datetime | None = None) -> str:
    """``<UTC time to the millisecond>-v<policy version>``: names sort in deploy order."""
    now = now or datetime.datetime.now(datetime.UTC)
    return f"{now:%Y%m%dT%H%M%S}.{now.microsecond // 1000:03d}Z-v{int(policy_version)}"


def release_dir(cfg: Config, release: str) -> str:
    return f"{cfg.deploy.install_root}/{RELEASES}/{release}"


def stage(bundle: Path, cfg: Config, user: str, staging: Path, release: str) -> dict[str, Path]:
    """Write config and units into ``staging``; robot path -> local source for everything to ship
    into the release folder."""
    rel = release_dir(cfg, release)
    (staging / "units").mkdir(parents=True)
    (staging / "config.yaml").write_text(cfg.to_yaml())
    for name, text in units(cfg, user).items():
        (staging / "units" / name).write_text(text)
    (staging / REQUIREMENTS).write_text("\n".join(requirements()) + "\n")
    return {
        f"{rel}/bundle": bundle,
        f"{rel}/config.yaml": staging / "config.yaml",
        f"{rel}/src/lookout": stage_code(staging / "src"),
        f"{rel}/{REQUIREMENTS}": staging / REQUIREMENTS,
        f"{rel}/units": staging / "units",
    }


def stage_secrets(secrets_dir: Path, staging: Path) -> Path:
    """A folder (0700) holding copies (0600) of only the robot's files of ``secrets_dir``."""
    out = staging / "secrets"
    auth.copy_private(secrets_dir, auth.robot_mount_files(auth.identities(secrets_dir)), out)
    return out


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


def activate_script(cfg: Config, release: str, root: str = "", sudo: bool = True, keep: int = KEEP) -> str:
    """The shell script, run on the robot once the release is complete, that makes it the running
    one: ``current`` -> the release by an atomic rename (``ln -s`` to a new name, ``mv -T`` over
    the old link), ``/etc/lookout/config.yaml`` -> ``current/config.yaml`` the same way, the units
    copied into place, and the releases beyond the newest ``keep`` removed (never the new one).
    Both links are relative, so the tree works under a stand-in root too. ``root`` prefixes every
    robot path."""
    q, s = shlex.quote, "sudo " if sudo else ""
    install = cfg.deploy.install_root
    rel, etc, conf = f"{RELEASES}/{release}", root + os.path.dirname(CONFIG_PATH), root + CONFIG_PATH
    link = os.path.relpath(f"{install}/{CURRENT}/config.yaml", os.path.dirname(CONFIG_PATH))
    return "; ".join(  # one line: a log line per command on the robot, and any login shell
        [
            "set -e",
            f"cd {q(root + install)}",
            # separate commands: set -e does not stop at a failure inside an && list
            f"test -s {q(rel)}/bundle/{B.MANIFEST}",
            f"test -s {q(rel)}/config.yaml",
            f"ln -sfn {q(rel)} {CURRENT}.new",
            f"mv -T {CURRENT}.new {CURRENT}",
            f"{s}mkdir -p {q(etc)} {q(root + UNIT_DIR)}",
            f"{s}ln -sfn {q(link)} {q(conf + '.new')}",
            f"{s}mv -T {q(conf + '.new')} {q(conf)}",
            f"{s}install -m 0644 {q(rel)}/units/*.service {q(root + UNIT_DIR)}/",
            f"ls -1 {RELEASES} | sort -r | tail -n +{keep + 1} | while IFS= read -r r; do "
            f'if [ "$r" != {q(release)} ]; then rm -rf -- "{RELEASES}/$r"; fi; done',
        ]
    )


def plan(bundle: Path, cfg: Config, opts: Options, staging: Path, policy_version: int = 0) -> Plan:
    install, user, q = cfg.deploy.install_root, opts.user, shlex.quote
    release = opts.release or release_name(policy_version)
    p = Plan(files=stage(bundle, cfg, user, staging, release), release=release)
    if opts.secrets is not None:
        p.secrets = stage_secrets(opts.secrets, staging)
    names = " ".join(UNITS)
    local = opts.target_dir is not None
    # target-dir: files under DIR, robot commands with the robot's own paths; remote: under --remote-root
    root = str(opts.target_dir) if local else opts.remote_root
    cmd_root = "" if local else opts.remote_root
    s = "sudo " if opts.sudo else ""
    py, rel = cmd_root + cfg.deploy.python, cmd_root + release_dir(cfg, release)
    venv = str(Path(py).parent.parent)
    remote_setup = (
        f"test -x {q(py)} || python3 -m venv {q(venv)}; {q(py)} -m pip install --quiet -r {q(f'{rel}/{REQUIREMENTS}')}"
    )
    start = f"{s}systemctl daemon-reload && {s}systemctl enable {names} && {s}systemctl restart {names}"
    python_step = "python environment" + (" (--skip-python: not run)" if opts.skip_python else "")
    start_step = "start the units" + ("" if opts.start else " (--no-start: not run)")
    activate = activate_script(cfg, release, root, sudo=opts.sudo and not local, keep=opts.keep)
    if local:
        assert opts.target_dir is not None
        tdir = opts.target_dir

        def make_release() -> None:
            (tdir / release_dir(cfg, release).lstrip("/")).mkdir(parents=True)  # a new release, never an old one

        p.steps.append(Step(f"make the release folder {release_dir(cfg, release)}", fn=make_release))
        for robot_path, src in p.files.items():
            dst = tdir / robot_path.lstrip("/")
            p.steps.append(Step(f"install {src} -> {dst}", fn=lambda s_=src, d=dst: _copy(s_, d)))
        if p.secrets is not None:
            dst = tdir / SECRETS_PATH.lstrip("/")
            staged = p.secrets
            p.steps.append(
                Step(
                    f"install the robot's credentials -> {dst}",
                    fn=lambda d=dst: auth.copy_private(staged, sorted(f.name for f in staged.iterdir()), d),
                )
            )
            p.steps.append(
                Step("own the credentials", ["sh", "-c", f"sudo chown -R {q(user)} {SECRETS_PATH}"], only_print=True)
            )
        p.steps.append(Step(python_step, ["sh", "-c", remote_setup], only_print=True))
        p.steps.append(Step(f"switch {install}/{CURRENT} to {release}", ["sh", "-c", activate]))
        p.steps.append(Step(start_step, ["sh", "-c", start], only_print=True))
        return p
    dest = f"{user}@{opts.host}"
    ssh = [*opts.ssh_argv(), dest]
    # no owner / group from this host: what arrives belongs to the ssh user, who runs the units
    rsync = ["rsync", "-az", "--mkpath", "--delete", "--no-owner", "--no-group", "-e", shlex.join(opts.ssh_argv())]
    if opts.rsync_path:
        rsync.append(f"--rsync-path={opts.rsync_path}")
    inst, sec = q(root + install), q(root + SECRETS_PATH)
    mkdir = (
        f"{s}mkdir -p {inst}/{RELEASES} {q(root + os.path.dirname(CONFIG_PATH))} && "
        f"{s}chown {q(user)} {inst} {inst}/{RELEASES}"
    )
    if p.secrets is not None:  # the unit user's own, so rsync writes into it as that user
        mkdir += f" && {s}mkdir -p {sec} && {s}chown -R {q(user)} {sec} && {s}chmod 0700 {sec}"
    mkdir += f" && mkdir {q(root + release_dir(cfg, release))}"  # a new release, never an old one
    p.steps.append(Step("make the install folders and the release folder", [*ssh, mkdir]))
    for robot_path, src in p.files.items():
        srcs = f"{src}/" if src.is_dir() else str(src)
        excl = ["--exclude=__pycache__", "--exclude=*.pyc"] if src.is_dir() else []
        p.steps.append(
            Step(
                f"ship {src.name} -> {robot_path}",
                [*rsync, *excl, srcs, f"{dest}:{root}{robot_path}{'/' if src.is_dir() else ''}"],
            )
        )
    if p.secrets is not None:
        p.steps.append(
            Step(
                f"ship the robot's credentials -> {SECRETS_PATH}",
                [*rsync, "--chmod=D0700,F0600", f"{p.secrets}/", f"{dest}:{root}{SECRETS_PATH}/"],
            )
        )
    p.steps.append(Step(python_step, [*ssh, remote_setup], only_print=opts.skip_python))
    p.steps.append(Step(f"switch {install}/{CURRENT} to {release}", [*ssh, f"sh -c {q(activate)}"]))
    p.steps.append(Step(start_step, [*ssh, start], only_print=not opts.start))
    return p


def run(p: Plan, dry_run: bool, out=None) -> int:
    out = out or sys.stdout
    for i, step in enumerate(p.steps, 1):
        print(f"[{i}/{len(p.steps)}] {step.show()}", file=out, flush=True)
        if dry_run or step.only_print:
            continue
        if step.fn is not None:
            try:
                step.fn()
            except OSError as e:
                print(f"lookout deploy: step {i} failed: {e}", file=out)
                return 1
        elif step.argv is not None:
            rc = subprocess.run(step.argv).returncode
            if rc != 0:
                print(f"lookout deploy: step {i} failed with exit code {rc}", file=out)
                return rc
    return 0


def check_no_secrets(p: Plan, secrets_dir: Path | None, environ: dict[str, str] | None = None) -> None:
    """SecretError when anything to ship besides the staged credentials holds a credential-like env
    value, the content of a key from the secrets dir (``ca.key`` included), or any PEM private key."""
    values = dict(os.environ if environ is None else environ)
    if secrets_dir is not None:
        for key in sorted(secrets_dir.rglob("*.key")):  # the name marks them as secrets for the scan
            values[f"secrets_key:{key.relative_to(secrets_dir)}"] = key.read_text(errors="replace").strip()
    for src in p.files.values():
        B.assert_no_secrets(src, values)
        for path in [src] if src.is_file() else sorted(src.rglob("*")):
            if path.is_file() and "__pycache__" not in path.parts and _PRIVATE_KEY.search(path.read_bytes()):
                raise B.SecretError(f"{path} contains a private key (credentials go only through --secrets)")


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
    p.add_argument("--remote-root", default="", help="put every robot path under this folder on the host")
    p.add_argument("--no-sudo", action="store_true", help="run the robot's commands without sudo")
    p.add_argument("--ssh-port", type=int, help="the robot's ssh port")
    p.add_argument("--ssh-key", default="", help="the ssh identity file (IdentitiesOnly)")
    p.add_argument("--ssh-option", action="append", default=[], metavar="OPT", help="an ssh -o option (repeatable)")
    p.add_argument("--rsync-path", default="", help="the rsync program on the robot")
    p.add_argument("--skip-python", action="store_true", help="leave the robot's venv as it is (print its step)")
    p.add_argument("--no-start", action="store_true", help="install, but do not run systemctl (print it)")
    p.add_argument("--keep", type=int, default=KEEP, help=f"releases kept on the robot (default {KEEP})")
    p.add_argument("--release", default="", help="the release folder's name (default <UTC time>-v<policy version>)")
    add_config_args(p)
    for action in p._actions:  # the shared --secrets shortcut means more here
        if action.dest == "secrets":
            action.help = (
                "a `lookout secrets init` dir: ship the robot identities' certificates (never ca.key) to "
                f"{SECRETS_PATH} and run every unit with mutual TLS (default: no authentication, router on loopback)"
            )
    a = p.parse_args(list(argv))
    if not a.target_dir and not a.host:
        p.error("--host is required (or --target-dir for a local install)")
    if a.target_dir and a.remote_root:
        p.error("--remote-root is for a remote install; --target-dir already is the robot's root")
    if a.remote_root and not a.remote_root.startswith("/"):
        p.error(f"--remote-root {a.remote_root!r} must be an absolute path")
    if a.keep < 1:
        p.error(f"--keep {a.keep}: at least 1 (the current release)")
    if a.release and (not _RELEASE.match(a.release) or a.release in (CURRENT, "..")):
        p.error(f"--release {a.release!r}: letters, digits, '.', '_' and '-' only")
    if a.ssh_port is not None and not 0 < a.ssh_port < 65536:
        p.error(f"--ssh-port {a.ssh_port}: not a port")
    bundle = Path(a.bundle)
    secrets = Path(a.secrets) if a.secrets else None
    try:
        manifest = B.verify(bundle)
        cfg = robot_config(bundle, overrides_from_args(a), a.config, secrets=secrets is not None)
        if secrets is not None:
            robot_ids = [f[:-4] for f in auth.robot_mount_files(auth.identities(secrets)) if f.endswith(".key")]
        elif not auth.is_loopback(cfg.transport.router_endpoint) and not cfg.security.insecure:
            raise ValueError(
                f"the robot's router would listen on {cfg.transport.router_endpoint} without authentication "
                "and refuse to start: pass --secrets DIR (or keep transport.router_endpoint on loopback)"
            )
    except (ValueError, FileNotFoundError, config_mod.ConfigError) as e:
        print(f"lookout deploy: {e}", file=sys.stderr)
        return 2
    opts = Options(
        user=a.user,
        host=a.host,
        target_dir=Path(a.target_dir).resolve() if a.target_dir else None,
        remote_root=a.remote_root.rstrip("/"),
        sudo=not a.no_sudo,
        ssh_port=a.ssh_port,
        ssh_key=a.ssh_key,
        ssh_options=list(a.ssh_option),
        rsync_path=a.rsync_path,
        secrets=secrets,
        skip_python=a.skip_python,
        start=not a.no_start,
        keep=a.keep,
        release=a.release,
    )
    where = (
        opts.target_dir
        if opts.target_dir
        else f"{a.user}@{a.host}" + (f":{opts.remote_root}" if opts.remote_root else "")
    )
    print(
        f"deploy {manifest['task']} policy v{manifest['policy_version']} to {where} as robot {cfg.robot.robot_id}"
        + (" (dry run)" if a.dry_run else "")
    )
    if secrets is not None:
        print(
            f"credentials: mutual TLS, the robot's certificates ({', '.join(robot_ids)}) "
            f"from {secrets} -> {SECRETS_PATH} (0700, files 0600, owned by {a.user}); no ca.key, no operator key"
        )
    else:
        print(
            "credentials: none (no --secrets): the robot runs without authentication, its router on "
            f"loopback only ({cfg.transport.router_endpoint})"
        )
    with tempfile.TemporaryDirectory(prefix="lookout-deploy-") as tmp:
        try:
            the_plan = plan(bundle, cfg, opts, Path(tmp), int(manifest["policy_version"]))
        except (ValueError, FileNotFoundError) as e:
            print(f"lookout deploy: {e}", file=sys.stderr)
            return 2
        try:  # nothing credential-like leaves this host but the robot's own credentials
            check_no_secrets(the_plan, secrets)
        except B.SecretError as e:
            print(f"lookout deploy: refused: {e}", file=sys.stderr)
            return 3
        print(f"release {the_plan.release}")
        return run(the_plan, a.dry_run)
