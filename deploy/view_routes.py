"""Teaching routes into the view memory, finding where they meet, and planning across them
(Mendes, Coimbra and Crisostomo, section 5.2).

:class:`RouteTeacher` teaches one route (one sequence id) frame by frame:

- while **learning**, each frame is first read against the *other* sequences (reads that
  tolerate a horizontal shift of ``sdm.teach_shift_px`` px, as do the shadow reads below); consecutive reads
  within the radius that recall ``connect_hits`` distinct views of one other route, in order (each
  in the index window ahead of the last), establish connection point **A** (an edge from this
  route's last stored view to the first view matched on the other route) and learning pauses
  (the route's indices skip one there, so its views before A and after B are not neighbours);
  otherwise the frame is stored with filtering (:meth:`ViewMemory.learn`);
- while **paused**, the frame is read on the route being shadowed (its sequence fixed, an index
  window around the last match); ``split_misses`` consecutive reads out of the radius mark the
  divergence **B** (an edge from the last view matched there to this route's next view) and
  learning resumes with those frames.

The motion stored with a view is the mean (the motion characters are yaw-rate levels) of the motions taught from
it up to the next stored view: with filtering, one view stands for a stretch of frames, and the
motion of its own frame alone would not describe that stretch.

A route's first and last views are always stored (its start and goal nodes), even when a view of
another route is within the radius: the paper does not say how it names a route's start and end,
and a goal must be a node of its own route.

:func:`build_graph` turns the memory and the connections into a ``networkx`` digraph: nodes are
``(seq, index)``, edges run along each sequence (weight: the taught seconds between the views,
from the stored timestamps) and across connections (a small fixed weight). :func:`plan` takes the
shortest path (Dijkstra; A* with no metric heuristic, which a topological map lacks, finds the
same path) and cuts it into legs ``(seq, i_from, i_to)``.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import Any

import networkx as nx
import numpy as np

from lookout.config import SdmConfig
from lookout.deploy.view_memory import MOTIONS, Recall, ViewMemory

#: weight of a connection edge, in taught seconds. Among near-equal paths the planner takes the one
#: with the fewest switches: at 0.1 s a same-route plan detoured through the other route's views
#: of a shared stretch that teaching had cut into several A/B pieces, and stalled at the switch
SWITCH_WEIGHT_S = 3.0


@dataclass(frozen=True)
class Connection:
    """An edge of the topological map found while teaching: ``kind`` A (joining) or B (leaving),
    from node ``src`` to node ``dst`` (each ``(seq, index)``), found at taught frame ``frame``
    (the first frame of the hit or miss run that established it)."""

    kind: str
    src: tuple[int, int]
    dst: tuple[int, int]
    frame: int

    def to_json(self) -> dict[str, Any]:
        return {"kind": self.kind, "src": list(self.src), "dst": list(self.dst), "frame": self.frame}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Connection:
        try:
            kind, src, dst, frame = (
                d["kind"],
                tuple(int(v) for v in d["src"]),
                tuple(int(v) for v in d["dst"]),
                int(d["frame"]),
            )
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"bad connection {d!r}: {e}") from None
        if kind not in ("A", "B") or len(src) != 2 or len(dst) != 2:
            raise ValueError(f"bad connection {d!r}")
        return cls(kind, src, dst, frame)  # type: ignore[arg-type]


@dataclass
class _Pending:
    image: np.ndarray
    timestamp: int
    motion: str
    frame: int
    stored: bool = False


@dataclass
class RouteTeacher:
    """Teaches sequence ``seq`` into ``memory`` (module docstring). ``detect=False`` teaches it
    alone, with no connection points (single-sequence teach and repeat); ``filtering=False``
    stores every frame."""

    memory: ViewMemory
    seq: int
    connect_hits: int = 3
    split_misses: int = 3
    window_back: int = 2
    window_ahead: int = 8
    filtering: bool = True
    detect: bool = True
    exemplars: bool = False  # store frames as exemplars (ViewMemory.append): the nearest-neighbour baseline
    own_sequence: bool = False  # filter and write against this route's own views only (ViewMemory.learn)
    # the reads that find A and B tolerate a small horizontal shift (ViewMemory.read): a route
    # driven over the shared stretch a degree or two off the other's heading still reads within
    # the radius there (sdm.teach_shift_px; docs/view-sequence-nav.md)
    max_shift: int = 0
    connections: list[Connection] = field(default_factory=list)
    frames: int = 0
    next_index: int = 0
    paused_on: int | None = None  # the sequence shadowed while paused
    last_match: int = -1
    _hits: list[tuple[int, Recall]] = field(default_factory=list)
    _misses: list[_Pending] = field(default_factory=list)
    _last_hit: _Pending | None = None  # while paused: the last frame read within the radius
    _last: _Pending | None = None
    _open: int | None = None  # index of the last stored view while its stretch is being taught
    _open_motions: list[str] = field(default_factory=list)
    # why no connection was found, for the teach log: reads of other routes within the radius, the
    # longest in-order run of distinct views they recalled, the nearest read
    other_hits: int = 0
    best_run: int = 0
    nearest_other: float = float("inf")

    @classmethod
    def from_config(cls, memory: ViewMemory, seq: int, sdm: SdmConfig, **kw: Any) -> RouteTeacher:
        """The teacher ``lookout sdm teach`` and the eval use: hits, misses, window, filtering
        and the reads' shift from ``sdm`` (``kw`` overrides)."""
        args: dict[str, Any] = dict(
            connect_hits=sdm.connect_hits,
            split_misses=sdm.split_misses,
            window_back=sdm.window_back,
            window_ahead=sdm.window_ahead,
            filtering=sdm.filtering,
            own_sequence=sdm.filter_own_sequence,
            max_shift=sdm.teach_shift_px,
        )
        return cls(memory, seq, **{**args, **kw})

    @property
    def learning(self) -> bool:
        return self.paused_on is None

    def observe(self, image: np.ndarray, timestamp: int, motion: str) -> str:
        """One taught frame; returns '' or the connection it established ('A' or 'B')."""
        frame, self.frames = self.frames, self.frames + 1
        item = _Pending(image, int(timestamp), motion, frame)
        self._last = item
        if self.paused_on is not None:
            return self._shadow(item)
        if frame == 0:
            self._store(item, force=True)
            return ""
        others = [s for s in self.memory.sequences() if s != self.seq]
        r = self.memory.read(image, exclude_seq=self.seq, max_shift=self.max_shift) if self.detect and others else None
        if r is not None:
            self.nearest_other = min(self.nearest_other, r.distance)
            self.other_hits += r.in_radius
        if r is None or not r.in_radius:
            self._hits = []
        elif self._hits and not self._follows(self._hits[-1][1], r):
            self._hits = [(frame, r)]
        else:
            self._hits.append((frame, r))
        run = _records([h.index for _, h in self._hits])
        self.best_run = max(self.best_run, run)
        if run >= self.connect_hits:
            first_frame, first = self._hits[0]
            src = (self.seq, self.next_index - 1)
            self.connections.append(Connection("A", src, (first.seq, first.index), first_frame))
            self.paused_on, self.last_match = first.seq, max(h.index for _, h in self._hits if h.seq == first.seq)
            self._hits, self._misses = [], []
            self._close()
            # an index gap: the views on either side of the shared stretch are not neighbours
            self.next_index += 1
            return "A"
        self._store(item)
        return ""

    def _window(self, index: int) -> tuple[int, int]:
        """The indices, inclusive, where the next view of a route traversed up to ``index`` may be."""
        return index - self.window_back, index + self.window_ahead

    def _follows(self, last: Recall, r: Recall) -> bool:
        """A hit continues a run when it recalls the same route, in the index window ahead of the
        last hit: a run of hits is a traversal of the other route."""
        lo, hi = self._window(last.index)
        return r.seq == last.seq and lo <= r.index <= hi

    def _shadow(self, item: _Pending) -> str:
        assert self.paused_on is not None
        r = self.memory.read(
            item.image,
            seq=self.paused_on,
            window=self._window(self.last_match),
            max_shift=self.max_shift,
        )
        if r is not None and r.in_radius:
            self.last_match = max(self.last_match, r.index)
            self._misses, self._last_hit = [], item
            return ""
        self._misses.append(item)
        if len(self._misses) < self.split_misses:
            return ""
        self.connections.append(
            Connection("B", (self.paused_on, self.last_match), (self.seq, self.next_index), self._misses[0].frame)
        )
        self.paused_on = None
        # the route's first view after B is its last frame still on the shared stretch: seen from
        # there (in the shared heading) a repeat can switch to this route before the paths part,
        # and that view's motion is this route's turn away
        pending = ([self._last_hit] if self._last_hit is not None else []) + self._misses
        self._misses, self._last_hit = [], None
        for k, p in enumerate(pending):
            self._store(p, force=k == 0)  # the first view after B is the connection's node
        return "B"

    def _close(self) -> None:
        """The motion of the last stored view becomes the mean motion of the frames from it up to
        the next stored one (the motion made after the view, over the stretch it stands for)."""
        if self._open is not None and self._open_motions:
            ordinal = round(float(np.mean([MOTIONS.index(m) for m in self._open_motions])))
            self.memory.relabel(self.seq, self._open, MOTIONS[ordinal])
        self._open, self._open_motions = None, []

    def _store(self, item: _Pending, force: bool = False) -> None:
        item.stored = self.memory.learn(
            item.image,
            self.seq,
            self.next_index,
            item.timestamp,
            item.motion,
            filtering=self.filtering,
            force=force,
            exemplars=self.exemplars,
            own_sequence=self.own_sequence,
        )
        if item.stored:
            self._close()
            self._open, self._open_motions = self.next_index, [item.motion]
            self.next_index += 1
        elif self._open is not None:
            self._open_motions.append(item.motion)

    def finish(self) -> None:
        """The route ended: store its last view (the goal node) unless it ended shadowing another
        route, whose views then stand for it."""
        if self._last is not None and self.paused_on is None and not self._last.stored:
            self._store(self._last, force=True)
        self._close()


