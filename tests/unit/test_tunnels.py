"""The tunnels renderer: ground truth from the segmentation buffer, deterministic per seed, cached and
validated on load."""

from __future__ import annotations

import numpy as np

from lookout.envs import tunnels as T


def test_ground_truth_is_deterministic_per_seed_and_the_cache_is_validated(tmp_path):
    spec = T.TunnelSpec(3, "eval", 0, length_m=40.0, revisit=True)
    a = T.load_or_render(spec, tmp_path)
    assert a.frames.shape[1:] == (96, 96, 3) and a.frames.dtype == np.uint8
    assert len(a.frames) == 400 and len(a.revisit_frames) > 0
    on = a.onsets()
    assert (on >= 0).sum() >= 5, (a.categories, on)  # events come into view
    i1, i2 = a.interest1(), a.interest2()
    assert 0 < len(i2) < len(i1) <= T.INTEREST1_FRAMES * len(on)
    # the same seed renders the same ground truth (and frames), from the cache and from scratch
    b = T.render(spec)
    assert np.array_equal(a.visible, b.visible) and np.array_equal(a.frames, b.frames)
    cached = T.load_or_render(spec, tmp_path)
    assert np.array_equal(cached.interest1(), i1) and np.array_equal(cached.interest2(), i2)
    # another seed is another tunnel
    c = T.render(T.TunnelSpec(4, "eval", 0, length_m=40.0))
    assert not np.array_equal(c.onsets(), on) or c.categories != a.categories
    # an event-free training tunnel has no events
    assert T.render(T.TunnelSpec(3, "train", 0, length_m=10.0)).visible.shape[1] == 0
    # a corrupted cache file is rendered again, not trusted
    path = T.cache_path(spec, tmp_path)
    path.write_bytes(b"garbage")
    again = T.load_or_render(spec, tmp_path)
    assert np.array_equal(again.visible, a.visible)
    # SubT's ground-truth format: one frame index per line
    T.write_subt(tmp_path / "gt.txt", i1)
    assert np.array_equal(np.loadtxt(tmp_path / "gt.txt", dtype=int), i1)


def test_scene_frames_are_rgb_from_every_scene():
    """The autoencoder's training frames (lookout prepare --task tunnels): RGB from each of the other
    scenes, whatever extra channels a scene's observation carries (seek's last action)."""
    frames = T.scene_frames(6, seed=0)
    assert frames.shape == (6, T.SIZE, T.SIZE, 3) and frames.dtype == np.uint8
    per_scene = frames.reshape(len(T.SCENE_TASKS), -1, T.SIZE, T.SIZE, 3)
    assert all(f.std() > 0 for f in per_scene)  # rendered scenes, not blank frames
