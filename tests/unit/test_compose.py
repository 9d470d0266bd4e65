"""compose.yaml and the Dockerfile, checked without Docker: every service's command exists, its
environment resolves into a valid config through the one config, explicit Zenoh endpoints only,
restart policies, healthchecks, the run-dir volume, actor replicas; the file is valid for Compose
v1.29 (its own schema, vendored) and v2; each connecting service mounts only its own credentials
and the router requires them; the Dockerfile names no registry or index."""

from __future__ import annotations

import contextlib
import importlib.util
import json
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from lookout import auth
from lookout import config as config_mod
from lookout.cli import COMMANDS
from lookout.deploy import compose
from lookout.deploy.install import RUNTIME_PACKAGES

SERVICES = {"router", "learner", "actor", "viewer"}
CONNECTING = {"router", "learner", "actor"}  # the viewer only serves the recording over HTTP
#: compose_spec.json of docker-compose 1.29.2 (Debian bookworm's docker-compose 1.29.2-3,
#: compose/config/compose_spec.json, Apache-2.0): what v1 validates a file without `version` by
V1_SCHEMA = Path(__file__).resolve().parent.parent / "data" / "compose_spec_v1.29.2.json"


#: the image's entrypoint
LOOKOUT = ["python", "-m", "lookout.cli"]


@pytest.fixture
def spec():
    return compose.load({})


def test_services_and_commands_exist(spec):
    assert set(spec["services"]) == SERVICES
    assert spec["services"]["viewer"]["profiles"] == ["viewer"]  # optional
    for name, svc in spec["services"].items():
        argv = compose.argv(svc)
        if argv[:3] == LOOKOUT:
            assert argv[3] in COMMANDS, (name, argv)
        else:
            assert argv[0] == "rerun" and (shutil.which("rerun") or importlib.util.find_spec("rerun")), argv
        hc = svc["healthcheck"]["test"]
        assert hc[0] == "CMD" and hc[1:4] == ["python", "-m", "lookout.deploy.health"], hc
        assert importlib.util.find_spec(hc[3]) is not None
        assert svc["restart"] in ("on-failure", "unless-stopped"), name
        assert svc["image"] == "lookout:latest" and svc["build"] == "."
        assert "runs:/runs" in svc["volumes"]
        assert "network_mode" not in svc  # the compose network and its service names
    assert compose.argv(spec["services"]["actor"]) == [*LOOKOUT, "actor", "--id", "auto"]
    assert "runs" in spec["volumes"]


def test_environment_resolves_into_a_valid_config(spec):
    cfgs = {}
    for name, svc in spec["services"].items():
        env = compose.environment(svc)
        assert all(k.startswith("LOOKOUT_") for k in env), env
        cfgs[name] = config_mod.load(environ=env)  # raises on an unknown or malformed field
    assert cfgs["router"].transport.router_endpoint == "tcp/0.0.0.0:7447"  # listens inside its container
    for name in ("learner", "actor"):
        c = cfgs[name]
        assert c.transport.router_endpoint == "tcp/router:7447"  # explicit endpoint, by service name
        assert c.run.run_dir == "/runs/cluster" and c.run.env_steps == 20000 and c.actor.num_actors == 2
    assert cfgs["learner"].run.resume is True  # a restarted learner continues
    assert int(spec["services"]["actor"]["deploy"]["replicas"]) == 2
    deps = spec["services"]["learner"]["depends_on"]
    assert deps["router"]["condition"] == "service_healthy"


def test_scaling_actors_with_one_variable():
    spec = compose.load({"LOOKOUT_ACTORS": "4", "LOOKOUT_ENV_STEPS": "50000", "LOOKOUT_TASK": "line_tracking"})
    actor = spec["services"]["actor"]
    assert int(actor["deploy"]["replicas"]) == 4
    cfg = config_mod.load(environ=compose.environment(actor))
    assert cfg.actor.num_actors == 4 and cfg.run.env_steps == 50000 and cfg.env.task == "line_tracking"


def test_no_multicast_and_no_private_addresses():
    text = compose.COMPOSE.read_text()
    body = "\n".join(line.split("#", 1)[0] for line in text.splitlines())  # comments may explain
    assert "multicast" not in body.lower() and "scouting" not in body.lower()
    assert "network_mode: host" not in body
    for prefix in ("10.", "192.168.", "172.16.", "224."):
        assert prefix not in body.replace("0.0.0.0", ""), prefix


def test_interpolation_like_compose():
    assert compose.interpolate("${A:-x}/${B}/${C-y}", {"A": "", "B": "b"}) == "x/b/y"
    assert compose.interpolate("${A:-x}", {"A": "a"}) == "a"


