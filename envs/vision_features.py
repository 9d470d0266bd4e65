"""Edge-distribution features of Choi, Lee and Won (2011), vectorized in numpy.

The pipeline of the paper's image processing, for one image or a batch:

1. resize the camera image to 40 x 30 (area averaging: each output pixel is the mean of the input
   pixels it covers), 2. convert to gray (luma), 3. extract edge pixels with five filters,
4. count edge pixels in 10 bins along the horizontal direction (columns, 4 per bin) and in 10 bins
   along the vertical direction (rows, 3 per bin).

The 10 *candidate features* (the paper's Table 1) are the 5 filters x 2 directions; each candidate
is a 10-bin distribution (edge pixels per bin / pixels per bin, in [0, 1]). Feature selection
picks 1 to 4 candidates (C(10,1) + ... + C(10,4) = 385 subsets); the recognizer's input is the
concatenation of the chosen candidates' bins. Numbering, 1-based as in the paper:

====  ==========================  =====================
 k     filter                      distribution along
====  ==========================  =====================
 1     Sobel (|Gx| + |Gy|)         horizontal (columns)
 2     Sobel                       vertical (rows)
 3     x differentiation           horizontal
 4     x differentiation           vertical
 5     y differentiation           horizontal
 6     y differentiation           vertical
 7     -45 deg differentiation     horizontal
 8     -45 deg differentiation     vertical
 9     +45 deg differentiation     horizontal
 10    +45 deg differentiation     vertical
====  ==========================  =====================

Filters (image rows grow downward, columns to the right; ``I`` the gray image as float):

- x:      ``I[r, c+1] - I[r, c]``
- y:      ``I[r+1, c] - I[r, c]``
- -45 deg: ``I[r+1, c+1] - I[r, c]``  (towards the lower right)
- +45 deg: ``I[r, c+1] - I[r+1, c]``  (towards the upper right)
- Sobel:  ``|Gx| + |Gy|`` with the 3x3 Sobel kernels (valid region)

A pixel is an edge pixel when ``|response| > threshold`` (``DIFF_THRESHOLD`` gray levels for the
differences; ``SOBEL_THRESHOLD`` = 4x that for Sobel, whose response to a step is 4x the step).
The response is written at the anchor pixel ``(r, c)`` (Sobel: the kernel centre); rows/columns
the filter cannot cover stay non-edge, so every edge map is (30, 40).
"""

from __future__ import annotations

import numpy as np

OUT_W, OUT_H = 40, 30
BINS = 10
FILTERS = ("sobel", "x", "y", "m45", "p45")
DIRECTIONS = ("horizontal", "vertical")
NUM_CANDIDATES = len(FILTERS) * len(DIRECTIONS)
DIFF_THRESHOLD = 24.0
SOBEL_THRESHOLD = 4 * DIFF_THRESHOLD


def candidate_name(k: int) -> str:
    """1-based candidate number -> 'sobel/horizontal' etc."""
    f, d = divmod(k - 1, 2)
    return f"{FILTERS[f]}/{DIRECTIONS[d]}"


def _area_matrix(n_in: int, n_out: int) -> np.ndarray:
    """(n_out, n_in) weights: output cell i averages the input cells it covers (fractional overlap)."""
    edges = np.linspace(0.0, n_in, n_out + 1)
    lo, hi = edges[:-1, None], edges[1:, None]
    j = np.arange(n_in)[None, :]
    overlap = np.clip(np.minimum(hi, j + 1) - np.maximum(lo, j), 0.0, None)
    return overlap / overlap.sum(axis=1, keepdims=True)


def to_gray(img: np.ndarray) -> np.ndarray:
    """(..., H, W, 3) uint8 RGB or (..., H, W) gray -> (..., H, W) float32 luma in 0..255."""
    a = np.asarray(img, dtype=np.float32)
    if a.ndim >= 3 and a.shape[-1] == 3:
        return a[..., 0] * 0.299 + a[..., 1] * 0.587 + a[..., 2] * 0.114
    return a


