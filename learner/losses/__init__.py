"""Algorithms (one file each) behind one interface, :class:`lookout.learner.losses.base.Algorithm`.

``ALGORITHMS`` maps the config's ``learner.algorithm`` to ``module:Class``; the learner loop
calls :func:`make_algorithm` and never names an algorithm itself.
"""

from __future__ import annotations

import importlib

import torch

from lookout.config import Config, algorithm_of

ALGORITHMS: dict[str, str] = {
    "dqn": "lookout.learner.losses.double_dqn:DQN",
    "double_dqn": "lookout.learner.losses.double_dqn:DoubleDQN",
    "clipped_double_q": "lookout.learner.losses.trimmed:ClippedDoubleQ",
    "trimmed": "lookout.learner.losses.trimmed:TrimmedQ",
    "tabular_q": "lookout.learner.losses.tabular_q:TabularQLearning",
    "guided_q": "lookout.learner.losses.guided:GuidedQ",
    "active_dueling": "lookout.learner.losses.active:ActiveDuelingDQN",
}


def make_algorithm(cfg: Config, obs_shape: tuple[int, ...], num_actions: int):
    algorithm = algorithm_of(cfg)
    try:
        target = ALGORITHMS[algorithm]
    except KeyError:
        raise ValueError(f"unknown algorithm {algorithm!r}; known: {', '.join(sorted(ALGORITHMS))}") from None
    module, _, cls = target.partition(":")
    algo = getattr(importlib.import_module(module), cls)(cfg, obs_shape, num_actions)
    return algo.to(resolve_device(cfg.learner.device))


def resolve_device(name: str) -> torch.device:
    """learner.device: 'auto' is the first CUDA GPU torch sees, else the CPU."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    device = torch.device(name)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"learner.device={name!r}, but torch sees no CUDA GPU here (use auto or cpu)")
    return device
