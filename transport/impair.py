"""Link impairment on the receiving side: delay, jitter, loss (i.i.d. or bursty), duplication,
reordering and links cut by a gate (partitions, radio range), seeded.

tc netem is not available here, so latency stress tests inject faults in the transport:
``Impaired(backend, receiver_id, rules, clock)`` wraps any backend; each subscription's
messages are held until ``receive time + delay + jitter`` and dropped with probability
``loss``, per (sender, receiver, stream) with its own seeded random stream. With
``burst_len`` the loss is a Gilbert-Elliott channel (a two-state Markov chain: every message
is lost in the bad state, none in the good one) with the same long-run rate ``loss`` and
bursts ``burst_len`` messages long on average. Jitter larger than the message spacing
reorders; ``reorder=False`` keeps each sender's order. Streams without a rule pass straight
through (the paper-faithful delay study delays ``emb`` only).

A ``gate(sender_id, receiver_id) -> bool`` cuts every stream of a link while it answers False,
liveliness included: a token behind a cut link is reported gone once the link has been down
for ``lease_s`` (what a Zenoh session's lease does when its peer becomes unreachable) and back
when the link heals.
"""

from __future__ import annotations

import heapq
import itertools
import math
import zlib
from dataclasses import dataclass, replace

import numpy as np

from transport.keys import parse


@dataclass(frozen=True)
class LinkImpairment:
    delay_s: float = 0.0
    jitter_s: float = 0.0  # uniform in [0, jitter_s], added to the delay
    loss: float = 0.0  # probability a message is dropped (the long-run rate when bursty)
    reorder: bool = True
    burst_len: float = 0.0  # mean loss-burst length in messages (Gilbert-Elliott); 0: i.i.d. loss
    duplicate: float = 0.0  # probability a message is delivered a second time
    duplicate_delay_s: float = 0.0  # the copy comes this much after the original (a replay, when long)

    def __post_init__(self) -> None:
        if not (0 <= self.delay_s <= 10 and 0 <= self.jitter_s <= 10 and 0 <= self.loss <= 1):
            raise ValueError("delay_s and jitter_s must be in [0, 10] s, loss in [0, 1]")
        if not (self.burst_len == 0 or 1 <= self.burst_len <= 1e4):
            raise ValueError("burst_len must be 0 (i.i.d. loss) or in [1, 10000] messages")
        if self.burst_len and self.loss and self.enter_burst_p > 1:
            raise ValueError(f"loss {self.loss:g} with burst_len {self.burst_len:g}: bursts that short cannot "
                             f"lose that much (burst_len must be >= {self.loss / (1 - self.loss):.2f})")
        if not (0 <= self.duplicate <= 1 and 0 <= self.duplicate_delay_s <= 60):
            raise ValueError("duplicate must be in [0, 1] and duplicate_delay_s in [0, 60] s")

    @property
    def enter_burst_p(self) -> float:
        """P(good -> bad) per message: the stationary share of the bad state, p / (p + 1/burst_len), is ``loss``."""
        if self.loss >= 1:
            return 1.0
        return self.loss / (self.burst_len * (1.0 - self.loss))


def stream_rules(rule: LinkImpairment, streams, emb_delay_s: float = 0.0) -> dict[str, LinkImpairment]:
    """Per-stream rules: ``rule`` on ``streams``, and the delay study's ``emb_delay_s`` (the paper's D/2)
    added on ``emb``. Streams left unimpaired are not in the result. The daemon's config and the lockstep
    harness both build their rules here."""
    out = {}
    for s in set(streams) | ({"emb"} if emb_delay_s else set()):
        extra = emb_delay_s if s == "emb" else 0.0
        r = replace(rule, delay_s=rule.delay_s + extra) if s in streams else LinkImpairment(delay_s=extra)
        if r.delay_s or r.jitter_s or r.loss or r.duplicate:
            out[s] = r
    return out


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
            if not self._o.link_up(link):
                self._o.cut += 1
                continue
            if rule is None:
                heapq.heappush(self._heap, (now, next(self._n), key, payload))
                continue
            rng = self._o.rng(link)
            if self._o.lost(rule, link, rng):
                self._o.dropped += 1
                continue
            release = now + rule.delay_s + (rng.uniform(0.0, rule.jitter_s) if rule.jitter_s else 0.0)
            if not rule.reorder:
                release = max(release, self._last_release.get(link, -math.inf))
                self._last_release[link] = release
            heapq.heappush(self._heap, (release, next(self._n), key, payload))
            if rule.duplicate and rng.random() < rule.duplicate:
                self._o.duplicated += 1
                heapq.heappush(self._heap, (release + rule.duplicate_delay_s, next(self._n), key, payload))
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


