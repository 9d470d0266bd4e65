"""compose.yaml and the Dockerfile, checked without Docker: every service's command exists, its
environment resolves into a valid config through the one config, explicit Zenoh endpoints only,
restart policies, healthchecks, the run-dir volume, actor replicas."""

from __future__ import annotations

import importlib.util
import shutil

import pytest

from lookout import config as config_mod
from lookout.cli import COMMANDS
from lookout.deploy import compose
from lookout.deploy.install import RUNTIME_PACKAGES

SERVICES = {"router", "learner", "actor", "viewer"}


@pytest.fixture
def spec():
    return compose.load({})


def test_services_and_commands_exist(spec):
    assert set(spec["services"]) == SERVICES
    assert spec["services"]["viewer"]["profiles"] == ["viewer"]  # optional
    for name, svc in spec["services"].items():
        argv = compose.argv(svc)
        if argv[0] == "lookout":
            assert argv[1] in COMMANDS, (name, argv)
        else:
            assert argv[0] == "rerun" and (shutil.which("rerun") or importlib.util.find_spec("rerun")), argv
        hc = svc["healthcheck"]["test"]
        assert hc[0] == "CMD" and hc[1:4] == ["python", "-m", "lookout.deploy.health"], hc
        assert importlib.util.find_spec(hc[3]) is not None
        assert svc["restart"] in ("on-failure", "unless-stopped"), name
        assert svc["image"] == "lookout:latest" and svc["build"] == "."
        assert "runs:/runs" in svc["volumes"]
        assert "network_mode" not in svc  # the compose network and its service names
    assert compose.argv(spec["services"]["actor"]) == ["lookout", "actor", "--id", "auto"]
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
    assert compose.entrypoint() == ["lookout"]
    for pkg in ("lookout", *RUNTIME_PACKAGES):
        assert f"COPY {pkg} ./{pkg}" in text, pkg
    assert "pip install ." in text and "USER lookout" in text
    ignore = (compose.REPO / ".dockerignore").read_text().split()
    assert ".git" in ignore and "runs" in ignore
