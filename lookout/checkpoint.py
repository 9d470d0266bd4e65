"""Atomic checkpoints in ``<run_dir>/checkpoints``: each one is written to a temporary folder
and renamed into place, then ``LATEST`` is replaced atomically, so a crash at any moment leaves
the previous checkpoint intact. A checkpoint holds ``state.pt`` (algorithm networks, targets,
optimizers, learner counters, the per-actor sequence table) and ``replay/`` (storage and
priorities, TorchRL's dumps format)."""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch


def checkpoint_dir(run_dir: str | Path) -> Path:
    return Path(run_dir) / "checkpoints"


def save(
    run_dir: str | Path, name: str, state: dict[str, Any], save_replay: Callable[[Path], None], keep: int = 2
) -> Path:
    root = checkpoint_dir(run_dir)
    root.mkdir(parents=True, exist_ok=True)
    final = root / name
    tmp = root / f".tmp-{name}-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    torch.save(state, tmp / "state.pt")
    save_replay(tmp / "replay")
    shutil.rmtree(final, ignore_errors=True)
    os.replace(tmp, final)
    latest_tmp = root / f".LATEST-{os.getpid()}"
    latest_tmp.write_text(name)
    os.replace(latest_tmp, root / "LATEST")
    kept = sorted(
        (p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".")), key=lambda p: p.stat().st_mtime
    )
    for old in kept[:-keep]:
        if old != final:
            shutil.rmtree(old, ignore_errors=True)
    return final


def latest(run_dir: str | Path) -> Path | None:
    """The newest complete checkpoint, or None."""
    root = checkpoint_dir(run_dir)
    try:
        name = (root / "LATEST").read_text().strip()
    except OSError:
        return None
    path = root / name
    return path if (path / "state.pt").exists() else None


def complete(run_dir: str | Path) -> list[Path]:
    """Every complete checkpoint of ``run_dir``, oldest first (names carry the update count)."""
    root = checkpoint_dir(run_dir)
    if not root.is_dir():
        return []
    return sorted(p for p in root.iterdir() if not p.name.startswith(".") and (p / "state.pt").exists())


def load_state(path: Path) -> dict[str, Any]:
    # weights_only: tensors and plain containers only, no arbitrary objects even from disk
    return torch.load(path / "state.pt", map_location="cpu", weights_only=True)


def load_policy(run_dir: str | Path):
    """(config, acting network with the checkpoint's weights, state, checkpoint path) of the newest
    checkpoint of ``run_dir``; FileNotFoundError when there is none."""
    from lookout.config import from_dict
    from lookout.networks import build_policy

    path = latest(run_dir)
    if path is None:
        raise FileNotFoundError(f"no checkpoint in {run_dir}")
    state = load_state(path)
    cfg = from_dict(state["config"])
    policy = build_policy(cfg, tuple(state["obs_shape"]), int(state["num_actions"]))
    policy.load_state_dict(state["policy"])
    return cfg, policy.eval(), state, path
