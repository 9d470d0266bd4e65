"""The learner's prioritized replay: TorchRL's TensorDictPrioritizedReplayBuffer over a
LazyTensorStorage for the transitions, and one ring of uint8 camera frames beside it, so a frame
is stored once although it is s_{t+k} of one transition and s_t of the next ones.

Every frame written gets a global write index ``w`` (slot ``w % frame_capacity``); transitions
store the write indices of their two frames. ``frame_capacity`` is
``learner.frame_capacity_factor`` x the transition capacity (plus slack): with episodes of L steps
an actor sends about 1 + 1/L frames per transition. If the ring ever overwrites a frame that a
live transition still uses (very short episodes), that transition is detected at sampling
(``frame_written[slot] != w``), given zero weight and a minimal priority, and counted in
``stale_samples``. Priorities come from the actors (initial) and from the loss (after updates).

Prefetch (``learner.prefetch``): while an update runs, a worker thread draws the next batch (the
sum-tree sample and the frame gather), so the learner's thread starts each update with a batch in
hand; the forward and backward passes release the GIL inside their kernels, which is the time the
draw runs in. One lock serialises the draw with inserts, priority write-backs and checkpoints, so
the ring and the trees are never read half-written. A prefetched batch was drawn before the
previous batch's priorities were written back: it sees priorities one update old, as Reverb's and
TorchRL's own prefetching samplers do (and once the storage wraps, a slot rewritten between draw and
write-back takes that write-back's priority: one slot in ``replay_capacity`` per insert, rarely).
"""

from __future__ import annotations

import threading
import warnings
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictPrioritizedReplayBuffer

from lookout.codec import DecodeError
from lookout.config import LearnerConfig
from lookout.messages import TRANSITION_TD_KEYS, TransitionBatch

PRIORITY_KEY = TRANSITION_TD_KEYS["priority"]
FRAME_SLACK = 1024
#: how many recent frame ids per actor incarnation stay resolvable for later batches
FRAME_ID_WINDOW = 8192
#: written instead of TorchRL's dump when the replay was empty at the checkpoint
EMPTY_MARKER = "EMPTY"


def _tensor(a: np.ndarray) -> torch.Tensor:
    with warnings.catch_warnings():  # decoded arrays are read-only views; the storage copies them
        warnings.simplefilter("ignore", UserWarning)
        return torch.from_numpy(a)


