"""The views of the generated homes (stand-in for R3ED): built once per machine, cached.

For one home (homes.py): grid nodes on free floor (a robot disk of radius
:data:`~lookout.envs.active_objects.homes.ROBOT_RADIUS` fits), their neighbours in the 8 move
directions (the straight segment stays free), and for every node x 8 yaws a depth render from
the robot's head camera (PyBullet's tiny renderer, with its segmentation mask). Depth is
back-projected to world-frame points, pixels past :data:`MAX_RANGE` dropped, and the rest
farthest-point sampled to a fixed count; each point keeps the index of the object it hit (-1 for
floor, walls and ceiling). ``visible[v, m]`` counts the sampled points of object m in view v.

Building is deterministic: the same (seed, home, parameters) gives byte-identical arrays.
"""

from __future__ import annotations

import fcntl
import logging
import math
import os
import time
import zipfile
from pathlib import Path

import numpy as np

from lookout.envs.active_objects.homes import (
    CLEARANCE,
    ROBOT_RADIUS,
    HomeSpec,
    build_scene,
    generate_home,
    grid_nodes,
    neighbor_table,
)
from lookout.envs.active_objects.views import HOMES, YAWS, HomeViews

log = logging.getLogger(__name__)

#: camera on the robot's head: height above the floor (m), pitch down (deg), horizontal field of view (deg)
CAMERA_HEIGHT = 0.85
CAMERA_PITCH_DEG = 12.0
CAMERA_HFOV_DEG = 65.0
NEAR, FAR = 0.05, 6.0
#: points farther than this from the camera (m) are dropped, as a depth sensor's range would
MAX_RANGE = 5.0
IMAGE_WIDTH, IMAGE_HEIGHT = 128, 96
#: farthest-point sampling runs on at most this many times points_per_view random valid pixels
FPS_POOL = 2
#: views farthest-point sampled together (one numpy pass over the batch)
FPS_BATCH = 32
#: cells of the footprint map (m)
FOOTPRINT_RES = 0.05
#: bump when the homes or the rendering change, so cached files of the old kind are rebuilt
VERSION = 3


def default_cache_dir(cache_dir: str | Path | None = None) -> Path:
    """``cache_dir`` when given (non-empty), else ~/.cache/lookout/active_objects."""
    if cache_dir:
        return Path(cache_dir).expanduser()
    return Path(os.path.expanduser("~/.cache/lookout/active_objects"))


def home_path(cache_dir: str | Path, seed: int, home: int, points_per_view: int, grid_step: float) -> Path:
    return Path(cache_dir) / f"home_s{int(seed)}_h{int(home)}_n{int(points_per_view)}_g{grid_step:g}_v{VERSION}.npz"


def _check_params(seed: int, home: int, points_per_view: int, grid_step: float, width: int, height: int) -> None:
    if int(seed) != seed or seed < 0:
        raise ValueError(f"dataset seed must be an integer >= 0, got {seed!r}")
    if int(home) != home or not 1 <= home <= HOMES:
        raise ValueError(f"home must be 1..{HOMES}, got {home!r}")
    if int(points_per_view) != points_per_view or points_per_view < 1:
        raise ValueError(f"points_per_view must be a positive integer, got {points_per_view!r}")
    if not (0.2 <= grid_step <= 2.0):
        raise ValueError(f"grid_step must be in [0.2, 2.0] m, got {grid_step!r}")
    if width < 8 or height < 6:
        raise ValueError(f"image must be at least 8 x 6 pixels, got {width} x {height}")


def camera_rays(width: int, height: int) -> np.ndarray:
    """(H*W, 3) per-pixel ray directions in the camera frame (right, up, forward), scaled so the
    forward component is 1: a pixel at eye depth z is at ``z * ray``. The tiny renderer samples
    pixel (row i, column j) at NDC (2j/W - 1, 1 - 2(i+1)/H), not at the pixel centre: with these
    rays the back-projected points fall on the surfaces to within a millimetre (measured against
    the furniture boxes), pixel centres would be off by up to half a pixel."""
    tx = math.tan(math.radians(CAMERA_HFOV_DEG) / 2)
    ty = tx * height / width
    xn = (2 * np.arange(width) / width - 1) * tx
    yn = (1 - 2 * (np.arange(height) + 1.0) / height) * ty
    gx, gy = np.meshgrid(xn, yn, indexing="xy")
    return np.stack([gx.ravel(), gy.ravel(), np.ones(gx.size)], axis=1)