def test_dockerfile_one_image_for_every_role():
    text = compose.DOCKERFILE.read_text()
    assert compose.entrypoint() == LOOKOUT
    for pkg in ("lookout", *RUNTIME_PACKAGES):
        assert f"COPY {pkg} ./{pkg}" in text, pkg
    # the dependencies in a layer of their own, read from pyproject; the project on top, alone
    assert "pip install -r /tmp/requirements.txt" in text and "COPY pyproject.toml /tmp/pyproject.toml" in text
    assert "pip install --no-deps --target /opt/project ." in text and "USER lookout" in text
    ignore = (compose.REPO / ".dockerignore").read_text().split()
    assert ".git" in ignore and "runs" in ignore and "secrets" in ignore  # credentials stay out of the build


def test_valid_for_compose_v1_29_schema():
    """Compose v1.29 validates the interpolated file against its compose_spec.json (Draft 4); it
    rejected the top-level `name:` ("'name' does not match any of the regexes: '^x-'")."""
    jsonschema = pytest.importorskip("jsonschema")
    schema = json.loads(V1_SCHEMA.read_text())
    for variables in ({}, {"LOOKOUT_ACTORS": "4", "LOOKOUT_SECRETS": "/srv/lookout-secrets"}):
        spec = compose.load(variables)
        errors = sorted(e.message for e in jsonschema.Draft4Validator(schema).iter_errors(spec))
        assert not errors, errors
    bad = {**compose.load({}), "name": "lookout"}
    assert any("name" in e.message for e in jsonschema.Draft4Validator(schema).iter_errors(bad))


@pytest.mark.timeout(60)
def test_docker_compose_v1_config_accepts_the_file(tmp_path):
    """Where docker-compose (v1) is installed, its own `config` check (no engine needed)."""
    exe = shutil.which("docker-compose")
    if exe is None:
        pytest.skip("docker-compose (v1) is not installed")
    r = subprocess.run(
        [exe, "-f", str(compose.COMPOSE), "config", "-q"],
        capture_output=True,
        text=True,
        timeout=50,
        env={"PATH": "/usr/bin:/bin", "LOOKOUT_SECRETS": str(tmp_path)},
    )
    assert r.returncode == 0, r.stdout + r.stderr


def test_each_service_mounts_only_its_own_credentials_and_the_router_requires_them(spec, tmp_path):
    svc = spec["services"]
    router_argv = compose.argv(svc["router"])
    assert "--insecure" not in router_argv and router_argv[-2:] == ["--secrets", compose.SECRETS_TARGET]
    for name in CONNECTING:
        mount = compose.mount_source(svc[name])
        assert mount == compose.REPO / "secrets" / auth.COMPOSE_MOUNTS / name, (name, mount)
        assert f"{compose.SECRETS_TARGET}:ro" in " ".join(svc[name]["volumes"]), name  # read-only
        if name != "router":
            assert compose.environment(svc[name])["LOOKOUT_SECURITY__SECRETS_DIR"] == compose.SECRETS_TARGET
    assert compose.mount_source(svc["viewer"]) is None
    moved = compose.load({"LOOKOUT_SECRETS": str(tmp_path / "s")})["services"]
    assert compose.mount_source(moved["learner"]) == tmp_path / "s" / auth.COMPOSE_MOUNTS / "learner"

    # what `lookout secrets init` writes there: the CA certificate and the identity's own pair
    ids = auth.init_secrets(tmp_path / "s", actors=3)
    root = tmp_path / "s" / auth.COMPOSE_MOUNTS
    assert {p.name for p in root.iterdir()} == CONNECTING
    assert sorted(p.name for p in (root / "learner").iterdir()) == ["ca.pem", "learner.key", "learner.pem"]
    assert sorted(p.name for p in (root / "router").iterdir()) == [
        "ca.pem",
        auth.MANIFEST,
        "router.key",
        "router.pem",
    ]
    assert sorted(p.name for p in (root / "actor").iterdir()) == sorted(
        ["ca.pem", *(f"actor-{k}.{ext}" for k in range(3) for ext in ("pem", "key"))]
    )
    for f in root.rglob("*"):
        assert f.name != "ca.key" and f.stat().st_mode & 0o077 == 0, f
    assert (root / "learner" / "learner.key").read_bytes() == (tmp_path / "s" / "learner.key").read_bytes()
    # the files each process reads come from its own mount alone
    assert auth.tls_client(root / "learner", "learner")["connect_certificate"].startswith(str(root / "learner"))
    assert auth.tls_router(root / "router") and auth.identities(root / "router") == ids
    # rotation rewrites the mounts; an identity gone from a mount is removed there
    (root / "learner" / "stale.pem").write_text("x")
    auth.init_secrets(tmp_path / "s", actors=3)
    assert not (root / "learner" / "stale.pem").exists()
    assert (root / "learner" / "learner.key").read_bytes() == (tmp_path / "s" / "learner.key").read_bytes()


