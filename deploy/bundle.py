"""A policy bundle on disk, and the rule that no secret goes into one.

A bundle is a folder::

    policy.pt      TorchScript: raw camera frames -> Q-values (preprocessing folded in)
    policy.onnx    the same graph as ONNX, for frames at the layout's size (when onnx is installed)
    manifest.json  observation and action layout, control rate, policy version, config hash,
                   source checkpoint, file hashes
    config.yaml    the resolved config the policy was trained with (credentials stripped)

Secrets: config fields whose *name* looks like a credential, and string values that *look like*
one (URL user:password, private keys, tokens), are blanked before anything is written; after
writing, every file is scanned for the values of credential-like environment variables, and a
bundle that holds one is deleted and refused.
"""

from __future__ import annotations

import contextlib
import datetime
import hashlib
import json
import os
import re
import shutil
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

MANIFEST = "manifest.json"
POLICY_TS = "policy.pt"
POLICY_ONNX = "policy.onnx"
CONFIG = "config.yaml"
FORMAT = "lookout-bundle"
FORMAT_VERSION = 1

SECRET_NAME = re.compile(
    r"(pass(word|wd)?|secret|token|credential|api_?key|private_?key|auth|cookie|session_?key)", re.IGNORECASE
)
SECRET_VALUE = re.compile(
    r"((://|\b[a-z0-9-]+/)[^/\s:@]+:[^/\s@]+@"  # scheme://user:password@host, tcp/user:password@host
    r"|-----BEGIN [A-Z ]*PRIVATE KEY-----"  # PEM private keys
    r"|(password|passwd|secret|token|api[_-]?key)\s*[=:]\s*\S"  # key=value credentials
    r"|AKIA[0-9A-Z]{16}"  # AWS access key ids
    r"|gh[pousr]_[A-Za-z0-9]{20,}"  # GitHub tokens
    r"|xox[abpr]-[A-Za-z0-9-]{10,})",  # Slack tokens
    re.IGNORECASE,
)
MIN_SECRET_LEN = 6  # shorter env values ("1", "yes") would match everywhere


class SecretError(RuntimeError):
    """Something that looks like a credential would have gone into a bundle."""


def scrub_config(data: Mapping[str, Mapping[str, Any]]) -> tuple[dict[str, dict[str, Any]], list[str]]:
    """A copy of a ``Config.to_dict()`` with credential-like fields blanked, and their dotted names."""
    out: dict[str, dict[str, Any]] = {}
    redacted: list[str] = []
    for section, values in data.items():
        out[section] = {}
        for name, value in values.items():
            if SECRET_NAME.search(name) or (isinstance(value, str) and SECRET_VALUE.search(value)):
                value = "" if isinstance(value, str) else type(value)()
                redacted.append(f"{section}.{name}")
            out[section][name] = value
    return out, redacted


def secret_env_values(environ: Mapping[str, str] | None = None) -> dict[str, str]:
    """Environment variables whose name looks like a credential (or whose value does) -> value."""
    environ = os.environ if environ is None else environ
    return {
        k: v
        for k, v in environ.items()
        if len(v) >= MIN_SECRET_LEN and (SECRET_NAME.search(k) or SECRET_VALUE.search(v))
    }


def assert_no_secrets(root: str | Path, environ: Mapping[str, str] | None = None) -> None:
    """Raise SecretError if ``root`` (a file, or any file under a folder) contains a credential-like
    env value."""
    secrets = secret_env_values(environ)
    root = Path(root)
    for path in [root] if root.is_file() else sorted(root.rglob("*")):
        if not path.is_file() or "__pycache__" in path.parts:
            continue
        data = path.read_bytes()
        for name, value in secrets.items():
            if value.encode() in data:
                raise SecretError(f"{path} contains the value of ${name}")


def sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def config_hash(data: Mapping[str, Any]) -> str:
    """sha256 of the config's canonical JSON (sorted keys): equal configs, equal hashes."""
    return hashlib.sha256(json.dumps(data, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def read_manifest(bundle: str | Path) -> dict[str, Any]:
    path = Path(bundle) / MANIFEST
    try:
        manifest = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"{bundle} is not a Lookout bundle: {e}") from None
    if manifest.get("format") != FORMAT or manifest.get("format_version") != FORMAT_VERSION:
        raise ValueError(
            f"{path}: format {manifest.get('format')!r} v{manifest.get('format_version')!r}, "
            f"this build reads {FORMAT!r} v{FORMAT_VERSION}"
        )
    return manifest


def verify(bundle: str | Path) -> dict[str, Any]:
    """The manifest, after checking every listed file against its sha256."""
    manifest = read_manifest(bundle)
    for name, digest in manifest["files"].items():
        if sha256_file(Path(bundle) / name) != digest:
            raise ValueError(f"{bundle}/{name} does not match its manifest hash")
    return manifest


@contextlib.contextmanager
def staging(out: Path) -> Iterator[Path]:
    """A scratch folder beside ``out`` to build a bundle in: moved into place when the block ends
    normally, deleted when it raises, so a failed export leaves nothing half-written."""
    tmp = out.with_name(f".{out.name}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    replace_dir(tmp, out)


def manifest_header(cfg: Any, policy_version: int) -> dict[str, Any]:
    """The fields every bundle's manifest starts with (the format, when, which task and policy)."""
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "created": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "task": cfg.env.task,
        "algorithm": cfg.learner.algorithm,
        "policy_version": int(policy_version),
    }


def write_manifest(tmp: Path, manifest: dict[str, Any], files: list[str], environ: Mapping[str, str] | None) -> None:
    """Hash ``files``, write the manifest, and refuse the bundle if anything in it looks like a
    credential of this host's environment."""
    import torch

    manifest["torch"] = torch.__version__
    manifest["files"] = {name: sha256_file(tmp / name) for name in files}
    (tmp / MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n")
    assert_no_secrets(tmp, environ)


def replace_dir(tmp: Path, final: Path) -> None:
    """Move a finished bundle into place (the old one goes only once the new one is complete)."""
    if final.exists():
        shutil.rmtree(final)
    os.replace(tmp, final)
