"""Zenoh sessions with Lookout's network rules, and an in-process bus for the serial mode.

Every session connects (or, for the router, listens) on explicit endpoints only; multicast and
gossip scouting are disabled. Big messages (weights) go reliable with congestion control BLOCK:
Zenoh's default DROP loses them silently.
"""

from __future__ import annotations

import collections
import json
import logging
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Protocol

import zenoh

from lookout import auth

if TYPE_CHECKING:
    from lookout.lifecycle import StopFlag

log = logging.getLogger(__name__)

Handler = Callable[[str, bytes], None]


def zenoh_config(mode: str, endpoint: str, creds: auth.Credentials | None = None) -> zenoh.Config:
    """A Zenoh config for ``mode`` (router | client | peer) on one explicit endpoint. With
    credentials (``creds``, else this process's, lookout.auth), the endpoint speaks TLS with
    client certificates, and a router enforces the access-control rules of lookout.auth."""
    if mode not in ("router", "client", "peer"):
        raise ValueError(f"zenoh mode {mode!r}")
    creds = creds or auth.current()
    conf = zenoh.Config()
    if creds.enabled:
        endpoint = auth.secure_endpoint(endpoint)
        if mode == "router":
            conf.insert_json5("transport/link/tls", json.dumps(auth.tls_router(creds.secrets_dir)))
            conf.insert_json5("access_control", json.dumps(auth.acl_config(auth.identities(creds.secrets_dir))))
        else:
            conf.insert_json5("transport/link/tls", json.dumps(auth.tls_client(creds.secrets_dir, creds.identity)))
    conf.insert_json5("mode", json.dumps(mode))
    if mode == "router":
        conf.insert_json5("listen/endpoints", json.dumps([endpoint]))
        conf.insert_json5("connect/endpoints", "[]")
    else:
        conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
        conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    conf.insert_json5("timestamping/enabled", "false" if mode != "router" else "true")
    return conf


def open_session(
    mode: str, endpoint: str, timeout_s: float = 30.0, creds: auth.Credentials | None = None
) -> zenoh.Session:
    """Open a session, retrying until ``timeout_s`` while the router is not up yet."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return zenoh.open(zenoh_config(mode, endpoint, creds))
        except zenoh.ZError as e:
            if time.monotonic() > deadline:
                raise ConnectionError(f"cannot open a zenoh {mode} session on {endpoint}: {e}") from None
            time.sleep(0.2)


class Publisher(Protocol):
    def put(self, data: bytes) -> None: ...
    def has_subscribers(self) -> bool: ...


class Bus(Protocol):
    """What the loops need from a transport."""

    def publisher(self, key: str, block: bool = True) -> Publisher: ...
    def subscribe(self, key: str, handler: Handler) -> None: ...
    def serve(self, key: str, reply: Callable[[], bytes | None]) -> None: ...
    def request(self, key: str, handler: Handler, timeout_s: float = 5.0) -> None: ...
    def close(self) -> None: ...


class _Closing:
    """``with bus:`` closes the bus however the block ends."""

    def close(self) -> None:
        raise NotImplementedError

    def __enter__(self):
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _ZPublisher:
    def __init__(self, pub: zenoh.Publisher):
        self._pub = pub

    def put(self, data: bytes) -> None:
        self._pub.put(data)

    def has_subscribers(self) -> bool:
        return bool(self._pub.matching_status.matching)  # type: ignore[attr-defined]  # zenoh's stub says bool


class ZenohBus(_Closing):
    """A client session on the router endpoint."""

    def __init__(
        self, endpoint: str, timeout_s: float = 30.0, mode: str = "client", creds: auth.Credentials | None = None
    ):
        self.session = open_session(mode, endpoint, timeout_s, creds)
        self._keep: list[object] = []

    def publisher(self, key: str, block: bool = True) -> Publisher:
        """Reliable publisher. ``block=True`` (transitions, weights): congestion control BLOCK, so
        nothing is dropped silently; ``block=False`` (high-rate state a control loop publishes):
        DROP under congestion, so a slow subscriber can never stall the loop."""
        cc = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
        pub = self.session.declare_publisher(key, congestion_control=cc, reliability=zenoh.Reliability.RELIABLE)
        self._keep.append(pub)
        return _ZPublisher(pub)

    def subscribe(self, key: str, handler: Handler) -> None:
        def cb(sample: zenoh.Sample) -> None:
            try:
                handler(str(sample.key_expr), sample.payload.to_bytes())
            except Exception:  # a handler bug must not kill zenoh's thread silently
                log.exception("handler for %s failed", key)

        self._keep.append(self.session.declare_subscriber(key, cb))

    def serve(self, key: str, reply: Callable[[], bytes | None]) -> None:
        def cb(query: zenoh.Query) -> None:
            data = reply()
            if data is not None:
                query.reply(key, data, congestion_control=zenoh.CongestionControl.BLOCK)

        self._keep.append(self.session.declare_queryable(key, cb))

    def request(self, key: str, handler: Handler, timeout_s: float = 5.0) -> None:
        """Ask a queryable; ``handler`` runs on each reply, on zenoh's thread. Never blocks."""

        def cb(reply: zenoh.Reply) -> None:
            if reply.ok is not None:
                handler(str(reply.ok.key_expr), reply.ok.payload.to_bytes())

        self.session.get(key, cb, timeout=timeout_s)

    def close(self) -> None:
        for obj in reversed(self._keep):
            try:
                obj.undeclare()  # type: ignore[attr-defined]
            except Exception:
                pass
        self._keep.clear()
        self.session.close()


