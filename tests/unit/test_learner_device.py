"""learner.device: auto trains on the first CUDA GPU when torch sees one, else on the CPU; the
replay and the published weights stay on the host either way."""

from __future__ import annotations

import pytest
import torch

from lookout.config import load
from lookout.learner.losses import make_algorithm, resolve_device


def test_auto_is_cpu_without_a_gpu_and_cuda_with_one(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert resolve_device("auto") == torch.device("cpu")
    with pytest.raises(ValueError, match="no CUDA GPU"):
        resolve_device("cuda")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert resolve_device("auto") == torch.device("cuda")
    assert resolve_device("cpu") == torch.device("cpu")


def test_algorithm_lives_on_the_resolved_device():
    cfg = load(None, ["env.task=seek", "learner.device=cpu"], environ={})
    algo = make_algorithm(cfg, (4, 24, 48), 3)
    assert algo.device == torch.device("cpu")
    assert all(p.device.type == "cpu" for p in algo.policy.parameters())
    assert all(g["fused"] for g in algo.optim.param_groups)  # one fused Adam kernel per step
