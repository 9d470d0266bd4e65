"""Everything the active-objects env and eval read, per dataset seed and Table I split, built once
and cached (``lookout prepare --task active_objects``).

Per split (views.SPLITS: pre-train homes P, training homes T, test home E):

- V_1: the detector (detector.py) trained on P's views; V_2: trained on P + T's views;
- the PointNet++ encoder (pointnet2.py) pretrained on P's views, frozen;
- per home of T and E (and any other home asked for): a :class:`~.views.ViewTable` with the frozen
  features, the ground-truth detectable objects per class, V_1's and V_2's detections and V_1's
  class distribution per detectable object (from the proposal holding most of its points,
  renormalised over the object classes; zeros where no proposal holds any of its points).

:func:`finetune_and_eval` is the paper's protocol for one collection: a copy of V_1 fine-tuned on
the distinct collected views of E with their ground truth, then mAP@0.25 / mAP@0.5 over all of E's
views and over the ones not collected.

Cache files (under ``active.cache_dir`` or dataset.default_cache_dir()) name the dataset seed,
split, home, points per view and grid step, plus a short hash of every other parameter that
shapes them; they are written to a temporary name and renamed, and one that fails to load is
rebuilt (with a warning), never a crash. A lock file per seed and split keeps concurrent callers
from building the same split twice.
"""

from __future__ import annotations

import dataclasses
import fcntl
import hashlib
import logging
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch

from . import dataset
from . import pointnet2 as pn2
from .detector import Detector, DetectorConfig, gather_proposals, home_proposals, set_home_proposals
from .map_eval import eval_arrays
from .views import HOMES, MIN_POINTS, NUM_CLASSES, SPLITS, HomeViews, ViewTable

log = logging.getLogger(__name__)

VERSION = 1
#: what the pipeline builds with (tests swap in tiny ones)
DETECTOR = DetectorConfig()
ENCODER = pn2.PointNet2Config()
FIT_EPOCHS = 30
#: fine-tuning epochs over the collected views (100 views: ~1,000 proposals, ~0.5 s on one core)
FINETUNE_EPOCHS = 20


@dataclasses.dataclass
class SplitArtifacts:
    seed: int
    split: int
    pretrain: tuple[int, ...]
    train: tuple[int, ...]
    test: int
    cache_dir: Path
    detector1: Path
    detector2: Path
    encoder: Path
    tables: dict[int, Path]  # home -> ViewTable file
    info: dict  # what was built now (and how long it took) or loaded


def _split_artifacts(active_cfg, split: int, p: dict, tables: dict[int, Path], info: dict) -> SplitArtifacts:
    pre, train, test = _check_split(split)
    return SplitArtifacts(
        int(active_cfg.dataset_seed),
        split,
        pre,
        train,
        test,
        p["dir"],
        p["detector1"],
        p["detector2"],
        p["encoder"],
        tables,
        info,
    )


def _check_split(split: int) -> tuple[tuple[int, ...], tuple[int, ...], int]:
    if split not in SPLITS:
        raise ValueError(f"split must be one of {sorted(SPLITS)}, got {split!r}")
    return SPLITS[split]


def _hash(*parts) -> str:
    return hashlib.sha1(repr(parts).encode()).hexdigest()[:10]


def _cache_dir(active_cfg) -> Path:
    d = dataset.default_cache_dir(active_cfg.cache_dir or None)
    d.mkdir(parents=True, exist_ok=True)
    return d


def _stem(active_cfg) -> str:
    return f"s{int(active_cfg.dataset_seed)}_n{int(active_cfg.points_per_view)}_g{float(active_cfg.grid_step):g}"