class _GatedLiveliness:
    """Liveliness behind the gate: a token whose link has been cut for the lease is reported gone (``delete``),
    and back (``put``) when the link heals, as a Zenoh peer sees a neighbour it can no longer reach."""

    def __init__(self, inner, owner: Impaired) -> None:
        self._inner, self._o = inner, owner
        self._present: set[str] = set()  # declared, as far as the swarm knows
        self._hidden: set[str] = set()  # declared, but reported gone to this receiver
        self._down_since: dict[str, float] = {}

    def drain(self) -> list[tuple[str, bytes]]:
        now = self._o.clock()
        out = []
        for key, kind in self._inner.drain():
            up = self._o.link_up(self._o.link_of(key))
            if kind == b"put":
                self._present.add(key)
                if up:
                    self._hidden.discard(key)
                    out.append((key, kind))
                else:
                    self._hidden.add(key)
            else:
                self._present.discard(key)
                self._down_since.pop(key, None)
                if key not in self._hidden:
                    out.append((key, kind))
                self._hidden.discard(key)
        for key in sorted(self._present):
            if self._o.link_up(self._o.link_of(key)):
                self._down_since.pop(key, None)
                if key in self._hidden:
                    self._hidden.discard(key)
                    out.append((key, b"put"))
            elif key not in self._hidden and now - self._down_since.setdefault(key, now) >= self._o.lease_s:
                self._hidden.add(key)
                out.append((key, b"delete"))
        return out

    def close(self) -> None:
        self._inner.close()


class _Unclosable:
    def __init__(self, source) -> None:
        self.drain = source.drain

    def close(self) -> None:
        pass


class Impaired:
    def __init__(self, inner, receiver_id: int, rules: dict[str, LinkImpairment], clock, seed: int = 0, *,
                 gate=None, lease_s: float = 1.0) -> None:
        """``gate(sender_id, receiver_id) -> bool``: False cuts the link (every stream and liveliness);
        ``lease_s``: how long a cut link takes to show its tokens gone."""
        self.inner = inner
        self.receiver_id = receiver_id
        self.rules = dict(rules)
        self.clock = clock
        self.seed = seed
        self.gate = gate
        self.lease_s = lease_s
        self.dropped = 0  # lost to the loss model
        self.cut = 0  # lost to a cut link
        self.duplicated = 0
        self._rngs: dict[tuple, np.random.Generator] = {}
        self._in_burst: dict[tuple, bool] = {}

    def link_of(self, key: str) -> tuple:
        try:
            _, stream, sender = parse(key)
        except ValueError:
            return ()
        return sender, self.receiver_id, stream

    def rule_for(self, key: str) -> tuple[LinkImpairment | None, tuple]:
        link = self.link_of(key)
        return (self.rules.get(link[2]) if link else None), link

    def link_up(self, link: tuple) -> bool:
        if self.gate is None or not link:
            return True
        try:
            sender = int(link[0])
        except ValueError:
            return True  # not a vehicle's key: no link to cut
        return sender == self.receiver_id or bool(self.gate(sender, self.receiver_id))

    def lost(self, rule: LinkImpairment, link: tuple, rng: np.random.Generator) -> bool:
        if not rule.loss:
            return False
        if not rule.burst_len:
            return rng.random() < rule.loss
        bad = self._in_burst.get(link, False)
        bad = rng.random() >= 1.0 / rule.burst_len if bad else rng.random() < rule.enter_burst_p
        self._in_burst[link] = bad
        return bad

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
        A loop that takes its messages by callback impairs them with ``hold`` (transport.backend.InboxSubscription).
        The gate does not cut them either: pings and pongs are keyed by their addressee, so the key names no
        sender (the clock exchange crosses a partition; nothing else does)."""
        return self.inner.subscribe_callback(key_expr, fn)

    def hold(self, source) -> _ImpairedSub:
        """The impairment over any drainable source (a ``LoopInbox`` filled by a callback).
        Closing the result does not close ``source``'s subscription."""
        return _ImpairedSub(_Unclosable(source), self)

    def declare_token(self, key: str):
        return self.inner.declare_token(key)

    def liveliness(self, key_expr: str, capacity: int = 256):
        live = self.inner.liveliness(key_expr, capacity)
        return live if self.gate is None else _GatedLiveliness(live, self)

    def close(self) -> None:
        self.inner.close()