def resize(gray: np.ndarray, width: int = OUT_W, height: int = OUT_H) -> np.ndarray:
    """(..., H, W) -> (..., height, width) by area averaging (exact block means for integer ratios)."""
    g = np.asarray(gray, dtype=np.float32)
    ah = _area_matrix(g.shape[-2], height).astype(np.float32)
    aw = _area_matrix(g.shape[-1], width).astype(np.float32)
    return ah @ g @ aw.T


def edge_maps(
    gray: np.ndarray, diff_threshold: float = DIFF_THRESHOLD, sobel_threshold: float = SOBEL_THRESHOLD
) -> np.ndarray:
    """(..., H, W) gray -> (..., 5, H, W) bool edge maps in FILTERS order."""
    g = np.asarray(gray, dtype=np.float32)
    out = np.zeros(g.shape[:-2] + (len(FILTERS),) + g.shape[-2:], dtype=bool)
    # sobel (valid 3x3), anchored at the centre
    gx = (g[..., :-2, 2:] + 2 * g[..., 1:-1, 2:] + g[..., 2:, 2:]) - (
        g[..., :-2, :-2] + 2 * g[..., 1:-1, :-2] + g[..., 2:, :-2]
    )
    gy = (g[..., 2:, :-2] + 2 * g[..., 2:, 1:-1] + g[..., 2:, 2:]) - (
        g[..., :-2, :-2] + 2 * g[..., :-2, 1:-1] + g[..., :-2, 2:]
    )
    out[..., 0, 1:-1, 1:-1] = (np.abs(gx) + np.abs(gy)) > sobel_threshold
    out[..., 1, :, :-1] = np.abs(g[..., :, 1:] - g[..., :, :-1]) > diff_threshold
    out[..., 2, :-1, :] = np.abs(g[..., 1:, :] - g[..., :-1, :]) > diff_threshold
    out[..., 3, :-1, :-1] = np.abs(g[..., 1:, 1:] - g[..., :-1, :-1]) > diff_threshold
    out[..., 4, :-1, :-1] = np.abs(g[..., :-1, 1:] - g[..., 1:, :-1]) > diff_threshold
    return out


def bin_counts(edges: np.ndarray, bins: int = BINS) -> tuple[np.ndarray, np.ndarray]:
    """(..., H, W) bool -> (horizontal (..., bins), vertical (..., bins)) edge-pixel counts.

    Horizontal: columns split into ``bins`` equal groups (W must be a multiple of bins), counting
    over all rows; vertical: rows split likewise (H a multiple of bins)."""
    e = np.asarray(edges, dtype=np.int64)
    h, w = e.shape[-2:]
    if h % bins or w % bins:
        raise ValueError(f"edge map {h}x{w}: height and width must be multiples of {bins}")
    cols = e.sum(axis=-2)  # (..., W)
    rows = e.sum(axis=-1)  # (..., H)
    horizontal = cols.reshape(cols.shape[:-1] + (bins, w // bins)).sum(-1)
    vertical = rows.reshape(rows.shape[:-1] + (bins, h // bins)).sum(-1)
    return horizontal, vertical


def candidates(img: np.ndarray, diff_threshold: float = DIFF_THRESHOLD) -> np.ndarray:
    """Camera image(s) (..., H, W, 3) uint8 or (..., H, W) gray -> (..., 10, 10) float32 candidate
    features: row k-1 is candidate k (see the table above), each bin = edge pixels / pixels in it."""
    g = resize(to_gray(img))
    e = edge_maps(g, diff_threshold, 4 * diff_threshold)  # (..., 5, 30, 40)
    hor, ver = bin_counts(e)  # (..., 5, 10) each
    hor = hor / float(OUT_H * (OUT_W // BINS))
    ver = ver / float(OUT_W * (OUT_H // BINS))
    return np.stack([hor, ver], axis=-2).reshape(e.shape[:-3] + (NUM_CANDIDATES, BINS)).astype(np.float32)


def select(cands: np.ndarray, subset: tuple[int, ...]) -> np.ndarray:
    """(..., 10, 10) candidates -> (..., 10 * len(subset)) recognizer input of 1-based ``subset``."""
    idx = [k - 1 for k in subset]
    c = np.asarray(cands)[..., idx, :]
    return c.reshape(c.shape[:-2] + (len(idx) * BINS,))
