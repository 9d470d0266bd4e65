"""The visual memory of lookout.interest: translation-invariant read by FFT, write with usage damping,
and losing interest under repeated writes."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from lookout.interest import (
    ConvAutoencoder,
    InterestModel,
    InterestOptions,
    VisualMemory,
    circular_similarity,
    load_autoencoder,
    map_interest,
    save_autoencoder,
)


def _mem(**kw) -> VisualMemory:
    return VisualMemory(8, 4, 6, 7, seed=1, **kw)


def test_translated_copy_reads_back_with_similarity_one_and_its_shift():
    m = _mem(usage=False)
    cube = torch.randn(4, 6, 7, generator=torch.Generator().manual_seed(3))
    cubes = m.memory.clone()
    cubes[5] = cube
    m.memory = cubes
    key = torch.roll(cube, shifts=(2, -3), dims=(-2, -1))
    w, best, shifts = m.address(key)
    assert math.isclose(float(best[5]), 1.0, abs_tol=1e-5)
    # M_5 = roll(key, (-2, 3)), so the best shift of cube 5 is (-2, 3) mod (6, 7)
    assert shifts[5].tolist() == [(-2) % 6, 3 % 7]
    assert int(w.argmax()) == 5
    read = m.read(key)
    assert torch.allclose(read, key, atol=1e-4)


def test_read_weights_sum_to_one():
    m = _mem()
    for seed in range(3):
        key = torch.randn(4, 6, 7, generator=torch.Generator().manual_seed(seed))
        for translation in (True, False):
            m.translation = translation
            w, _, _ = m.address(key)
            assert math.isclose(float(w.sum()), 1.0, rel_tol=1e-5)
            assert (w >= 0).all()


def test_fft_similarity_equals_brute_force_circular_correlation():
    gen = torch.Generator().manual_seed(0)
    key = torch.randn(3, 5, 6, generator=gen, dtype=torch.float64)
    mem = torch.randn(4, 3, 5, 6, generator=gen, dtype=torch.float64)
    g = circular_similarity(key, mem)
    k, m = key.numpy(), mem.numpy()
    for i in range(4):
        for dy in range(5):
            for dx in range(6):
                # sum_x key[x] M_i[x + s]
                brute = (k * np.roll(m[i], shift=(-dy, -dx), axis=(-2, -1))).sum()
                brute /= np.linalg.norm(k) * np.linalg.norm(m[i])
                assert math.isclose(float(g[i, dy, dx]), float(np.clip(brute, -1, 1)), abs_tol=1e-9)


def test_usage_damping_equals_a_hand_computation():
    m = VisualMemory(3, 1, 2, 2, gamma_w=5.0, seed=0)
    m.memory = torch.tensor([[[[1.0, 0.0], [0.0, 0.0]]], [[[0.0, 1.0], [0.0, 0.0]]], [[[0.0, 0.0], [1.0, 1.0]]]])
    m.usage = torch.tensor([0.9, 0.0, 0.5])
    key = torch.tensor([[[0.0, 1.0], [0.2, 0.0]]])
    # by hand: cosines of the key with each cube, softmax(5 tan(pi/2 c)), damping where w < usage
    kn = math.sqrt(1.0 + 0.04)
    c = [0.0, 1.0 / kn, 0.2 / (kn * math.sqrt(2))]
    logits = [5 * math.tan(math.pi / 2 * min(ci, 1 - 1e-6)) for ci in c]
    mx = max(logits)
    e = [math.exp(x - mx) for x in logits]
    w = [x / sum(e) for x in e]
    u = [0.9, 0.0, 0.5]
    damped = [wi * (1 - ui) if wi < ui else wi for wi, ui in zip(w, u)]
    damped = [d / sum(damped) for d in damped]
    mem0 = m.memory.clone()
    got = m.write(key)
    assert np.allclose(got.numpy(), damped, atol=1e-6)
    assert np.allclose(m.usage.numpy(), [d + (1 - d) * ui for d, ui in zip(damped, u)], atol=1e-6)
    want = [(1 - d) * mem0[i] + d * key for i, d in enumerate(damped)]
    assert torch.allclose(m.memory, torch.stack(want), atol=1e-6)


def test_repeated_writes_drive_a_keys_interest_to_about_zero():
    gen = torch.Generator().manual_seed(4)
    key = torch.relu(torch.randn(4, 6, 7, generator=gen))
    for usage in (True, False):
        m = _mem(usage=usage)
        first = m.interest(key)
        for _ in range(30):
            m.write(key)
        assert first > 0.3
        assert m.interest(key) < 0.01, usage


def test_online_loses_interest_in_a_frame_that_stays_and_autoencoder_round_trip(tmp_path):
    torch.manual_seed(0)
    ae = ConvAutoencoder(channels=8, width=8)
    path = tmp_path / "ae.pt"
    save_autoencoder(ae, path)
    ae2 = load_autoencoder(path)
    frame = np.random.default_rng(0).integers(0, 255, (96, 96, 3), dtype=np.uint8)
    model = InterestModel(ae2, InterestOptions(memory_size=10))
    levels = [model.online(frame) for _ in range(20)]
    assert all(math.isfinite(v) for v in levels)
    assert levels[-1] < 0.05 < levels[0]
    frozen = InterestModel(ae2, InterestOptions(memory_size=10, online_write=False))
    same = [frozen.online(frame) for _ in range(3)]
    assert max(same) - min(same) < 1e-6
    path.write_bytes(b"not a model")
    with pytest.raises(ValueError):
        load_autoencoder(path)


def test_a_batch_write_moves_each_cube_by_the_batch_mean_of_its_single_key_updates():
    # the anchor's write of a batch: M <- M + rate * mean_p w_p (key_p - M), all w_p from the same memory
    gen = torch.Generator().manual_seed(5)
    m = VisualMemory(6, 3, 2, 2, usage=False, rate=0.4, seed=2)
    keys = torch.randn(5, 3, 2, 2, generator=gen)
    mem0 = m.memory.clone()
    each = torch.stack([m.write_weights(k) for k in keys])  # (P, N), nothing written yet
    got = m.write(keys)
    assert torch.allclose(got, each, atol=1e-6)
    want = mem0 + 0.4 * torch.stack([(each[:, i].view(-1, 1, 1, 1) * (keys - mem0[i])).mean(dim=0) for i in range(6)])
    assert torch.allclose(m.memory, want, atol=1e-6)
    # the kept spectrum followed the cubes: a read equals one from a memory built fresh from them
    fresh = VisualMemory(6, 3, 2, 2, usage=False, seed=0)
    fresh.memory = m.memory.clone()
    assert torch.allclose(m.read(keys), fresh.read(keys), atol=1e-5)


def test_tile_keys_make_the_interest_blind_to_where_a_tile_sits_in_the_map():
    # with the map's tiles as keys, moving the whole map by a multiple of the tile moves nothing the
    # memory compares: the level of the shifted map equals the original's
    torch.manual_seed(0)
    ae = ConvAutoencoder(channels=8, width=8)
    model = InterestModel(ae, InterestOptions(memory_size=10, patch=3, online_write=False))
    gen = torch.Generator().manual_seed(6)
    model.short_term(codes=torch.relu(torch.randn(20, 8, 12, 12, generator=gen)))
    code = torch.relu(torch.randn(8, 12, 12, generator=gen))
    shifted = torch.roll(code, shifts=(3, -6), dims=(-2, -1))
    assert math.isclose(model.interest(code), model.interest(shifted), rel_tol=1e-5)
    # the whole-map key (patch 12) is not: its read is a blend of whole cubes
    whole = InterestModel(ae, InterestOptions(memory_size=10, patch=12, online_write=False, translation=False))
    whole.short_term(codes=torch.relu(torch.randn(20, 8, 12, 12, generator=gen)))
    assert not math.isclose(whole.interest(code), whole.interest(shifted), rel_tol=1e-3)


def test_bad_tiles_and_write_rates_are_refused():
    ae = ConvAutoencoder(channels=8, width=8)
    with pytest.raises(ValueError, match="patch"):
        InterestModel(ae, InterestOptions(patch=5))
    for cells in (-1, 145):
        with pytest.raises(ValueError, match="level_cells"):
            InterestModel(ae, InterestOptions(level_cells=cells))
    m = VisualMemory(4, 2, 2, 2)
    before = m.memory.clone()
    for rate in (0.0, 1.5):
        with pytest.raises(ValueError, match="rate"):
            VisualMemory(4, 2, 2, 2, rate=rate)
        with pytest.raises(ValueError, match="rate"):
            m.write(torch.ones(2, 2, 2), rate=rate)
    assert torch.equal(m.memory, before)  # a refused write changes nothing


def test_the_level_over_the_most_unlike_cells_equals_a_hand_computation():
    # a 2 x 2 map of 2 channels, 1 - cos per position: (0,0) parallel (0), (0,1) orthogonal (1), (1,0) opposite
    # (2), (1,1) zero in both (counted as equal, 0)
    code = torch.zeros(2, 2, 2)
    read = torch.zeros(2, 2, 2)
    code[:, 0, 0], read[:, 0, 0] = torch.tensor([1.0, 0.0]), torch.tensor([2.0, 0.0])
    code[:, 0, 1], read[:, 0, 1] = torch.tensor([1.0, 0.0]), torch.tensor([0.0, 1.0])
    code[:, 1, 0], read[:, 1, 0] = torch.tensor([0.0, 1.0]), torch.tensor([0.0, -3.0])
    assert math.isclose(map_interest(code, read), (0 + 1 + 2 + 0) / 4, abs_tol=1e-6)
    assert math.isclose(map_interest(code, read, cells=2), (2 + 1) / 2, abs_tol=1e-6)
    assert math.isclose(map_interest(code, read, cells=1), 2.0, abs_tol=1e-6)
    assert math.isclose(map_interest(code, read, cells=4), map_interest(code, read), abs_tol=1e-6)
