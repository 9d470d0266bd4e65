"""``lookout camera --device /dev/video0 --robot-id R``: camera frames onto ``robot/<id>/camera/rgb``.

The source is a V4L2 device (``/dev/videoN``), a video file, or a folder of images (sorted by
name), read through OpenCV (opencv-python-headless). Frames are converted to RGB, resized to
``deploy.camera_width`` x ``deploy.camera_height`` (0 = the policy's ``env.width`` x
``env.height``; area interpolation) and published as CameraFrame at ``robot.camera_rate_hz``,
stamped with the capture time. ``--loop`` replays a file or folder. Under systemd it notifies
READY=1 and WATCHDOG=1 while frames keep coming: a camera that stops delivering is restarted.
"""

from __future__ import annotations

import argparse
import logging
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

import cv2
import numpy as np

from lookout import codec, keys
from lookout.deploy.systemd import Watchdog
from lookout.lifecycle import StopFlag
from lookout.messages import CameraFrame
from lookout.transport import ZenohBus

log = logging.getLogger("lookout.camera")

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".ppm", ".pgm", ".tif", ".tiff"}


def frames(device: str, loop: bool = False) -> Iterator[np.ndarray]:
    """BGR frames from a device, a video file or an image folder (until it ends, or forever with loop)."""
    path = Path(device)
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not files:
            raise FileNotFoundError(f"no images ({', '.join(sorted(IMAGE_SUFFIXES))}) in {device}")
        while True:
            for f in files:
                img = cv2.imread(str(f), cv2.IMREAD_COLOR)
                if img is None:
                    log.warning("cannot read %s, skipped", f)
                    continue
                yield img
            if not loop:
                return
    is_v4l2 = device.startswith("/dev/video")
    while True:
        cap = cv2.VideoCapture(device, cv2.CAP_V4L2) if is_v4l2 else cv2.VideoCapture(device)
        if not cap.isOpened():
            raise OSError(f"cannot open camera or video {device!r}")
        try:
            while True:
                ok, img = cap.read()
                if not ok:
                    break
                yield img
        finally:
            cap.release()
        if is_v4l2:
            raise OSError(f"camera {device} stopped delivering frames")
        if not loop:
            return


def to_rgb(bgr: np.ndarray, width: int, height: int) -> np.ndarray:
    """BGR (h, w, 3) or gray (h, w) -> RGB uint8 (height, width, 3), area-resized when the size differs."""
    img = cv2.cvtColor(bgr, cv2.COLOR_GRAY2RGB) if bgr.ndim == 2 else cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    if img.shape[:2] != (height, width):
        img = cv2.resize(img, (width, height), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(img, dtype=np.uint8)


def _args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--device", help="V4L2 device, video file or image folder (default: deploy.camera_device)")
    p.add_argument("--fps", type=float, default=0.0, help="frames per second (default: robot.camera_rate_hz)")
    p.add_argument("--loop", action="store_true", help="replay a video file or image folder forever")
    p.add_argument("--duration", type=float, default=0.0, help="stop after this many seconds (0 = until done)")


def main(argv: Sequence[str]) -> int:
    from lookout.flags import parse_config, setup_logging

    args, cfg = parse_config("camera", argv, _args)
    setup_logging("camera")
    dc = cfg.deploy
    device = args.device or dc.camera_device
    robot_id = cfg.robot.robot_id  # --robot-id: the shared shortcut
    width, height = dc.camera_width or cfg.env.width, dc.camera_height or cfg.env.height
    period = 1.0 / (args.fps or cfg.robot.camera_rate_hz)
    log.info("camera %s -> robot %s rgb %dx%d at %.1f Hz", device, robot_id, width, height, 1 / period)

    bus = ZenohBus(cfg.transport.router_endpoint, cfg.transport.connect_timeout_s)
    pub = bus.publisher(keys.robot_camera(robot_id, "rgb"), block=False)
    stop = StopFlag()
    watchdog = Watchdog()
    seq, t0 = 0, time.monotonic()
    next_frame = t0
    try:
        source = frames(device, args.loop)
        watchdog.ready(f"camera {device}")
        for bgr in source:
            # --- publish one frame, stamped at capture ---
            stamp = time.time()
            pub.put(codec.encode(CameraFrame(stream="rgb", seq=seq, stamp=stamp, rgb=to_rgb(bgr, width, height))))
            seq += 1
            watchdog()  # only while frames come: a stalled camera is restarted by systemd
            if seq % 100 == 0:
                log.info("%d frames", seq)
            # --- pace ---
            next_frame += period
            if stop.wait(max(0.0, next_frame - time.monotonic())):
                break
            next_frame = max(next_frame, time.monotonic() - period)
            if args.duration and time.monotonic() - t0 >= args.duration:
                break
    except OSError as e:  # cannot open / read the source
        log.error("%s", e)
        return 1
    finally:
        log.info("camera stopping after %d frames", seq)
        time.sleep(0.1)
        bus.close()
    return 0
