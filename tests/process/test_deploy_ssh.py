"""lookout deploy over real ssh + rsync: a real sshd (Debian's openssh-server) on 127.0.0.1 and a
free port, a host key and a client key made for the test, known_hosts checked strictly; the deploy
goes into a folder standing in for the robot's root (``--remote-root``), without sudo, pip or
systemctl (``--no-sudo --skip-python --no-start``).

- v1 with ``--secrets``: release layout, units that pass ``systemd-analyze verify``, the robot's
  credentials only (0700 / 0600, the unit user's), mutual TLS in the robot's config;
- v2 switches ``current`` (v1 is kept: ``--keep`` defaults to 3);
- a transfer that fails half way (the robot's rsync refuses the code) exits nonzero before the
  switch: ``current``, the config and the units are still v2's;
- a later deploy with ``--keep 1`` prunes every other release, the failed one included.

Without sshd / rsync the ssh test skips, unless LOOKOUT_CI=1 (CI installs them): then it fails.
The ``--target-dir`` tests check the credentials and the refusals without ssh.
"""

from __future__ import annotations

import configparser
import json
import os
import pwd
import shutil
import socket
import stat
import subprocess
from pathlib import Path

import pytest
import torch

from lookout import auth, codec, keys
from lookout import config as config_mod
from lookout.deploy import bundle as B
from lookout.deploy import install
from lookout.messages import PilotStatus
from lookout.procs import free_port, start_router
from lookout.transport import ZenohBus

from helpers import line_tracking_bundle, lookout_cmd, skip_or_fail, systemd_verify_problems, wait_until

torch.set_num_threads(1)

SSHD = "/usr/sbin/sshd"
NOT_ROBOT = ("ca.key", "operator.key", "operator.pem", "learner.key", "supervisor.key", "actor-0.key")


def _need_tools() -> None:
    missing = [t for t, ok in (("sshd", os.access(SSHD, os.X_OK)), ("rsync", shutil.which("rsync"))) if not ok]
    missing += [t for t in ("ssh", "ssh-keygen") if shutil.which(t) is None]
    if missing:
        skip_or_fail(f"{', '.join(missing)} not installed (apt-get install openssh-server rsync)")


@pytest.fixture(scope="module")
def bundles(tmp_path_factory) -> dict[int, Path]:
    root = tmp_path_factory.mktemp("bundles")
    return {v: line_tracking_bundle(root / f"v{v}", v) for v in (1, 2, 3)}


@pytest.fixture(scope="module")
def secrets(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("secrets") / "secrets"
    auth.init_secrets(out, actors=1)
    return out


@pytest.fixture
def sshd(tmp_path, procs) -> dict:
    """A real sshd on 127.0.0.1:<free port> accepting the test's key for this user; ``procs``
    kills it (and its per-connection children) at teardown, also when the test fails."""
    _need_tools()
    d = tmp_path / "sshd"
    d.mkdir()
    for name in ("host_key", "client_key"):
        subprocess.run(["ssh-keygen", "-q", "-t", "ed25519", "-N", "", "-f", str(d / name)], check=True, timeout=30)
    (d / "authorized_keys").write_text((d / "client_key.pub").read_text())
    port = free_port()
    cfg = d / "sshd_config"
    cfg.write_text(
        "\n".join(
            [
                "ListenAddress 127.0.0.1",
                f"Port {port}",
                f"HostKey {d / 'host_key'}",
                f"AuthorizedKeysFile {d / 'authorized_keys'}",
                "PasswordAuthentication no",
                "KbdInteractiveAuthentication no",
                "PermitRootLogin prohibit-password",  # the tests may run as root
                "UsePAM no",
                "StrictModes no",  # tmp_path's modes are not sshd's business here
                f"PidFile {d / 'sshd.pid'}",
                "",
            ]
        )
    )
    try:
        Path("/run/sshd").mkdir(parents=True, exist_ok=True)  # a root sshd's privilege-separation dir
    except PermissionError:
        pass  # not root: sshd runs unprivileged and does not separate
    child = procs.start("sshd", [SSHD, "-D", "-e", "-f", str(cfg)])

    def banner() -> bool:
        if child.poll() is not None:
            raise AssertionError(f"sshd exited with {child.returncode}:\n{procs.log('sshd')[-2000:]}")
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=1) as s:
                return s.recv(64).startswith(b"SSH-2.0")
        except OSError:
            return False

    wait_until(banner, 20, lambda: f"sshd on port {port}:\n{procs.log('sshd')[-2000:]}")
    known = d / "known_hosts"
    key_type, key = (d / "host_key.pub").read_text().split()[:2]
    known.write_text(f"[127.0.0.1]:{port} {key_type} {key}\n")  # only the test's host key is trusted
    user = pwd.getpwuid(os.getuid()).pw_name
    return {"port": port, "key": d / "client_key", "known_hosts": known, "user": user, "log": lambda: procs.log("sshd")}


