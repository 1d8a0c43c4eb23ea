"""Pub/sub backends behind one small interface (python-can style), looked up by name.

``zenoh``: real Zenoh sessions (peer mode; explicit endpoints with multicast scouting off
for a laptop swarm, or multicast scouting for a WiFi swarm). ``memory``: an in-process
bus with the same semantics for tests and single-process harnesses; it does not model
the network (no loss, no reordering, no transport latency — use the impairment wrapper),
and it only connects sessions of one process.

zenoh-python has no asyncio API and runs callbacks on its own threads; every subscription
here is a bounded ring buffer the event loop *drains* (``drain()``), so a slow consumer
drops the oldest messages instead of blocking anyone (docs/design.md §8 measured this as the
cheaper bridge with ten daemons on two cores).
"""

from __future__ import annotations

import asyncio
import functools
import json
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Protocol


@dataclass(frozen=True)
class SessionConfig:
    backend: str = "zenoh"  # "zenoh" | "memory"
    listen: tuple[str, ...] = ()  # e.g. ("tcp/127.0.0.1:7447",)
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False  # True for a real WiFi swarm without known endpoints
    lease_ms: int = 3000  # shortened lease: a dead peer's liveliness token vanishes within it
    hub: str = "default"  # memory backend: sessions with the same hub name see each other
    # mutual TLS with the swarm's own CA (transport.pki.TlsFiles), and the access-control list (JSON) that this
    # peer enforces on what it receives; None: plain TCP, anyone who reaches the endpoint is heard
    tls: object | None = None
    acl_json: str = ""

    def __post_init__(self) -> None:
        if self.backend not in ("zenoh", "memory"):
            raise ValueError(f"backend must be 'zenoh' or 'memory', got {self.backend!r}")
        if not 200 <= self.lease_ms <= 60000:
            raise ValueError("lease_ms must be in [200, 60000]")
        if self.tls is not None and self.backend == "zenoh":
            for which, eps in (("listen", self.listen), ("connect", self.connect)):
                plain = [e for e in eps if not e.startswith("tls/")]
                if plain:
                    raise ValueError(f"{which} endpoint {plain[0]!r} is not TLS: with the swarm's TLS every endpoint "
                                     "is tls/HOST:PORT (docs/security.md#transport)")
            if self.multicast_scouting:
                raise ValueError("multicast scouting with TLS: give the peers' tls/ endpoints instead")


class Subscription(Protocol):
    def drain(self) -> list[tuple[str, bytes]]: ...
    def close(self) -> None: ...


class Token(Protocol):
    def undeclare(self) -> None: ...


class Backend(Protocol):
    def publish(self, key: str, payload: bytes, *, realtime: bool = False) -> None: ...
    def subscribe(self, key_expr: str, capacity: int = 256) -> Subscription: ...
    def subscribe_callback(self, key_expr: str, fn) -> Subscription: ...
    def declare_token(self, key: str) -> Token: ...
    def liveliness(self, key_expr: str, capacity: int = 256) -> Subscription: ...
    def close(self) -> None: ...


def open_backend(cfg: SessionConfig) -> Backend:
    if cfg.backend == "memory":
        return MemoryBackend(cfg.hub)
    return ZenohBackend(cfg)


# --- key matching (the subset of Zenoh's key-expression language swarmd uses) ----------
@functools.lru_cache(maxsize=65536)  # a swarm has few distinct (expression, key) pairs; every publish asks
def key_matches(expr: str, key: str) -> bool:
    e, k = expr.split("/"), key.split("/")

    def match(i: int, j: int) -> bool:
        if i == len(e):
            return j == len(k)
        if e[i] == "**":
            return any(match(i + 1, jj) for jj in range(j, len(k) + 1))
        if j == len(k):
            return False
        return (e[i] == "*" or e[i] == k[j]) and match(i + 1, j + 1)
    return match(0, 0)


