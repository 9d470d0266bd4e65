"""Edge filters, bins, resize and candidate layout of envs.vision_features against hand-computed
values on tiny synthetic images."""

from __future__ import annotations

import numpy as np

from lookout.envs import vision_features as vf


def step_image(col: int = 20, lo: float = 0.0, hi: float = 100.0) -> np.ndarray:
    """30 x 40 gray: columns < col are lo, the rest hi (a vertical edge)."""
    g = np.full((30, 40), lo, np.float32)
    g[:, col:] = hi
    return g


def test_vertical_step_filters_and_bins():
    e = vf.edge_maps(step_image())
    sobel, x, y, m45, p45 = e
    # x: I[r, c+1] - I[r, c] jumps at c = 19, every row
    assert x.sum() == 30 and x[:, 19].all()
    # y: no change down a column
    assert y.sum() == 0
    # -45 deg: I[r+1, c+1] - I[r, c]; +45 deg: I[r, c+1] - I[r+1, c]: both at c = 19 for rows 0..28
    assert m45.sum() == 29 and m45[:29, 19].all()
    assert p45.sum() == 29 and p45[:29, 19].all()
    # sobel at the kernel centre: columns 19 and 20 (Gx = 400), rows 1..28 (valid region)
    assert sobel.sum() == 56 and sobel[1:29, 19].all() and sobel[1:29, 20].all()

    hor, ver = vf.bin_counts(e)
    # horizontal bins: 4 columns each -> column 19 in bin 4, column 20 in bin 5
    np.testing.assert_array_equal(hor[1], [0, 0, 0, 0, 30, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(hor[0], [0, 0, 0, 0, 28, 28, 0, 0, 0, 0])
    # vertical bins: 3 rows each
    np.testing.assert_array_equal(ver[1], [3] * 10)
    np.testing.assert_array_equal(ver[0], [4, 6, 6, 6, 6, 6, 6, 6, 6, 4])
    np.testing.assert_array_equal(ver[3], [3] * 9 + [2])


def test_single_pixel_separates_the_diagonals():
    g = np.zeros((30, 40), np.float32)
    g[10, 10] = 100.0
    _, x, y, m45, p45 = vf.edge_maps(g)
    assert {tuple(p) for p in np.argwhere(x)} == {(10, 9), (10, 10)}
    assert {tuple(p) for p in np.argwhere(y)} == {(9, 10), (10, 10)}
    assert {tuple(p) for p in np.argwhere(m45)} == {(9, 9), (10, 10)}
    assert {tuple(p) for p in np.argwhere(p45)} == {(10, 9), (9, 10)}


def test_threshold_is_strict():
    g = step_image(hi=vf.DIFF_THRESHOLD)  # a step of exactly the threshold is not an edge
    assert vf.edge_maps(g)[1].sum() == 0
    assert vf.edge_maps(step_image(hi=vf.DIFF_THRESHOLD + 1))[1].sum() == 30


def test_horizontal_step_is_a_y_edge():
    g = np.zeros((30, 40), np.float32)
    g[15:] = 200.0
    _, x, y, _, _ = vf.edge_maps(g)
    assert x.sum() == 0 and y.sum() == 40 and y[14].all()
    hor, ver = vf.bin_counts(y)
    np.testing.assert_array_equal(hor, [4] * 10)
    np.testing.assert_array_equal(ver, [0, 0, 0, 0, 40, 0, 0, 0, 0, 0])  # row 14 in bin 4 (rows 12-14)


def test_resize_is_block_mean_and_identity():
    rng = np.random.default_rng(0)
    img = rng.uniform(0, 255, (60, 80)).astype(np.float32)
    out = vf.resize(img)
    assert out.shape == (30, 40)
    np.testing.assert_allclose(out, img.reshape(30, 2, 40, 2).mean(axis=(1, 3)), rtol=1e-5)
    small = rng.uniform(0, 255, (30, 40)).astype(np.float32)
    np.testing.assert_allclose(vf.resize(small), small, rtol=1e-5)
    # 80 x 40 (the vision tasks' camera) -> 40 x 30: rows average fractional overlaps
    tall = np.repeat(np.arange(40, dtype=np.float32)[:, None], 80, axis=1)
    r = vf.resize(tall)
    assert r.shape == (30, 40)
    np.testing.assert_allclose(r[0], 0.25, rtol=1e-4)  # rows 0 (weight 1) and 1 (weight 1/3)


def test_gray_and_candidates_layout_and_batch():
    rgb = np.zeros((30, 40, 3), np.uint8)
    rgb[:, 20:] = 200  # gray 200 step
    c = vf.candidates(rgb)
    assert c.shape == (10, 10) and c.dtype == np.float32
    # candidate 3 = x differentiation along the horizontal: 30 edge pixels in bin 4, / (30 rows x 4 cols)
    np.testing.assert_allclose(c[2], np.eye(10)[4] * 30 / 120)
    # candidate 4 = x differentiation along the vertical: 3 per bin, / (40 cols x 3 rows)
    np.testing.assert_allclose(c[3], np.full(10, 3 / 120))
    # candidate 6 (y along the vertical) is empty
    assert c[5].sum() == 0
    batch = vf.candidates(np.stack([rgb, rgb[:, ::-1]]))
    assert batch.shape == (2, 10, 10)
    np.testing.assert_allclose(batch[0], c)
    assert vf.select(batch, (3, 4)).shape == (2, 20)
    np.testing.assert_allclose(vf.select(c, (4, 3)), np.concatenate([c[3], c[2]]))
    assert vf.candidate_name(1) == "sobel/horizontal" and vf.candidate_name(10) == "p45/vertical"
