"""The learner process: receive and validate batches, insert into prioritized replay, train at a
bounded sample-to-insert ratio, broadcast weights every K updates, checkpoint, report.

Reads:  keys.transitions(run, *) (TransitionBatch), keys.actor_stats(run, *) (ActorStats)
Writes: keys.weights (WeightsUpdate), keys.learner_stats (LearnerStats), keys.control (stop at
        the end of the run), keys.credit (Credit, learner.rate_limit=hold); serves
        keys.weights_latest (the current WeightsUpdate)
Files:  run_dir/metrics.jsonl, run_dir/recording*.rrd, run_dir/checkpoints/, run_dir/summary.json
"""

from __future__ import annotations

import collections
import dataclasses
import json
import logging
import os
import random
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from lookout import checkpoint, codec, keys
from lookout.config import Config
from lookout.envs.registry import env_spec
from lookout.learner.losses import make_algorithm
from lookout.learner.recording import Metrics, Recording
from lookout.learner.replay import Replay
from lookout.lifecycle import RUN_ENDED_FILE, Every, StopFlag
from lookout.messages import ActorStats, Control, Credit, LearnerStats, TransitionBatch, WeightsUpdate
from lookout.transport import Bus, Inbox

log = logging.getLogger(__name__)

LIVE_S = 5.0  # an actor incarnation silent for longer is no longer waited for


@dataclasses.dataclass
class ActorRecord:
    """What the learner knows of one actor incarnation (checkpointed)."""

    actor_id: int
    incarnation: int
    next_seq: int = 0
    accepted: int = 0
    published: int = 0
    batches: int = 0  # batches the actor reports having put on the wire (its next seq)
    env_steps: int = 0
    policy_version: int = -1
    final: bool = False
    batches_accepted: int = 0
    rejected: int = 0  # transitions of this incarnation's batches that decoded and were then rejected
    credit_wait_s: float = 0.0  # seconds it reports having waited for credit


@dataclasses.dataclass
class Counters:
    updates: int = 0
    policy_version: int = 0
    samples: int = 0
    transitions_accepted: int = 0
    transitions_rejected: int = 0
    messages_rejected: int = 0
    seq_gaps: int = 0
    rejected_by_reason: dict = dataclasses.field(default_factory=dict)
    stats_rejected: int = 0
    stats_rejected_by_reason: dict = dataclasses.field(default_factory=dict)
    handler_errors: int = 0  # messages whose handling raised something other than DecodeError (dropped)
    data_wait_s: float = 0.0  # seconds, after the first update, the ratio held the learner back (no data to train on)
    run_started_at: float = dataclasses.field(default_factory=time.time)  # wall clock; kept across restarts


