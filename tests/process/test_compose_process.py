"""The compose topology as local processes: compose.yaml's commands and environment for the
router, the learner and 2 actor replicas (``--id auto``), with service hosts mapped to 127.0.0.1, the router's port
to the one it got listening on port 0 and the /runs volume to a temporary folder. A short run
completes (the learner stops at env_steps once it made learner.min_updates updates, however fast
the actors are next to it, and writes summary.json), and the healthchecks pass. Where a Docker
engine answers, a real ``docker compose up`` smoke test runs too."""

from __future__ import annotations

import json
import shutil
import subprocess

import pytest
import yaml

from lookout.auth import init_secrets
from lookout.deploy import compose
from lookout.procs import free_port, wait_for_endpoint

from helpers import skip_or_fail, wait_until

ENV_STEPS = 800
MIN_UPDATES = 20
# a short run: first updates sooner; and it ends on progress (env_steps and MIN_UPDATES), not on
# whether the actors reach env_steps before the learner's first update
SHORT = {"LOOKOUT_LEARNER__LEARNING_STARTS": "200", "LOOKOUT_LEARNER__MIN_UPDATES": str(MIN_UPDATES)}


def _local(value: str, port: int, runs: str, secrets: str = "") -> str:
    """Compose-network names -> this host: the only substitutions made (``/secrets``: the host
    folder the service mounts there)."""
    if value == compose.SECRETS_TARGET and secrets:
        return secrets
    for host in ("router:", "0.0.0.0:", "127.0.0.1:"):
        value = value.replace(f"{host}7447", f"127.0.0.1:{port}")
    return value.replace("/runs", runs)


def _argv(argv: list[str], port: int, runs: str, secrets: str = "") -> list[str]:
    import sys

    out = [_local(a, port, runs, secrets) for a in argv]
    if out[0] == "lookout":
        return [sys.executable, "-m", "lookout.cli", *out[1:]]
    if out[:2] == ["python", "-m"]:
        return [sys.executable, *out[1:]]
    return out


@pytest.mark.timeout(120)
def test_compose_topology_as_local_processes(procs, tmp_path):
    """With the credentials `lookout secrets init` writes, each process given only its service's
    mount (mutual TLS and access control on, as in the containers)."""
    init_secrets(tmp_path / "secrets", actors=2)
    spec = compose.load(
        {
            "LOOKOUT_ENV_STEPS": str(ENV_STEPS),
            "LOOKOUT_ENVS_PER_ACTOR": "2",
            "LOOKOUT_SECRETS": str(tmp_path / "secrets"),
        }
    )
    runs = str(tmp_path / "runs")
    port = free_port()  # nothing listens there: only for the negative healthcheck below
    svc = spec["services"]

    def start(name: str, service: str, extra_env: dict | None = None, extra_argv: tuple = ()):
        mount = compose.mount_source(svc[service])
        assert mount is not None and mount.is_relative_to(tmp_path / "secrets"), (service, mount)
        secrets = str(mount)
        env = {k: _local(v, port, runs, secrets) for k, v in compose.environment(svc[service]).items()}
        return procs.start(
            name,
            [*_argv(compose.argv(svc[service]), port, runs, secrets), *extra_argv],
            env={**env, **SHORT, **(extra_env or {})},
        )

    def healthy(service: str) -> bool:
        hc = _argv(svc[service]["healthcheck"]["test"][1:], port, runs)
        return subprocess.run(hc, capture_output=True, timeout=10).returncode == 0

    # --- router, healthy before anything depends on it (depends_on: service_healthy); it listens
    # on port 0 and reports the port it got (lookout.procs: no race for a free port) ---
    assert not healthy("router")
    ready = tmp_path / "router.endpoint"
    router = start(
        "router", "router", {"LOOKOUT_TRANSPORT__ROUTER_ENDPOINT": "tcp/127.0.0.1:0"}, ("--ready-file", str(ready))
    )
    port = int(wait_for_endpoint(ready, router, 20).rpartition(":")[2])
    wait_until(lambda: healthy("router"), 20, lambda: "router healthcheck: " + procs.log("router")[-2000:])
    assert "authenticated: mutual TLS" in procs.log("router"), procs.log("router")[-2000:]
    # --- learner and the actor replicas: one command, --id auto, so each claims the lowest id
    # free in the run dir they share, as in the containers ---
    learner = start("learner", "learner")
    replicas = int(svc["actor"]["deploy"]["replicas"])
    actors = [start(f"actor-{n}", "actor") for n in range(1, replicas + 1)]
    run_dir = tmp_path / "runs" / "cluster"
    wait_until(lambda: (run_dir / "metrics.jsonl").exists(), 60, lambda: "metrics: " + procs.log("learner")[-2000:])
    assert healthy("learner")

    # --- the learner ends the run at env_steps and MIN_UPDATES: exit 0, summary; actors stop on
    # its broadcast ---
    assert learner.wait(90) == 0, procs.log("learner")[-3000:]
    for a in actors:
        assert a.wait(20) == 0
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["env_steps"] >= ENV_STEPS, summary
    assert summary["transitions_accepted"] == summary["transitions_published"] > 0, summary
    assert summary["seq_gaps"] == 0 and summary["updates"] >= MIN_UPDATES, summary
    assert sorted(summary["actors"]) == [str(i) for i in range(replicas)]  # distinct ids
    assert (run_dir / "checkpoints" / "LATEST").exists()


