"""lookout camera as a real process: frames from an image folder and from a video file arrive on
robot/<id>/camera/rgb, in order, RGB, at the configured size."""

from __future__ import annotations

import threading
import time

import cv2
import numpy as np
import pytest

from lookout import codec, keys
from lookout.deploy.camera import to_rgb
from lookout.messages import CameraFrame
from lookout.transport import ZenohBus

from helpers import lookout_cmd, wait_until

W, H = 32, 24
PROBE = b"probe"  # not a message: the handler recognises it before decoding


def _images(n: int) -> list[np.ndarray]:
    """Distinct BGR test pictures (64 x 48): a bar that moves, a colour per frame."""
    out = []
    for i in range(n):
        img = np.full((48, 64, 3), 30 * i, np.uint8)
        img[:, 8 * i : 8 * i + 8] = (0, 0, 255)  # red in BGR
        out.append(img)
    return out


def _receive(procs, router, rid: str, device: str, n: int) -> list[CameraFrame]:
    bus = ZenohBus(router, timeout_s=20)
    got: list[CameraFrame] = []
    lock = threading.Lock()

    heard_probe = threading.Event()

    def h(_k: str, data: bytes) -> None:
        if data == PROBE:
            heard_probe.set()
            return
        with lock:
            got.append(codec.decode(data, CameraFrame, max_bytes=1 << 22))

    try:
        bus.subscribe(keys.robot_camera(rid, "rgb"), h)
        # the subscription is live at the router once a put from another session reaches it;
        # only then can the camera start without its first frames going nowhere
        with ZenohBus(router, timeout_s=20) as prober:
            probe = prober.publisher(keys.robot_camera(rid, "rgb"))

            def probed() -> bool:
                probe.put(PROBE)
                return heard_probe.wait(0.2)

            wait_until(probed, 30, "the test's camera subscription at the router")
        cam = procs.start(
            f"camera-{rid}",
            lookout_cmd(
                "camera",
                "--device",
                device,
                "--robot-id",
                rid,
                "--router",
                router,
                "--fps",
                "20",
                "--set",
                f"deploy.camera_width={W}",
                "--set",
                f"deploy.camera_height={H}",
            ),
        )
        assert cam.wait(40) == 0, procs.log(f"camera-{rid}")
        wait_until(
            lambda: len(got) >= n, 30, lambda: f"{n} frames, got {len(got)}: " + procs.log(f"camera-{rid}")[-1500:]
        )
        time.sleep(0.2)
        with lock:
            return list(got)
    finally:
        bus.close()


@pytest.mark.timeout(60)
def test_camera_publishes_an_image_folder(procs, router, tmp_path):
    imgs = _images(5)
    folder = tmp_path / "frames"
    folder.mkdir()
    for i, img in enumerate(imgs):
        cv2.imwrite(str(folder / f"{i:03d}.png"), img)
    frames = _receive(procs, router, "cam1", str(folder), len(imgs))
    assert len(frames) == len(imgs)  # no --loop: each image once
    assert [f.seq for f in frames] == list(range(len(imgs)))
    for i, (f, img) in enumerate(zip(frames, imgs)):
        assert f.stream == "rgb" and f.rgb.shape == (H, W, 3) and f.rgb.dtype == np.uint8
        np.testing.assert_array_equal(f.rgb, to_rgb(img, W, H))  # lossless png: exact
        assert f.rgb[5, 4 * i + 1].tolist() == [255, 0, 0]  # the red bar, as RGB, halved with the image
        assert f.rgb[5, (4 * i + 16) % W].tolist() == [30 * i] * 3  # the background
    stamps = [f.stamp for f in frames]
    assert stamps == sorted(stamps) and abs(time.time() - stamps[-1]) < 10


@pytest.mark.timeout(60)
def test_camera_publishes_a_video_file(procs, router, tmp_path):
    imgs = _images(6)
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (64, 48))
    assert writer.isOpened()
    for img in imgs:
        writer.write(img)
    writer.release()
    frames = _receive(procs, router, "cam2", str(path), len(imgs))
    assert len(frames) == len(imgs)
    for f, img in zip(frames, imgs):
        assert f.rgb.shape == (H, W, 3)
        err = np.abs(f.rgb.astype(int) - to_rgb(img, W, H).astype(int)).mean()
        assert err < 12, err  # MJPG is lossy: close, in order