def _records(indices: list[int]) -> int:
    """How many of ``indices`` lie ahead of every one before them: the distinct views of a run of
    hits taken in the other route's order (a route passing the other way recalls them backwards)."""
    best, n = -1, 0
    for i in indices:
        if i > best:
            best, n = i, n + 1
    return n


# --- the topological map ---


def build_graph(memory: ViewMemory, connections: list[Connection]) -> nx.DiGraph:
    """Nodes ``(seq, index)`` of every stored view; edges along sequences and across connections."""
    g = nx.DiGraph()
    for seq in memory.sequences():
        rows = memory.meta[memory.meta[:, 0] == seq]
        stamp = {int(i): int(t) for _, i, t, _ in rows}
        idx = sorted(stamp)
        g.add_nodes_from((seq, i) for i in idx)
        for a, b in itertools.pairwise(idx):
            if b == a + 1:  # a gap in the indices is a stretch taught on another route
                g.add_edge((seq, a), (seq, b), weight=max(stamp[b] - stamp[a], 1) / 1000.0)
    for c in connections:
        if c.src in g and c.dst in g:
            g.add_edge(c.src, c.dst, weight=SWITCH_WEIGHT_S, kind=c.kind)
    return g


Leg = tuple[int, int, int]  # (seq, i_from, i_to)


