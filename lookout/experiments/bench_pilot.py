"""``lookout bench pilot --bundle B [--calls N]``: latency of one policy decision from raw frames
(preprocessing folded in), TorchScript and, when the bundle has it and onnxruntime is installed,
ONNX Runtime; one thread each, as the pilot runs."""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch

from lookout.deploy import bundle as B
from lookout.deploy.pilot import load_policy


def _percentiles(fn: Callable[[], object], calls: int) -> dict[str, float]:
    for _ in range(min(50, calls)):
        fn()
    t = np.empty(calls)
    for i in range(calls):
        t0 = time.perf_counter()
        fn()
        t[i] = time.perf_counter() - t0
    return {"p50_ms": float(np.percentile(t, 50) * 1e3), "p99_ms": float(np.percentile(t, 99) * 1e3)}


def main(argv: Sequence[str]) -> int:
    p = argparse.ArgumentParser(prog="lookout bench pilot")
    p.add_argument("--bundle", required=True)
    p.add_argument("--calls", type=int, default=2000)
    p.add_argument("--json", help="also write the result here")
    a = p.parse_args(list(argv))
    torch.set_num_threads(1)
    manifest, model = load_policy(a.bundle)
    ob = manifest["observation"]
    rng = np.random.default_rng(0)
    frames = {
        "rgb": rng.integers(0, 256, (ob["height"], ob["width"], 3), dtype=np.uint8),
        "depth": rng.uniform(0, 6, (ob["height"], ob["width"], 1)).astype(np.float32),
        "thermal": rng.uniform(0, 60, (ob["height"], ob["width"], 1)).astype(np.float32),
    }
    t = {k: torch.from_numpy(v) for k, v in frames.items()}
    result: dict[str, object] = {"observation": ob["shape"], "calls": a.calls}
    with torch.no_grad():
        result["torchscript"] = _percentiles(lambda: model(t["rgb"], t["depth"], t["thermal"]), a.calls)
    try:
        import onnxruntime as ort
    except ImportError:
        result["onnxruntime"] = "onnxruntime not installed"
    else:
        if manifest.get("onnx"):
            so = ort.SessionOptions()
            so.intra_op_num_threads = so.inter_op_num_threads = 1
            sess = ort.InferenceSession(str(Path(a.bundle) / B.POLICY_ONNX), so)
            feed = {n: frames[n] for n in manifest["onnx"]["inputs"]}
            result["onnxruntime"] = _percentiles(lambda: sess.run(None, feed), a.calls)
        else:
            result["onnxruntime"] = f"no ONNX in the bundle: {manifest.get('onnx_skipped')}"
    print(json.dumps(result, indent=2))
    if a.json:
        Path(a.json).write_text(json.dumps(result, indent=2))
    return 0