def _ssh_args(sshd: dict, root: Path) -> list[str]:
    return [
        "--host",
        "127.0.0.1",
        "--user",
        sshd["user"],
        "--ssh-port",
        str(sshd["port"]),
        "--ssh-key",
        str(sshd["key"]),
        "--ssh-option",
        f"UserKnownHostsFile={sshd['known_hosts']}",
        "--ssh-option",
        "GlobalKnownHostsFile=/dev/null",
        "--ssh-option",
        "StrictHostKeyChecking=yes",  # the test's own host key, checked
        "--remote-root",
        str(root),
        "--no-sudo",
        "--skip-python",
        "--no-start",
        "--robot-id",
        "rover7",
    ]


def _current(root: Path) -> str:
    link = root / "opt/lookout/current"
    assert link.is_symlink()
    target = os.readlink(link)
    assert target.startswith("releases/")  # relative: the same tree works under any root
    return target.split("/", 1)[1]


def _verify_units(unit_dir: Path) -> None:
    units = sorted(str(p) for p in unit_dir.glob("*.service"))
    assert [Path(u).name for u in units] == sorted(install.UNITS)
    if shutil.which("systemd-analyze") is None:
        return  # tests/unit/test_deploy.py says so in its skip
    problems = systemd_verify_problems(units)
    assert not problems, problems


def _assert_robot_credentials(sec: Path, secrets: Path) -> None:
    assert stat.S_IMODE(sec.stat().st_mode) == 0o700
    names = sorted(p.name for p in sec.iterdir())
    assert names == sorted(auth.robot_mount_files(auth.identities(secrets)))
    for f in sec.iterdir():
        st = f.stat()
        assert stat.S_IMODE(st.st_mode) == 0o600 and st.st_uid == os.getuid(), f
        assert f.read_bytes() == (secrets / f.name).read_bytes(), f
    for name in NOT_ROBOT:
        assert not (sec / name).exists(), name
    assert {"router.key", "pilot.key", "bridge.key", "camera.key", "interest.key", "identities.json"} <= set(names)


