"""``lookout interest --robot-id R [--fleet F]``: how interesting each camera frame is, on the robot.

It reads ``robot/<id>/camera/rgb``, encodes each new frame (resized to 96 x 96) with the long-term
stage's encoder (``interest.encoder_path``, trained by ``lookout prepare --task tunnels``), reads the
visual memory, then writes the frame into it (``interest.online_write``: a scene that stays stops
being interesting), and publishes one :class:`~lookout.messages.InterestScore` per frame on
``robot/<id>/interest`` (level, smoothed level, flagged, threshold).

The memory starts as ``lookout prepare --task tunnels`` left it (``interest.memory_path``): written
with event-free tunnels, with the threshold on the smoothed level calibrated on a validation
tunnel. A file made for another encoder or other settings, or corrupt, is refused before anything
connects (exit 2). ``interest.memory_path=empty`` starts empty, at ``interest.threshold``.

With ``--fleet F`` it also listens on ``fleet/F/uninteresting``: every
:class:`~lookout.messages.UninterestingMap` there (from another robot or an operator) is written
into this robot's memory ``interest.fleet_writes`` times, so what one has seen enough of the
others stop flagging. A map that is oversized, undecodable, of another encoder's shape or out of
range is rejected and counted (``fleet_rejected``, ``last_rejection`` in every score). When its
own flagged streak ends (the smoothed level falls below the threshold again) the robot publishes
the map of that frame there itself.

``--rerun FILE`` records the levels and the top-k most interesting frames' thumbnails.
"""

from __future__ import annotations

import heapq
import logging
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from lookout import codec, keys
from lookout.flags import parse_config, setup_logging
from lookout.lifecycle import StopFlag
from lookout.messages import CameraFrame, InterestScore, UninterestingMap

log = logging.getLogger("lookout.interest")

MAX_FRAME_BYTES = 32 * 2**20  # the largest camera frame accepted (as the pilot's)


class InterestNode:
    """The process's state and one step per camera frame; the loop in :func:`main` only wires it to
    the bus, so tests drive it directly."""

    def __init__(
        self,
        model,
        robot_id: str,
        threshold: float,
        smoothing: float,
        fleet_writes: int,
        max_map_bytes: int,
        top_k: int = 8,
        recording=None,
    ):
        self.model = model
        self.robot_id = robot_id
        from lookout.interest import LevelSmoother

        self.threshold = threshold
        self.smoother = LevelSmoother(smoothing)
        self.fleet_writes, self.max_map_bytes = fleet_writes, max_map_bytes
        # fleet maps are whole code maps, whatever tiles the memory keys on
        self.dims = {"C": model.memory.c, "H": model.map_size, "W": model.map_size}
        self.flagged = False
        self.fleet_maps = self.fleet_rejected = 0
        self.last_rejection = ""
        self.top_k = top_k
        self._top: list[tuple[float, int]] = []
        self.rec = recording

    def fleet_message(self, data: bytes) -> bool:
        """Write a fleet map into the memory; False (and counted) when rejected."""
        import torch

        try:
            msg = codec.decode(data, UninterestingMap, max_bytes=self.max_map_bytes, dims=self.dims)
        except codec.DecodeError as e:
            self.fleet_rejected += 1
            self.last_rejection = f"malformed:{e.reason}"
            log.warning("fleet map rejected: %s", e)
            return False
        if msg.sender == self.robot_id:
            return True  # our own, already in memory
        self.model.mark_uninteresting(torch.from_numpy(np.array(msg.code)), self.fleet_writes)
        self.fleet_maps += 1
        return True

    def frame(self, rgb: np.ndarray, seq: int, frame_stamp: float) -> tuple[InterestScore, object]:
        """Score one (H, W, 3) uint8 frame. Returns the score and the frame's code."""
        import cv2

        from lookout.interest import FRAME_SIZE

        small = (
            rgb
            if rgb.shape[:2] == (FRAME_SIZE, FRAME_SIZE)
            else cv2.resize(rgb, (FRAME_SIZE, FRAME_SIZE), interpolation=cv2.INTER_AREA)
        )
        code = self.model.encode(small)[0]
        level = self.model.online_code(code)
        smoothed = self.smoother(level)
        self.flagged = smoothed >= self.threshold
        if self.rec is not None:
            self._record(seq, level, smoothed, small)
        return InterestScore(
            stamp=time.time(),
            frame_stamp=frame_stamp,
            frame_seq=seq,
            level=level,
            smoothed=min(2.0, smoothed),
            flagged=self.flagged,
            threshold=self.threshold,
            fleet_maps=self.fleet_maps,
            fleet_rejected=self.fleet_rejected,
            last_rejection=self.last_rejection,
        ), code

    def _record(self, seq: int, level: float, smoothed: float, small: np.ndarray) -> None:
        import rerun as rr

        self.rec.set_time("frame", sequence=seq)
        self.rec.log("interest/level", rr.Scalars(level))
        self.rec.log("interest/smoothed", rr.Scalars(float(smoothed)))
        if len(self._top) < self.top_k or level > self._top[0][0]:
            if len(self._top) >= self.top_k:
                heapq.heappop(self._top)
            heapq.heappush(self._top, (level, seq))
            self.rec.log(f"interest/top/{seq}", rr.Image(small))


