"""Benchmarks and evaluations: every harness that measures Lookout, one module each, behind the two
tables that ``lookout bench <name>`` and ``lookout eval <name>`` read.

This package sits on top of the layers (it may import any runtime package; none imports it), so
that nothing the actors, the learner, the bridge or the pilot run depends on an experiment.
Entries are ``module:function(argv)`` strings, imported only when that one is run.
"""

from __future__ import annotations

#: lookout bench <name> -> (entry point, help)
BENCHES: dict[str, tuple[str, str]] = {
    "codec": (
        "lookout.experiments.bench_codec:main",
        "hostile messages (>= 100,000) against the decoder: rejected, slowest rejection, non-DecodeError exceptions",
    ),
    "env": (
        "lookout.experiments.bench_env:main",
        "steps/s of each robot task at the default resolution, single process",
    ),
    "bridge": (
        "lookout.experiments.bench_bridge:main",
        "bridge command-to-frame latency, watchdog stop time, frames lost at 1 kHz (virtual CAN)",
    ),
    "bias": (
        "lookout.experiments.bench_bias:main",
        "tabular Q / double / clipped double / trimmed Q bias on the noisy grid world",
    ),
    "pilot": (
        "lookout.experiments.bench_pilot:main",
        "exported policy: frames -> Q-values latency, TorchScript and ONNX Runtime (--bundle B)",
    ),
    "qbias": (
        "lookout.experiments.bench_qbias:main",
        "deep Q(s0) vs Monte-Carlo return of DQN / DDQN / CDQ / trimmed, real processes",
    ),
    "learner": (
        "lookout.experiments.bench_learner:main",
        "updates/s of one learner on one core (batch 64, seek) and where an update's time goes",
    ),
    "throughput": (
        "lookout.experiments.bench_throughput:main",
        "env steps/s: machine limits, lookout over Zenoh, TorchRL's async collector",
    ),
    "ingest": (
        "lookout.experiments.bench_ingest:main",
        "one learner's ingest ceiling: K synthetic actors replay recorded batches at rising rates; ceiling per K, py-spy bound",
    ),
    "learn": (
        "lookout.experiments.bench_learn:main",
        "greedy return vs wall seconds from launch: lookout train, a TorchRL-native DQN (2-3 update ratios), serial",
    ),
}

#: lookout eval <name> -> (entry point, help)
EVALS: dict[str, tuple[str, str]] = {
    "interestingness": (
        "lookout.experiments.eval_interestingness:main",
        "Wang et al. visual memory (Ali et al.'s memorability half): AUC-OP, P/R/F1, mem % of 8 methods on rendered tunnels",
    ),
    "seek-episodes": (
        "lookout.experiments.eval_seek_episodes:main",
        "which seek episodes a greedy policy loses against the expert and a scan-then-centre policy, and why",
    ),
    "policy": (
        "lookout.experiments.eval_policy:main",
        "greedy return of a checkpoint vs a uniformly random policy on held-out seeds",
    ),
    "vision-nav": (
        "lookout.experiments.eval_vision_nav:main",
        "Choi, Lee and Won 2011: edge features, feature selection, recognizer, tabular Q (real processes), unseen layouts",
    ),
    "victim-search": (
        "lookout.experiments.eval_victim_search:main",
        "Petricek et al.: rs_dH and AP of greedy / Q / GQ / optimal-incomplete / A* / optimal on held-out scenes",
    ),
    "victim-scenes": (
        "lookout.experiments.victim_scenes:main",
        "why greedy / optimal-incomplete come close to optimal: rs_dH beside map lead, first-sight gain, redundancy per scene generator",
    ),
    "sdm-nav": (
        "lookout.experiments.eval_sdm_nav:main",
        "Mendes et al.: view-sequence SDM, connection points and planning vs kNN / no disambiguation / single sequence / odometry",
    ),
    "active-objects": (
        "lookout.experiments.eval_active_objects:main",
        "Table II: mAP@0.25/0.5 after fine-tuning V_1 on 100 steps of views: heuristics, learned rewards, proposed, ablations",
    ),
}