@pytest.mark.timeout(180)
def test_deploy_over_real_ssh_switches_releases_atomically(tmp_path, sshd, bundles, secrets, capfd):
    root = tmp_path / "robot"
    root.mkdir()
    args = _ssh_args(sshd, root)

    # --- a host key that is not the test's: ssh refuses before anything is shipped ---
    wrong = tmp_path / "wrong_known_hosts"
    key_type, other_key = (tmp_path / "sshd/client_key.pub").read_text().split()[:2]  # some other ed25519 key
    wrong.write_text(f"[127.0.0.1]:{sshd['port']} {key_type} {other_key}\n")
    strict = [a.replace(str(sshd["known_hosts"]), str(wrong)) for a in args]
    assert install.main(["--bundle", str(bundles[1]), *strict]) == 255  # ssh's own exit code
    capfd.readouterr()
    assert not list(root.iterdir())

    # --- v1, with the robot's credentials ---
    rc = install.main(["--bundle", str(bundles[1]), *args, "--secrets", str(secrets)])
    out = capfd.readouterr().out
    assert rc == 0, out + sshd["log"]()[-2000:]
    assert "credentials: mutual TLS" in out and "would run on the robot" in out  # pip, systemctl printed
    assert f"Accepted publickey for {sshd['user']}" in sshd["log"]()  # real ssh, the test's key
    v1 = _current(root)
    assert v1.endswith("-v1")
    assert B.verify(root / "opt/lookout/current/bundle")["policy_version"] == 1
    for pkg in ("", *install.RUNTIME_PACKAGES):
        assert (root / "opt/lookout/current/src/lookout" / pkg / "__init__.py").exists(), pkg
    conf = root / "etc/lookout/config.yaml"
    assert conf.is_symlink() and os.readlink(conf) == "../../opt/lookout/current/config.yaml"
    cfg = config_mod.load(conf, environ={})
    assert cfg.robot.robot_id == "rover7" and cfg.transport.router_endpoint == "tcp/127.0.0.1:7447"
    assert cfg.security.secrets_dir == install.SECRETS_PATH and cfg.security.identity == ""
    unit_dir = root / "etc/systemd/system"
    _verify_units(unit_dir)
    cp = configparser.ConfigParser(strict=False, interpolation=None)
    cp.read(unit_dir / "lookout-pilot.service")
    pilot = cp["Service"]["ExecStart"].split()
    assert pilot[pilot.index("--bundle") + 1] == "/opt/lookout/current/bundle"
    assert "PYTHONPATH=/opt/lookout/current/src" in (unit_dir / "lookout-pilot.service").read_text()
    _assert_robot_credentials(root / "etc/lookout/secrets", secrets)

    # --- v2: current switches, v1 stays (--keep 3) ---
    assert install.main(["--bundle", str(bundles[2]), *args, "--secrets", str(secrets)]) == 0
    capfd.readouterr()
    v2 = _current(root)
    assert v2.endswith("-v2") and v2 > v1
    assert B.verify(root / "opt/lookout/current/bundle")["policy_version"] == 2
    releases = root / "opt/lookout/releases"
    assert sorted(p.name for p in releases.iterdir()) == [v1, v2]
    units_v2 = {p.name: p.read_bytes() for p in unit_dir.iterdir()}

    # --- v3, whose transfer fails half way: nothing switches ---
    fake = tmp_path / "robot-rsync"
    fake.write_text(
        '#!/bin/sh\ncase "$*" in *src/lookout*) echo "injected failure" >&2; exit 12;; esac\nexec rsync "$@"\n'
    )
    fake.chmod(0o755)
    rc = install.main(["--bundle", str(bundles[3]), *args, "--secrets", str(secrets), "--rsync-path", str(fake)])
    out, err = capfd.readouterr()
    assert rc != 0 and "failed with exit code" in out and "injected failure" in err
    partial = [p.name for p in releases.iterdir() if p.name.endswith("-v3")]
    assert len(partial) == 1 and (releases / partial[0] / "bundle/manifest.json").exists()  # it got that far
    assert not (releases / partial[0] / "src/lookout").exists()
    assert _current(root) == v2
    assert B.verify(root / "opt/lookout/current/bundle")["policy_version"] == 2
    assert json.loads((root / "opt/lookout/current/bundle/manifest.json").read_text())["policy_version"] == 2
    assert config_mod.load(conf, environ={}).robot.robot_id == "rover7"
    assert {p.name: p.read_bytes() for p in unit_dir.iterdir()} == units_v2

    # --- v3 again with --keep 1: every other release goes, the failed one too; no --secrets now ---
    assert install.main(["--bundle", str(bundles[3]), *args, "--keep", "1"]) == 0
    assert "without authentication" in capfd.readouterr().out
    v3 = _current(root)
    assert v3.endswith("-v3") and [p.name for p in releases.iterdir()] == [v3]
    assert config_mod.load(conf, environ={}).security.secrets_dir == ""


def test_target_dir_installs_only_the_robots_credentials(tmp_path, bundles, secrets, capsys):
    root = tmp_path / "robot"
    assert install.main(["--bundle", str(bundles[1]), "--target-dir", str(root), "--secrets", str(secrets)]) == 0
    out = capsys.readouterr().out
    assert "would run on the robot: sh -c 'sudo chown -R lookout /etc/lookout/secrets'" in out
    _assert_robot_credentials(root / "etc/lookout/secrets", secrets)
    assert config_mod.load(root / "etc/lookout/config.yaml", environ={}).security.secrets_dir == install.SECRETS_PATH
    # the keys go nowhere but the secrets folder
    keys = [(secrets / n).read_bytes() for n in os.listdir(secrets) if n.endswith(".key")]
    for f in (root / "opt").rglob("*"):
        if f.is_file():
            assert not any(k in f.read_bytes() for k in keys), f
    # --dry-run: the same layout, nothing written
    assert install.main(["--bundle", str(bundles[1]), "--target-dir", str(tmp_path / "dry"), "--dry-run"]) == 0
    assert not (tmp_path / "dry").exists()