def _paths(active_cfg, split: int) -> dict:
    pre, train, test = _check_split(split)
    d = _cache_dir(active_cfg)
    base = (VERSION, dataset.VERSION, int(active_cfg.dataset_seed), int(active_cfg.points_per_view))
    base += (float(active_cfg.grid_step),)
    det_h = _hash(base, dataclasses.asdict(DETECTOR), FIT_EPOCHS)
    enc_h = _hash(base, dataclasses.asdict(ENCODER))
    tab_h = _hash(det_h, enc_h, MIN_POINTS)
    stem = _stem(active_cfg)
    homes = sorted({*train, test})
    return {
        "dir": d,
        "detector1": d / f"det1_{stem}_split{split}_{det_h}.pt",
        "detector2": d / f"det2_{stem}_split{split}_{det_h}.pt",
        "encoder": d / f"pn2_{stem}_split{split}_{enc_h}.pt",
        "table": lambda h: d / f"table_{stem}_split{split}_h{int(h)}_{tab_h}.npz",
        "homes": homes,
        "lock": d / f"split_{stem}_split{split}.lock",
    }


def _proposal_path(active_cfg, home: int) -> Path:
    h = _hash(VERSION, dataset.VERSION, DETECTOR.proposal_key())
    return _cache_dir(active_cfg) / f"props_{_stem(active_cfg)}_h{int(home)}_{h}.npz"


# --- atomic files, rebuilt when unreadable --------------------------------------------------------


