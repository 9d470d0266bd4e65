"""Batching, initial priorities and backlog for the actor's outgoing transitions."""

from __future__ import annotations

import collections
import logging
import time

import numpy as np

from lookout import codec
from lookout.actors.nstep import Transition
from lookout.messages import TransitionBatch
from lookout.transport import Publisher

log = logging.getLogger(__name__)

#: a frame id older than the newest by this much is never referenced again (the learner keeps more)
SENT_WINDOW = 4096


class BatchPublisher:
    """Collects transitions into TransitionBatch messages with gap-free sequence numbers; each
    frame goes out once, with the first batch that references it.

    While no learner subscribes (start-up, a learner restart) encoded batches wait in a bounded
    backlog instead of vanishing; past ``backlog_batches`` the oldest are dropped and counted.
    ``put`` never waits for the learner beyond Zenoh's own reliable-send queue.
    """

    def __init__(
        self,
        pub: Publisher,
        actor_id: int,
        incarnation: int,
        batch_size: int,
        backlog_batches: int,
        num_guides: int = 0,
    ):
        self.pub = pub
        self.num_guides = num_guides  # > 0: batches carry guide / has_guide columns of this width
        self.actor_id, self.incarnation = actor_id, incarnation
        self.batch_size = batch_size
        self.pending: list[Transition] = []
        self.sent: set[int] = set()  # frame ids already on the wire
        self.backlog: collections.deque[tuple[int, bytes]] = collections.deque()
        self.backlog_batches = backlog_batches
        self.seq = 0
        self.transitions_published = 0
        self.transitions_dropped = 0
        self._matched = False
        self._checked = 0.0

    def add(self, transitions: list[Transition]) -> None:
        self.pending.extend(transitions)

    def ready(self) -> bool:
        return len(self.pending) >= self.batch_size

    def make_batch(self, policy_version: int) -> TransitionBatch:
        chunk, self.pending = self.pending[: self.batch_size], self.pending[self.batch_size :]
        guide = has_guide = None
        if self.num_guides:  # this env supplies planner targets: every batch carries the columns
            has_guide = np.array([t.guide is not None for t in chunk], dtype=bool)
            guide = np.stack(
                [t.guide if t.guide is not None else np.zeros(self.num_guides, np.float32) for t in chunk]
            ).astype(np.float32)
        frames: dict[int, np.ndarray] = {}
        for t in chunk:
            frames.setdefault(t.obs_id, t.observation)
            frames.setdefault(t.next_obs_id, t.next_observation)
        new = sorted(i for i in frames if i not in self.sent)
        self.sent.update(new)
        if len(self.sent) > 2 * SENT_WINDOW:  # ids this old are never referenced again
            newest = max(self.sent)
            self.sent = {i for i in self.sent if i >= newest - SENT_WINDOW}
        b = TransitionBatch(
            actor_id=self.actor_id,
            incarnation=self.incarnation,
            seq=self.seq,
            policy_version=policy_version,
            sent_at=time.time(),
            frames=(
                np.stack([frames[i] for i in new]) if new else np.zeros((0, *chunk[0].observation.shape), np.uint8)
            ),
            frame_ids=np.array(new, dtype=np.int64),
            obs_id=np.array([t.obs_id for t in chunk], dtype=np.int64),
            action=np.array([t.action for t in chunk], dtype=np.int64),
            next_obs_id=np.array([t.next_obs_id for t in chunk], dtype=np.int64),
            reward=np.array([t.reward for t in chunk], dtype=np.float32),
            done=np.array([t.done for t in chunk], dtype=bool),
            terminated=np.array([t.terminated for t in chunk], dtype=bool),
            discount=np.array([t.discount for t in chunk], dtype=np.float32),
            priority=np.array([t.priority for t in chunk], dtype=np.float32),
            guide=guide,
            has_guide=has_guide,
        )
        self.seq += 1
        return b

    def _learner_present(self) -> bool:
        now = time.monotonic()
        if not self._matched or now - self._checked > 0.5:
            self._matched, self._checked = self.pub.has_subscribers(), now
        return self._matched

    def publish(self, batch: TransitionBatch) -> None:
        self.backlog.append((len(batch), codec.encode(batch)))
        while len(self.backlog) > self.backlog_batches:
            n, _ = self.backlog.popleft()
            self.transitions_dropped += n
        self.flush()

    def flush(self) -> None:
        if not self.backlog or not self._learner_present():
            return
        while self.backlog:
            n, data = self.backlog.popleft()
            self.pub.put(data)
            self.transitions_published += n