def test_credentials_smuggled_past_secrets_are_refused(tmp_path, bundles, secrets, capsys):
    # the CA's key (or any key of the secrets dir) inside a bundle: refused, nothing installed
    bad = tmp_path / "bad"
    shutil.copytree(bundles[1], bad)
    (bad / "notes.txt").write_bytes((secrets / "ca.key").read_bytes())
    root = tmp_path / "robot"
    assert install.main(["--bundle", str(bad), "--target-dir", str(root), "--secrets", str(secrets)]) == 3
    assert not root.exists()
    # any PEM private key, also without --secrets
    assert install.main(["--bundle", str(bad), "--target-dir", str(root)]) == 3
    assert "private key" in capsys.readouterr().err
    assert not root.exists()
    # a --set secrets_dir is blanked (the deploying host's path means nothing on the robot)
    assert (
        install.main(
            ["--bundle", str(bundles[1]), "--target-dir", str(root), "--set", f"security.secrets_dir={secrets}"]
        )
        == 0
    )
    assert config_mod.load(root / "etc/lookout/config.yaml", environ={}).security.secrets_dir == ""
    assert not (root / "etc/lookout/secrets").exists()
    # a secrets dir without the robot's identities is refused before anything is copied
    partial = tmp_path / "partial"
    shutil.copytree(secrets, partial)
    (partial / auth.MANIFEST).write_text(json.dumps({"identities": ["router", "learner"]}))
    root2 = tmp_path / "robot2"
    assert install.main(["--bundle", str(bundles[1]), "--target-dir", str(root2), "--secrets", str(partial)]) == 2
    assert "bridge" in capsys.readouterr().err and not root2.exists()


@pytest.mark.timeout(90)
def test_the_robots_credentials_are_enough_for_mutual_tls(tmp_path, procs, bundles, secrets):
    """The shipped subset works: the robot's router starts with it (its pair, the CA certificate and
    identities.json) and the pilot's command reaches a subscriber presenting the camera's
    certificate; the operator has no key on the robot."""
    root = tmp_path / "robot"
    assert install.main(["--bundle", str(bundles[1]), "--target-dir", str(root), "--secrets", str(secrets)]) == 0
    sec = root / "etc/lookout/secrets"
    conf = str(root / "etc/lookout/config.yaml")
    _, endpoint = start_router(procs, extra=["--config", conf, "--secrets", str(sec)], timeout_s=30)
    assert endpoint.startswith("tls/127.0.0.1:")
    key = keys.robot_cmd_drive("rover7")
    camera = ZenohBus(endpoint, timeout_s=20, creds=auth.Credentials(str(sec), "camera"))
    pilot = ZenohBus(endpoint, timeout_s=20, creds=auth.Credentials(str(sec), "pilot"))
    got: list[bytes] = []
    try:
        camera.subscribe(key, lambda _k, d: got.append(bytes(d)))
        pub = pilot.publisher(key)

        def delivered() -> bool:
            pub.put(b"drive")  # again until the subscription has reached the router
            return bool(got)

        wait_until(delivered, 20, "the pilot's command through the robot's authenticated router")
        # the installed pilot itself, from the robot's config: it presents its certificate (the
        # router refuses a plain session) and reports, holding for want of frames
        statuses: list[PilotStatus] = []
        camera.subscribe(
            keys.robot_pilot_status("rover7"),
            lambda _k, d: statuses.append(codec.decode(bytes(d), PilotStatus, max_bytes=1 << 20)),
        )
        bundle = root / "opt/lookout/current/bundle"
        procs.start(
            "pilot",
            lookout_cmd(
                "pilot",
                "--bundle",
                str(bundle),
                "--config",
                conf,
                "--robot-id",
                "rover7",
                "--router",
                "tcp/" + endpoint[4:],
                "--secrets",  # the installed folder, which the config names by its robot path
                str(sec),
            ),
        )
        wait_until(lambda: statuses, 60, lambda: "the installed pilot's status: " + procs.log("pilot")[-2000:])
        assert statuses[-1].state == "HOLDING", statuses[-1]
    finally:
        pilot.close()
        camera.close()
    with pytest.raises(FileNotFoundError):
        auth.tls_client(sec, "operator")
