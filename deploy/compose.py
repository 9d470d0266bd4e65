"""Read ``compose.yaml`` the way ``docker compose`` does, for the tests that check it and run its
topology as local processes: ``${VAR:-default}`` / ``${VAR}`` interpolation, YAML merge keys,
each service's argv (the image's ENTRYPOINT + the service's command) and environment."""

from __future__ import annotations

import json
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml

REPO = Path(__file__).resolve().parent.parent
COMPOSE = REPO / "compose.yaml"
DOCKERFILE = REPO / "Dockerfile"
_VAR = re.compile(r"\$\{([A-Za-z_][A-Za-z0-9_]*)(?::?-([^}]*))?\}")


def interpolate(text: str, variables: Mapping[str, str]) -> str:
    """Compose's variable substitution: ${VAR}, ${VAR:-default} (unset or empty -> default)."""

    def sub(m: re.Match) -> str:
        value = variables.get(m.group(1), "")
        return value if value else (m.group(2) or "")

    return _VAR.sub(sub, text)


def load(variables: Mapping[str, str] | None = None, path: Path = COMPOSE) -> dict[str, Any]:
    return yaml.safe_load(interpolate(path.read_text(), variables or {}))


def entrypoint() -> list[str]:
    """The Dockerfile's ENTRYPOINT (exec form)."""
    for line in DOCKERFILE.read_text().splitlines():
        if line.startswith("ENTRYPOINT"):
            return json.loads(line[len("ENTRYPOINT") :].strip())
    return []


def argv(service: Mapping[str, Any]) -> list[str]:
    """What the container runs: entrypoint (the service's or the image's) + command."""
    ep = service.get("entrypoint", entrypoint())
    ep = ep if isinstance(ep, list) else ep.split()
    cmd = service.get("command", [])
    return [*ep, *(cmd if isinstance(cmd, list) else cmd.split())]


def environment(service: Mapping[str, Any]) -> dict[str, str]:
    env = service.get("environment") or {}
    if isinstance(env, list):
        env = dict(item.split("=", 1) for item in env)
    return {str(k): str(v) for k, v in env.items()}


SECRETS_TARGET = "/secrets"


def mount_source(service: Mapping[str, Any], target: str = SECRETS_TARGET) -> Path | None:
    """The host folder a service bind-mounts at ``target`` (relative paths from compose.yaml's
    folder, as compose resolves them); None when it mounts nothing there."""
    for volume in service.get("volumes") or []:
        parts = str(volume).split(":")
        if len(parts) >= 2 and parts[1] == target and parts[0].startswith((".", "/", "~")):
            source = Path(parts[0]).expanduser()
            return source if source.is_absolute() else (COMPOSE.parent / source).resolve()
    return None


#: where the host-network variant's router listens (compose interpolates it at ``up``)
HOST_PORT = "${LOOKOUT_HOST_PORT:-17447}"


def host_network(spec: Mapping[str, Any]) -> dict[str, Any]:
    """compose.yaml (as loaded, variables left for compose) on the host's network, for tests on one
    machine: every service gets ``network_mode: host`` and loses its published ports, the router
    listens on 127.0.0.1:``HOST_PORT`` and everyone connects there, the viewer binds 127.0.0.1 -- so
    every connection stays on loopback (the compose network's addresses are not). Actor ids need no
    network (``--id auto`` claims them in the shared run dir)."""
    out = json.loads(json.dumps(spec))  # a deep copy, merge keys already resolved by the loader
    out = {k: v for k, v in out.items() if not k.startswith("x-")}
    endpoint = f"tcp/127.0.0.1:{HOST_PORT}"
    for name, svc in out["services"].items():
        svc.pop("ports", None)
        svc["network_mode"] = "host"
        env = svc.get("environment")
        if isinstance(env, dict) and "LOOKOUT_TRANSPORT__ROUTER_ENDPOINT" in env:
            env["LOOKOUT_TRANSPORT__ROUTER_ENDPOINT"] = endpoint
        test = svc.get("healthcheck", {}).get("test")
        if isinstance(test, list):
            svc["healthcheck"]["test"] = [
                re.sub(r"^(router|127\.0\.0\.1):7447$", f"127.0.0.1:{HOST_PORT}", str(a)) for a in test
            ]
        if name == "viewer" and isinstance(svc.get("command"), list):
            svc["command"] = ["--bind", "127.0.0.1", *svc["command"]]
    return out


def main(argv: list[str] | None = None) -> int:
    """``python -m lookout.deploy.compose host-network [--file compose.yaml]``: the host-network
    variant as YAML on stdout (deploy/docker/cluster-smoke.sh runs it inside the image)."""
    import argparse
    import sys

    p = argparse.ArgumentParser(prog="python -m lookout.deploy.compose")
    p.add_argument("variant", choices=["host-network"])
    p.add_argument("--file", type=Path, default=COMPOSE, help="compose.yaml to transform")
    a = p.parse_args(argv)
    try:
        spec = yaml.safe_load(a.file.read_text())
    except (OSError, yaml.YAMLError) as e:
        print(f"python -m lookout.deploy.compose: {a.file}: {e}", file=sys.stderr)
        return 2
    sys.stdout.write("# generated from compose.yaml by python -m lookout.deploy.compose host-network\n")
    yaml.safe_dump(host_network(spec), sys.stdout, sort_keys=False)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