def legs_of(path: list[tuple[int, int]]) -> list[Leg]:
    """A node path cut into runs of one sequence."""
    legs: list[Leg] = []
    for seq, i in path:
        if legs and legs[-1][0] == seq:
            legs[-1] = (seq, legs[-1][1], i)
        else:
            legs.append((seq, i, i))
    return legs


def plan(graph: nx.DiGraph, start: tuple[int, int], goal: tuple[int, int]) -> list[Leg]:
    """The shortest taught-time path from ``start`` to ``goal`` as legs; ValueError when none."""
    for name, node in (("start", start), ("goal", goal)):
        if node not in graph:
            raise ValueError(f"{name} {node} is not a stored view")
    try:
        path = nx.shortest_path(graph, start, goal, weight="weight")
    except nx.NetworkXNoPath:
        raise ValueError(f"no taught path from {start} to {goal}") from None
    return legs_of(path)


def resolve(spec: str, routes: dict[str, int], memory: ViewMemory) -> tuple[int, int]:
    """``NAME``, ``NAME:start``, ``NAME:end`` or ``NAME:<index>`` -> a node; NAME alone is its end."""
    name, _, where = spec.partition(":")
    if name not in routes:
        raise ValueError(f"unknown route {name!r}; taught: {', '.join(sorted(routes)) or 'none'}")
    seq = routes[name]
    idx = memory.indices(seq)
    if idx.size == 0:
        raise ValueError(f"route {name!r} has no stored views")
    where = where or "end"
    if where == "end":
        return seq, int(idx[-1])
    if where == "start":
        return seq, int(idx[0])
    try:
        i = int(where)
    except ValueError:
        raise ValueError(f"{spec!r}: after ':' give start, end or a view index") from None
    if i not in set(idx.tolist()):
        raise ValueError(f"{spec!r}: route {name!r} has no stored view {i}")
    return seq, i
