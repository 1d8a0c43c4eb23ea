"""Link impairment on the receiving side: delay, jitter, loss and reordering, seeded.

tc netem is not available here, so latency stress tests inject faults in the transport:
``Impaired(backend, receiver_id, rules, clock)`` wraps any backend; each subscription's
messages are held until ``receive time + delay + jitter`` and dropped with probability
``loss``, per (sender, receiver, stream) with its own seeded random stream. Jitter larger
than the message spacing reorders; ``reorder=False`` keeps each sender's order. Streams
without a rule pass straight through (the paper-faithful delay study delays ``emb`` only).
"""

from __future__ import annotations

import heapq
import itertools
import math
import zlib
from dataclasses import dataclass

import numpy as np

from transport.keys import parse


@dataclass(frozen=True)
class LinkImpairment:
    delay_s: float = 0.0
    jitter_s: float = 0.0  # uniform in [0, jitter_s], added to the delay
    loss: float = 0.0  # probability a message is dropped
    reorder: bool = True

    def __post_init__(self) -> None:
        if not (0 <= self.delay_s <= 10 and 0 <= self.jitter_s <= 10 and 0 <= self.loss <= 1):
            raise ValueError("delay_s and jitter_s must be in [0, 10] s, loss in [0, 1]")


class _ImpairedSub:
    def __init__(self, inner, owner: Impaired) -> None:
        self._inner, self._o = inner, owner
        self._heap: list = []
        self._n = itertools.count()
        self._last_release: dict[tuple, float] = {}

    def drain(self) -> list[tuple[str, bytes]]:
        now = self._o.clock()
        for key, payload in self._inner.drain():
            rule, link = self._o.rule_for(key)
            if rule is None:
                heapq.heappush(self._heap, (now, next(self._n), key, payload))
                continue
            rng = self._o.rng(link)
            if rule.loss and rng.random() < rule.loss:
                self._o.dropped += 1
                continue
            release = now + rule.delay_s + (rng.uniform(0.0, rule.jitter_s) if rule.jitter_s else 0.0)
            if not rule.reorder:
                release = max(release, self._last_release.get(link, -math.inf))
                self._last_release[link] = release
            heapq.heappush(self._heap, (release, next(self._n), key, payload))
        out = []
        while self._heap and self._heap[0][0] <= now:
            _, _, key, payload = heapq.heappop(self._heap)
            out.append((key, payload))
        return out

    def next_release_s(self) -> float | None:
        """When (this impairment's clock) the earliest held message is due; None when none is held."""
        return self._heap[0][0] if self._heap else None

    def close(self) -> None:
        self._inner.close()


class _Unclosable:
    def __init__(self, source) -> None:
        self.drain = source.drain

    def close(self) -> None:
        pass


class Impaired:
    def __init__(self, inner, receiver_id: int, rules: dict[str, LinkImpairment], clock, seed: int = 0) -> None:
        self.inner = inner
        self.receiver_id = receiver_id
        self.rules = dict(rules)
        self.clock = clock
        self.seed = seed
        self.dropped = 0
        self._rngs: dict[tuple, np.random.Generator] = {}

    def rule_for(self, key: str) -> tuple[LinkImpairment | None, tuple]:
        try:
            _, stream, sender = parse(key)
        except ValueError:
            return None, ()
        return self.rules.get(stream), (sender, self.receiver_id, stream)

    def rng(self, link: tuple) -> np.random.Generator:
        g = self._rngs.get(link)
        if g is None:
            g = np.random.default_rng([self.seed, zlib.crc32(repr(link).encode())])
            self._rngs[link] = g
        return g

    def publish(self, key: str, payload: bytes, *, realtime: bool = False) -> None:
        self.inner.publish(key, payload, realtime=realtime)

    def subscribe(self, key_expr: str, capacity: int = 256) -> _ImpairedSub:
        return _ImpairedSub(self.inner.subscribe(key_expr, capacity), self)

    def subscribe_callback(self, key_expr: str, fn):
        """Not impaired: callbacks serve the clock exchange, whose point is to measure the link as it is.
        A loop that takes its messages by callback impairs them with ``hold`` (transport.backend.InboxSubscription)."""
        return self.inner.subscribe_callback(key_expr, fn)

    def hold(self, source) -> _ImpairedSub:
        """The impairment over any drainable source (a ``LoopInbox`` filled by a callback).
        Closing the result does not close ``source``'s subscription."""
        return _ImpairedSub(_Unclosable(source), self)

    def declare_token(self, key: str):
        return self.inner.declare_token(key)

    def liveliness(self, key_expr: str, capacity: int = 256):
        return self.inner.liveliness(key_expr, capacity)

    def close(self) -> None:
        self.inner.close()
