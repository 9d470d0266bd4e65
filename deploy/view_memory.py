"""A Sparse Distributed Memory of camera views (Mendes, Coimbra and Crisostomo, "Path Planning for
Robot Navigation using View Sequences", sections 3.2, 4 and 5).

What is stored is the paper's vector ``<image, seq_id, i, timestamp, motion>`` (eq. 2): an 8-bit
grey image (64 x 80 = 5120 bytes) and four integers. The memory follows section 3.2:

- **Hard locations placed by Randomised Reallocation** (Ratitch and Precup): the memory starts
  empty; a write that finds fewer than ``min_locations`` hard locations within the radius of its
  address allocates the missing ones, each at the datum's address plus uniform integer noise of
  at most ``spread`` grey levels per pixel (so the new location is well inside the radius).
- **Integers and an arithmetic distance.** Addresses and contents are bytes; the distance is L1.
  It is reported per pixel (the mean absolute grey-level difference, 0..255) so that a radius
  reads the same at any image size.
- **Learning** ``h_t = h_{t-1} + alpha (x - h_{t-1})`` on every activated location, alpha = 1 by
  default (one-shot learning: a location holds the last datum written to it).
- **Reading** activates the locations within the radius; the image read is the mean of their
  contents (Kanerva's averaging read), and the symbolic fields (sequence, index, timestamp,
  motion) are those of the nearest active location, since averaging a sequence id means nothing.
- **Sequence restriction** (section 5.3, after Jaeckel and Karlsson): the sequence id is an
  address coordinate that a read may fix, which truncates the address space to that sequence's
  locations; an index window truncates it further to the part of the sequence being followed.
- **Filtering** (section 5.1): a view is stored only when no location lies within the radius
  (:meth:`ViewMemory.learn`).

Files (:meth:`save` / :func:`load`) are ``.npz`` without pickles, validated on load: a corrupt,
truncated or mismatched file is a :class:`MemoryFileError` naming what is wrong, and loading never
writes. Saving goes through a temporary file and a rename, so an interrupted save leaves the old
file as it was.
"""

from __future__ import annotations

import json
import os
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

FORMAT = "lookout-sdm-views"
#: 2: views are blurred after equalisation (lookout.envs.routes.view_of), so a version-1 file's
#: views would not compare with live ones; 3: views are equalised per region (CLAHE), not globally
VERSION = 3
IMAGE_SHAPE = (64, 80)  # the paper's 5120-byte image (section 4), rows x columns
#: a file may hold at most this many hard locations (64 x 80 bytes each, twice: ~200 MB)
MAX_LOCATIONS = 20_000
MAX_FILE_BYTES = 512 * 2**20
MAX_META_BYTES = 4 * 2**20
#: motion characters (section 4: "a single character"): yaw-rate levels from the sharpest right
#: turn (0) through straight ahead (4) to the sharpest left (8); nine levels, so that the mean
#: motion over a filtered stretch of a gentle curve is not rounded to straight
MOTIONS = "012345678"


class MemoryFileError(ValueError):
    """A memory file that cannot be used: unreadable, corrupt, or not a view memory of this shape."""