class LoopInbox:
    """Messages a transport thread hands to an asyncio loop, with a wake-up: the callback bridge
    (docs/transport.md). ``push`` is the callback for ``Backend.subscribe_callback``; the loop drains
    it like a subscription and ``await wait(timeout_s)`` returns as soon as something is queued.

    The loop is kicked only while it waits (``_waiting`` is set before the queue is checked, the
    queue filled before the flag is read), so a burst costs one wake-up, not one per message."""

    def __init__(self, capacity: int = 4096) -> None:
        self._q: deque = deque(maxlen=capacity)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._wake: asyncio.Future | None = None
        self._waiting = False

    def push(self, key: str, payload: bytes) -> None:  # any thread
        self._q.append((key, payload))
        loop = self._loop
        if self._waiting and loop is not None:
            try:
                loop.call_soon_threadsafe(self._kick)
            except RuntimeError:  # the loop has closed: nothing left to wake
                pass

    def _kick(self) -> None:
        if self._wake is not None and not self._wake.done():
            self._wake.set_result(None)

    def __len__(self) -> int:
        return len(self._q)

    def drain(self) -> list[tuple[str, bytes]]:
        out = []
        while self._q:
            out.append(self._q.popleft())
        return out

    async def wait(self, timeout_s: float) -> bool:
        """Sleep until a message is queued or ``timeout_s`` passes; True when messages are waiting."""
        self._loop = loop = asyncio.get_running_loop()
        self._waiting = True
        try:
            if self._q:
                return True
            self._wake = loop.create_future()
            timer = loop.call_later(max(0.0, timeout_s), self._kick)
            try:
                await self._wake
            finally:
                timer.cancel()
            return bool(self._q)
        finally:
            self._waiting = False


class InboxSubscription:
    """A callback subscription into a ``LoopInbox``: what an event-driven loop drains and awaits.

    Over ``transport.impair.Impaired`` the messages pass its delay, jitter and loss like a
    ring subscription's (``Impaired.hold``): ``wait`` still ends on the raw arrival, the
    message comes out of ``drain`` at its release time, and ``next_release_s`` (on the
    impairment's clock) says when to look again."""

    def __init__(self, backend, key_expr: str, capacity: int = 4096) -> None:
        self.inbox = LoopInbox(capacity)
        self._handle = backend.subscribe_callback(key_expr, self.inbox.push)
        hold = getattr(backend, "hold", None)
        self._held = hold(self.inbox) if hold is not None else None

    def drain(self) -> list[tuple[str, bytes]]:
        return self._held.drain() if self._held is not None else self.inbox.drain()

    def next_release_s(self) -> float | None:
        return self._held.next_release_s() if self._held is not None else None

    async def wait(self, timeout_s: float) -> bool:
        return await self.inbox.wait(timeout_s)

    def close(self) -> None:
        self._handle.close()


class _Ring:
    """Bounded FIFO filled from any thread, drained by the event loop; drops the oldest."""

    def __init__(self, capacity: int) -> None:
        self._q: deque = deque(maxlen=capacity)
        self._lock = threading.Lock()
        self.dropped = 0
        self.closed = False

    def push(self, item) -> None:
        with self._lock:
            if len(self._q) == self._q.maxlen:
                self.dropped += 1
            self._q.append(item)

    def drain(self) -> list:
        with self._lock:
            out = list(self._q)
            self._q.clear()
        return out


# --- memory ----------------------------------------------------------------------------
@dataclass
class _Hub:
    lock: threading.Lock = field(default_factory=threading.Lock)
    subs: list = field(default_factory=list)  # (expr, ring)
    live_subs: list = field(default_factory=list)
    tokens: set = field(default_factory=set)


_HUBS: dict[str, _Hub] = {}
_HUBS_LOCK = threading.Lock()


class _MemSub:
    def __init__(self, hub: _Hub, registry: list, expr: str, capacity: int) -> None:
        self.expr = expr
        self.ring = _Ring(capacity)
        self._hub, self._registry = hub, registry
        with hub.lock:
            registry.append(self)

    def drain(self) -> list[tuple[str, bytes]]:
        return self.ring.drain()

    @property
    def dropped(self) -> int:
        return self.ring.dropped

    def close(self) -> None:
        with self._hub.lock:
            if self in self._registry:
                self._registry.remove(self)


