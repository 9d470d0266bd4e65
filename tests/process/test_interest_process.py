"""``lookout interest`` against ``lookout sim`` over a real Zenoh router: it starts from a calibrated
memory file, scores every camera frame (finite levels, flagged at the file's threshold), an operator's "uninteresting" fleet map of the current view makes the next identical
frame's level drop, and malformed fleet messages are rejected and counted."""

from __future__ import annotations

import math
import time

import cv2
import numpy as np
import pytest
import torch

from lookout import codec, keys
from lookout.config import Config
from lookout.interest import (
    FRAME_SIZE,
    ConvAutoencoder,
    InterestModel,
    InterestOptions,
    file_digest,
    load_autoencoder,
    save_autoencoder,
    save_memory,
)
from lookout.messages import CameraFrame, InterestScore, UninterestingMap

from helpers import Recorder, lookout_cmd, wait_until

RID = "int1"
FLEET = "f1"
THRESHOLD = 0.0625  # exact in binary: it crosses the wire unchanged


@pytest.mark.timeout(150)
def test_interest_scores_frames_and_fleet_maps_lower_the_level(procs, router, tmp_path):
    torch.manual_seed(0)
    ae_path = tmp_path / "ae.pt"
    save_autoencoder(ConvAutoencoder(channels=8, width=8), ae_path)
    model = InterestModel(load_autoencoder(ae_path))
    # the robot starts from a calibrated memory file, as `lookout prepare --task tunnels` leaves one
    # (here: a fresh memory and a chosen threshold, saved for this encoder and these settings)
    mem_path = tmp_path / "memory.pt"
    start = InterestModel(load_autoencoder(ae_path), InterestOptions(online_write=False))
    save_memory(mem_path, start, THRESHOLD, Config().interest.smoothing, file_digest(ae_path), {"test": True})
    procs.start(
        "sim",
        lookout_cmd(
            "sim",
            "--robot-id",
            RID,
            "--router",
            router,
            "--set",
            "env.task=line_tracking",
            "--set",
            "env.width=96",
            "--set",
            "env.height=96",
        ),
    )
    # online_write off: an identical frame keeps its level until something is written by the fleet
    procs.start(
        "interest",
        lookout_cmd(
            "interest",
            "--robot-id",
            RID,
            "--fleet",
            FLEET,
            "--router",
            router,
            "--set",
            f"interest.encoder_path={ae_path}",
            "--set",
            "interest.online_write=false",
            "--set",
            f"interest.memory_path={mem_path}",
            "--set",
            "interest.max_map_bytes=65536",
        ),
    )
    from lookout.transport import ZenohBus

    with ZenohBus(router, timeout_s=20) as bus:
        rec = Recorder()
        k_score, k_cam = keys.robot_interest(RID), keys.robot_camera(RID, "rgb")
        bus.subscribe(k_score, rec.handler(InterestScore))
        bus.subscribe(k_cam, rec.handler(CameraFrame))
        fleet = bus.publisher(keys.fleet_uninteresting(FLEET))
        logs = lambda: procs.log("interest")[-2000:] + procs.log("sim")[-1000:]  # noqa: E731

        scores = wait_until(lambda: len(rec.get(k_score)) >= 5 and rec.get(k_score), 90, "interest scores: " + logs())
        assert all(math.isfinite(s.level) and math.isfinite(s.smoothed) for s in scores)
        # flagged on the file's calibrated threshold
        assert all(s.threshold == THRESHOLD and s.flagged == (s.smoothed >= THRESHOLD) for s in scores)
        assert [s.frame_seq for s in scores] == sorted({s.frame_seq for s in scores})  # one per frame, in order
        # the robot stands still: once it has settled its frames are identical, and so are their levels

        def settled():
            f = rec.get(k_cam)[-3:]
            sc = [x for x in rec.get(k_score) if len(f) == 3 and x.frame_seq >= f[0].seq]
            same = len(f) == 3 and all(np.array_equal(f[0].rgb, g.rgb) for g in f)
            return same and len(sc) >= 2 and abs(sc[-1].level - sc[-2].level) < 1e-6 and (f, sc)

        frames, scores = wait_until(settled, 60, "a settled robot and steady levels: " + logs())
        before = scores[-1].level
        assert before > 0.05
        # malformed fleet messages: garbage, oversize, another encoder's shape, NaN, negative values
        good = model.encode(cv2.resize(frames[-1].rgb, (FRAME_SIZE, FRAME_SIZE), interpolation=cv2.INTER_AREA))[0]
        code = good.numpy().astype(np.float32)
        bad = [
            b"garbage",
            codec.encode(UninterestingMap(stamp=time.time(), sender="op", code=np.zeros((8, 64, 64), np.float32))),
            codec.encode(UninterestingMap(stamp=time.time(), sender="op", code=np.zeros((9, 12, 12), np.float32))),
            codec.encode(UninterestingMap(stamp=time.time(), sender="op", code=np.full_like(code, np.nan))),
            codec.encode(UninterestingMap(stamp=time.time(), sender="op", code=-np.ones_like(code))),
        ]
        for b in bad:
            fleet.put(b)
        last = wait_until(
            lambda: (s := rec.get(k_score)) and s[-1].fleet_rejected >= 5 and s[-1], 30, "rejections counted: " + logs()
        )
        assert last.fleet_rejected == 5 and last.fleet_maps == 0
        assert last.last_rejection == "malformed:range", last.last_rejection
        assert abs(last.level - before) < 0.01  # nothing of them reached the memory (the view may creep a pixel)

        # an operator marks the current view uninteresting: the next identical frame's level drops
        fleet.put(codec.encode(UninterestingMap(stamp=time.time(), sender="operator", code=code)))
        after = wait_until(
            lambda: [s for s in rec.get(k_score) if s.fleet_maps >= 1], 30, "fleet map written: " + logs()
        )
        first = after[0]
        # a random-weights encoder and a fresh memory: the map spreads over the cubes, so the drop is
        # partial (with a memory that holds scenes it goes into the best-matching cube)
        assert first.level < 0.8 * before, (before, first.level)
        # still the same view (the resting robot may creep by a pixel here and there)
        now = next(f for f in reversed(rec.get(k_cam)) if f.seq == first.frame_seq)
        assert np.abs(now.rgb.astype(int) - frames[-1].rgb.astype(int)).mean() < 1.0
