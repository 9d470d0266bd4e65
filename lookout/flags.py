"""The flags every process understands, declared once: ``--config``, one ``--set section.field=value``
and the named shortcuts, all resolved into the one typed :class:`lookout.config.Config`.

Each process's ``main(argv)`` calls :func:`parse_config` with its own extra flags; this module sits
in the contract layer so the processes need not import the command table (:mod:`lookout.cli`).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from lookout import auth
from lookout import config as config_mod


def setup_logging(role: str) -> None:
    level = os.environ.get("LOOKOUT_LOG", "INFO").upper()
    logging.basicConfig(
        level=level, stream=sys.stderr, format=f"%(asctime)s {role} %(levelname)s %(name)s: %(message)s"
    )


# --- shared config flags ---
#
# Every command that takes a config declares its flags here, once: ``--config``, ``--set`` and the
# named shortcuts below (each is ``--set <key>=VALUE``). ``--set`` has this one implementation:
# :func:`overrides_from_args` collects the items (shortcuts after ``--set``), :func:`lookout.config.load`
# parses them; a command that hands them to child processes forwards the same list. ``--seed`` always
# means ``run.seed``: the base seed a command derives everything random from (actor K seeds its envs
# from seed + 1000*K); evaluation episodes have their own ``--eval-seed``.

#: flag dest -> (config key, type, help)
SHORTCUTS: dict[str, tuple[str, type, str]] = {
    "run_dir": ("run.run_dir", str, "run.run_dir"),
    "run_name": ("run.name", str, "run.name (the <run> in Zenoh keys)"),
    "seed": ("run.seed", int, "run.seed: the base seed everything random derives from"),
    "env_steps": ("run.env_steps", int, "run.env_steps"),
    "actors": ("actor.num_actors", int, "actor.num_actors"),
    "router": ("transport.router_endpoint", str, "transport.router_endpoint, e.g. tcp/127.0.0.1:7447"),
    "algorithm": ("learner.algorithm", str, "learner.algorithm"),
    "task": ("env.task", str, "env.task: a built-in task, module:callable (your make_env(cfg)) or gym:<id>"),
    "robot_id": ("robot.robot_id", str, "robot.robot_id: the <id> in robot/<id>/... keys"),
    "secrets": ("security.secrets_dir", str, "security.secrets_dir: credentials from `lookout secrets init DIR`"),
}


def add_config_args(parser: argparse.ArgumentParser) -> None:
    """The flags every process understands; they override the one config."""
    g = parser.add_argument_group("config")
    g.add_argument("--config", help="YAML config file (e.g. a run dir's config.yaml)")
    g.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SECTION.FIELD=VALUE",
        help="override any config field (repeatable; lookout config --doc lists them)",
    )
    for dest, (_, typ, text) in SHORTCUTS.items():
        g.add_argument("--" + dest.replace("_", "-"), dest=dest, type=typ, help=text)
    g.add_argument("--resume", action="store_true", default=None, help="run.resume")
    g.add_argument(
        "--insecure",
        action="store_true",
        default=None,
        help="security.insecure: let a router listen beyond loopback without authentication",
    )


_COMMAND_SHORTCUT = "shortcut:"


def add_shortcut(parser: argparse.ArgumentParser, flag: str, key: str, text: str = "", typ: type = str) -> None:
    """A command's own shortcut flag for ``--set <key>=VALUE`` (e.g. the bridge's ``--can-channel``)."""
    parser.add_argument(
        flag,
        dest=_COMMAND_SHORTCUT + key,
        type=typ,
        metavar=flag.lstrip("-").upper().replace("-", "_"),
        help=f"{key} {text}".strip(),
    )


def overrides_from_args(args: argparse.Namespace) -> list[str]:
    """The ``section.field=value`` overrides of the parsed flags: ``--set`` items, then the shortcuts."""
    overrides = list(getattr(args, "set", None) or [])
    for dest, (key, _, _) in SHORTCUTS.items():
        value = getattr(args, dest, None)
        if value is not None:
            overrides.append(f"{key}={value}")
    for dest, value in vars(args).items():
        if dest.startswith(_COMMAND_SHORTCUT) and value is not None:
            overrides.append(f"{dest[len(_COMMAND_SHORTCUT) :]}={value}")
    if getattr(args, "resume", None):
        overrides.append("run.resume=true")
    if getattr(args, "insecure", None):
        overrides.append("security.insecure=true")
    return overrides


def forward_argv(args: argparse.Namespace) -> list[str]:
    """The parsed config flags as ``--config F --set k=v ...`` for a child command (a bench's training
    runs): flags the caller adds after these win, as shortcuts are applied after ``--set``."""
    head = ["--config", str(args.config)] if getattr(args, "config", None) else []
    return head + [x for o in overrides_from_args(args) for x in ("--set", o)]


def config_from_args(args: argparse.Namespace, base: str | Path | None = None) -> config_mod.Config:
    """The config of the parsed flags: ``--config`` (else ``base``) <- environment <- overrides."""
    return config_mod.load(args.config or base, overrides_from_args(args))


def process_config(
    prog: str, args: argparse.Namespace, base: str | Path | None = None, actor_id: int | None = None
) -> config_mod.Config:
    """The config of a process's parsed flags, with its identity recorded (``auth.use``): every
    process that opens a Zenoh session gets its config here, so none forgets its certificate."""
    cfg = config_from_args(args, base)
    auth.use(prog, cfg.security, actor_id)  # this process's identity
    return cfg


def parse_config(
    prog: str,
    argv: Sequence[str],
    extra: Callable[[argparse.ArgumentParser], None] | None = None,
    *,
    base: str | Path | None = None,
    description: str | None = None,
) -> tuple[argparse.Namespace, config_mod.Config]:
    """Parse ``argv`` for a process: its own flags (``extra``) plus the config flags."""
    parser = argparse.ArgumentParser(prog=f"lookout {prog}", description=description)
    if extra:
        extra(parser)
    add_config_args(parser)
    args = parser.parse_args(list(argv))
    actor_id = getattr(args, "id", None)
    try:
        cfg = process_config(prog, args, base, actor_id if isinstance(actor_id, int) else None)
    except config_mod.ConfigError as e:
        parser.error(str(e))
    return args, cfg