def shift_search(
    image: np.ndarray, stack: np.ndarray, max_shift: int, trim: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """The one horizontal shift search of the memory and the navigator: per image of ``stack``
    (n, h, w), the least mean absolute difference over shifts s in +-max_shift between the central
    columns of ``image`` (h, w) and that image moved by s (``image(x) ~ stack(x - s)``), and that s.
    Of equal distances the smallest |s| wins. ``trim`` leaves out that fraction of the columns,
    the ones that differ most."""
    h, w = image.shape
    m = int(max_shift)
    if not 0 < m < w // 2:
        raise ValueError(f"max_shift must be in (0, {w // 2}), got {max_shift}")
    if not 0.0 <= trim < 1.0:
        raise ValueError(f"trim must be in [0, 1), got {trim}")
    x = image[:, m : w - m]
    keep = max(1, int(round((w - 2 * m) * (1.0 - trim))))
    shifts = np.array(sorted(range(-m, m + 1), key=lambda s: (abs(s), s)))
    d = np.empty((len(shifts), stack.shape[0]))
    for k, s in enumerate(shifts):
        cols = np.abs(stack[:, :, m - s : w - m - s] - x).mean(axis=1)  # (n, columns)
        d[k] = (np.sort(cols, axis=1)[:, :keep] if keep < cols.shape[1] else cols).mean(axis=1)
    best = d.argmin(axis=0)
    return d[best, np.arange(d.shape[1])], shifts[best]


@dataclass(frozen=True)
class Recall:
    """What a read returns. ``distance`` is per pixel from the query to the nearest location
    considered (in radius or not); ``active`` is how many locations were within the radius."""

    seq: int
    index: int
    timestamp: int
    motion: str
    distance: float
    active: int
    image: np.ndarray
    shift: int = 0  # a shift-tolerant read: the horizontal shift of the nearest location (see read)

    @property
    def in_radius(self) -> bool:
        return self.active > 0


class ViewMemory:
    """The SDM (module docstring). ``radius`` is per pixel (mean absolute grey-level difference)."""

    def __init__(
        self,
        radius: float,
        *,
        min_locations: int = 1,
        alpha: float = 1.0,
        spread: int = 2,
        image_shape: tuple[int, int] = IMAGE_SHAPE,
        seed: int = 0,
        max_locations: int = MAX_LOCATIONS,
        write_radius: float | None = None,
    ):
        if radius <= 0:
            raise ValueError(f"radius must be > 0, got {radius}")
        if not 0.0 <= alpha <= 1.0:
            raise ValueError(f"alpha must be in [0, 1], got {alpha}")
        if min_locations < 1:
            raise ValueError(f"min_locations must be >= 1, got {min_locations}")
        if spread < 0 or spread >= radius:
            raise ValueError(f"spread must be in [0, radius) so a new location is within the radius, got {spread}")
        self.radius, self.min_locations, self.alpha, self.spread = (
            float(radius),
            int(min_locations),
            float(alpha),
            int(spread),
        )
        # filtering and writes use write_radius (default: the activation radius, as the paper);
        # reads use radius. A smaller write radius stores views closer together than the radius
        write_radius = self.radius if write_radius is None else float(write_radius)
        if not spread < write_radius <= self.radius:
            raise ValueError(f"write_radius must be in (spread, radius], got {write_radius}")
        self.write_radius = write_radius
        self.image_shape = tuple(int(v) for v in image_shape)
        self.pixels = int(np.prod(self.image_shape))
        self.max_locations = int(max_locations)
        self.rng = np.random.default_rng(seed)
        self.addresses = np.zeros((0, self.pixels), np.uint8)
        self.contents = np.zeros((0, self.pixels), np.float32)  # float: alpha < 1 blends
        self.meta = np.zeros((0, 4), np.int64)  # seq, index, timestamp, motion code
        self.writes = 0

    # --- sizes ---
    def __len__(self) -> int:
        return int(self.addresses.shape[0])

    @property
    def nbytes(self) -> int:
        """Bytes of the hard locations as stored (addresses and contents as bytes, 4 integers)."""
        return len(self) * (2 * self.pixels + 4 * 8)

    def sequences(self) -> list[int]:
        return sorted({int(s) for s in self.meta[:, 0]})

    def indices(self, seq: int) -> np.ndarray:
        """The indices stored for ``seq``, sorted."""
        return np.unique(self.meta[self.meta[:, 0] == seq, 1])

    # --- distance ---
    def _flat(self, image: np.ndarray) -> np.ndarray:
        image = np.asarray(image)
        if image.shape != self.image_shape or image.dtype != np.uint8:
            raise ValueError(f"a view must be uint8 {self.image_shape}, got {image.dtype} {image.shape}")
        return image.reshape(-1)

    def distances(self, image: np.ndarray, rows: np.ndarray | None = None) -> np.ndarray:
        """Per-pixel L1 distance from ``image`` to the addresses (all, or ``rows``)."""
        x = self._flat(image).astype(np.int16)
        a = self.addresses if rows is None else self.addresses[rows]
        return np.abs(a.astype(np.int16) - x).sum(axis=1, dtype=np.int64) / self.pixels

    def shifted_distances(
        self, image: np.ndarray, rows: np.ndarray, max_shift: int, trim: float = 0.0
    ) -> tuple[np.ndarray, np.ndarray]:
        """Per row, the least per-pixel L1 distance over horizontal shifts s in +-max_shift between
        the central columns of ``image`` and the address moved by s (``image(x) ~ address(x - s)``),
        and that s. ``trim``: the distance leaves out that fraction of the columns, the ones that
        differ most, so that something standing in part of the view (a parked car) does not move
        the whole view out of the radius or drag the shift."""
        h, w = self.image_shape
        x = self._flat(image).reshape(h, w).astype(np.int16)
        return shift_search(x, self.addresses[rows].reshape(-1, h, w).astype(np.int16), max_shift, trim)

    def _rows(self, seq: int | None, window: tuple[int, int] | None, exclude_seq: int | None = None) -> np.ndarray:
        keep = np.ones(len(self), bool)
        if seq is not None:
            keep &= self.meta[:, 0] == seq
        if exclude_seq is not None:
            keep &= self.meta[:, 0] != exclude_seq
        if window is not None:
            keep &= (self.meta[:, 1] >= window[0]) & (self.meta[:, 1] <= window[1])
        return np.flatnonzero(keep)

    # --- read ---
    def read(
        self,
        image: np.ndarray,
        seq: int | None = None,
        window: tuple[int, int] | None = None,
        exclude_seq: int | None = None,
        max_shift: int = 0,
        trim: float = 0.0,
    ) -> Recall | None:
        """Read at ``image``; ``seq`` fixes the sequence coordinate, ``window`` = (lo, hi) the index
        range, ``exclude_seq`` leaves one sequence out (the one being taught). ``max_shift`` > 0:
        a shift-tolerant read, the distance to each location is the least over horizontal shifts
        (:meth:`shifted_distances`), so a view seen with the head turned a little still reads
        within the radius, and the shift is returned. None when no location is addressable."""
        rows = self._rows(seq, window, exclude_seq)
        if rows.size == 0:
            return None
        if max_shift:
            d, shifts = self.shifted_distances(image, rows, max_shift, trim)
        else:
            d, shifts = self.distances(image, rows), np.zeros(rows.size, np.int64)
        near = int(np.argmin(d))
        active = rows[d <= self.radius]
        best = rows[near]
        if active.size:
            mean = self.contents[active].mean(axis=0)
        else:
            mean = self.contents[best]
        s, i, t, m = (int(v) for v in self.meta[best])
        return Recall(
            seq=s,
            index=i,
            timestamp=t,
            motion=MOTIONS[m],
            distance=float(d[near]),
            active=int(active.size),
            image=np.clip(np.rint(mean), 0, 255).astype(np.uint8).reshape(self.image_shape),
            shift=int(shifts[near]),
        )

    # --- write ---
    def write(
        self, image: np.ndarray, seq: int, index: int, timestamp: int, motion: str, own_sequence: bool = False
    ) -> int:
        """Store one datum at its own address (auto-associative), by Randomised Reallocation;
        returns the number of hard locations allocated for it. ``own_sequence``: the sequence id
        is part of the address, so only locations of ``seq`` are activated (others are far)."""
        if motion not in MOTIONS or len(motion) != 1:
            raise ValueError(f"motion must be one of {MOTIONS!r}, got {motion!r}")
        x = self._flat(image)
        meta = np.array([seq, index, timestamp, MOTIONS.index(motion)], np.int64)
        rows = self._rows(seq if own_sequence else None, None)
        active = rows[self.distances(image, rows) <= self.write_radius] if rows.size else np.zeros(0, np.int64)
        missing = max(0, self.min_locations - active.size)
        if len(self) + missing > self.max_locations:
            raise MemoryError(f"the memory is full ({len(self)} of {self.max_locations} hard locations)")
        if missing:
            noise = self.rng.integers(-self.spread, self.spread + 1, (missing, self.pixels)) if self.spread else 0
            new = np.clip(x.astype(np.int16) + noise, 0, 255).astype(np.uint8).reshape(missing, self.pixels)
            first = len(self)
            self.addresses = np.concatenate([self.addresses, new])
            # a new location starts empty (zeros), then learns like every active one
            self.contents = np.concatenate([self.contents, np.zeros((missing, self.pixels), np.float32)])
            self.meta = np.concatenate([self.meta, np.zeros((missing, 4), np.int64)])
            active = np.concatenate([active, np.arange(first, first + missing)])
        self.contents[active] += self.alpha * (x.astype(np.float32) - self.contents[active])
        self.meta[active] = meta  # symbolic fields: the last datum (alpha = 1 keeps them consistent)
        self.writes += 1
        return missing

    def relabel(self, seq: int, index: int, motion: str) -> int:
        """Set the motion of the locations holding ``(seq, index)``; returns how many."""
        rows = (self.meta[:, 0] == seq) & (self.meta[:, 1] == index)
        self.meta[rows, 3] = MOTIONS.index(motion)
        return int(rows.sum())

    def append(self, image: np.ndarray, seq: int, index: int, timestamp: int, motion: str) -> None:
        """Store the datum in a location of its own at exactly its address, activating nothing:
        a plain exemplar store (the exact nearest-neighbour baseline), not an SDM write."""
        if motion not in MOTIONS or len(motion) != 1:
            raise ValueError(f"motion must be one of {MOTIONS!r}, got {motion!r}")
        if len(self) >= self.max_locations:
            raise MemoryError(f"the memory is full ({len(self)} of {self.max_locations} hard locations)")
        x = self._flat(image)
        self.addresses = np.concatenate([self.addresses, x[None]])
        self.contents = np.concatenate([self.contents, x[None].astype(np.float32)])
        self.meta = np.concatenate([self.meta, np.array([[seq, index, timestamp, MOTIONS.index(motion)]], np.int64)])
        self.writes += 1

    def learn(
        self,
        image: np.ndarray,
        seq: int,
        index: int,
        timestamp: int,
        motion: str,
        filtering: bool = True,
        force: bool = False,
        exemplars: bool = False,
        own_sequence: bool = False,
    ) -> bool:
        """Section 5.1: store the view unless a location lies within the radius (``filtering``);
        ``force`` stores it anyway (a route's first and last views), in a location of its own
        (:meth:`append`); ``exemplars`` stores every view that way instead of an SDM write.
        True when stored. ``own_sequence``: filter (and write) against this sequence's locations
        only, the sequence id being part of the address (reads restricted to a sequence could not
        recall a view of another one that stands in for this one's)."""
        if filtering and not force:
            rows = self._rows(seq if own_sequence else None, None)
            if rows.size and float(self.distances(image, rows).min()) <= self.write_radius:
                return False
        if exemplars or force:
            # a forced view gets a location of its own: an SDM write would overwrite the
            # neighbours in its radius (alpha = 1), losing the views they hold
            self.append(image, seq, index, timestamp, motion)
        else:
            self.write(image, seq, index, timestamp, motion, own_sequence=own_sequence)
        return True

    # --- files ---
    def save(self, path: str | Path, extra: dict[str, Any] | None = None) -> None:
        """Write the memory and ``extra`` (JSON: routes, graph, calibration) atomically."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        meta = {
            "format": FORMAT,
            "version": VERSION,
            "image_shape": list(self.image_shape),
            "radius": self.radius,
            "write_radius": self.write_radius,
            "min_locations": self.min_locations,
            "alpha": self.alpha,
            "spread": self.spread,
            "locations": len(self),
            "writes": self.writes,
            "extra": extra or {},
        }
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        with open(tmp, "wb") as f:
            np.savez(
                f,
                meta=np.frombuffer(json.dumps(meta).encode(), np.uint8),
                addresses=self.addresses,
                contents=np.clip(np.rint(self.contents), 0, 255).astype(np.uint8),
                records=self.meta,
            )
        os.replace(tmp, path)


def load(
    path: str | Path, *, max_locations: int = MAX_LOCATIONS, image_shape: tuple[int, int] | None = IMAGE_SHAPE
) -> tuple[ViewMemory, dict[str, Any]]:
    """A memory and its ``extra`` from ``path``, validated (module docstring); never writes."""
    path = Path(path)

    def bad(why: str) -> MemoryFileError:
        return MemoryFileError(f"{path}: {why}")

    try:
        size = path.stat().st_size
    except OSError as e:
        raise bad(f"cannot read ({e.strerror})") from None
    if size > MAX_FILE_BYTES:
        raise bad(f"{size} bytes is more than a view memory may be ({MAX_FILE_BYTES})")
    try:
        with zipfile.ZipFile(path) as z:
            names = set(z.namelist())
            want = {"meta.npy", "addresses.npy", "contents.npy", "records.npy"}
            if names != want:
                raise bad(f"not a view memory: holds {sorted(names)}, expected {sorted(want)}")
            for info in z.infolist():  # bound what decompression could expand to
                if info.file_size > MAX_FILE_BYTES:
                    raise bad(f"{info.filename} would expand to {info.file_size} bytes")
        with np.load(path, allow_pickle=False) as npz:
            raw = npz["meta"]
            if raw.dtype != np.uint8 or raw.ndim != 1 or raw.size > MAX_META_BYTES:
                raise bad("the header is not a bounded JSON byte string")
            meta = json.loads(raw.tobytes().decode())
            arrays = {k: npz[k] for k in ("addresses", "contents", "records")}
    except MemoryFileError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, UnicodeDecodeError, KeyError) as e:
        raise bad(f"corrupt or not a view memory ({type(e).__name__}: {e})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise bad(f"not a view memory (format {meta.get('format') if isinstance(meta, dict) else None!r})")
    if meta.get("version") != VERSION:
        raise bad(f"format version {meta.get('version')!r}, this code reads {VERSION}")
    try:
        shape = tuple(int(v) for v in meta["image_shape"])
        n = int(meta["locations"])
        mem = ViewMemory(
            float(meta["radius"]),
            min_locations=int(meta["min_locations"]),
            alpha=float(meta["alpha"]),
            spread=int(meta["spread"]),
            image_shape=shape,
            max_locations=max_locations,
            write_radius=float(meta.get("write_radius", meta["radius"])),
        )
    except (KeyError, TypeError, ValueError) as e:
        raise bad(f"bad header ({e})") from None
    if image_shape is not None and shape != tuple(image_shape):
        raise bad(f"views are {shape}, expected {tuple(image_shape)}")
    if not 0 <= n <= max_locations:
        raise bad(f"{n} hard locations, at most {max_locations} allowed")
    a, c, r = arrays["addresses"], arrays["contents"], arrays["records"]
    for name, arr, dtype, cols in (
        ("addresses", a, np.uint8, mem.pixels),
        ("contents", c, np.uint8, mem.pixels),
        ("records", r, np.int64, 4),
    ):
        if arr.dtype != dtype or arr.shape != (n, cols):
            raise bad(f"{name} is {arr.dtype} {arr.shape}, expected {np.dtype(dtype)} {(n, cols)}")
    if n and (r[:, 3].min() < 0 or r[:, 3].max() >= len(MOTIONS) or r[:, 1].min() < 0):
        raise bad("records hold a motion code or an index out of range")
    mem.addresses, mem.contents, mem.meta = a.copy(), c.astype(np.float32), r.copy()
    mem.writes = int(meta.get("writes", n))
    extra = meta.get("extra", {})
    if not isinstance(extra, dict):
        raise bad("extra is not a mapping")
    return mem, extra