def test_dockerfile_names_no_registry_or_index():
    text = compose.DOCKERFILE.read_text()
    lines = [line for line in text.splitlines() if not line.lstrip().startswith("#")]
    froms = [line.split()[1] for line in lines if line.startswith("FROM ")]
    assert froms == ["${BASE_IMAGE}", "build", "${BASE_IMAGE}"], froms  # multi-stage, one base, from an ARG
    args = dict((m.group(1), m.group(2)) for m in (re.match(r"ARG (\w+)(?:=(.*))?$", line) for line in lines) if m)
    assert args["BASE_IMAGE"] == "lookout-base:bookworm"  # deploy/docker/build-base.sh (debootstrap + docker import)
    assert {"PIP_INDEX_URL", "PIP_EXTRA_INDEX_URL", "TORCH_INDEX_URL", "EXTRA_CA_CERT"} <= set(args)
    assert args["TORCH_INDEX_URL"].endswith("/whl/cpu")  # CPU torch by default
    for line in lines:  # URLs only as ARG defaults
        assert "://" not in line or line.startswith("ARG "), line
    assert '--index-url "$TORCH_INDEX_URL"' in text
    final = text.rsplit("FROM ", 1)[1]
    assert "build-essential" not in text and "BUILD_PACKAGES" not in final and "COPY --from=build /opt/venv" in final
    assert "secrets" not in "".join(line.split("#")[0] for line in lines)  # never built into the image
    base = (compose.REPO / "deploy" / "docker" / "build-base.sh").read_text()
    assert "debootstrap --variant=minbase" in base and "docker import" in base and "python3-venv" in base
    torch_pin = re.search(r'"torch==([^"]+)"', (compose.REPO / "pyproject.toml").read_text())
    assert torch_pin and args["TORCH_VERSION"] == torch_pin.group(1)


@pytest.mark.timeout(30)
def test_docker_scripts_parse_and_ci_runs_the_cluster():
    for script in ("build-base.sh", "cluster-smoke.sh", "engine.sh"):
        path = compose.REPO / "deploy" / "docker" / script
        r = subprocess.run(["sh", "-n", str(path)], capture_output=True, text=True, timeout=20)
        assert r.returncode == 0, r.stderr
    ci = (compose.REPO / ".ci" / "run").read_text()
    # the engine is installed and started, and the cluster run comes before the tests, which then
    # may not skip the real-engine and real-ssh tests
    order = [
        ci.index(x)
        for x in ("engine.sh install", "engine.sh start", "cluster-smoke.sh", "export LOOKOUT_CI=1", "python -m pytest")
    ]
    assert order == sorted(order), order
    assert 'engine.sh stop "$ENGINE_DIR"\' EXIT' in ci  # the dockerd it started is stopped


def test_host_network_variant_keeps_every_connection_on_loopback(tmp_path):
    """The variant the tests run (python -m lookout.deploy.compose host-network): on the host's
    network, no published ports, the router on 127.0.0.1:LOOKOUT_HOST_PORT and everyone there."""
    import yaml

    out = tmp_path / "hostnet.yaml"
    with out.open("w") as f, contextlib.redirect_stdout(f):
        assert compose.main(["host-network"]) == 0
    variant = compose.load({"LOOKOUT_HOST_PORT": "23456"}, path=out)
    assert set(variant["services"]) == SERVICES and "runs" in variant["volumes"]
    for name, svc in variant["services"].items():
        assert svc["network_mode"] == "host" and "ports" not in svc, name
        env = compose.environment(svc)
        if "LOOKOUT_TRANSPORT__ROUTER_ENDPOINT" in env:
            assert env["LOOKOUT_TRANSPORT__ROUTER_ENDPOINT"] == "tcp/127.0.0.1:23456", name
        for arg in svc["healthcheck"]["test"]:
            assert ":" not in str(arg) or str(arg).startswith("127.0.0.1:") or "/" in str(arg), (name, arg)
    assert variant["services"]["viewer"]["command"][:2] == ["--bind", "127.0.0.1"]
    # what the containers run is unchanged
    base = compose.load({})
    for name in SERVICES:
        assert compose.argv(variant["services"][name]) == compose.argv(base["services"][name]) or name == "viewer"
    assert yaml.safe_load(out.read_text())["services"]["actor"]["deploy"]["replicas"]  # still replicas
    assert compose.main(["host-network", "--file", str(tmp_path / "missing.yaml")]) == 2