class _CallbackRing:
    """The memory backend's stand-in for a ring: delivery calls ``fn(key, payload)`` at once."""

    def __init__(self, fn) -> None:
        self.fn = fn
        self.dropped = 0

    def push(self, item) -> None:
        self.fn(*item)


class _MemToken:
    def __init__(self, backend: MemoryBackend, key: str) -> None:
        self.key, self._b = key, backend

    def undeclare(self) -> None:
        self._b._undeclare(self.key)


class MemoryBackend:
    def __init__(self, hub: str = "default") -> None:
        with _HUBS_LOCK:
            self._hub = _HUBS.setdefault(hub, _Hub())
        self._tokens: set[str] = set()
        self._subs: list[_MemSub] = []

    def publish(self, key: str, payload: bytes, *, realtime: bool = False) -> None:
        with self._hub.lock:
            targets = [s for s in self._hub.subs if key_matches(s.expr, key)]
        for s in targets:
            s.ring.push((key, bytes(payload)))

    def subscribe(self, key_expr: str, capacity: int = 256) -> _MemSub:
        s = _MemSub(self._hub, self._hub.subs, key_expr, capacity)
        self._subs.append(s)
        return s

    def subscribe_callback(self, key_expr: str, fn) -> _MemSub:
        """``fn(key, payload)`` runs on the publisher's thread, for work that must not wait for the loop
        (the clock ping/pong stamps arrival times there)."""
        s = _MemSub(self._hub, self._hub.subs, key_expr, 1)
        s.ring = _CallbackRing(fn)
        self._subs.append(s)
        return s

    def declare_token(self, key: str) -> _MemToken:
        with self._hub.lock:
            self._hub.tokens.add(key)
            targets = [s for s in self._hub.live_subs if key_matches(s.expr, key)]
        self._tokens.add(key)
        for s in targets:
            s.ring.push((key, b"put"))
        return _MemToken(self, key)

    def _undeclare(self, key: str) -> None:
        with self._hub.lock:
            self._hub.tokens.discard(key)
            targets = [s for s in self._hub.live_subs if key_matches(s.expr, key)]
        self._tokens.discard(key)
        for s in targets:
            s.ring.push((key, b"delete"))

    def liveliness(self, key_expr: str, capacity: int = 256) -> _MemSub:
        s = _MemSub(self._hub, self._hub.live_subs, key_expr, capacity)
        with self._hub.lock:
            alive = [k for k in self._hub.tokens if key_matches(key_expr, k)]
        for k in alive:  # history: tokens declared before we subscribed
            s.ring.push((k, b"put"))
        self._subs.append(s)
        return s

    def close(self) -> None:
        for k in list(self._tokens):
            self._undeclare(k)
        for s in self._subs:
            s.close()


# --- zenoh -------------------------------------------------------------------------------
CONNECT_RETRY_MAX_MS = 2000
TLS_ANY_PORT = "tls/0.0.0.0:0"


def zenoh_config(cfg: SessionConfig):
    import zenoh

    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "true" if cfg.multicast_scouting else "false")
    listen = list(cfg.listen)
    if cfg.tls is not None and not listen:
        # with the ACL every message is judged by the link it arrives on, so each pair of peers needs a link of
        # its own: one relayed by a third peer arrives under the relay's certificate and is refused. Zenoh's
        # gossip opens each pair's link from one side only, so a peer nobody can connect to missed about half
        # its neighbours (an observer heard 2 of 3 daemons): it listens, on an ephemeral port
        listen = [TLS_ANY_PORT]
    if listen:
        c.insert_json5("listen/endpoints", json.dumps(listen))
    if cfg.connect:
        c.insert_json5("connect/endpoints", json.dumps(list(cfg.connect)))
    c.insert_json5("transport/link/tx/lease", str(cfg.lease_ms))
    # a peer that went away (its daemon restarted, its host rebooted) is retried at most this far apart, so its
    # data resumes within ~2 s of its session coming back: with Zenoh's default (4 s) a 8 s outage took 3.1 s
    c.insert_json5("connect/retry", json.dumps({"period_init_ms": 1000, "period_max_ms": CONNECT_RETRY_MAX_MS,
                                                 "period_increase_factor": 2.0}))
    if cfg.tls is not None:
        from transport.pki import tls_json

        c.insert_json5("transport/link/tls", json.dumps(tls_json(cfg.tls)))
    if cfg.acl_json:
        c.insert_json5("access_control", cfg.acl_json)
    return c