class Learner:
    def __init__(self, cfg: Config, bus: Bus, stop: StopFlag | None = None):
        torch.set_num_threads(1)
        self.cfg, self.bus = cfg, bus
        self.stop = stop if stop is not None else StopFlag(install_signals=False)
        self.idle_sleep_s = 0.002  # a step with nothing to learn from yields the core to the actors
        self.run_dir = Path(cfg.resolve_run_dir().run.run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.obs_shape, self.num_actions = env_spec(cfg)
        c, h, w = self.obs_shape
        self.dims = {"C": c, "H": h, "W": w, "NUM_ACTIONS": self.num_actions}
        self.algo = make_algorithm(cfg, self.obs_shape, self.num_actions)
        # TorchRL's PrioritizedSampler draws its sample mass from numpy's global RNG: seeded here,
        # a serial run (lookout eval) gives the same policy every time
        np.random.seed(cfg.run.seed)
        self.replay = Replay(cfg.learner)
        self.c = Counters()
        self.actors: dict[tuple[int, int], ActorRecord] = {}
        self.last_seen: dict[tuple[int, int], float] = {}
        self.recent_returns: collections.deque[float] = collections.deque(maxlen=100)
        self.latencies: collections.deque[float] = collections.deque(maxlen=2000)  # seconds, recent batches
        self.bytes_received = 0
        self.resumed_from = self.restore() if cfg.run.resume else None

        # --- wiring ---
        run = cfg.run.name
        self.transitions_in, self.stats_in = Inbox(), Inbox()
        bus.subscribe(keys.transitions(run), self.transitions_in)
        bus.subscribe(keys.actor_stats(run), self.stats_in)
        self.weights_pub = bus.publisher(keys.weights(run))
        self.stats_pub = bus.publisher(keys.learner_stats(run))
        self.control_pub = bus.publisher(keys.control(run))
        self.holding = cfg.learner.rate_limit == "hold"
        self.incarnation = random.SystemRandom().getrandbits(62)
        self.credit_pub = bus.publisher(keys.credit(run)) if self.holding else None
        self.credit_due = Every(cfg.learner.credit_interval_s, start_due=True)
        self._last_grants: list[tuple[int, int, int]] = []
        self._weights_bytes: bytes | None = None
        bus.serve(keys.weights_latest(run), lambda: self._weights_bytes)

        # --- outputs ---
        self.metrics = Metrics(self.run_dir / "metrics.jsonl")
        rrd = "recording.rrd" if self.resumed_from is None else f"recording-{self.c.updates}.rrd"
        self.recording = Recording(self.run_dir / rrd, run, cfg.run.rerun)
        self.t_start = time.monotonic()
        self.stats_due = Every(cfg.run.stats_interval_s)
        self.checkpoint_due = Every(cfg.learner.checkpoint_interval_s)
        self._interval = {
            "t": time.monotonic(),
            "updates": self.c.updates,
            "env_steps": self.env_steps(),
            "loss": [],
            "q": [],
            "returns": [],
        }
        self.publish_weights()
        self.publish_stats()

    # --- receive ---
    def check_batch(self, b: TransitionBatch) -> None:
        """Bounds on a batch that decoded: its seq is next (or a bounded jump past it), its rewards
        and priorities lie in the ranges of security.*. Raises DecodeError."""
        sc = self.cfg.security
        key = (b.actor_id, b.incarnation)
        expected = self.actors[key].next_seq if key in self.actors else 0
        if b.seq < expected:
            raise codec.DecodeError("stale", f"actor {b.actor_id} seq {b.seq} < expected {expected}")
        if b.seq - expected > sc.max_seq_jump:
            raise codec.DecodeError(
                "seq_jump", f"actor {b.actor_id} seq {b.seq} > expected {expected} + {sc.max_seq_jump}"
            )
        if len(b) and float(np.abs(b.reward).max()) > sc.max_abs_reward:
            raise codec.DecodeError("range", f"reward beyond +-{sc.max_abs_reward} (security.max_abs_reward)")
        if len(b) and float(b.priority.max()) > sc.max_priority:
            raise codec.DecodeError("range", f"priority above {sc.max_priority} (security.max_priority)")

    def receive_transitions(self, data: bytes) -> None:
        b: TransitionBatch | None = None
        try:
            b = codec.decode(data, TransitionBatch, max_bytes=self.cfg.transport.max_transition_bytes, dims=self.dims)
            self.check_batch(b)
            self.replay.insert(b)  # raises "frame" (inserting nothing) for a frame never received
        except codec.DecodeError as e:
            self.reject(e, data, b)
            return
        key = (b.actor_id, b.incarnation)
        rec = self.actors.setdefault(key, ActorRecord(b.actor_id, b.incarnation))  # only once accepted
        self.c.seq_gaps += b.seq - rec.next_seq
        rec.next_seq = b.seq + 1
        rec.accepted += len(b)
        rec.batches_accepted += 1
        self.c.transitions_accepted += len(b)
        self.latencies.append(time.time() - b.sent_at)

    def reject(self, err: codec.DecodeError, data: bytes, decoded: TransitionBatch | None = None) -> None:
        """Count a rejected batch: its real length when it decoded, else what its bytes can hold
        (codec.peek_batch_size: never a size the sender merely claims)."""
        if decoded is not None:
            n = len(decoded)
            rec = self.actors.get((decoded.actor_id, decoded.incarnation))
            if rec is not None:
                rec.rejected += n
        else:
            n = codec.peek_batch_size(data, self.cfg.transport.max_transition_bytes)
        self.c.messages_rejected += 1
        self.c.transitions_rejected += n
        count = self.c.rejected_by_reason.get(err.reason, 0) + 1
        self.c.rejected_by_reason[err.reason] = count
        if count <= 10 or count % 100 == 0:
            log.warning("rejected a transition batch (%d so far for %r): %s", count, err.reason, err)

    def check_stats(self, s: ActorStats) -> None:
        """Bounds on stats that decoded: counters never go back, env_steps grows by at most
        security.max_env_steps_per_stats per message, the policy version is not past what this
        learner published (plus security.max_version_jump). Raises DecodeError."""
        sc = self.cfg.security
        counters = (s.env_steps, s.episodes, s.transitions_published, s.batches_published, s.transitions_dropped)
        if min(counters) < 0:
            raise codec.DecodeError("range", "negative counter")
        rec = self.actors.get((s.actor_id, s.incarnation))
        before = rec.env_steps if rec is not None else 0
        if s.env_steps < before:
            raise codec.DecodeError("range", f"env_steps went back from {before} to {s.env_steps}")
        if s.env_steps - before > sc.max_env_steps_per_stats:
            raise codec.DecodeError(
                "env_steps_jump", f"env_steps {before} -> {s.env_steps} (security.max_env_steps_per_stats)"
            )
        if not -1 <= s.policy_version <= self.c.policy_version + sc.max_version_jump:
            raise codec.DecodeError("version_jump", f"policy_version {s.policy_version}")

    def reject_stats(self, err: codec.DecodeError) -> None:
        self.c.stats_rejected += 1
        count = self.c.stats_rejected_by_reason.get(err.reason, 0) + 1
        self.c.stats_rejected_by_reason[err.reason] = count
        if count <= 10 or count % 100 == 0:
            log.warning("rejected actor stats (%d so far for %r): %s", count, err.reason, err)

    def receive_stats(self, data: bytes) -> None:
        try:
            s = codec.decode(data, ActorStats, max_bytes=self.cfg.transport.max_stats_bytes)
            self.check_stats(s)
        except codec.DecodeError as e:
            self.reject_stats(e)
            return
        k = (s.actor_id, s.incarnation)
        rec = self.actors.setdefault(k, ActorRecord(s.actor_id, s.incarnation))
        rec.published, rec.env_steps, rec.policy_version = s.transitions_published, s.env_steps, s.policy_version
        rec.batches = s.batches_published
        rec.credit_wait_s = s.credit_wait_s
        rec.final = rec.final or s.final
        self.last_seen[k] = time.monotonic()
        returns = s.episode_returns.tolist()
        self._interval["returns"].extend(returns)
        self.recent_returns.extend(returns)
        if s.frame is not None:
            self.recording.frame(self.c.updates, s.actor_id, s.frame)

    def receive(self) -> int:
        items = self.transitions_in.drain(limit=256)
        for _, data in items:
            self.bytes_received += len(data)
            self.backstop(self.receive_transitions, data)
        for _, data in self.stats_in.drain(limit=1024):
            self.backstop(self.receive_stats, data)
        return len(items)

    def backstop(self, handle: Any, data: bytes) -> None:
        """Handle one message; anything it raises is counted and the message dropped, so no single
        message can take the learner down."""
        try:
            handle(data)
        except Exception:
            self.c.handler_errors += 1
            if self.c.handler_errors <= 10 or self.c.handler_errors % 100 == 0:
                log.exception("dropped a message whose handling failed (%d so far)", self.c.handler_errors)

    # --- learn ---
    def can_update(self) -> bool:
        lc = self.cfg.learner
        if len(self.replay) < max(lc.learning_starts, lc.batch_size):
            return False
        return self.c.samples + lc.batch_size <= lc.samples_per_insert * self.c.transitions_accepted

    # --- credit (learner.rate_limit=hold: the Reverb SampleToInsertRatio idea) ---
    def grants(self) -> list[tuple[int, int, int]]:
        """(actor_id, incarnation, seq) for every live incarnation: it may publish batches with seq
        below that. Inserts are held to samples / samples_per_insert plus an error buffer; until the
        replay can be sampled, to what learning needs to start. The room left is split evenly and
        counted from the batches each one reports sending, so batches lost with a crashed learner
        never hold an actor back."""
        lc, live = self.cfg.learner, self.live()
        if not live:
            return []
        per_batch = self.cfg.actor.publish_batch
        buffer = lc.rate_error_buffer or 4 * per_batch * len(live)
        start = max(lc.learning_starts, lc.batch_size)
        if len(self.replay) < start:
            allowed = self.c.transitions_accepted + (start - len(self.replay)) + buffer
        else:
            allowed = self.c.samples / lc.samples_per_insert + buffer
        each = int(max(0.0, allowed - self.c.transitions_accepted) // (per_batch * len(live)))
        return sorted((r.actor_id, r.incarnation, max(r.next_seq, r.batches) + each) for r in live)

    def publish_credit(self) -> None:
        rows = self.grants()
        if rows == self._last_grants and not self.credit_due():
            return
        self._last_grants = rows
        grants = np.array(rows, dtype=np.int64).reshape(-1, 3)
        assert self.credit_pub is not None
        self.credit_pub.put(codec.encode(Credit(learner_incarnation=self.incarnation, grants=grants)))

    def learn(self) -> None:
        sample = self.replay.sample()  # on the host, where the replay is
        batch = sample if self.algo.device.type == "cpu" else sample.to(self.algo.device, non_blocking=True)
        metrics, td_error = self.algo.update(batch)
        self.replay.update_priority(sample, td_error.cpu())  # .cpu() of a CPU tensor is the tensor itself
        self.c.updates += 1
        self.c.samples += self.cfg.learner.batch_size
        self._interval["loss"].append(metrics.get("loss", float("nan")))
        self._interval["q"].append(metrics.get("q_mean", float("nan")))

    # --- publish weights ---
    def publish_weights(self) -> None:
        tensors = {k: v.detach().cpu().numpy() for k, v in self.algo.policy.state_dict().items()}
        msg = WeightsUpdate(version=self.c.updates, algorithm=self.cfg.learner.algorithm, tensors=tensors)
        self._weights_bytes = codec.encode(msg)
        self.weights_pub.put(self._weights_bytes)
        self.c.policy_version = self.c.updates

    # --- checkpoint ---
    def save_checkpoint(self) -> Path:
        state = {
            "algorithm": self.algo.state_dict(),
            "counters": dataclasses.asdict(self.c),
            "actors": [dataclasses.asdict(r) for r in self.actors.values()],
            "policy": self.algo.policy.state_dict(),
            "config": self.cfg.to_dict(),
            "obs_shape": list(self.obs_shape),
            "num_actions": self.num_actions,
        }
        path = checkpoint.save(
            self.run_dir, f"ckpt-{self.c.updates:09d}", state, self.replay.save, keep=self.cfg.learner.keep_checkpoints
        )
        log.info("checkpoint %s (replay %d, updates %d)", path.name, len(self.replay), self.c.updates)
        return path

    def restore(self) -> Path | None:
        path = checkpoint.latest(self.run_dir)
        if path is None:
            log.warning("--resume: no checkpoint in %s, starting fresh", self.run_dir)
            return None
        state = checkpoint.load_state(path)
        self.algo.load_state_dict(state["algorithm"])
        self.c = Counters(**state["counters"])
        self.actors = {(r["actor_id"], r["incarnation"]): ActorRecord(**r) for r in state["actors"]}
        self.replay.load(path / "replay")
        log.info(
            "resumed from %s: updates %d, policy version %d, replay %d",
            path.name,
            self.c.updates,
            self.c.policy_version,
            len(self.replay),
        )
        return path

    # --- stats ---
    def env_steps(self) -> int:
        return sum(r.env_steps for r in self.actors.values())

    def transitions_published(self) -> int:
        """Per incarnation, what it reported publishing, but never less than what arrived from it
        (an actor that crashed never sent its last count)."""
        return sum(max(r.published, r.accepted + r.rejected) for r in self.actors.values())

    def batches_published(self) -> int:
        """Per incarnation, batches up to the highest sequence number seen (gaps included), or what
        it reported when that is more (in flight or lost at the end)."""
        return sum(max(r.next_seq, r.batches) for r in self.actors.values())

    def wall_seconds(self) -> float:
        """Since the run started (kept in the checkpoint, so a restarted learner continues it)."""
        return time.time() - self.c.run_started_at

    def live(self) -> list[ActorRecord]:
        now = time.monotonic()
        return [r for k, r in self.actors.items() if not r.final and now - self.last_seen.get(k, -1e9) < LIVE_S]

    def actor_restarts(self) -> int:
        ids = collections.Counter(r.actor_id for r in self.actors.values())
        return sum(n - 1 for n in ids.values())

    def stats(self, final: bool = False) -> LearnerStats:
        iv, now = self._interval, time.monotonic()
        dt = max(now - iv["t"], 1e-6)
        env_steps = self.env_steps()
        mean = lambda xs: float(np.mean(xs)) if xs else None  # noqa: E731
        live = self.live()
        lat = np.asarray(self.latencies) * 1e3
        s = LearnerStats(
            updates=self.c.updates,
            policy_version=self.c.policy_version,
            transitions_accepted=self.c.transitions_accepted,
            transitions_rejected=self.c.transitions_rejected,
            messages_rejected=self.c.messages_rejected,
            seq_gaps=self.c.seq_gaps,
            replay_size=len(self.replay),
            priority_sum=self.replay.priority_sum(),
            env_steps=env_steps,
            transitions_published=self.transitions_published(),
            actor_restarts=self.actor_restarts(),
            bytes_received=self.bytes_received,
            latency_ms_p50=float(np.percentile(lat, 50)) if lat.size else None,
            latency_ms_p99=float(np.percentile(lat, 99)) if lat.size else None,
            updates_per_s=(self.c.updates - iv["updates"]) / dt,
            env_steps_per_s=(env_steps - iv["env_steps"]) / dt,
            loss=mean(iv["loss"]),
            return_mean=mean(iv["returns"]),
            final=final,
            actor_versions=np.array([[r.actor_id, r.policy_version] for r in live], dtype=np.int64).reshape(-1, 2),
        )
        self.metrics.write(
            {
                "time": time.time(),
                "wall_s": now - self.t_start,
                "charts/env_steps": s.env_steps,
                "charts/env_steps_per_s": s.env_steps_per_s,
                "charts/updates": s.updates,
                "charts/updates_per_s": s.updates_per_s,
                "charts/policy_version": s.policy_version,
                "charts/return_mean": s.return_mean,
                "charts/actor_restarts": s.actor_restarts,
                "losses/loss": s.loss,
                "losses/q_mean": mean(iv["q"]),
                "transport/transitions_accepted": s.transitions_accepted,
                "transport/transitions_rejected": s.transitions_rejected,
                "transport/messages_rejected": s.messages_rejected,
                "transport/seq_gaps": s.seq_gaps,
                "transport/transitions_published": s.transitions_published,
                "replay/size": s.replay_size,
                "replay/priority_sum": s.priority_sum,
                "replay/stale_samples": self.replay.stale_samples,
                "transport/bytes_received": s.bytes_received,
                "transport/latency_ms_p50": s.latency_ms_p50,
                "transport/latency_ms_p99": s.latency_ms_p99,
                "replay/samples_per_insert": self.c.samples / max(self.c.transitions_accepted, 1),
            }
        )
        self.recording.scalars(
            self.c.updates,
            {
                "charts/return_mean": s.return_mean,
                "losses/loss": s.loss,
                "charts/env_steps_per_s": s.env_steps_per_s,
                "charts/updates_per_s": s.updates_per_s,
                "replay/size": s.replay_size,
            },
        )
        self._interval = {
            "t": now,
            "updates": self.c.updates,
            "env_steps": env_steps,
            "loss": [],
            "q": [],
            "returns": [],
        }
        return s

    def publish_stats(self, final: bool = False) -> None:
        self.stats_pub.put(codec.encode(self.stats(final)))

    # --- the loop ---
    def step(self) -> None:
        t = time.monotonic()
        # --- receive ---
        received = self.receive()

        # --- learn (bounded by the sample-to-insert ratio: wait for data rather than over-train) ---
        if self.can_update():
            self.learn()
            # --- publish weights ---
            if self.c.updates - self.c.policy_version >= self.cfg.learner.publish_interval:
                self.publish_weights()
        else:
            if not received and self.idle_sleep_s:
                time.sleep(self.idle_sleep_s)
            if self.c.updates:  # held back by the ratio, not waiting for learning to start
                self.c.data_wait_s += time.monotonic() - t

        # --- credit: how far each actor may run ahead ---
        if self.holding:
            self.publish_credit()

        # --- checkpoint and stats ---
        if self.checkpoint_due():
            self.save_checkpoint()
        if self.stats_due():
            self.publish_stats()

        # --- end of run ---
        lc, rc = self.cfg.learner, self.cfg.run
        if rc.env_steps and self.env_steps() >= rc.env_steps and self.c.updates >= lc.min_updates:
            self.end_run(
                f"env_steps {self.env_steps()} >= {rc.env_steps}"
                + (f", updates {self.c.updates} >= {lc.min_updates}" if lc.min_updates else "")
            )
        elif lc.max_updates and self.c.updates >= lc.max_updates:
            self.end_run(f"updates {self.c.updates} >= {lc.max_updates}")

    def end_run(self, reason: str) -> None:
        (self.run_dir / RUN_ENDED_FILE).write_text(reason + "\n")
        self.control_pub.put(codec.encode(Control(command="stop", reason=reason)))
        self.run_complete = True
        self.stop.set(reason)

    def drain(self, timeout_s: float) -> None:
        """Take in what actors still send: until every live incarnation sent its final stats and
        everything it published arrived, or the timeout."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.receive()
            # in flight: batches past the last sequence number seen (a gap never arrives, so it
            # does not hold the drain up; it is counted in seq_gaps)
            pending = [r for r in self.actors.values() if r.next_seq < r.batches]
            if not self.live() and not pending and not len(self.transitions_in):
                return
            time.sleep(0.01)
        log.warning(
            "drain timed out: live %s, batches in flight %s",
            [r.actor_id for r in self.live()],
            [(r.actor_id, r.batches - r.next_seq) for r in self.actors.values() if r.next_seq < r.batches],
        )

    def run(self) -> None:
        self.run_complete = False
        log.info(
            "learner: %s on %s, obs %s, %d actions",
            self.cfg.learner.algorithm,
            self.cfg.env.task,
            self.obs_shape,
            self.num_actions,
        )
        while not self.stop:
            self.step()
        self.finish(self.cfg.run.stop_drain_timeout_s if self.run_complete else 3.0)

    def finish(self, drain_timeout_s: float) -> None:
        """Drain, publish the final weights, checkpoint, summarize, report, close outputs."""
        self.drain(drain_timeout_s)
        if self.c.updates != self.c.policy_version:
            self.publish_weights()
        self.save_checkpoint()
        self.replay.close()
        self.write_summary()
        self.publish_stats(final=True)
        self.metrics.close()
        self.recording.close()

    def write_summary(self) -> dict[str, Any]:
        by_actor: dict[str, dict[str, int]] = {}
        for r in self.actors.values():
            a = by_actor.setdefault(str(r.actor_id), {"incarnations": 0, "published": 0, "accepted": 0})
            a["incarnations"] += 1
            a["published"] += max(r.published, r.accepted + r.rejected)
            a["accepted"] += r.accepted
        summary = {
            "env_steps": self.env_steps(),
            "transitions_published": self.transitions_published(),
            "transitions_accepted": self.c.transitions_accepted,
            "transitions_rejected": self.c.transitions_rejected,
            "messages_rejected": self.c.messages_rejected,
            "rejected_by_reason": self.c.rejected_by_reason,
            "stats_rejected": self.c.stats_rejected,
            "stats_rejected_by_reason": self.c.stats_rejected_by_reason,
            "handler_errors": self.c.handler_errors,
            "batches_published": self.batches_published(),
            "batches_accepted": sum(r.batches_accepted for r in self.actors.values()),
            "seq_gaps": self.c.seq_gaps,
            "updates": self.c.updates,
            "policy_version": self.c.policy_version,
            "actor_restarts": self.actor_restarts(),
            "wall_seconds": round(self.wall_seconds(), 3),
            "learner_seconds": round(time.monotonic() - self.t_start, 3),
            "final_return_mean": float(np.mean(self.recent_returns)) if self.recent_returns else None,
            "samples_per_insert": round(self.c.samples / max(self.c.transitions_accepted, 1), 4),
            "rate_limit": self.cfg.learner.rate_limit,
            "credit_wait_s": round(sum(r.credit_wait_s for r in self.actors.values()), 3),
            "data_wait_s": round(self.c.data_wait_s, 3),
            "replay_size": len(self.replay),
            "replay_priority_sum": self.replay.priority_sum(),
            "stop_reason": self.stop.reason,
            "actors": by_actor,
        }
        tmp = self.run_dir / f".summary-{os.getpid()}.json"
        tmp.write_text(json.dumps(summary, indent=2))
        os.replace(tmp, self.run_dir / "summary.json")
        return summary


def main(argv: Sequence[str]) -> int:
    from lookout.flags import parse_config, setup_logging
    from lookout.transport import ZenohBus

    _, cfg = parse_config("learner", argv)
    setup_logging("learner")
    if cfg.run.resume and not cfg.run.run_dir:
        raise SystemExit("lookout learner: --resume needs --run-dir (or --config of the run)")
    log.info("config:\n%s", cfg.to_yaml())
    stop = StopFlag()
    bus = ZenohBus(cfg.transport.router_endpoint, cfg.transport.connect_timeout_s)
    try:
        Learner(cfg, bus, stop).run()  # the summary and the last checkpoint are written
        stop.stopped_cleanly()
    finally:
        time.sleep(0.2)  # let the final stats leave before the session closes
        bus.close()
    return 0