class LocalBus(_Closing):
    """In-process bus for the serial mode and unit tests. Delivery is synchronous and in order;
    key expressions support a trailing ``*`` chunk like Zenoh's."""

    def __init__(self) -> None:
        self._subs: list[tuple[str, Handler]] = []
        self._served: dict[str, Callable[[], bytes | None]] = {}
        self._lock = threading.Lock()

    @staticmethod
    def _match(pattern: str, key: str) -> bool:
        p, k = pattern.split("/"), key.split("/")
        return len(p) == len(k) and all(a == "*" or a == b for a, b in zip(p, k))

    def publisher(self, key: str, block: bool = True) -> Publisher:
        bus = self

        class _P:
            def put(self, data: bytes) -> None:
                bus.put(key, data)

            def has_subscribers(self) -> bool:
                return any(bus._match(p, key) for p, _ in bus._subs)

        return _P()

    def put(self, key: str, data: bytes) -> None:
        with self._lock:
            subs = [h for p, h in self._subs if self._match(p, key)]
        for h in subs:
            h(key, data)

    def subscribe(self, key: str, handler: Handler) -> None:
        with self._lock:
            self._subs.append((key, handler))

    def serve(self, key: str, reply: Callable[[], bytes | None]) -> None:
        self._served[key] = reply

    def request(self, key: str, handler: Handler, timeout_s: float = 5.0) -> None:
        fn = self._served.get(key)
        data = fn() if fn else None
        if data is not None:
            handler(key, data)

    def close(self) -> None:
        self._subs.clear()


class Inbox:
    """A thread-safe FIFO that a subscriber callback fills without ever blocking the sender;
    the owning loop drains it. Bytes are kept as received and decoded on the loop's thread.
    With ``maxlen``, a full inbox drops its oldest item for each new one and counts it
    (:meth:`take_dropped`), so a flood costs memory for ``maxlen`` messages at most."""

    def __init__(self, maxlen: int | None = None) -> None:
        self._q: collections.deque[tuple[str, bytes]] = collections.deque(maxlen=maxlen)
        self._dropped = 0

    def __call__(self, key: str, data: bytes) -> None:
        if self._q.maxlen is not None and len(self._q) >= self._q.maxlen:
            self._dropped += 1
        self._q.append((key, data))

    def take_dropped(self) -> int:
        """Items dropped from a full inbox since the last call."""
        n, self._dropped = self._dropped, 0
        return n

    def __len__(self) -> int:
        return len(self._q)

    def drain(self, limit: int | None = None) -> list[tuple[str, bytes]]:
        out: list[tuple[str, bytes]] = []
        while self._q and (limit is None or len(out) < limit):
            out.append(self._q.popleft())
        return out


class Latest:
    """Keeps only the newest message (weights): the actor applies it when it gets to it."""

    def __init__(self) -> None:
        self._item: tuple[str, bytes] | None = None
        self._lock = threading.Lock()

    def __call__(self, key: str, data: bytes) -> None:
        with self._lock:
            self._item = (key, data)

    def take(self) -> tuple[str, bytes] | None:
        with self._lock:
            item, self._item = self._item, None
        return item


def run_router(endpoint: str, stop: threading.Event | StopFlag | None = None, ready_file: str | None = None) -> None:
    """Run a Zenoh router (zenoh-python in router mode) until ``stop`` is set. Port 0 listens on a
    port the kernel picks; ``ready_file`` receives the endpoint listened on (lookout.procs)."""
    from lookout import procs

    creds = auth.current()
    security = auth.check_listen(endpoint, creds)  # raises InsecureListen: beyond loopback, no auth
    if creds.enabled:
        endpoint = auth.secure_endpoint(endpoint)
    session = zenoh.open(zenoh_config("router", endpoint, creds))
    stop = stop if stop is not None else threading.Event()
    try:
        bound = procs.bound_endpoint(endpoint)
        log.info("zenoh router %s listening on %s (multicast scouting disabled); %s", session.zid(), bound, security)
        if ready_file:
            procs.report_endpoint(ready_file, bound)
        while not stop.wait(0.5):
            pass
    finally:
        session.close()