def camera_basis(yaw: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(right, up, forward) world unit vectors of the camera at yaw index ``yaw``."""
    a, pt = yaw * math.pi / 4, math.radians(CAMERA_PITCH_DEG)
    fwd = np.array([math.cos(a) * math.cos(pt), math.sin(a) * math.cos(pt), -math.sin(pt)])
    right = np.array([math.sin(a), -math.cos(a), 0.0])
    up = np.cross(right, fwd)
    return right, up, fwd


def fps(points: np.ndarray, k: int) -> np.ndarray:
    """Indices of ``k`` farthest-point samples of ``points`` (P, 3), starting from index 0; P >= k."""
    return fps_batch(np.asarray(points)[None], k)[0]


def fps_batch(points: np.ndarray, k: int) -> np.ndarray:
    """(B, k) farthest-point sample indices of each of B clouds ``points`` (B, P, 3), each starting
    from its index 0. One pass serves the whole batch, which amortises numpy's per-call overhead
    (the loop over k is the cost); a cloud padded with copies of its point 0 samples as unpadded
    while it has k distinct points, since copies sit at distance 0 once point 0 is taken."""
    b, n = points.shape[:2]
    if k > n:
        raise ValueError(f"cannot pick {k} of {n} points")
    x, y, z = (np.ascontiguousarray(points[:, :, c], dtype=np.float32) for c in range(3))
    out = np.empty((b, k), np.int64)
    dist = np.full((b, n), np.inf, np.float32)
    t, u = np.empty((b, n), np.float32), np.empty((b, n), np.float32)
    rows = np.arange(b)
    i = np.zeros(b, np.int64)
    for s in range(k):
        out[:, s] = i
        np.subtract(x, x[rows, i][:, None], out=t)
        np.multiply(t, t, out=t)
        np.subtract(y, y[rows, i][:, None], out=u)
        np.multiply(u, u, out=u)
        np.add(t, u, out=t)
        np.subtract(z, z[rows, i][:, None], out=u)
        np.multiply(u, u, out=u)
        np.add(t, u, out=t)
        np.minimum(dist, t, out=dist)
        i = dist.argmax(axis=1)
    return out


def footprint_map(spec: HomeSpec, res: float = FOOTPRINT_RES) -> tuple[np.ndarray, tuple[float, float, float]]:
    """(H, W) uint8 occupancy (1 = wall or furniture; row = y, column = x) and (x0, y0, res)."""
    t = 0.1
    x0, y0 = -t, -t
    nx, ny = int(math.ceil((spec.width + 2 * t) / res)), int(math.ceil((spec.depth + 2 * t) / res))
    xc = x0 + (np.arange(nx) + 0.5) * res
    yc = y0 + (np.arange(ny) + 0.5) * res
    occ = np.zeros((ny, nx), np.uint8)
    occ[:, (xc < 0) | (xc > spec.width)] = 1
    occ[(yc < 0) | (yc > spec.depth), :] = 1
    for cx, cy, _, dx, dy, _ in list(spec.walls) + [f.box for f in spec.furniture]:
        cols = (xc >= cx - dx / 2) & (xc <= cx + dx / 2)
        rows = (yc >= cy - dy / 2) & (yc <= cy + dy / 2)
        occ[np.ix_(rows, cols)] = 1
    return occ, (x0, y0, res)


def build_home_views(
    seed: int,
    home: int,
    points_per_view: int = 1024,
    grid_step: float = 0.5,
    width: int = IMAGE_WIDTH,
    height: int = IMAGE_HEIGHT,
) -> HomeViews:
    """Render and sample every view of home ``home`` (1..7) of dataset ``seed``."""
    import pybullet as p

    _check_params(seed, home, points_per_view, grid_step, width, height)
    seed, home, n_pts = int(seed), int(home), int(points_per_view)
    spec = generate_home(seed, home)
    nodes = grid_nodes(spec, grid_step)
    if len(nodes) == 0:
        raise ValueError(f"home {home} of seed {seed} has no free grid node at step {grid_step}")
    neighbors = neighbor_table(spec, nodes, grid_step, ROBOT_RADIUS, CLEARANCE)
    boxes, classes = spec.boxes, spec.classes
    m = len(boxes)

    rays = camera_rays(width, height)
    aspect = width / height
    vfov = math.degrees(2 * math.atan(math.tan(math.radians(CAMERA_HFOV_DEG) / 2) / aspect))
    proj = p.computeProjectionMatrixFOV(vfov, aspect, NEAR, FAR)
    g = len(nodes)
    points = np.empty((g * YAWS, n_pts, 3), np.float32)
    inst = np.empty((g * YAWS, n_pts), np.int16)
    visible = np.empty((g * YAWS, m), np.int32)
    client = p.connect(p.DIRECT)
    try:
        bodies = build_scene(spec, client)
        lookup = np.full(max(bodies) + 2, -1, np.int64)  # body id + 1 -> object index (seg -1: nothing)
        for body, obj in bodies.items():
            lookup[body + 1] = obj
        pools: list[tuple[int, np.ndarray, np.ndarray]] = []  # (view, world points, object ids)
        for node, (x, y) in enumerate(nodes):
            eye = np.array([x, y, CAMERA_HEIGHT], np.float64)
            for yaw in range(YAWS):
                right, up, fwd = camera_basis(yaw)
                view = p.computeViewMatrix(eye.tolist(), (eye + fwd).tolist(), up.tolist())
                _, _, _, zbuf, seg = p.getCameraImage(
                    width, height, view, proj, renderer=p.ER_TINY_RENDERER, shadow=0, physicsClientId=client
                )
                zb = np.asarray(zbuf, np.float64).reshape(-1)
                z = FAR * NEAR / (FAR - (FAR - NEAR) * zb)
                cam = rays * z[:, None]
                segm = np.asarray(seg, np.int64).reshape(-1)
                ok = (segm >= 0) & (zb < 1.0) & (np.einsum("ij,ij->i", cam, cam) <= MAX_RANGE**2)
                v = node * YAWS + yaw
                if not ok.any():
                    raise RuntimeError(f"home {home} seed {seed}: view {v} (node {node}, yaw {yaw}) sees nothing")
                world = eye + cam[ok] @ np.stack([right, up, fwd])
                ids = lookup[segm[ok] + 1]
                pool = _pool(len(world), n_pts, np.random.default_rng([seed, home, 3, v]))
                pools.append((v, world[pool], ids[pool]))
                if len(pools) == FPS_BATCH or v == g * YAWS - 1:
                    for v_, pts, ids_ in _sample(pools, n_pts):
                        points[v_], inst[v_] = pts, ids_
                        visible[v_] = np.bincount(ids_[ids_ >= 0], minlength=m)
                    pools = []
    finally:
        p.disconnect(client)
    foot, origin = footprint_map(spec)
    return HomeViews(
        seed=seed,
        home=home,
        grid_step=float(grid_step),
        nodes=nodes.astype(np.float32),
        neighbors=neighbors,
        boxes=boxes,
        classes=classes,
        points=points,
        inst=inst,
        visible=visible,
        footprint=foot,
        footprint_origin=origin,
    ).validate()


def _pool(p: int, n: int, rng: np.random.Generator) -> np.ndarray:
    """Indices into p valid pixels that farthest-point sampling runs on: a random FPS_POOL * n of
    them (sorted), all when fewer; repeated up to n when fewer than n."""
    if p <= n:
        return np.resize(np.arange(p), n)
    return np.sort(rng.choice(p, size=min(p, FPS_POOL * n), replace=False))


def _sample(pools: list[tuple[int, np.ndarray, np.ndarray]], n: int) -> list[tuple[int, np.ndarray, np.ndarray]]:
    """(view, n points, n ids) per pool: FPS over the batch, each pool padded with copies of its
    point 0 to the longest. A pool of exactly n (few valid pixels, repeated) is kept whole."""
    width = max(len(pts) for _, pts, _ in pools)
    batch = np.empty((len(pools), width, 3), np.float64)
    for r, (_, pts, _) in enumerate(pools):
        batch[r, : len(pts)] = pts
        batch[r, len(pts) :] = pts[0]
    pick = fps_batch(batch, n) if width > n else np.tile(np.arange(n), (len(pools), 1))
    out = []
    for r, (v, pts, ids) in enumerate(pools):
        sel = pick[r] if len(pts) > n else np.arange(n)
        out.append((v, pts[sel].astype(np.float32), ids[sel].astype(np.int16)))
    return out


def _matches(hv: HomeViews, seed: int, home: int, points_per_view: int, grid_step: float) -> bool:
    return (
        hv.seed == seed
        and hv.home == home
        and hv.points.shape[1] == points_per_view
        and math.isclose(hv.grid_step, grid_step)
        and hv.num_nodes > 0
    )


def load_or_build(
    seed: int, home: int, cache_dir: str | Path | None = None, points_per_view: int = 1024, grid_step: float = 0.5
) -> HomeViews:
    """The cached views of one home; built (and saved, atomically) when absent or invalid. A lock
    file beside the cache keeps concurrent callers from building the same home twice."""
    _check_params(seed, home, points_per_view, grid_step, IMAGE_WIDTH, IMAGE_HEIGHT)
    path = home_path(default_cache_dir(cache_dir), seed, home, points_per_view, grid_step)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path.with_name(path.name + ".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if path.exists():
            try:
                hv = HomeViews.load(path)
                if _matches(hv, seed, home, points_per_view, grid_step):
                    return hv
                log.warning("%s holds other parameters; rebuilding", path)
            except (ValueError, KeyError, OSError, EOFError, zipfile.BadZipFile) as e:
                log.warning("%s is not a valid home file (%s); rebuilding", path, e)
        log.info("building the views of home %d (dataset seed %d; cached at %s)", home, seed, path)
        t0 = time.perf_counter()
        hv = build_home_views(seed, home, points_per_view, grid_step)
        hv.save(path)
        log.info(
            "home %d: %d nodes, %d views, %d objects in %.1f s",
            home,
            hv.num_nodes,
            hv.num_views,
            len(hv.boxes),
            time.perf_counter() - t0,
        )
        return hv


def load_or_build_all(
    seed: int, cache_dir: str | Path | None = None, points_per_view: int = 1024, grid_step: float = 0.5
) -> list[HomeViews]:
    """Homes 1..7 of dataset ``seed`` (list index = home - 1)."""
    return [load_or_build(seed, h, cache_dir, points_per_view, grid_step) for h in range(1, HOMES + 1)]
