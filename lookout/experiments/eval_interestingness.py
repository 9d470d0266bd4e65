"""``lookout eval interestingness``: the visual memory that loses interest (lookout/interest.py) and
its ablations and baselines on rendered tunnel sequences (envs/tunnels.py), with the anchor's AUC-OP
and the paper's eqs. 14-17 (lookout/experiments/interest_metrics.py). docs/interestingness.md.

Per seed: 3 event-free training tunnels (the short-term stage writes them), 1 validation tunnel
(each method's frame threshold: best F1 on interest-1), N eval tunnels, each scored with a fresh
copy of the method's short-term memory, then its revisit segment (0.3 m off the first pass) read
without writing (the translation test).

Methods: full (long + short + online), long_term_only (the autoencoder's reconstruction error),
no_online_write (read only: no losing interest), no_translation (cosine read), no_usage (no usage
damping), knn_novelty (cosine distance of the code to the nearest training code), frame_difference
(mean absolute difference to the previous frame), random.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from lookout.experiments import interest_metrics as M
from lookout.flags import parse_config, setup_logging

log = logging.getLogger("lookout.eval.interestingness")

METHODS = (
    "full",
    "long_term_only",
    "no_online_write",
    "no_translation",
    "no_usage",
    "knn_novelty",
    "frame_difference",
    "random",
)
#: the memory methods -> (usage, translation, online_write)
MEMORY_METHODS = {
    "full": (True, True, True),
    "no_online_write": (True, True, False),
    "no_translation": (True, False, True),
    "no_usage": (False, True, True),
}
DELTAS = (1, 2, 4)
#: frames of the persistent event that must stay below the threshold to count as "lost interest"
SETTLE_FRAMES = 5
#: the flag threshold `lookout interest` had before it loaded a calibrated memory (an empty memory's
#: row of "robot_flags")
EMPTY_THRESHOLD = 0.25
#: the score quantile an event's onset must rise above to count as seen at onset ("onset_above_q97")
ONSET_QUANTILE = 0.97


def _args(p) -> None:
    p.add_argument("--sequences", type=int, default=7, help="eval tunnels per seed")
    p.add_argument("--num-seeds", type=int, default=1, help="seeds run.seed, run.seed + 1, ...")
    p.add_argument("--length-m", type=float, default=0.0, help="tunnel length (0 = 150-250 m, drawn per tunnel)")
    p.add_argument("--json", default="", help="write the results here")
    p.add_argument("--png", default="", help="interest traces and AUC-OP curves")
    p.add_argument("--gt-dir", default="", help="write each eval tunnel's ground truth here in SubT's format")


class _Scorer:
    """One score per frame of a sequence for each method; memory methods start from a fresh copy of
    their short-term memory."""

    def __init__(self, ae, base, short, bank, rng):
        self.ae, self.base, self.short, self.bank, self.rng = ae, base, short, bank, rng
        self.online_time, self.online_frames = 0.0, 0
        self._codes: dict = {}

    def codes(self, seq):
        name = seq.spec.name()
        if name not in self._codes:  # every method of a sequence scores the same codes
            self._codes[name] = self.base.encode(seq.frames)
        return self._codes[name]

    def __call__(self, method: str, seq, revisit: bool = False) -> tuple[np.ndarray, float | None]:
        codes = self.codes(seq)
        if method in MEMORY_METHODS:
            src = self.short[method]
            m = src.fork()
            m.opt = dataclasses.replace(src.opt, online_write=MEMORY_METHODS[method][2])
            t = time.perf_counter()
            out = np.array([m.online_code(c) for c in codes], dtype=np.float64)
            if method == "full":
                self.online_time += time.perf_counter() - t
                self.online_frames += len(codes)
            rv = None
            if revisit and len(seq.revisit_frames):
                m.opt.online_write = False  # the revisit is read only: what the first pass left in memory
                rv = float(np.mean([m.online_code(c) for c in self.base.encode(seq.revisit_frames)]))
            return out, rv
        if method == "long_term_only":
            return _recon_error(self.ae, seq.frames), None
        if method == "knn_novelty":
            return _knn(codes, self.bank), None
        if method == "frame_difference":
            return _frame_difference(seq.frames), None
        return self.rng.random(len(seq.frames)), None


def _recon_error(ae, frames: np.ndarray) -> np.ndarray:
    import torch

    from lookout.interest import to_tensor

    out = []
    with torch.no_grad():
        for i in range(0, len(frames), 256):
            x = to_tensor(frames[i : i + 256])
            out.append(((ae(x) - x) ** 2).mean(dim=(1, 2, 3)).numpy())
    return np.concatenate(out).astype(np.float64)


def _knn(codes, bank) -> np.ndarray:
    import torch

    q = torch.nn.functional.normalize(codes.flatten(1), dim=1)
    return (1.0 - (q @ bank.T).max(dim=1).values).double().numpy()


def _frame_difference(frames: np.ndarray) -> np.ndarray:
    f = frames.astype(np.float32)
    d = np.zeros(len(f))
    d[1:] = np.abs(f[1:] - f[:-1]).mean(axis=(1, 2, 3)) / 255.0
    return d


def _losing_interest(scores: np.ndarray, onset: int, threshold: float) -> int:
    """Frames from the persistent object's onset until the score stays below the threshold for
    SETTLE_FRAMES frames (-1: never)."""
    for k in range(0, len(scores) - onset - SETTLE_FRAMES + 1):
        if (scores[onset + k : onset + k + SETTLE_FRAMES] < threshold).all():
            return k
    return -1


def onset_peaks(
    scores: np.ndarray, onsets: np.ndarray, categories: list[str], quantile: float = ONSET_QUANTILE
) -> dict[str, list[bool]]:
    """Per event category, whether each visible event's peak score over its interest-1 frames (the
    first INTEREST1_FRAMES from its onset) lies above the sequence's ``quantile`` score: an event
    below it cannot be flagged at its onset without flagging more than 1 - quantile of the tunnel."""
    from lookout.envs.tunnels import INTEREST1_FRAMES

    bar = float(np.quantile(scores, quantile))
    out: dict[str, list[bool]] = {}
    for cat, t in zip(categories, onsets):
        if t >= 0:
            out.setdefault(cat, []).append(bool(scores[t : t + INTEREST1_FRAMES].max() > bar))
    return out


def _seq_metrics(scores: np.ndarray, seq, threshold: float) -> dict:
    from lookout.envs.tunnels import mask

    n = len(scores)
    i1, i2 = seq.interest1(), seq.interest2()
    m1, m2 = mask(i1, n), mask(i2, n)
    auc = {}
    curves = {}
    for name, gt in (("interest-1", i1), ("interest-2", i2)):
        c, a = M.auc_op(gt, scores, DELTAS, tol=1)
        auc[name] = {f"delta={d}": float(v) for d, v in zip(DELTAS, a)}
        curves[name] = c[0].tolist()
    return {
        "auc_op": auc,
        "frame": {"interest-1": M.frame_prf(m1, scores, threshold), "interest-2": M.frame_prf(m2, scores, threshold)},
        "paper": M.paper_metrics(m1, scores, threshold),
        "mem_percent": M.mem_percent(m1, scores, threshold),
        "_curve": curves,
    }


def _mean(values) -> float:
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], dtype=float)
    return float(v.mean()) if v.size else float("nan")


def run(cfg, sequences: int, num_seeds: int, length_m: float, gt_dir: str = "") -> dict:
    import torch

    from lookout.envs import tunnels as T
    from lookout.interest import InterestModel, InterestOptions

    torch.set_num_threads(1)
    ic = cfg.interest
    ae, ae_path, report = T.load_or_train_encoder(
        ic.encoder_path, frames=ic.ae_frames, steps=ic.ae_steps, seed=cfg.run.seed
    )
    t_start = time.time()
    per_seq: dict[str, list[dict]] = {m: [] for m in METHODS}
    props: dict[str, list] = {
        "losing_interest_full": [],
        "losing_interest_no_online_write": [],
        "revisit_full": [],
        "revisit_no_translation": [],
    }
    seen_at_onset: dict[str, dict[str, list[bool]]] = {"full": {}, "long_term_only": {}}
    traces = []
    robot: dict[str, list[dict]] = {"calibrated": [], "empty_memory": []}
    online_time, online_frames = 0.0, 0
    for s in range(num_seeds):
        seed = cfg.run.seed + s
        st = T.streams(seed, sequences, length_m)
        t0 = time.time()
        seqs = {k: [T.load_or_render(sp, ic.tunnels_cache or None) for sp in v] for k, v in st.items()}
        for q in (q for v in seqs.values() for q in v):
            q.min_pixels = ic.min_pixels
        log.info("seed %d: %d sequences ready in %.0f s", seed, sum(len(v) for v in seqs.values()), time.time() - t0)
        base = InterestModel(ae, InterestOptions.of(ic, seed))
        train_codes = torch.cat([base.encode(q.frames) for q in seqs["train"]])
        bank = torch.nn.functional.normalize(train_codes[::4].flatten(1), dim=1)
        short: dict[str, InterestModel] = {}
        for name, (usage, translation, _) in MEMORY_METHODS.items():
            if name == "no_online_write":
                continue
            m = InterestModel(ae, InterestOptions.of(ic, seed, usage=usage, translation=translation))
            m.short_term(codes=train_codes)
            short[name] = m
        short["no_online_write"] = short["full"]
        scorer = _Scorer(ae, base, short, bank, np.random.default_rng(seed))
        val = seqs["val"][0]
        for method in METHODS:
            vs, _ = scorer(method, val)
            thr = M.best_threshold(T.mask(val.interest1(), len(vs)), vs)
            for q in seqs["eval"]:
                sc, rv = scorer(method, q, revisit=method in ("full", "no_translation"))
                r = _seq_metrics(sc, q, thr)
                r.update(
                    {
                        "sequence": q.spec.name(),
                        "threshold": thr,
                        "frames": len(sc),
                        "events": len(q.categories),
                        "events_visible": int((q.onsets() >= 0).sum()),
                    }
                )
                cats = q.categories
                if "persistent" in cats:
                    onset = int(q.onsets()[cats.index("persistent")])
                    if onset >= 0 and method in ("full", "no_online_write"):
                        props[f"losing_interest_{method}"].append(_losing_interest(sc, onset, thr))
                if rv is not None:
                    props[f"revisit_{method}"].append(rv)
                if method in seen_at_onset:
                    for cat, seen in onset_peaks(sc, q.onsets(), cats).items():
                        seen_at_onset[method].setdefault(cat, []).extend(seen)
                per_seq[method].append(r)
                if method in ("full", "long_term_only", "no_online_write") and len(traces) < 3 * 3:
                    traces.append(
                        {
                            "sequence": q.spec.name(),
                            "method": method,
                            "scores": sc.tolist(),
                            "threshold": thr,
                            "interest1": q.interest1().tolist(),
                        }
                    )
            log.info("seed %d %s done (%.0f s)", seed, method, time.time() - t_start)
        # what `lookout interest` flags: from the memory and threshold `lookout prepare` calibrates,
        # and, as it did before that, from an empty memory at a fixed threshold
        cal, cal_thr, _ = T.calibrate_memory(
            ae, InterestOptions.of(ic, seed), ic.smoothing, seed, ic.tunnels_cache or None, ic.min_pixels
        )
        starts = {
            "calibrated": (cal, cal_thr),
            "empty_memory": (InterestModel(ae, InterestOptions.of(ic, seed)), EMPTY_THRESHOLD),
        }
        for q in seqs["eval"]:
            gt = T.mask(q.interest1(), len(q.frames))
            for name, (start, thr) in starts.items():
                lv = start.flag_levels(scorer.codes(q), ic.smoothing)
                robot[name].append(
                    {**M.frame_prf(gt, lv, thr), "threshold": thr, "flagged_fraction": float((lv >= thr).mean())}
                )
        log.info("seed %d robot flags done (%.0f s)", seed, time.time() - t_start)
        if gt_dir:
            d = Path(gt_dir)
            d.mkdir(parents=True, exist_ok=True)
            for q in seqs["eval"]:
                T.write_subt(d / f"{q.spec.name()}-interest-1.txt", q.interest1())
                T.write_subt(d / f"{q.spec.name()}-interest-2.txt", q.interest2())
        online_time += scorer.online_time
        online_frames += scorer.online_frames
    props["onset"] = seen_at_onset
    return _summarise(
        per_seq,
        props,
        robot,
        traces,
        online_time,
        online_frames,
        ae_path,
        report,
        time.time() - t_start,
        sequences,
        num_seeds,
        length_m,
        cfg.run.seed,
    )


def _summarise(
    per_seq,
    props,
    robot,
    traces,
    online_time,
    online_frames,
    ae_path,
    report,
    wall,
    sequences,
    num_seeds,
    length_m,
    seed0,
) -> dict:
    methods = {}
    curves = {}
    for m, rows in per_seq.items():
        auc = {
            c: {f"delta={d}": _mean(r["auc_op"][c][f"delta={d}"] for r in rows) for d in DELTAS}
            for c in ("interest-1", "interest-2")
        }
        frame = {
            c: {k: _mean(r["frame"][c][k] for r in rows) for k in ("precision", "recall", "f1")}
            for c in ("interest-1", "interest-2")
        }
        paper = {k: _mean(r["paper"][k] for r in rows) for k in rows[0]["paper"]}
        curves[m] = np.mean([r["_curve"]["interest-1"] for r in rows], axis=0).tolist()
        methods[m] = {
            "auc_op": auc,
            "frame": frame,
            "paper": paper,
            "mem_percent": _mean(r["mem_percent"] for r in rows),
            "per_sequence": [{k: v for k, v in r.items() if k != "_curve"} for r in rows],
        }

    def col(m, f):
        return [f(r) for r in per_seq[m]]

    auc1 = lambda c: lambda r: r["auc_op"][c]["delta=1"]  # noqa: E731
    comparisons = {}
    for c in ("interest-1", "interest-2"):
        comparisons[f"full-long_term_only auc_op {c} delta=1"] = M.paired_interval(
            col("full", auc1(c)), col("long_term_only", auc1(c))
        )
        comparisons[f"long_term_only-random auc_op {c} delta=1"] = M.paired_interval(
            col("long_term_only", auc1(c)), col("random", auc1(c))
        )
    comparisons["full-no_online_write auc_op interest-2 delta=1"] = M.paired_interval(
        col("full", auc1("interest-2")), col("no_online_write", auc1("interest-2"))
    )
    comparisons["full-long_term_only mem_percent"] = M.paired_interval(
        col("full", lambda r: r["mem_percent"]), col("long_term_only", lambda r: r["mem_percent"])
    )
    f1 = lambda r: r["frame"]["interest-1"]["f1"]  # noqa: E731
    comparisons["full-long_term_only f1 interest-1"] = M.paired_interval(col("full", f1), col("long_term_only", f1))
    rf, rn = props["revisit_full"], props["revisit_no_translation"]
    return {
        "methods": methods,
        "properties": {
            "losing_interest_frames": {
                "full": props["losing_interest_full"],
                "full_mean": _mean(x for x in props["losing_interest_full"] if x >= 0),
                "full_never": sum(1 for x in props["losing_interest_full"] if x < 0),
                "no_online_write": props["losing_interest_no_online_write"],
            },
            # the share of visible events whose first frames score above the tunnel's 97th percentile
            "onset_above_q97": {
                m: {"all": _mean(x for v in by.values() for x in v)}
                | {c: {"share": _mean(v), "events": len(v)} for c, v in sorted(by.items())}
                for m, by in props["onset"].items()
            },
            "revisit_interest": {
                "full": _mean(rf),
                "no_translation": _mean(rn),
                "full_per_sequence": rf,
                "no_translation_per_sequence": rn,
            },
        },
        "comparisons": comparisons,
        "robot_flags": {
            name: {
                **{k: _mean(r[k] for r in rows) for k in ("precision", "recall", "f1", "flagged_fraction")},
                "thresholds": sorted({r["threshold"] for r in rows}),
                "per_sequence": rows,
            }
            for name, rows in robot.items()
        }
        | {
            "calibrated-empty_memory f1": M.paired_interval(
                [r["f1"] for r in robot["calibrated"]], [r["f1"] for r in robot["empty_memory"]]
            )
        },
        "ms_per_frame": 1000.0 * online_time / max(online_frames, 1),
        "auc_op_curves_interest1_delta1": curves,
        "traces": traces,
        "setup": {
            "sequences": sequences,
            "num_seeds": num_seeds,
            "seed": seed0,
            "length_m": length_m,
            "encoder": str(ae_path),
            "encoder_trained_now": report,
            "wall_s": wall,
        },
    }


def plot(result: dict, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    traces = result["traces"]
    seqs = sorted({t["sequence"] for t in traces})
    fig, axes = plt.subplots(len(seqs) + 1, 1, figsize=(12, 2.6 * (len(seqs) + 1)))
    axes = np.atleast_1d(axes)
    for ax, name in zip(axes, seqs):
        for t in (t for t in traces if t["sequence"] == name):
            s = np.asarray(t["scores"])
            ax.plot(s / max(s.max(), 1e-9), lw=0.8, label=f"{t['method']} (/max)")
        for i in next(t for t in traces if t["sequence"] == name)["interest1"]:
            ax.axvspan(i - 0.5, i + 0.5, color="orange", alpha=0.3, lw=0)
        ax.set_title(f"{name}: interest traces, interest-1 frames shaded")
        ax.legend(fontsize=7, loc="upper right")
    ax = axes[-1]
    x = np.linspace(0, 1, 101)
    for m, c in result["auc_op_curves_interest1_delta1"].items():
        ax.plot(x, c, label=f"{m} [{np.mean(c):.3f}]")
    ax.set_xlabel("sequence length (fraction)")
    ax.set_ylabel("real-time precision")
    ax.set_title("AUC-OP curves, interest-1, delta=1, tau=1")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)


def main(argv: Sequence[str]) -> int:
    args, cfg = parse_config("eval interestingness", argv, _args, description=__doc__)
    setup_logging("eval-interestingness")
    result = run(cfg, args.sequences, args.num_seeds, args.length_m, args.gt_dir)
    result["setup"]["argv"] = list(argv)
    summary = {
        m: {
            "auc_op_i1_d1": r["auc_op"]["interest-1"]["delta=1"],
            "auc_op_i2_d1": r["auc_op"]["interest-2"]["delta=1"],
            "f1_i1": r["frame"]["interest-1"]["f1"],
            "mem_percent": r["mem_percent"],
        }
        for m, r in result["methods"].items()
    }
    for m, v in summary.items():
        print(f"{m:18s} " + "  ".join(f"{k} {x:.3f}" for k, x in v.items()))
    print(
        "properties:",
        json.dumps(
            result["properties"]["revisit_interest"]
            | {"losing_interest_full_mean": result["properties"]["losing_interest_frames"]["full_mean"]}
        ),
    )
    for m, by in result["properties"]["onset_above_q97"].items():
        cats = ", ".join(f"{c} {v['share']:.2f}/{v['events']}" for c, v in by.items() if c != "all")
        print(f"events above the 97th percentile at onset, {m}: {by['all']:.2f} ({cats})")
    print(f"ms_per_frame {result['ms_per_frame']:.2f}, wall {result['setup']['wall_s']:.0f} s")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result, indent=1))
    if args.png:
        plot(result, args.png)
    return 0