class _ZSub:
    def __init__(self, handle, live: bool) -> None:
        self._h = handle
        self._live = live

    def drain(self) -> list[tuple[str, bytes]]:
        out = []
        while True:
            s = self._h.try_recv()
            if s is None:
                return out
            if self._live:
                out.append((str(s.key_expr), b"delete" if str(s.kind).endswith("DELETE") else b"put"))
            else:
                out.append((str(s.key_expr), s.payload.to_bytes()))

    def close(self) -> None:
        try:
            self._h.undeclare()
        except Exception:  # already closed with its session
            pass


class ZenohBackend:
    def __init__(self, cfg: SessionConfig) -> None:
        import zenoh

        self._z = zenoh
        try:
            self._session = zenoh.open(zenoh_config(cfg))
        except Exception as e:
            raise OSError(f"cannot open a Zenoh session (listen {list(cfg.listen)}, connect {list(cfg.connect)}): "
                          f"{e}") from None
        self._pubs: dict[tuple[str, bool], object] = {}
        self._subs: list[_ZSub] = []

    def publish(self, key: str, payload: bytes, *, realtime: bool = False) -> None:
        pub = self._pubs.get((key, realtime))
        if pub is None:
            z = self._z
            # beacons and embeddings: express and droppable; commands: real-time priority
            pub = self._session.declare_publisher(
                key, express=True,
                congestion_control=z.CongestionControl.BLOCK if realtime else z.CongestionControl.DROP,
                priority=z.Priority.REAL_TIME if realtime else z.Priority.DATA)
            self._pubs[(key, realtime)] = pub
        pub.put(payload)

    def subscribe(self, key_expr: str, capacity: int = 256) -> _ZSub:
        s = _ZSub(self._session.declare_subscriber(key_expr, self._z.handlers.RingChannel(capacity)), live=False)
        self._subs.append(s)
        return s

    def subscribe_callback(self, key_expr: str, fn) -> _ZSub:
        """``fn(key, payload)`` runs on a Zenoh thread (see MemoryBackend.subscribe_callback)."""
        h = self._session.declare_subscriber(key_expr, lambda smp: fn(str(smp.key_expr), smp.payload.to_bytes()))
        s = _ZSub(h, live=False)
        self._subs.append(s)
        return s

    def declare_token(self, key: str):
        return self._session.liveliness().declare_token(key)

    def liveliness(self, key_expr: str, capacity: int = 256) -> _ZSub:
        h = self._session.liveliness().declare_subscriber(key_expr, self._z.handlers.RingChannel(capacity),
                                                          history=True)
        s = _ZSub(h, live=True)
        self._subs.append(s)
        return s

    def close(self) -> None:
        for s in self._subs:
            s.close()
        self._session.close()