def _args(p) -> None:
    p.add_argument(
        "--fleet", default="", help="fleet name: exchange 'uninteresting' feature maps on fleet/<F>/uninteresting"
    )
    p.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (0 = until signalled)")
    p.add_argument("--rerun", default="", help="record levels and the top-k thumbnails to this .rrd file")


def main(argv: Sequence[str]) -> int:
    import torch

    from lookout.interest import (
        InterestModel,
        InterestOptions,
        MemoryFileError,
        default_encoder_path,
        default_memory_path,
        file_digest,
        load_autoencoder,
        load_memory,
    )
    from lookout.transport import Inbox, Latest, ZenohBus

    args, cfg = parse_config("interest", argv, _args, description=__doc__)
    setup_logging("interest")
    torch.set_num_threads(1)
    ic, rid = cfg.interest, cfg.robot.robot_id
    path = Path(ic.encoder_path) if ic.encoder_path else default_encoder_path()
    if not path.exists():
        log.error("no interest encoder at %s: run `lookout prepare --task tunnels` first", path)
        return 2
    model = InterestModel(load_autoencoder(path), InterestOptions.of(ic, cfg.run.seed))
    threshold = ic.threshold
    if ic.memory_path != "empty":
        mpath = Path(ic.memory_path) if ic.memory_path else default_memory_path()
        try:
            cal = load_memory(mpath, model, ic.smoothing, file_digest(path))
        except MemoryFileError as e:
            log.error("%s (`lookout prepare --task tunnels` makes it; interest.memory_path=empty starts empty)", e)
            return 2
        threshold = threshold or cal.threshold
        log.info("short-term memory %s, calibrated threshold %.4f (%s)", mpath, cal.threshold, cal.report.get("val_f1"))
    recording = None
    if args.rerun:
        import rerun as rr

        recording = rr.RecordingStream("lookout-interest", recording_id=rid)
        recording.save(args.rerun)
    node = InterestNode(model, rid, threshold, ic.smoothing, ic.fleet_writes, ic.max_map_bytes, ic.top_k, recording)
    stop = StopFlag()
    t_end = time.monotonic() + args.duration if args.duration > 0 else float("inf")
    with ZenohBus(cfg.transport.router_endpoint, timeout_s=cfg.transport.connect_timeout_s) as bus:
        frames, fleet = Latest(), Inbox()
        bus.subscribe(keys.robot_camera(rid, "rgb"), frames)
        pub = bus.publisher(keys.robot_interest(rid), block=False)
        fleet_pub = None
        if args.fleet:
            bus.subscribe(keys.fleet_uninteresting(args.fleet), fleet)
            fleet_pub = bus.publisher(keys.fleet_uninteresting(args.fleet))
        log.info("interest for robot %s (fleet %r), encoder %s", rid, args.fleet, path)
        frames_rejected, last_seq = 0, -1
        while not stop and time.monotonic() < t_end:
            for _, data in fleet.drain():
                node.fleet_message(data)
            item = frames.take()
            if item is None:
                stop.wait(0.005)
                continue
            try:
                f = codec.decode(item[1], CameraFrame, max_bytes=MAX_FRAME_BYTES)
                if f.rgb is None:
                    raise codec.DecodeError("field", "rgb frame without an rgb image")
            except codec.DecodeError as e:
                frames_rejected += 1
                log.warning("camera frame rejected (%d so far): %s", frames_rejected, e)
                continue
            if f.seq == last_seq:
                continue
            last_seq = f.seq
            was_flagged = node.flagged
            score, code = node.frame(np.asarray(f.rgb), max(0, f.seq), f.stamp)
            pub.put(codec.encode(score))
            if fleet_pub is not None and was_flagged and not node.flagged:
                # this robot has now seen enough of what it flagged: tell the others
                fleet_pub.put(
                    codec.encode(UninterestingMap(stamp=time.time(), sender=rid, code=code.numpy().astype(np.float32)))
                )
    if recording is not None:
        recording.flush()
    return 0