def _save_torch(obj, path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    tmp.replace(path)


def _load_or(path: Path, load, build, what: str):
    """load(path) when it works, else build() (which saves); a file that fails to load is logged."""
    if path.exists():
        try:
            return load(path), False
        except Exception as e:  # noqa: BLE001 - any unreadable cache file is rebuilt
            log.warning("%s: %s is unreadable (%s: %s); rebuilding", what, path, type(e).__name__, e)
    return build(), True


# --- per-home inputs ------------------------------------------------------------------------------


def _homes(active_cfg) -> list[HomeViews]:
    return dataset.load_or_build_all(
        int(active_cfg.dataset_seed),
        active_cfg.cache_dir or None,
        points_per_view=int(active_cfg.points_per_view),
        grid_step=float(active_cfg.grid_step),
    )


def _proposals(active_cfg, home: HomeViews) -> np.ndarray:
    """The home's proposal labels, from the cache file or clustered now (and saved)."""
    path = _proposal_path(active_cfg, home.home)

    def load(p):
        with np.load(p, allow_pickle=False) as z:
            lab = z["labels"]
        if lab.shape != home.points.shape[:2]:
            raise ValueError(f"labels {lab.shape} do not match the home's views {home.points.shape[:2]}")
        return lab

    def build():
        lab = home_proposals(home.points, DETECTOR)
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez_compressed(tmp, labels=lab)
        tmp.replace(path)
        return lab

    lab, _ = _load_or(path, load, build, f"proposals of home {home.home}")
    set_home_proposals(home.points, lab, DETECTOR)
    return lab


def build_table(home: HomeViews, v1: Detector, v2: Detector, encoder: pn2.PointNet2) -> ViewTable:
    """The ViewTable of one home (see the module's docstring)."""
    nv, m = home.num_views, len(home.boxes)
    features = pn2.encode(encoder, home)
    class_counts = np.zeros((nv, NUM_CLASSES), np.int32)
    for v in range(nv):
        np.add.at(class_counts[v], home.classes[home.detectable(v)], 1)
    refs = [(home, v) for v in range(nv)]
    flat = {}
    for which, d in ((1, v1), (2, v2)):
        dets = d.detect_views(refs)
        off = np.zeros(nv + 1, np.int64)
        off[1:] = np.cumsum([len(x) for x in dets])
        flat[which] = (
            np.concatenate([x.boxes for x in dets]) if off[-1] else np.zeros((0, 6), np.float32),
            np.concatenate([x.classes for x in dets]) if off[-1] else np.zeros(0, np.int64),
            np.concatenate([x.scores for x in dets]) if off[-1] else np.zeros(0, np.float32),
            off,
        )
    # V_1's class distribution per detectable object: the proposal holding most of its points
    labels = home_proposals(home.points, v1.cfg)
    batch = gather_proposals([(home.points[v], labels[v], None) for v in range(nv)], v1.cfg, None)
    probs, _ = v1.proposal_outputs(batch)
    cls_p = probs[:, :NUM_CLASSES]
    cls_p = cls_p / np.maximum(cls_p.sum(axis=1, keepdims=True), 1e-12)
    first = np.searchsorted(batch.view, np.arange(nv))
    object_probs = np.zeros((nv, m, NUM_CLASSES), np.float32)
    for v in range(nv):
        objs = home.detectable(v)
        if len(objs) == 0:
            continue
        lab, inst = labels[v].astype(np.int64), home.inst[v].astype(np.int64)
        ok = (lab >= 0) & (inst >= 0)
        n_prop = int(lab.max()) + 1
        if n_prop == 0:
            continue
        counts = np.bincount(lab[ok] * m + inst[ok], minlength=n_prop * m).reshape(n_prop, m)
        for o in objs:
            if counts[:, o].max() > 0:
                object_probs[v, o] = cls_p[first[v] + int(counts[:, o].argmax())]
    return ViewTable(
        features=features,
        class_counts=class_counts,
        det1_boxes=flat[1][0].astype(np.float32),
        det1_classes=flat[1][1].astype(np.int64),
        det1_scores=flat[1][2].astype(np.float32),
        det1_offsets=flat[1][3],
        det2_boxes=flat[2][0].astype(np.float32),
        det2_classes=flat[2][1].astype(np.int64),
        det2_scores=flat[2][2].astype(np.float32),
        det2_offsets=flat[2][3],
        object_probs=object_probs,
    ).validate()


# --- the split ------------------------------------------------------------------------------------


def _load_detector(path: Path) -> Detector:
    return Detector.from_state_dict(torch.load(path, weights_only=True))


def _load_encoder(path: Path) -> pn2.PointNet2:
    return pn2.from_state_dict(torch.load(path, weights_only=True))


def prepare_split(active_cfg, split: int) -> SplitArtifacts:
    """Build whatever of the split's detectors, encoder and view tables is not cached yet."""
    pre, train, test = _check_split(split)
    p = _paths(active_cfg, split)
    info: dict = {}
    with open(p["lock"], "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        homes = _homes(active_cfg)
        by_id = {h.home: h for h in homes}
        t0 = time.perf_counter()
        for h in homes:
            _proposals(active_cfg, h)
        info["proposals_s"] = round(time.perf_counter() - t0, 1)

        def fit(which: int, ids: Sequence[int]):
            def build():
                t = time.perf_counter()
                d = Detector(DETECTOR)
                out = d.fit([by_id[i] for i in ids], epochs=FIT_EPOCHS)
                _save_torch(d.state_dict(), p[f"detector{which}"])
                info[f"V{which}_fit_s"] = round(time.perf_counter() - t, 1)
                info[f"V{which}_train_acc"] = round(out["train_acc"], 3)
                return d

            return _load_or(p[f"detector{which}"], _load_detector, build, f"detector V_{which}")[0]

        v1 = fit(1, pre)
        v2 = fit(2, (*pre, *train))

        def build_encoder():
            net, out = pn2.pretrain([by_id[i] for i in pre], ENCODER)
            _save_torch(pn2.state_dict(net), p["encoder"])
            info["encoder_s"] = round(out["seconds"], 1)
            return net

        enc, _ = _load_or(p["encoder"], _load_encoder, build_encoder, "PointNet++ encoder")
        tables = {}
        for h in p["homes"]:
            tables[h] = _table(p, by_id[h], v1, v2, enc, info)
    return _split_artifacts(active_cfg, split, p, tables, info)


def _table(p: dict, home: HomeViews, v1: Detector, v2: Detector, enc: pn2.PointNet2, info: dict) -> Path:
    path = p["table"](home.home)

    def load(x):
        t = ViewTable.load(x)
        if len(t.features) != home.num_views or t.object_probs.shape[1] != len(home.boxes):
            raise ValueError(f"{len(t.features)} views / {t.object_probs.shape[1]} objects do not match the home")
        return t

    def build():
        t0 = time.perf_counter()
        t = build_table(home, v1, v2, enc)
        t.save(path)
        info[f"table_h{home.home}_s"] = round(time.perf_counter() - t0, 1)
        return t

    _load_or(path, load, build, f"view table of home {home.home}")
    return path


# --- what the env and the eval call ---------------------------------------------------------------

_MEMO: dict[tuple, object] = {}


def _memo_key(active_cfg, split: int, *rest) -> tuple:
    return (str(_cache_dir(active_cfg)), _stem(active_cfg), split, _hash(dataclasses.asdict(DETECTOR)), *rest)


def _artifacts(active_cfg, split: int) -> SplitArtifacts:
    """The split's files; when all are there, without loading anything (an env process needs one
    home and its table, not the seven homes): files that turn out unreadable are rebuilt where
    they are read."""
    key = _memo_key(active_cfg, split, "artifacts")
    art = _MEMO.get(key)
    if art is not None and all(x.exists() for x in (art.detector1, art.detector2, art.encoder, *art.tables.values())):
        return art  # type: ignore[return-value]
    p = _paths(active_cfg, split)
    tables = {h: p["table"](h) for h in p["homes"]}
    if all(x.exists() for x in (p["detector1"], p["detector2"], p["encoder"], *tables.values())):
        art = _split_artifacts(active_cfg, split, p, tables, {"cached": True})
    else:
        art = prepare_split(active_cfg, split)
    _MEMO[key] = art
    return art


def detector(active_cfg, split: int, which: int) -> Detector:
    """V_1 (which = 1, pre-train homes only) or V_2 (which = 2, pre-train + train homes), loaded from the cache."""
    if which not in (1, 2):
        raise ValueError(f"which must be 1 or 2, got {which!r}")
    art = _artifacts(active_cfg, split)
    path = art.detector1 if which == 1 else art.detector2
    try:
        return _load_detector(path)
    except Exception as e:  # noqa: BLE001 - rebuilt below
        log.warning("detector V_%d: %s is unreadable (%s); rebuilding the split", which, path, e)
        path.unlink(missing_ok=True)
        _MEMO.pop(_memo_key(active_cfg, split, "artifacts"), None)
        art = _artifacts(active_cfg, split)
        return _load_detector(art.detector1 if which == 1 else art.detector2)


def load_home(active_cfg, home: int) -> HomeViews:
    if not 1 <= int(home) <= HOMES:
        raise ValueError(f"home must be 1..{HOMES}, got {home!r}")
    hv = dataset.load_or_build(
        int(active_cfg.dataset_seed),
        int(home),
        active_cfg.cache_dir or None,
        points_per_view=int(active_cfg.points_per_view),
        grid_step=float(active_cfg.grid_step),
    )
    _proposals(active_cfg, hv)
    return hv


def load_home_and_table(active_cfg, split: int, home: int) -> tuple[HomeViews, ViewTable]:
    """One home's views and its view table for the split (built when missing; any home 1..7)."""
    hv = load_home(active_cfg, home)
    art = _artifacts(active_cfg, split)
    path = art.tables.get(int(home))
    if path is None or not path.exists():
        p = _paths(active_cfg, split)
        info: dict = {}
        with open(p["lock"], "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            path = _table(p, hv, detector(active_cfg, split, 1), detector(active_cfg, split, 2), _encoder(art), info)
        art.tables[int(home)] = path
    try:
        return hv, ViewTable.load(path)
    except Exception as e:  # noqa: BLE001 - rebuilt below
        log.warning("view table %s is unreadable (%s); rebuilding", path, e)
        path.unlink(missing_ok=True)
        art.tables.pop(int(home), None)
        return load_home_and_table(active_cfg, split, home)


def _encoder(art: SplitArtifacts) -> pn2.PointNet2:
    return _load_encoder(art.encoder)


def evaluate(d: Detector, home: HomeViews, views: Sequence[int]) -> tuple[float, float]:
    """mAP@0.25 and mAP@0.5 (in %) of detector ``d`` over ``views`` of ``home`` (NaN for no views)."""
    if len(views) == 0:
        return float("nan"), float("nan")
    dets = d.detect_views([(home, v) for v in views])
    preds = {v: (x.boxes, x.classes, x.scores) for v, x in zip(views, dets, strict=True)}
    gts = {v: home.gt(v) for v in views}
    return tuple(100.0 * eval_arrays(preds, gts, thr)[0] for thr in (0.25, 0.5))  # type: ignore[return-value]


def _home_setup(active_cfg, split: int, home: int | None) -> tuple[HomeViews, Detector, tuple[float, float]]:
    """The home (None: the split's test home), the split's V_1 and V_1's own mAP there, memoised."""
    home = _check_split(split)[2] if home is None else int(home)
    key = _memo_key(active_cfg, split, "finetune-home", home)
    hit = _MEMO.get(key)
    if hit is None:
        v1 = detector(active_cfg, split, 1)
        hv = load_home(active_cfg, home)
        hit = (hv, v1, evaluate(v1, hv, range(hv.num_views)))
        _MEMO[key] = hit
    return hit  # type: ignore[return-value]


def finetune_and_eval(
    active_cfg,
    split: int,
    collected: Sequence[int],
    epochs: int = FINETUNE_EPOCHS,
    seed: int = 0,
    home: int | None = None,
) -> dict:
    """Fine-tune a copy of V_1 on the distinct collected views of the split's test home (``home``:
    another home, as lookout.experiments.active_oracle_check does on the training homes), with
    their ground truth, and score it on that home: mAP@0.25 / @0.5 (in %) over all views and over
    the views not collected, beside V_1's own (``pretrain_*``)."""
    t0 = time.perf_counter()
    hv, v1, (pre25, pre50) = _home_setup(active_cfg, split, home)
    views = np.unique(np.asarray(list(collected), np.int64))
    if len(views) and (views[0] < 0 or views[-1] >= hv.num_views):
        raise ValueError(f"collected views must be in 0..{hv.num_views - 1}, got {views[0]}..{views[-1]}")
    if epochs < 0:
        raise ValueError(f"epochs must be >= 0, got {epochs}")
    d = v1.copy(seed=seed)
    fit = d.finetune([(hv, int(v)) for v in views], epochs=epochs) if len(views) else {"seconds": 0.0}
    m25, m50 = evaluate(d, hv, range(hv.num_views))
    rest = np.setdiff1d(np.arange(hv.num_views), views)
    u25, u50 = evaluate(d, hv, rest.tolist())
    return {
        "mAP25": m25,
        "mAP50": m50,
        "mAP25_uncollected": u25,
        "mAP50_uncollected": u50,
        "pretrain_mAP25": pre25,
        "pretrain_mAP50": pre50,
        "collected_distinct": int(len(views)),
        "finetune_s": round(float(fit["seconds"]), 2),
        "seconds": round(time.perf_counter() - t0, 2),
    }


def prepare(cfg) -> str:
    """``lookout prepare --task active_objects``: the split ``cfg.active.split`` built or loaded."""
    torch.set_num_threads(1)
    a = cfg.active
    t0 = time.perf_counter()
    art = prepare_split(a, int(a.split))
    built = ", ".join(f"{k} {v}" for k, v in art.info.items() if k != "proposals_s") or "all cached"
    return (
        f"active_objects: dataset seed {art.seed} split {art.split} (pre-train {list(art.pretrain)}, train "
        f"{list(art.train)}, test {art.test}): V_1, V_2, PointNet++ and view tables of homes "
        f"{sorted(art.tables)} in {art.cache_dir} ({built}; {time.perf_counter() - t0:.0f} s)"
    )
