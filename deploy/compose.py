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
