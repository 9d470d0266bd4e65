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
from typing import Callable, Sequence

from lookout import config as config_mod


def setup_logging(role: str) -> None:
    level = os.environ.get("LOOKOUT_LOG", "INFO").upper()
    logging.basicConfig(level=level, stream=sys.stderr,
                        format=f"%(asctime)s {role} %(levelname)s %(name)s: %(message)s")


# --- shared config flags ---

def add_config_args(parser: argparse.ArgumentParser) -> None:
    """The flags every process understands; they override the one config."""
    g = parser.add_argument_group("config")
    g.add_argument("--config", help="YAML config file (e.g. a run dir's config.yaml)")
    g.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                   help="override any config field (repeatable)")
    g.add_argument("--run-dir", help="run.run_dir")
    g.add_argument("--run-name", help="run.name (the <run> in Zenoh keys)")
    g.add_argument("--seed", type=int, help="run.seed")
    g.add_argument("--env-steps", type=int, help="run.env_steps")
    g.add_argument("--resume", action="store_true", default=None, help="run.resume")
    g.add_argument("--actors", type=int, help="actor.num_actors")
    g.add_argument("--router", help="transport.router_endpoint, e.g. tcp/127.0.0.1:7447")
    g.add_argument("--algorithm", help="learner.algorithm")
    g.add_argument("--task", help="env.task")


_SHORTCUTS = {"run_dir": "run.run_dir", "run_name": "run.name", "seed": "run.seed", "env_steps": "run.env_steps",
              "resume": "run.resume", "actors": "actor.num_actors", "router": "transport.router_endpoint",
              "algorithm": "learner.algorithm", "task": "env.task"}


def config_from_args(args: argparse.Namespace) -> config_mod.Config:
    overrides = list(args.set)
    for attr, key in _SHORTCUTS.items():
        value = getattr(args, attr, None)
        if value is not None:
            overrides.append(f"{key}={value}")
    return config_mod.load(args.config, overrides)


def parse_config(prog: str, argv: Sequence[str], extra: Callable[[argparse.ArgumentParser], None] | None = None
                 ) -> tuple[argparse.Namespace, config_mod.Config]:
    """Parse ``argv`` for a process: its own flags (``extra``) plus the config flags."""
    parser = argparse.ArgumentParser(prog=f"lookout {prog}")
    if extra:
        extra(parser)
    add_config_args(parser)
    args = parser.parse_args(list(argv))
    try:
        cfg = config_from_args(args)
    except config_mod.ConfigError as e:
        parser.error(str(e))
    return args, cfg