class _Rebound:
    """A subscription (or token) of a :class:`Resumable` session: made again on every new session."""

    def __init__(self, owner: Resumable, kind: str, args: tuple) -> None:
        self._owner, self._kind, self._args = owner, kind, args
        self._inner = None
        self.bind()

    def bind(self) -> None:
        self._inner = getattr(self._owner.inner, self._kind)(*self._args)

    def drain(self) -> list[tuple[str, bytes]]:
        o = self._owner
        with o._lock:
            if o._down:  # between two sessions: nothing arrives
                return []
            out = self._inner.drain()
        if out and o.restarted_at is not None and o.resumed_after_s is None and any(map(o.remote, (k for k, _ in out))):
            o.resumed_after_s = time.monotonic() - o.restarted_at  # the first peer's data on the new session
        return out

    def close(self) -> None:
        o = self._owner
        with o._lock:
            if self in o._bound:
                o._bound.remove(self)
            if not o._down:
                (self._inner.undeclare if self._kind == "declare_token" else self._inner.close)()

    undeclare = close

    def __getattr__(self, name: str):  # what a subscription of the session itself offers (e.g. ``dropped``)
        return getattr(self._inner, name)


class Resumable:
    """A session that can be closed and opened again in flight (``restart``), new settings included (a deny
    list, rotated certificates), with every subscription, callback and liveliness token of it declared again on
    the new one; the daemon's parts keep the objects they hold. What arrives between the two sessions is lost,
    and what is published then is dropped and counted (``dropped_while_down``), as on a link that drops
    (docs/faults.md scenario 13). ``restart`` may run on another thread while the owner's loop goes on publishing
    and draining: closing and opening a session takes 0.1 s on a quiet host and much more on a busy one, which a
    control loop must never wait for (a reload inline once held a 20 Hz loop past PX4's offboard timeout)."""

    def __init__(self, cfg: SessionConfig, remote=lambda key: True) -> None:
        """``remote(key)``: whether a message under ``key`` came from a peer (Zenoh also delivers a session's own
        puts to its own subscribers), for ``resumed_after_s``."""
        self.cfg = cfg
        self.remote = remote
        self.inner = open_backend(cfg)
        self._bound: list[_Rebound] = []
        self._lock = threading.Lock()
        self._down = False  # between closing the old session and binding everything on the new one
        self.dropped_while_down = 0
        self.restarts = 0
        self.restarted_at: float | None = None  # monotonic time of the last restart
        self.resumed_after_s: float | None = None  # from it to the first message drained on the new session

    def publish(self, key: str, payload: bytes, *, realtime: bool = False) -> None:
        with self._lock:
            if self._down:
                self.dropped_while_down += 1
                return
            self.inner.publish(key, payload, realtime=realtime)

    def _bind(self, kind: str, *args) -> _Rebound:
        with self._lock:
            r = _Rebound(self, kind, args)
            self._bound.append(r)
        return r

    def subscribe(self, key_expr: str, capacity: int = 256) -> _Rebound:
        return self._bind("subscribe", key_expr, capacity)

    def subscribe_callback(self, key_expr: str, fn) -> _Rebound:
        return self._bind("subscribe_callback", key_expr, fn)

    def liveliness(self, key_expr: str, capacity: int = 256) -> _Rebound:
        return self._bind("liveliness", key_expr, capacity)

    def declare_token(self, key: str) -> _Rebound:
        return self._bind("declare_token", key)

    def restart(self, cfg: SessionConfig | None = None) -> None:
        """Close the session and open one with ``cfg`` (default: the same settings). OSError if the new one cannot
        open: then the old settings are opened again (and should even they fail, the session stays down). The slow
        part (close, open) holds no lock: publishing and draining meanwhile drop and return nothing."""
        with self._lock:
            self._down = True
            old = self.inner
        try:
            old.close()
            try:
                new, refused = open_backend(cfg or self.cfg), None
                self.cfg = cfg or self.cfg
            except OSError as e:
                # the old settings again; if even they cannot open, the session stays down (publishing counted as
                # dropped, nothing arriving: the swarm sees this vehicle's beacons stop) and the error is raised
                new, refused = open_backend(self.cfg), e
            with self._lock:
                self.inner = new
                for r in self._bound:
                    r.bind()
                self._down = False
            if refused is not None:
                raise refused
        finally:
            with self._lock:
                self.restarts += 1
                self.restarted_at, self.resumed_after_s = time.monotonic(), None

    def close(self) -> None:
        with self._lock:
            if not self._down:
                self.inner.close()