class Replay:
    def __init__(self, cfg: LearnerConfig, frame_capacity_factor: float | None = None, prefetch: bool | None = None):
        self.cfg = cfg
        self._lock = threading.Lock()
        prefetch = cfg.prefetch if prefetch is None else prefetch
        self._pool = ThreadPoolExecutor(1, thread_name_prefix="replay-prefetch") if prefetch else None
        self._next: Future[TensorDict] | None = None
        self.buffer = TensorDictPrioritizedReplayBuffer(
            alpha=cfg.priority_alpha,
            beta=cfg.priority_beta,
            priority_key=PRIORITY_KEY,
            storage=LazyTensorStorage(cfg.replay_capacity),
            batch_size=cfg.batch_size,
        )
        factor = cfg.frame_capacity_factor if frame_capacity_factor is None else frame_capacity_factor
        self.frame_capacity = int(cfg.replay_capacity * factor) + FRAME_SLACK
        self.frames: torch.Tensor | None = None  # (frame_capacity, C, H, W) uint8, allocated on first use
        self.frame_written = torch.full((self.frame_capacity,), -1, dtype=torch.int64)
        self.frames_written = 0
        self.ids: dict[tuple[int, int], dict[int, int]] = {}  # (actor, incarnation) -> frame id -> write index
        self.stale_samples = 0

    def __len__(self) -> int:
        return len(self.buffer)

    # --- frames ---
    def _write_frames(self, frames: torch.Tensor) -> torch.Tensor:
        if self.frames is None:
            self.frames = torch.zeros((self.frame_capacity, *frames.shape[1:]), dtype=torch.uint8)
        w = torch.arange(self.frames_written, self.frames_written + len(frames), dtype=torch.int64)
        slots = w % self.frame_capacity
        self.frames[slots] = frames
        self.frame_written[slots] = w
        self.frames_written += len(frames)
        return w

    def _extend(self, obs_w: torch.Tensor, next_w: torch.Tensor, fields: dict) -> None:
        data = {"obs_w": obs_w, "next_obs_w": next_w, **fields}
        self.buffer.extend(TensorDict(data, batch_size=[len(obs_w)]))

    @staticmethod
    def _fields(batch: TransitionBatch) -> dict:
        return {
            td_key: _tensor(getattr(batch, name))
            for name, td_key in TRANSITION_TD_KEYS.items()
            if getattr(batch, name) is not None
        }

    def insert(self, batch: TransitionBatch) -> None:
        """Insert a batch from an actor: its new frames, then its transitions. Raises DecodeError
        ("frame") and inserts nothing when a transition names a frame this replay never got."""
        with self._lock:
            self._insert(batch)

    def _insert(self, batch: TransitionBatch) -> None:
        known = self.ids.setdefault((batch.actor_id, batch.incarnation), {})
        new_ids = batch.frame_ids.tolist()
        fresh = set(new_ids)
        refs = set(batch.obs_id.tolist()) | set(batch.next_obs_id.tolist())
        missing = [i for i in refs if i not in fresh and i not in known]
        if missing:
            raise DecodeError(
                "frame",
                f"actor {batch.actor_id} references {len(missing)} frames never received (e.g. id {missing[0]})",
            )
        if new_ids:
            for fid, w in zip(new_ids, self._write_frames(_tensor(batch.frames)).tolist()):
                known[fid] = w
        lookup = np.vectorize(known.__getitem__, otypes=[np.int64])
        self._extend(
            torch.from_numpy(lookup(batch.obs_id)), torch.from_numpy(lookup(batch.next_obs_id)), self._fields(batch)
        )
        if len(known) > 2 * FRAME_ID_WINDOW:  # forget ids no later batch can still reference
            newest = max(known)
            for fid in [f for f in known if f < newest - FRAME_ID_WINDOW]:
                del known[fid]

    def insert_pairs(self, obs: torch.Tensor, next_obs: torch.Tensor, fields: dict) -> None:
        """Insert transitions that come with both frames (no frame identity, e.g. TorchRL's collector)."""
        with self._lock:
            self._extend(self._write_frames(obs), self._write_frames(next_obs), fields)

    # --- sample and priorities ---
    def sample(self) -> TensorDict:
        """A prioritized batch with ``observation`` and ``("next", "observation")`` gathered from the
        frame ring and importance weights under ``_weight`` (zero for a transition whose frame was
        overwritten). With prefetch, the batch drawn while the last update ran, and the next draw
        is started."""
        if self._pool is None:
            return self._draw()
        batch = (self._next if self._next is not None else self._pool.submit(self._draw)).result()
        self._next = self._pool.submit(self._draw)
        return batch

    def close(self) -> None:
        """Stop the prefetch thread (a pending draw is finished and dropped)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool, self._next = None, None

    def _draw(self) -> TensorDict:
        with self._lock:
            return self._gather(self.buffer.sample())

    def _gather(self, td: TensorDict) -> TensorDict:
        ow, nw = td["obs_w"], td["next_obs_w"]
        os_, ns = ow % self.frame_capacity, nw % self.frame_capacity
        valid = (self.frame_written[os_] == ow) & (self.frame_written[ns] == nw)
        td.set("observation", self.frames[os_])
        td.set(("next", "observation"), self.frames[ns])
        td.set("_valid", valid)
        td.set("_weight", td["priority_weight"] * valid)
        if not bool(valid.all()):
            self.stale_samples += int((~valid).sum())
        return td

    def update_priority(self, sample: TensorDict, td_error: torch.Tensor) -> None:
        prio = td_error.detach().float().clamp_min(1e-6)
        if "_valid" in sample.keys():
            prio = torch.where(sample["_valid"], prio, torch.full_like(prio, 1e-6))
        sample.set(PRIORITY_KEY, prio)
        with self._lock:
            self.buffer.update_tensordict_priority(sample)

    def priority_sum(self) -> float:
        """Sum of the stored items' priorities (after the alpha exponent): the sum tree's root."""
        tree = self.buffer.sampler._sum_tree
        return float(tree.query(0, tree.capacity)) if len(self) else 0.0

    def priorities(self) -> torch.Tensor:
        """Current priorities of the stored items (for checks and tests)."""
        tree = self.buffer.sampler._sum_tree
        return torch.tensor([tree[i] for i in range(len(self))])

    def storage_bytes(self) -> int:
        """Bytes held for transitions and frames (the replay's memory, excluding the sum trees)."""
        storage = self.buffer.storage._storage
        n = (
            0
            if storage is None
            else sum(t.numel() * t.element_size() for t in storage.values(include_nested=True, leaves_only=True))
        )
        frames = 0 if self.frames is None else self.frames.numel()
        return n + frames + self.frame_written.numel() * 8

    # --- checkpoint ---
    def save(self, path: Path) -> None:
        # TorchRL cannot dump a storage that never received data ("Cannot save a non-initialized
        # storage."): a learner that checkpoints before its first transition (it started before
        # its actors) writes only the marker below, and load() leaves the buffer empty
        with self._lock:
            self._save(Path(path))

    def _save(self, path: Path) -> None:
        if len(self.buffer):
            self.buffer.dumps(path)
        else:
            Path(path).mkdir(parents=True, exist_ok=True)
            (Path(path) / EMPTY_MARKER).write_text("no transitions when this checkpoint was written\n")
        used = min(self.frames_written, self.frame_capacity)
        torch.save(
            {
                "frames": None if self.frames is None else self.frames[:used].clone(),
                "frame_shape": None if self.frames is None else list(self.frames.shape[1:]),
                "frame_written": self.frame_written,
                "frames_written": self.frames_written,
                "ids": [[a, i, list(m.keys()), list(m.values())] for (a, i), m in self.ids.items()],
            },
            Path(path) / "frames.pt",
        )

    def load(self, path: Path) -> None:
        with self._lock:
            self._load(Path(path))

    def _load(self, path: Path) -> None:
        self._next = None  # a batch drawn before the load is not of this replay
        if not (Path(path) / EMPTY_MARKER).exists():
            self.buffer.loads(path)
        state = torch.load(Path(path) / "frames.pt", weights_only=True)
        self.frame_written = state["frame_written"]
        self.frames_written = int(state["frames_written"])
        if state["frames"] is not None:
            self.frames = torch.zeros((self.frame_capacity, *state["frame_shape"]), dtype=torch.uint8)
            self.frames[: len(state["frames"])] = state["frames"]
        self.ids = {(a, i): dict(zip(k, v)) for a, i, k, v in state["ids"]}
