"""``lookout bench ingest``: one learner's ingest ceiling, the transitions/s that one ``lookout learner``
can receive, validate, insert and train at before it falls behind, and what bounds it.

- **Recording.** A real ``seek`` actor (lookout.actors.loop.Actor, in this process over the in-process
  LocalBus, acting with its initial weights) runs until it has published ``--record-batches``
  TransitionBatches; their wire bytes are kept once per run in a temp folder (:func:`record`).
- **Load generator.** K synthetic actor processes (``python -m lookout.experiments.bench_ingest
  --synthetic-actor ...``, started through lookout.procs) replay that recording, no env and no
  policy: each is its own actor id and incarnation, re-stamps ``seq`` gap-free from 0, shifts the
  frame ids (and every transition's ``obs_id`` / ``next_obs_id``) by one recording's span per pass,
  so every pass's frames are fresh ids of that incarnation the replay accepts, stamps ``sent_at``
  when it sends, and publishes on ``transitions/<id>`` through a real Zenoh router at its share of
  the aggregate target rate (:class:`Stamper`, :func:`synthetic_actor_main`). It also publishes
  ActorStats (``env_steps`` = transitions sent), so the learner's live-actor and published
  accounting is the one real actors get. The bench sets the rate through a small JSON control
  file the generators poll (no Zenoh key of its own: keys live in lookout/keys.py only).
- **Learner.** ``lookout learner`` (``env.task=seek``, ``run.env_steps=0``, its configured
  sample-to-insert ratio) in its own process on the same router.
- **Ceiling search.** Per K, one router + learner + K generators; the target rate steps up through
  ``--rates``; at each level, after ``--warmup-s``, a window of ``--window-s`` measures from the
  learner's LearnerStats: accepted transitions/s, updates/s, publish-to-insert latency p50/p99,
  rejected, and from the generators' ActorStats what they actually published. A level is kept up
  with when accepted >= 95 % of the target and latency p99 does not grow over the window
  (:func:`judge`). The ladder of that K stops at its first failure; ``--refine`` bisections
  between the last level kept up with and the first that was not follow, each after the learner
  caught up (:func:`next_probe`). The ceiling is the highest level kept up with below the lowest
  that was not (:func:`ceiling`).
- **Bound.** ``py-spy record`` samples the learner for ``--profile-s`` seconds at the first level it
  fell behind at (saturated: what bounds it) and, after it caught up, at the ceiling;
  :func:`attribute` sorts the stacks into decode / check / replay insert (TorchRL extend, frame
  ring, ids) / learn / Zenoh callback threads / ... and reports fractions of the samples, with each
  learner thread's CPU (named as the OS names it: Zenoh's Rust threads show there) over the same time.

JSON (``--json F``): ``rows`` (one per K and rate), per K ``ceiling`` (``ceiling_lower_bound``:
every level was kept up with, so the real ceiling is higher), ``profile`` (``past_ceiling``,
``at_ceiling``), ``drain`` and ``lost_after_drain``, the settings and the recording's size. Method and the scaling plan:
docs/ingest-ceiling.md.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import json
import os
import random
import re
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

RUN = "ingest"
DEFAULT_K = (2, 8, 32)
DEFAULT_RATES = (2000, 4000, 8000, 16000, 32000)
KEEP_UP = 0.95  # accepted / target at or above this: kept up
GENERATOR_STATS_S = 0.25  # a synthetic actor's ActorStats period
LEARNER_STATS_S = 0.5
RECORD_BATCHES = 300


# --- recording ---


def write_recording(path: Path, batches: Iterable[bytes]) -> int:
    """Length-prefixed wire bytes, one after the other; returns how many."""
    n = 0
    with open(path, "wb") as f:
        for data in batches:
            f.write(struct.pack("<Q", len(data)))
            f.write(data)
            n += 1
    return n


def read_recording(path: Path) -> list[bytes]:
    raw = Path(path).read_bytes()
    out, i = [], 0
    while i < len(raw):
        if i + 8 > len(raw):
            raise ValueError(f"{path}: truncated length prefix at byte {i}")
        (n,) = struct.unpack_from("<Q", raw, i)
        if i + 8 + n > len(raw):
            raise ValueError(f"{path}: truncated batch at byte {i}")
        out.append(raw[i + 8 : i + 8 + n])
        i += 8 + n
    return out


def record(cfg, n_batches: int, path: Path) -> Path:
    """Run a real actor over the in-process bus until it published ``n_batches`` batches; keep
    their wire bytes in ``path``."""
    from lookout import keys
    from lookout.actors.loop import Actor
    from lookout.transport import LocalBus

    if n_batches < 1:
        raise ValueError(f"n_batches must be >= 1, got {n_batches}")
    bus = LocalBus()
    got: list[bytes] = []
    bus.subscribe(keys.transitions(cfg.run.name, "*"), lambda _k, data: got.append(data))
    actor = Actor(cfg, 0, bus)
    try:
        while len(got) < n_batches:
            actor.step()
    finally:
        for env in actor.envs:
            env.close()
        bus.close()
    write_recording(path, got[:n_batches])
    return path


def decode_recording(blobs: Sequence[bytes], max_bytes: int = 1 << 30) -> list:
    """The recording's batches, checked to be one self-contained incarnation in order: every
    frame a transition names came in that batch or an earlier one (else replaying it as a fresh
    incarnation would be rejected as ``frame``). Raises ValueError."""
    from lookout import codec
    from lookout.messages import TransitionBatch

    if not blobs:
        raise ValueError("the recording holds no batches")
    batches = [codec.decode(b, TransitionBatch, max_bytes=max_bytes) for b in blobs]
    seen: set[int] = set()
    for i, b in enumerate(batches):
        seen.update(b.frame_ids.tolist())
        refs = set(b.obs_id.tolist()) | set(b.next_obs_id.tolist())
        if not refs <= seen:
            raise ValueError(
                f"recorded batch {i} names frames sent before the recording began: {sorted(refs - seen)[:3]}"
            )
    return batches


# --- re-stamping (pure) ---


def frame_span(batches: Sequence) -> int:
    """One past the largest frame id a recording uses: the shift between two passes over it."""
    return 1 + max(
        max(int(b.frame_ids.max()) if len(b.frame_ids) else -1, int(b.obs_id.max()), int(b.next_obs_id.max()))
        for b in batches
    )


def restamp(b, *, actor_id: int, incarnation: int, seq: int, frame_offset: int, sent_at: float):
    """``b`` as sent by (actor_id, incarnation) with sequence number ``seq`` at ``sent_at``, every
    frame id (its frames' and its transitions') shifted by ``frame_offset``."""
    if frame_offset < 0:
        raise ValueError(f"frame_offset must be >= 0, got {frame_offset}")
    return dataclasses.replace(
        b,
        actor_id=actor_id,
        incarnation=incarnation,
        seq=seq,
        sent_at=sent_at,
        frame_ids=b.frame_ids + frame_offset,
        obs_id=b.obs_id + frame_offset,
        next_obs_id=b.next_obs_id + frame_offset,
    )


class Stamper:
    """Replays a recording as one actor incarnation, forever: batch n goes out with seq n; pass p
    over the recording shifts frame ids by p x span, so ids never repeat within the incarnation
    and each pass names only frames sent earlier in that pass."""

    def __init__(self, batches: Sequence, actor_id: int, incarnation: int):
        if not batches:
            raise ValueError("Stamper needs at least one recorded batch")
        self.batches, self.actor_id, self.incarnation = list(batches), actor_id, incarnation
        self.span = frame_span(self.batches)
        self.seq = 0

    def next(self, now: float):
        n = len(self.batches)
        b = restamp(
            self.batches[self.seq % n],
            actor_id=self.actor_id,
            incarnation=self.incarnation,
            seq=self.seq,
            frame_offset=(self.seq // n) * self.span,
            sent_at=now,
        )
        self.seq += 1
        return b


# --- judging levels (pure) ---


def latency_growing(p99_series: Sequence[float], min_ms: float = 20.0) -> bool:
    """Latency p99 samples over a window grow: the last third's median exceeds twice the first
    third's plus ``min_ms`` (a queue building up, not noise)."""
    xs = [x for x in p99_series if x is not None]
    if len(xs) < 3:
        return False
    third = max(1, len(xs) // 3)
    first, last = float(np.median(xs[:third])), float(np.median(xs[-third:]))
    return last > 2.0 * first + min_ms


def judge(target_per_s: float, accepted_per_s: float, p99_series: Sequence[float]) -> bool:
    """Kept up: accepted >= KEEP_UP x target and no growing latency."""
    if target_per_s <= 0:
        raise ValueError(f"target rate must be > 0, got {target_per_s}")
    return accepted_per_s >= KEEP_UP * target_per_s and not latency_growing(p99_series)


def ceiling(rows: Sequence[dict]) -> float | None:
    """The highest target rate kept up with, counting only the levels below the lowest one that
    was not (the learner is taken to be monotone in the rate: a level above a failure that
    passes is noise, or ran into what the failure left). None when even the lowest failed."""
    best = None
    for r in sorted(rows, key=lambda r: r["target_per_s"]):
        if not r["kept_up"]:
            break
        best = r["target_per_s"]
    return best


# --- the synthetic actor process ---


def write_control(path: Path, rate_per_actor: float, stop: bool = False) -> None:
    tmp = path.with_name(f".{path.name}-{os.getpid()}")
    tmp.write_text(json.dumps({"rate": float(rate_per_actor), "stop": bool(stop)}))
    os.replace(tmp, path)


def read_control(path: Path) -> dict:
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return {"rate": 0.0, "stop": False}


class Pacer:
    """When the next batch is due at ``rate`` transitions/s. A deficit beyond ``max_behind_s`` is
    forgiven (a stall does not turn into a burst); what was not sent shows as a lower rate."""

    def __init__(self, max_behind_s: float = 0.25):
        self.rate, self.due, self.max_behind_s = 0.0, 0.0, max_behind_s

    def set_rate(self, rate: float, now: float) -> None:
        if rate < 0:
            raise ValueError(f"rate must be >= 0, got {rate}")
        if rate != self.rate:
            self.rate, self.due = rate, now

    def wait_s(self, now: float) -> float | None:
        """Seconds until the next batch is due (0: now); None while the rate is 0."""
        if self.rate <= 0:
            return None
        if now - self.due > self.max_behind_s:
            self.due = now
        return max(0.0, self.due - now)

    def sent(self, n: int) -> None:
        self.due += n / self.rate


def actor_stats(**given: Any):
    """ActorStats with ``given``; every other scalar field a synthetic actor has nothing to say
    about is zero (counters, rates), False or None (optional)."""
    from lookout.messages import ActorStats, ScalarSpec

    values: dict[str, Any] = {}
    for f in dataclasses.fields(ActorStats):
        spec = f.metadata.get("spec")
        if f.name in given or f.default is not dataclasses.MISSING or not isinstance(spec, ScalarSpec):
            continue
        values[f.name] = None if spec.optional else spec.type(0)
    return ActorStats(**(values | given))


def synthetic_actor_main(argv: Sequence[str]) -> int:
    from lookout import codec, keys
    from lookout.transport import ZenohBus

    p = argparse.ArgumentParser(prog="bench_ingest --synthetic-actor")
    p.add_argument("--synthetic-actor", action="store_true")
    p.add_argument("--id", type=int, required=True)
    p.add_argument("--router", required=True)
    p.add_argument("--recording", required=True)
    p.add_argument("--control", required=True)
    p.add_argument("--run-name", default=RUN)
    a = p.parse_args(list(argv))
    batches = decode_recording(read_recording(Path(a.recording)))
    incarnation = random.SystemRandom().getrandbits(62)
    stamper = Stamper(batches, a.id, incarnation)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    bus = ZenohBus(a.router, 30.0)
    pub = bus.publisher(keys.transitions(a.run_name, a.id))
    stats_pub = bus.publisher(keys.actor_stats(a.run_name, a.id))
    published = 0

    def stats(final: bool = False) -> None:
        stats_pub.put(
            codec.encode(
                actor_stats(
                    actor_id=a.id,
                    incarnation=incarnation,
                    pid=os.getpid(),
                    env_steps=published,
                    transitions_published=published,
                    batches_published=stamper.seq,
                    policy_version=-1,
                    final=final,
                    episode_returns=np.zeros(0, np.float32),
                )
            )
        )

    pacer = Pacer()
    next_control = next_stats = 0.0
    try:
        while not stop.is_set():
            now = time.monotonic()
            if now >= next_control:
                ctl = read_control(Path(a.control))
                if ctl.get("stop"):
                    break
                pacer.set_rate(float(ctl.get("rate", 0.0)), now)
                next_control = now + 0.1
            if now >= next_stats:
                stats()
                next_stats = now + GENERATOR_STATS_S
            wait = pacer.wait_s(now)
            if wait is None or wait > 0:  # sleep to whatever comes first: the batch, control, stats
                time.sleep(max(0.0, min(next_control, next_stats, now + (wait if wait is not None else 1.0)) - now))
                continue
            b = stamper.next(time.time())
            pub.put(codec.encode(b))
            published += len(b)
            pacer.sent(len(b))
        stats(final=True)
        time.sleep(0.2)  # let the final stats leave before the session closes
    finally:
        bus.close()
    return 0


# --- the cluster of one K ---


class Watch:
    """LearnerStats (with the bench's receive time) and the latest ActorStats per incarnation."""

    def __init__(self, bus) -> None:
        from lookout import codec, keys
        from lookout.messages import ActorStats, LearnerStats

        self.lock = threading.Lock()
        self.learner: list[tuple[float, Any]] = []
        self.actors: dict[tuple[int, int], Any] = {}

        def on_learner(_k: str, data: bytes) -> None:
            s = codec.decode(data, LearnerStats, max_bytes=1 << 24)
            with self.lock:
                self.learner.append((time.monotonic(), s))

        def on_actor(_k: str, data: bytes) -> None:
            s = codec.decode(data, ActorStats, max_bytes=1 << 22)
            with self.lock:
                self.actors[(s.actor_id, s.incarnation)] = s

        bus.subscribe(keys.learner_stats(RUN), on_learner)
        bus.subscribe(keys.actor_stats(RUN, "*"), on_actor)

    def published(self) -> int:
        with self.lock:
            return sum(s.transitions_published for s in self.actors.values())

    def count(self) -> int:
        with self.lock:
            return len(self.learner)

    def latest(self):
        with self.lock:
            return self.learner[-1] if self.learner else None

    def since(self, i: int) -> list[tuple[float, Any]]:
        with self.lock:
            return list(self.learner[i:])

    def fresh(self, timeout: float = 10.0) -> tuple[float, Any]:
        """The next LearnerStats to arrive."""
        n = self.count()
        _wait_for(lambda: self.count() > n, timeout, "learner stats")
        return self.latest()


def _wait_for(pred: Callable[[], object], timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > deadline:
            raise TimeoutError(f"timed out after {timeout:.0f} s waiting for {what}")
        time.sleep(0.05)


class Cluster:
    """A router, ``lookout learner`` and K synthetic actors, stopped together on leaving the block."""

    def __init__(self, workdir: Path, k: int, recording: Path, learner_overrides: Sequence[str] = ()):
        from lookout.procs import Group

        self.workdir, self.k, self.recording = Path(workdir), k, Path(recording)
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.group = Group(self.workdir / "logs")
        self.control = self.workdir / "control.json"
        self.overrides = list(learner_overrides)
        self.bus = None

    def __enter__(self) -> Cluster:
        try:
            self.start()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start(self) -> None:
        from lookout.procs import lookout_argv, start_router
        from lookout.transport import ZenohBus

        write_control(self.control, 0.0)
        _, self.endpoint = start_router(self.group, timeout_s=30)
        self.learner = self.group.start(
            "learner",
            lookout_argv(
                "learner",
                "--router",
                self.endpoint,
                "--run-name",
                RUN,
                "--task",
                "seek",
                "--env-steps",
                "0",
                "--run-dir",
                str(self.workdir / "run"),
                "--set",
                f"run.stats_interval_s={LEARNER_STATS_S}",
                "--set",
                "run.rerun=false",
                "--set",
                "learner.checkpoint_interval_s=1000000",
                "--set",
                "learner.rate_limit=none",  # the generators ignore credit: raw ingest is measured
                *sum((["--set", o] for o in self.overrides), []),
            ),
        )
        self.bus = ZenohBus(self.endpoint, 30)
        self.watch = Watch(self.bus)
        _wait_for(lambda: self.watch.count() > 0 or self.learner.poll() is not None, 120, "the learner's first stats")
        if self.learner.poll() is not None:
            raise RuntimeError(f"learner exited with {self.learner.returncode}:\n{self.group.log('learner')[-3000:]}")
        for i in range(self.k):
            self.group.start(
                f"synthetic{i}",
                [
                    sys.executable,
                    "-m",
                    "lookout.experiments.bench_ingest",
                    "--synthetic-actor",
                    "--id",
                    str(i),
                    "--router",
                    self.endpoint,
                    "--recording",
                    str(self.recording),
                    "--control",
                    str(self.control),
                ],
            )
        _wait_for(
            lambda: len(self.watch.actors) >= self.k or self._dead(), 60 + 3 * self.k, f"{self.k} synthetic actors"
        )
        if self._dead():
            raise RuntimeError("a process of the cluster exited:\n" + self._dead())

    def _dead(self) -> str:
        out = []
        for c in self.group.children:
            if c.poll() is not None:
                out.append(f"{c.name} rc {c.returncode}:\n{c.log()[-1500:]}")
        return "\n".join(out)

    def cpu_seconds(self) -> dict[str, float]:
        """CPU seconds used so far by the learner, the generators (together) and the router."""
        import psutil

        out = {"learner": 0.0, "generators": 0.0, "router": 0.0}
        for c in self.group.children:
            role = "generators" if c.name.startswith("synthetic") else c.name
            if role not in out or not c.running():
                continue
            try:
                t = psutil.Process(c.pid).cpu_times()
                out[role] += t.user + t.system
            except psutil.NoSuchProcess:
                pass
        return out

    def set_rate(self, total_per_s: float) -> None:
        write_control(self.control, total_per_s / self.k)

    def close(self) -> dict | None:
        """Stop in order: the generators (they send final stats), the learner (it drains, writes
        summary.json), then the router and the rest; the learner's summary when it wrote one."""
        try:
            write_control(self.control, 0.0, stop=True)
        except OSError:
            pass
        gens = [c for c in self.group.children if c.name.startswith("synthetic")]
        deadline = time.monotonic() + 10.0
        for c in gens:
            c.wait(max(0.05, deadline - time.monotonic()))
        if self.bus is not None:
            try:
                self.bus.close()
            except Exception:
                pass
            self.bus = None
        learner = next((c for c in self.group.children if c.name == "learner"), None)
        if learner is not None:
            learner.stop(grace=60.0)
        self.group.close(grace=10.0)
        path = self.workdir / "run" / "summary.json"
        return json.loads(path.read_text()) if path.exists() else None

    def drain(self, timeout: float = 180.0) -> dict[str, Any]:
        """Rate 0, then wait until the learner has taken all the generators published (or the
        timeout): published, accepted and rejected transitions at that point."""
        self.set_rate(0.0)
        deadline = time.monotonic() + timeout
        published, since = self.watch.published(), time.monotonic()
        while time.monotonic() - since < 4 * GENERATOR_STATS_S + 0.2 and time.monotonic() < deadline:
            time.sleep(0.05)  # until every generator's stats have said the same for a while
            if (now := self.watch.published()) != published:
                published, since = now, time.monotonic()
        while True:
            _, s = self.watch.fresh()
            if s.transitions_accepted + s.transitions_rejected >= published or time.monotonic() > deadline:
                break
        taken = s.transitions_accepted + s.transitions_rejected
        return {
            "published": published,
            "accepted": s.transitions_accepted,
            "rejected": s.transitions_rejected,
            "lost": published - taken,
            "drained": taken >= published,  # False: the timeout came first (lost counts what was still queued)
        }


def measure(cluster: Cluster, target_per_s: float, warmup_s: float, window_s: float) -> dict[str, Any]:
    """One level: the rate set, ``warmup_s`` left to settle, then a window of ``window_s``."""
    cluster.set_rate(target_per_s)
    time.sleep(warmup_s)
    t0, a = cluster.watch.fresh()
    pub0 = cluster.watch.published()
    i0 = cluster.watch.count()
    cpu0 = cluster.cpu_seconds()
    time.sleep(window_s)
    t1, z = cluster.watch.fresh()
    pub1 = cluster.watch.published()
    cpu1 = cluster.cpu_seconds()
    series = [s for _, s in cluster.watch.since(i0)]
    dt = t1 - t0
    accepted = z.transitions_accepted - a.transitions_accepted
    published = pub1 - pub0
    p99 = [s.latency_ms_p99 for s in series]
    row = {
        "k": cluster.k,
        "target_per_s": float(target_per_s),
        "published_per_s": published / dt,
        "accepted_per_s": accepted / dt,
        "updates_per_s": (z.updates - a.updates) / dt,
        "samples_per_insert": (z.updates - a.updates) * _batch_size(cluster) / max(accepted, 1),
        "latency_ms_p50": z.latency_ms_p50,
        "latency_ms_p99": z.latency_ms_p99,
        "latency_ms_p99_series": p99,
        "latency_growing": latency_growing(p99),
        "lost": published - accepted,
        "backlog_at_end": pub1 - z.transitions_accepted - z.transitions_rejected,
        "rejected": z.transitions_rejected - a.transitions_rejected,
        "messages_rejected": z.messages_rejected,
        "seq_gaps": z.seq_gaps,
        "replay_size": z.replay_size,
        "window_s": dt,
        # CPU seconds per second: near 1.0 for the learner = its one thread saturated; well below
        # 1.0 with a backlog = it was waiting for a core (a loaded machine)
        "learner_cpu": (cpu1["learner"] - cpu0["learner"]) / dt,
        "generators_cpu": (cpu1["generators"] - cpu0["generators"]) / dt,
        "router_cpu": (cpu1["router"] - cpu0["router"]) / dt,
    }
    row["kept_up"] = judge(target_per_s, row["accepted_per_s"], p99)
    row["generator_short"] = row["published_per_s"] < KEEP_UP * target_per_s
    return row


def _batch_size(cluster: Cluster) -> int:
    for o in cluster.overrides:
        if o.startswith("learner.batch_size="):
            return int(o.split("=", 1)[1])
    from lookout.config import LearnerConfig

    return LearnerConfig().batch_size


# --- what bounds it: py-spy stacks sorted into phases ---

_FRAME = re.compile(r"^(?P<fn>\S+) \((?P<file>[^:)]*)(?::\d+)?\)$")

#: (function, file) -> phase, looked for from the stack's root to its leaf; py-spy names methods
#: by their qualified name (``Learner.learn``) and files by their base name
_PHASES: list[tuple[str, str, str]] = [
    ("learn", "loop.py", "learn (sample + update + priorities)"),
    ("publish_weights", "loop.py", "publish weights"),
    ("receive_stats", "loop.py", "actor stats in"),
    ("publish_stats", "loop.py", "learner stats out"),
    ("save_checkpoint", "loop.py", "checkpoint"),
    ("drain", "transport.py", "inbox drain"),
    ("cb", "transport.py", "zenoh receive (callback thread)"),
    ("__call__", "transport.py", "zenoh receive (callback thread)"),
]
_RECEIVE_PHASES: list[tuple[str, str, str]] = [
    ("decode", "codec.py", "decode"),
    ("check_batch", "loop.py", "check"),
    ("insert", "replay.py", "replay insert"),
]
#: within Replay.insert
_INSERT_PHASES: list[tuple[str, str, str]] = [
    ("_write_frames", "replay.py", "replay insert: frame ring"),
    ("_extend", "replay.py", "replay insert: TorchRL extend"),
]
ZENOH_THREAD = "zenoh receive (callback thread)"


def _parse_frame(text: str) -> tuple[str, str]:
    """``Learner.learn (loop.py:240)`` -> (``learn``, ``loop.py``)."""
    m = _FRAME.match(text.strip())
    if not m:
        return text.strip(), ""
    return m["fn"].rsplit(".", 1)[-1], m["file"].replace("\\", "/").rsplit("/", 1)[-1]


def classify(frames: Sequence[str]) -> str:
    """One py-spy stack (root first, thread frame excluded) -> the phase it is in."""
    parsed = [_parse_frame(f) for f in frames]
    for i, (fn, file) in enumerate(parsed):
        if fn == "receive_transitions" and file == "loop.py":
            for j, (fn2, file2) in enumerate(parsed[i + 1 :], start=i + 1):
                for name, base, phase in _RECEIVE_PHASES:
                    if fn2 == name and file2 == base:
                        if name != "insert":
                            return phase
                        for fn3, file3 in parsed[j + 1 :]:
                            for name3, base3, phase3 in _INSERT_PHASES:
                                if fn3 == name3 and file3 == base3:
                                    return phase3
                        return "replay insert: frame ids, rest"
            return "receive bookkeeping"
        for name, base, phase in _PHASES:
            if fn == name and file == base:
                return phase
    if parsed and parsed[-1][0] == "sleep":
        return "idle (sleep)"
    return "other"


def attribute(raw: str) -> dict[str, Any]:
    """py-spy ``-f raw --threads`` output -> sample counts per phase, overall and per thread."""
    phases: collections.Counter[str] = collections.Counter()
    threads: collections.Counter[str] = collections.Counter()
    for line in raw.splitlines():
        line = line.strip()
        if not line:
            continue
        stack, _, count = line.rpartition(" ")
        if not count.isdigit():
            continue
        n = int(count)
        frames = stack.split(";")
        thread = "?"
        if frames and frames[0].startswith("process "):
            frames = frames[1:]
        if frames and frames[0].startswith("thread "):
            thread, frames = frames[0], frames[1:]
        phase = classify(frames)
        if "pyo3-closure" in thread:  # the threads Zenoh runs Python callbacks on
            phase = ZENOH_THREAD
        elif "MainThread" not in thread and phase != ZENOH_THREAD:
            phase = "other thread" if phase == "other" else f"{phase} [other thread]"
        phases[phase] += n
        threads[thread] += n
    total = sum(phases.values())
    return {
        "samples": total,
        "fractions": {k: v / total for k, v in phases.most_common()} if total else {},
        "threads": dict(threads.most_common()),
    }


def thread_cpu(pid: int) -> dict[int, tuple[str, float]]:
    """CPU seconds per OS thread of ``pid``, with the thread's name (Zenoh's Rust runtime names
    its threads, so its receive work shows here even where py-spy sees no Python frame)."""
    import psutil

    try:
        threads = psutil.Process(pid).threads()
    except psutil.NoSuchProcess:
        return {}
    out = {}
    for t in threads:
        try:
            name = Path(f"/proc/{pid}/task/{t.id}/comm").read_text().strip()
        except OSError:
            name = "?"
        out[t.id] = ("main" if t.id == pid else name, t.user_time + t.system_time)
    return out


SPY_RATE = 100  # py-spy samples per second


def profile(pid: int, seconds: float, out: Path, gil: bool = False) -> dict[str, Any]:
    """py-spy record on ``pid`` for ``seconds``, attributed; with each thread's CPU share. With
    ``gil``, py-spy samples only the thread holding the GIL, so the samples taken over the ones
    asked for is the share of time the GIL was held, and the phases say by what."""
    if shutil.which("py-spy") is None:
        return {"error": "py-spy not installed (pip install py-spy)"}
    secs = max(1, int(round(seconds)))
    c0, t0 = thread_cpu(pid), time.monotonic()
    cmd = ["py-spy", "record", "-d", str(secs), "-r", str(SPY_RATE), "-f", "raw", "--threads", "-o", str(out)]
    cmd += ["--gil"] if gil else []
    r = subprocess.run([*cmd, "--pid", str(pid), "--nonblocking"], capture_output=True, text=True, timeout=secs + 60)
    c1, dt = thread_cpu(pid), time.monotonic() - t0
    shares = {f"{name} ({tid})": (cpu - c0.get(tid, (name, 0.0))[1]) / dt for tid, (name, cpu) in c1.items()}
    result: dict[str, Any] = {
        "command": " ".join(cmd) + " --pid PID --nonblocking",
        # CPU seconds per second of each busy thread over the recording (1.0 = one core)
        "thread_cpu_share": {k: round(v, 3) for k, v in sorted(shares.items(), key=lambda kv: -kv[1]) if v > 0.005},
        "process_cpu_share": round(sum(shares.values()), 3),
    }
    if r.returncode != 0 or not out.exists():
        result["error"] = f"py-spy exited {r.returncode}: {r.stderr[-800:]}"
        return result
    result |= attribute(out.read_text())
    if gil:
        result["gil_held_share"] = round(result["samples"] / (secs * SPY_RATE), 3)
    return result


# --- the search ---


def next_probe(rows: Sequence[dict]) -> float | None:
    """Bisection between the highest level kept up with and the lowest one that was not: the rate
    to try next, or None when there is no such bracket (nothing kept up, or nothing failed)."""
    lo = ceiling(rows)
    failed = [r["target_per_s"] for r in rows if not r["kept_up"]]
    if lo is None or not failed:
        return None
    hi = min(f for f in failed if f > lo)
    return (lo + hi) / 2


def search(
    k: int,
    rates: Sequence[float],
    recording: Path,
    workdir: Path,
    warmup_s: float,
    window_s: float,
    profile_s: float,
    overrides: Sequence[str] = (),
    log: Callable[[str], None] = print,
    refine: int = 0,
) -> dict[str, Any]:
    """Step the rate up for one K until the learner falls behind, bisect ``refine`` times between
    the last level kept up with and the first that was not (each after a drain); profile it past
    and at the ceiling."""
    rows: list[dict] = []
    out: dict[str, Any] = {"k": k}

    def level(rate: float, after_drain: bool) -> dict:
        row = measure(cluster, rate, warmup_s, window_s) | {"after_drain": after_drain}
        rows.append(row)
        log(
            f"K={k:3d} target {rate:8.0f}/s  published {row['published_per_s']:8.0f}/s  accepted "
            f"{row['accepted_per_s']:8.0f}/s  updates {row['updates_per_s']:5.1f}/s  p50/p99 "
            f"{_ms(row['latency_ms_p50'])}/{_ms(row['latency_ms_p99'])} ms  rejected {row['rejected']}  "
            f"cpu learner {row['learner_cpu']:.2f} gens {row['generators_cpu']:.2f}  "
            f"{'kept up' if row['kept_up'] else 'FELL BEHIND'}{' (generators short)' if row['generator_short'] else ''}"
        )
        return row

    with Cluster(workdir, k, recording, overrides) as cluster:
        # the learner's first inserts allocate its replay and frame ring and its first updates
        # warm torch up: at half the lowest level, then caught up, before any level is measured
        cluster.set_rate(min(rates) / 2)
        _wait_for(
            lambda: (s := cluster.watch.latest()) is not None and s[1].updates > 0, 120, "the learner's first updates"
        )
        cluster.drain()
        for rate in sorted(rates):
            if not level(rate, after_drain=False)["kept_up"]:
                break
        failed = rows[-1] if rows and not rows[-1]["kept_up"] else None
        out["profile"] = {}
        if profile_s > 0 and failed is not None:  # still running at the level it fell behind at: saturated
            out["profile"]["past_ceiling"] = _profile_at(cluster, failed["target_per_s"], 0.0, profile_s, log, gil=True)
        drained = True
        for _ in range(refine):
            probe = next_probe(rows)
            if probe is None:
                break
            if not (drained := cluster.drain()["drained"]):
                log(f"K={k:3d} the learner did not catch up within the drain timeout: no further levels")
                break
            level(probe, after_drain=True)
        out["ceiling_per_s"] = ceiling(rows)
        if profile_s > 0 and drained and not (rows[-1]["kept_up"] or cluster.drain()["drained"]):
            log(f"K={k:3d} the learner did not catch up within the drain timeout: no profile at the ceiling")
            drained = False
        if profile_s > 0 and drained:
            at = out["ceiling_per_s"] or min(rates)
            out["profile"]["at_ceiling"] = _profile_at(cluster, at, warmup_s, profile_s, log)
        out["drain"] = cluster.drain()
        log(f"K={k:3d} after drain: {out['drain']}")
    out["rows"] = rows
    return out


def _profile_at(
    cluster: Cluster, rate: float, warmup_s: float, seconds: float, log: Callable[[str], None], gil: bool = False
) -> dict:
    cluster.set_rate(rate)
    time.sleep(warmup_s)
    out = {"target_per_s": rate} | profile(cluster.learner.pid, seconds, cluster.workdir / f"pyspy-{int(rate)}.txt")
    fr = out.get("fractions", {})
    log(
        f"K={cluster.k:3d} py-spy at {rate:.0f}/s (learner CPU {out.get('process_cpu_share', 0):.2f}): "
        + (", ".join(f"{p} {f:.0%}" for p, f in list(fr.items())[:7]) or out.get("error", ""))
    )
    if gil:
        g = profile(cluster.learner.pid, seconds, cluster.workdir / f"pyspy-gil-{int(rate)}.txt", gil=True)
        out["gil"] = g
        log(
            f"K={cluster.k:3d} GIL held {g.get('gil_held_share', 0):.0%} of the time, by: "
            + (", ".join(f"{p} {f:.0%}" for p, f in list(g.get("fractions", {}).items())[:5]) or g.get("error", ""))
        )
    return out


def _ms(x: float | None) -> str:
    return "-" if x is None else f"{x:.0f}"


def _ints(text: str, what: str) -> list[int]:
    try:
        vals = [int(float(x)) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{what}: comma-separated numbers, got {text!r}") from None
    if not vals or min(vals) <= 0:
        raise argparse.ArgumentTypeError(f"{what}: positive numbers, got {text!r}")
    return vals


def main(argv: Sequence[str]) -> int:
    argv = list(argv)
    if "--synthetic-actor" in argv:
        return synthetic_actor_main(argv)
    from lookout.config import load

    p = argparse.ArgumentParser(prog="lookout bench ingest", description=__doc__.split("\n\n")[0])
    p.add_argument("--k", type=lambda s: _ints(s, "--k"), default=list(DEFAULT_K), help="synthetic actor counts")
    p.add_argument(
        "--rates",
        type=lambda s: _ints(s, "--rates"),
        default=list(DEFAULT_RATES),
        help="aggregate transitions/s levels",
    )
    p.add_argument("--window-s", type=float, default=8.0, help="measurement window per level")
    p.add_argument("--warmup-s", type=float, default=3.0, help="settling time after each rate change")
    p.add_argument(
        "--refine", type=int, default=2, help="bisections between the last level kept up with and the first not"
    )
    p.add_argument(
        "--profile-s",
        type=float,
        default=5.0,
        help="py-spy seconds on the learner past and at each K's ceiling (0 = no profile)",
    )
    p.add_argument("--record-batches", type=int, default=RECORD_BATCHES, help="batches of the real actor recorded")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE", help="learner config override")
    p.add_argument("--json", help="write the result here")
    p.add_argument("--workdir", help="folder for the recording, logs and py-spy output (kept; default: a temp folder)")
    p.add_argument("--keep", action="store_true", help="keep the temp folder")
    args = p.parse_args(argv)
    if args.window_s <= 0 or args.warmup_s < 0 or args.profile_s < 0 or args.record_batches < 1 or args.refine < 0:
        p.error("--window-s must be > 0, --warmup-s, --profile-s and --refine >= 0, --record-batches >= 1")
    if args.workdir:
        root = Path(args.workdir)
        root.mkdir(parents=True, exist_ok=True)
    else:
        root = Path(tempfile.mkdtemp(prefix="lookout-ingest-"))
    try:
        # the recording actor has no learner to grant it credit, so it runs free (rate_limit=none)
        cfg = load(
            None,
            [
                "env.task=seek",
                f"run.name={RUN}",
                "run.rerun=false",
                f"run.run_dir={root / 'record'}",
                "learner.rate_limit=none",
            ],
        )
        t0 = time.monotonic()
        rec = record(cfg, args.record_batches, root / "recording.bin")
        blobs = read_recording(rec)
        batches = decode_recording(blobs)
        info = {
            "batches": len(blobs),
            "transitions_per_batch": float(np.mean([len(b) for b in batches])),
            "frames_per_transition": sum(len(b.frame_ids) for b in batches) / sum(len(b) for b in batches),
            "bytes_per_transition": sum(map(len, blobs)) / sum(len(b) for b in batches),
            "seconds": round(time.monotonic() - t0, 2),
        }
        print(f"recording: {info}", flush=True)
        result: dict[str, Any] = {
            "recording": info,
            "settings": {
                "k": args.k,
                "rates": args.rates,
                "window_s": args.window_s,
                "warmup_s": args.warmup_s,
                "profile_s": args.profile_s,
                "refine": args.refine,
                "learner_overrides": args.set,
                "keep_up": KEEP_UP,
                "cpus": os.cpu_count(),
            },
            "rows": [],
            "ceiling": {},
            "ceiling_lower_bound": {},
            "profile": {},
            "drain": {},
            "lost_after_drain": {},
        }
        for k in args.k:
            res = search(
                k,
                args.rates,
                rec,
                root / f"k{k}",
                args.warmup_s,
                args.window_s,
                args.profile_s,
                args.set,
                lambda s: print(s, flush=True),
                refine=args.refine,
            )
            result["rows"] += res["rows"]
            result["ceiling"][str(k)] = res["ceiling_per_s"]
            result["ceiling_lower_bound"][str(k)] = all(r["kept_up"] for r in res["rows"])
            result["profile"][str(k)] = res.get("profile")
            result["drain"][str(k)] = res["drain"]
            result["lost_after_drain"][str(k)] = res["drain"]["lost"]
        print("\n  K  ceiling transitions/s")
        for k, c in result["ceiling"].items():
            text = f"below {min(args.rates)}" if c is None else f"{c:.0f}"
            print(f"{k:>3s}  {'>= ' if result['ceiling_lower_bound'][k] else ''}{text}")
        if args.json:
            Path(args.json).write_text(json.dumps(result, indent=2))
    finally:
        if args.keep or args.workdir:
            print(f"kept {root}")
        else:
            shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
