"""The view SDM (deploy/view_memory.py): one-shot exact recall, filtering, Randomised Reallocation
exactly when too few locations are in radius, sequence-fixed reads, validated files."""

from __future__ import annotations

import numpy as np
import pytest

from lookout.deploy.view_memory import MOTIONS, MemoryFileError, ViewMemory, load

SHAPE = (64, 80)


def views(n: int, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, SHAPE, dtype=np.uint8) for _ in range(n)]


def nudge(image: np.ndarray, by: int) -> np.ndarray:
    """``image`` with every pixel moved by ``by`` grey levels (per-pixel distance ~by)."""
    return np.clip(image.astype(np.int16) + by, 0, 255).astype(np.uint8)


def test_one_shot_recall_is_exact():
    mem = ViewMemory(radius=10.0, spread=2)
    data = views(5)
    for i, v in enumerate(data):
        mem.write(v, seq=1, index=i, timestamp=1000 + i, motion=MOTIONS[i % 5])
    for i, v in enumerate(data):
        r = mem.read(v)
        assert r is not None and r.in_radius
        assert (r.seq, r.index, r.timestamp, r.motion) == (1, i, 1000 + i, MOTIONS[i % 5])
        np.testing.assert_array_equal(r.image, v)  # alpha = 1: the content is the datum itself
        assert r.distance <= mem.spread


def test_filtering_stores_only_views_out_of_radius():
    mem = ViewMemory(radius=10.0)
    base = views(1)[0]
    assert mem.learn(base, 1, 0, 0, "4")
    assert not mem.learn(nudge(base, 5), 1, 1, 0, "4")  # within the radius: dropped
    assert len(mem) == 1 and mem.writes == 1
    assert mem.learn(views(1, seed=3)[0], 1, 1, 0, "5")  # a different view: stored
    assert mem.learn(nudge(base, 5), 1, 2, 0, "4", force=True)  # forced (a route's goal view)
    assert mem.writes == 3
    assert mem.learn(nudge(base, 5), 1, 3, 0, "4", filtering=False)


@pytest.mark.parametrize("min_locations", [1, 2, 3])
def test_reallocation_exactly_when_too_few_locations_in_radius(min_locations):
    mem = ViewMemory(radius=10.0, spread=2, min_locations=min_locations)
    base, other = views(2)
    assert mem.write(base, 1, 0, 0, "4") == min_locations  # empty memory: all new
    assert len(mem) == min_locations
    # the same place again: min_locations are already in radius, nothing is allocated
    assert mem.write(nudge(base, 3), 1, 1, 0, "4") == 0
    assert len(mem) == min_locations
    # a far view: none in radius, min_locations new ones, each within the radius of the datum
    assert mem.write(other, 1, 2, 0, "3") == min_locations
    assert len(mem) == 2 * min_locations
    assert np.all(mem.distances(other)[-min_locations:] <= mem.spread)
    # partly covered: drop all but one location around `other`, then write there again
    if min_locations > 1:
        keep = np.ones(len(mem), bool)
        keep[-(min_locations - 1) :] = False
        mem.addresses, mem.contents, mem.meta = mem.addresses[keep], mem.contents[keep], mem.meta[keep]
        assert mem.write(other, 1, 3, 0, "3") == min_locations - 1


def test_alpha_blends_contents():
    mem = ViewMemory(radius=20.0, alpha=0.5, spread=0)
    base = np.full(SHAPE, 100, np.uint8)
    mem.write(base, 1, 0, 0, "4")
    mem.write(np.full(SHAPE, 110, np.uint8), 1, 1, 0, "4")
    # a new location starts at 0: 0 -> 50 (first write) -> 50 + 0.5 * (110 - 50) = 80
    assert int(mem.read(base).image[0, 0]) == 80


def test_fixed_sequence_read_never_returns_another_sequence():
    mem = ViewMemory(radius=10.0)
    a, b = views(2, seed=7)
    mem.write(a, seq=1, index=0, timestamp=0, motion="4")
    mem.write(b, seq=2, index=0, timestamp=0, motion="6")
    rng = np.random.default_rng(1)
    for _ in range(50):
        q = a if rng.random() < 0.5 else nudge(a, int(rng.integers(-4, 5)))
        r = mem.read(q, seq=2)  # the query is sequence 1's view: fixed to 2, it still reads 2
        assert r is not None and r.seq == 2 and not r.in_radius
        assert mem.read(q).seq == 1  # unrestricted, the nearest one
    assert mem.read(a, seq=3) is None
    assert mem.read(a, exclude_seq=1).seq == 2
    mem.write(nudge(b, 40), seq=2, index=9, timestamp=0, motion="2")
    assert mem.read(nudge(b, 40), seq=2, window=(0, 3)).index == 0  # the index window truncates too


def test_save_load_round_trip_and_validation(tmp_path):
    mem = ViewMemory(radius=12.0, min_locations=2)
    for i, v in enumerate(views(4)):
        mem.write(v, seq=1 + i % 2, index=i, timestamp=i, motion="4")
    path = tmp_path / "m.npz"
    mem.save(path, {"routes": {"L1": 1, "L2": 2}})
    back, extra = load(path)
    assert extra == {"routes": {"L1": 1, "L2": 2}} and len(back) == len(mem) and back.radius == 12.0
    np.testing.assert_array_equal(back.addresses, mem.addresses)
    np.testing.assert_array_equal(back.meta, mem.meta)

    good = path.read_bytes()
    (tmp_path / "trunc.npz").write_bytes(good[: len(good) // 2])
    (tmp_path / "junk.npz").write_bytes(b"not a memory at all")
    for name in ("trunc.npz", "junk.npz", "missing.npz"):
        with pytest.raises(MemoryFileError):
            load(tmp_path / name)
    assert (tmp_path / "trunc.npz").read_bytes() == good[: len(good) // 2]  # nothing overwritten
    with pytest.raises(MemoryFileError, match="views are"):
        load(path, image_shape=(32, 40))
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(MemoryFileError, match="not a view memory"):
        load(tmp_path / "other.npz")
    with pytest.raises(MemoryFileError, match="at most"):
        load(path, max_locations=2)