def _compose_cli() -> list[str]:
    """`docker compose` (v2), else `docker-compose` (v1.29), else []."""
    if shutil.which("docker") and subprocess.run(["docker", "compose", "version"], capture_output=True).returncode == 0:
        return ["docker", "compose"]
    return ["docker-compose"] if shutil.which("docker-compose") else []


def _docker_engine() -> str:
    """'' when Compose, an engine and the image are usable, else why not."""
    if shutil.which("docker") is None:
        return "no docker client installed"
    if not _compose_cli():
        return "neither the docker compose plugin nor docker-compose is installed"
    r = subprocess.run(["docker", "info"], capture_output=True, text=True, timeout=20)
    if r.returncode != 0:
        return "no Docker engine answers (docker info: " + (r.stderr.strip().splitlines() or ["?"])[-1] + ")"
    if subprocess.run(["docker", "image", "inspect", IMAGE], capture_output=True, timeout=20).returncode != 0:
        return f"no {IMAGE} image (deploy/docker/cluster-smoke.sh builds it, as .ci/run does)"
    return ""


IMAGE = "lookout:latest"


@pytest.mark.timeout(600)
def test_docker_compose_up_smoke(tmp_path):
    """The real thing where an engine and the image are there: credentials from `lookout secrets
    init` (readable by the image's uid 1000), a short run with 2 actors under `up --exit-code-from
    learner`, which returns the learner's exit code: 0, with its summary. (The first actor to exit
    on the stop broadcast makes Compose stop the rest; the learner, already ending, finishes its
    drain, checkpoint and summary within its stop_grace_period.) deploy/docker/cluster-smoke.sh does
    more (scale to 3, kill -9 of the learner and resume)."""
    import os

    why = _docker_engine()
    if why:
        skip_or_fail(why)

    secrets = tmp_path / "secrets"
    init_secrets(secrets, actors=2)
    if os.geteuid() == 0:
        for path in [secrets / "compose", *(secrets / "compose").rglob("*")]:
            os.chown(path, 1000, 1000)
    project = f"lookoutsmoke{free_port()}"
    env_vars = {
        "LOOKOUT_ENV_STEPS": "2000",
        # ends on progress: on an idle machine the actors reached 2000 steps before the first update
        "LOOKOUT_MIN_UPDATES": str(MIN_UPDATES),
        "LOOKOUT_RUN_NAME": "smoke",
        "LOOKOUT_HOST_PORT": str(free_port()),
        "LOOKOUT_SECRETS": str(secrets),
    }
    env = {**os.environ, **env_vars}
    # on the host's network: every connection of the test stays on 127.0.0.1
    hostnet = tmp_path / "compose.hostnet.yaml"
    hostnet.write_text(yaml.safe_dump(compose.host_network(yaml.safe_load(compose.COMPOSE.read_text()))))
    base = [*_compose_cli(), "-p", project, "--project-directory", str(compose.REPO), "-f", str(hostnet)]

    def run(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
        return subprocess.run([*base, *args], env=env, capture_output=True, text=True, timeout=timeout)

    try:
        up = run("up", "--no-build", "--exit-code-from", "learner", "router", "learner", "actor", timeout=480)
        assert up.returncode == 0, up.stdout[-4000:] + up.stderr[-3000:]
        summary = subprocess.run(
            [
                "docker",
                "run",
                "--rm",
                "-v",
                f"{project}_runs:/runs",
                "--entrypoint",
                "cat",
                IMAGE,
                "/runs/smoke/summary.json",
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
        s = json.loads(summary.stdout)
        assert s["env_steps"] >= 2000 and s["updates"] > 0, s
        assert sorted(s["actors"]) == ["0", "1"], s["actors"]
        assert s["transitions_published"] == s["transitions_accepted"] > 0, s
    finally:
        run("down", "-v")
