"""Synthetic thermal image: per-object surface temperatures seen through the thermal camera.

The thermal camera is rendered like the RGB-D camera (TinyRenderer, from the head's pose, with its
own narrower field of view) but only its segmentation is used: each pixel takes the temperature of
the body it sees (people warm, walls and floor ambient, heated decoys hot), then the optics blur
it slightly (3x3) and the sensor adds Gaussian noise (its NETD). Everything uses the caller's
generator, so a seed replays the same noise.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

#: thermal image -> uint8 observation channel: this span of C maps onto 0..255
THERMAL_SPAN_C = (10.0, 50.0)


def synthesize(
    seg: np.ndarray,
    depth: np.ndarray,
    temperatures: Mapping[int, float],
    background_c: float,
    ambient_c: float,
    rng: np.random.Generator,
    noise_c: float,
) -> np.ndarray:
    """(H, W) float32 temperatures in C from a segmentation (body ids, -1 = nothing).

    ``depth`` (m) attenuates a little toward ambient with distance (atmospheric absorption).
    """
    ids = np.unique(seg)
    temp = np.full(seg.shape, background_c, dtype=np.float32)
    for b in ids:
        if b >= 0:
            temp[seg == b] = temperatures.get(int(b), background_c)
    atten = np.exp(-np.clip(depth, 0.0, 50.0) / 60.0).astype(np.float32)
    temp = np.where(seg >= 0, ambient_c + (temp - ambient_c) * atten, temp)
    # 3x3 box blur (edge-padded): the optics of a small thermal core
    pad = np.pad(temp, 1, mode="edge")
    h, w = temp.shape
    temp = sum(pad[i : i + h, j : j + w] for i in range(3) for j in range(3)) / 9.0
    if noise_c > 0:
        temp = temp + rng.normal(0.0, noise_c, temp.shape)
    return temp.astype(np.float32)


def to_uint8(temp_c: np.ndarray) -> np.ndarray:
    """Temperatures (C) -> uint8 over :data:`THERMAL_SPAN_C` (the learner's observation channel)."""
    lo, hi = THERMAL_SPAN_C
    return np.clip((temp_c - lo) * (255.0 / (hi - lo)), 0, 255).astype(np.uint8)
