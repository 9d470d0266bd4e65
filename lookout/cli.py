"""The ``lookout`` command: one table of subcommands, each a ``module:function(argv)``.

Entry points are imported lazily so ``lookout router`` does not pay for torch, and so this
front door depends on the rest of the tree only by name.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Sequence

from lookout import config as config_mod
from lookout.experiments import BENCHES, EVALS
from lookout.flags import parse_config, setup_logging

#: name -> (entry point, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "train": ("lookout.supervisor:main", "start a router, the learner and N actors on loopback and supervise them"),
    "prepare": (
        "lookout.envs.registry:prepare_main",
        "build what the task needs once before actors start (victim_search: segmentation models)",
    ),
    "router": ("lookout.cli:router_main", "run a Zenoh router on the configured endpoint"),
    "learner": ("lookout.learner.loop:main", "run the learner process"),
    "actor": ("lookout.actors.loop:main", "run one actor process (--id K)"),
    "evaluate": (
        "lookout.experiments.eval_policy:main",
        "greedy return of a checkpoint vs a random policy (= lookout eval policy)",
    ),
    "config": ("lookout.cli:config_main", "print the resolved config (or --doc: every field with its doc)"),
    "bench": ("lookout.cli:bench_main", "benchmarks: lookout bench <name> (see lookout bench --help)"),
    "eval": ("lookout.cli:eval_main", "end-to-end evaluations: lookout eval <name> (see lookout eval --help)"),
    "sim": ("lookout.envs.sim_twin:main", "run the sim twin: one simulated robot serving robot/<id>/* (--robot-id R)"),
    "bridge": ("lookout.bridge.loop:main", "run the hardware bridge: robot topics over Zenoh <-> CAN (--robot-id R)"),
    "can-sim": (
        "lookout.bridge.emulator:main",
        "emulate the robot's four CAN Simple axes (virtual/socketcan bus or --slcan-pty)",
    ),
    "export": (
        "lookout.deploy.export:main",
        "export a run's policy as a self-contained bundle (TorchScript, ONNX, manifest, config)",
    ),
    "pilot": (
        "lookout.deploy.pilot:main",
        "run an exported policy on a robot: camera + state topics in, robot/<id>/cmd/* out",
    ),
    "camera": (
        "lookout.deploy.camera:main",
        "publish frames from a V4L2 camera, a video file or an image folder on robot/<id>/camera/rgb",
    ),
    "interest": (
        "lookout.deploy.interest:main",
        "score each camera frame's interestingness with a visual memory that loses interest (--robot-id R [--fleet F])",
    ),
    "secrets": (
        "lookout.auth:secrets_main",
        "credentials for authenticated Zenoh: lookout secrets init DIR (a CA, per-identity certificates, files 0600)",
    ),
    "sdm": (
        "lookout.cli:sdm_main",
        "view-sequence navigation: lookout sdm teach|repeat (see lookout sdm --help)",
    ),
    "deploy": (
        "lookout.deploy.install:main",
        "ship bundle, code and config to a robot over ssh/rsync and install systemd units",
    ),
}


def _resolve(target: str) -> Callable[[Sequence[str]], int | None]:
    module, _, fn = target.partition(":")
    return getattr(importlib.import_module(module), fn)


# --- small commands ---


def router_main(argv: Sequence[str]) -> int:
    from lookout.lifecycle import StopFlag
    from lookout.transport import run_router

    args, cfg = parse_config(
        "router",
        argv,
        lambda p: p.add_argument(
            "--ready-file",
            help="once listening, write the endpoint listened on here (port 0: the port the "
            "kernel picked; lookout.procs)",
        ),
    )
    setup_logging("router")
    from lookout.auth import InsecureListen

    try:
        run_router(cfg.transport.router_endpoint, StopFlag(), ready_file=args.ready_file)
    except InsecureListen as e:
        print(f"lookout router: {e}", file=sys.stderr)
        return 2
    return 0


def config_main(argv: Sequence[str]) -> int:
    args, cfg = parse_config("config", argv, lambda p: p.add_argument("--doc", action="store_true"))
    print(config_mod.describe() if args.doc else cfg.to_yaml(), end="\n")
    return 0


def bench_main(argv: Sequence[str]) -> int:
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in BENCHES:
        print("usage: lookout bench <name> [options]\n\nbenchmarks:")
        for name, (_, text) in BENCHES.items():
            print(f"  {name:12s} {text}")
        return 0 if argv and argv[0] in ("-h", "--help") else 2
    return int(_resolve(BENCHES[argv[0]][0])(argv[1:]) or 0)


def eval_main(argv: Sequence[str]) -> int:
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in EVALS:
        print("usage: lookout eval <name> [options]\n\nevaluations:")
        for name, (_, text) in EVALS.items():
            print(f"  {name:12s} {text}")
        return 0 if argv and argv[0] in ("-h", "--help") else 2
    return int(_resolve(EVALS[argv[0]][0])(argv[1:]) or 0)


#: lookout sdm <name>: view-sequence navigation with a sparse distributed memory (docs/view-sequence-nav.md)
SDM: dict[str, tuple[str, str]] = {
    "teach": (
        "lookout.deploy.view_robot:teach_main",
        "teach one route into a view memory: --robot-id R --route NAME --memory M",
    ),
    "repeat": (
        "lookout.deploy.view_robot:repeat_main",
        "follow taught views to a goal: --robot-id R --memory M --goal L2[:end] [--start L1]",
    ),
}


def sdm_main(argv: Sequence[str]) -> int:
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in SDM:
        print("usage: lookout sdm <teach|repeat> [options]\n\nprocesses:")
        for name, (_, text) in SDM.items():
            print(f"  {name:12s} {text}")
        return 0 if argv and argv[0] in ("-h", "--help") else 2
    return int(_resolve(SDM[argv[0]][0])(argv[1:]) or 0)


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command in this process (tests call it too, so it leaves signal handling alone)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in COMMANDS:
        print("usage: lookout <command> [options]\n\ncommands:")
        for name, (_, text) in COMMANDS.items():
            print(f"  {name:12s} {text}")
        return 0 if argv and argv[0] in ("-h", "--help") else 2
    return int(_resolve(COMMANDS[argv[0]][0])(argv[1:]) or 0)


def entry() -> None:
    """The ``lookout`` executable and ``python -m lookout.cli``: a process of its own, so a closed
    pipe (``| head``) may end it quietly; inside another program (pytest) SIGPIPE stays ignored."""
    import signal

    signal.signal(signal.SIGPIPE, signal.SIG_DFL)
    sys.exit(main())


if __name__ == "__main__":
    entry()
