"""Swarm-clock offset to each peer from ping/pong over the transport (docs/design.md §3), sans-I/O.

A pings at t1 (its swarm clock); B stamps the arrival t2 and its reply t3 (B's clock);
A receives the pong at t4. Then offset(B - A) = ((t2 - t1) + (t3 - t4)) / 2 and the round
trip is (t4 - t1) - (t3 - t2); the true offset lies within +-rtt/2 of the estimate. Per peer
the sample with the smallest round trip over a sliding window is kept (queueing only ever
adds delay). Offsets are bounded, not compensated: ``bound_s()`` = max over peers of
|offset| + rtt / 2 feeds the safety margins and the take-off check.

In flight a clock can still jump (an NTP step, a bad RTC): ``skew()`` says whose. More than half
of the peers (two at least) beyond the limit, even at their best, means this daemon's clock is the
odd one; otherwise the peers beyond it are. Only then are offsets compensated: a skewed peer's
beacon stamps are read on this clock (stamp - offset), and a skewed daemon reads every peer's that
way, so neither a 1 s skew's beacons look 1 s old (lost) or from the future (rejected).
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from dataclasses import dataclass

from transport.wire import Ping, Pong


@dataclass(frozen=True)
class SkewVerdict:
    """Whose clock is off: this daemon's (``own_offset_s``: its clock minus the swarm's, from the median peer),
    or the peers in ``skewed_peers``; both empty when every fresh offset is within the limit."""

    own_offset_s: float | None = None
    skewed_peers: frozenset[int] = frozenset()
    offsets_s: dict | None = None  # peer -> its measured offset (peer's clock - this one's), fresh peers only
    bound_s: float = 0.0  # the offset bound left once the skew named here is compensated (bound_s() with it)

    def correction_s(self, peer: int) -> float:
        """What to subtract from ``peer``'s stamps to read them on this clock: its offset, where a skew is
        known (this daemon's, or that peer's), else 0 (offsets within the limit are bounded, not compensated)."""
        if self.offsets_s is None or (self.own_offset_s is None and peer not in self.skewed_peers):
            return 0.0
        return float(self.offsets_s.get(peer, 0.0))


@dataclass(frozen=True)
class OffsetSample:
    offset_s: float
    rtt_s: float
    at_s: float


class ClockOffsetEstimator:
    def __init__(self, vehicle_id: int, window: int = 16, max_age_s: float = 10.0) -> None:
        self.vehicle_id = vehicle_id
        self.window = window
        self.max_age_s = max_age_s
        self._samples: dict[int, deque[OffsetSample]] = {}
        self._seq = 0
        self.rejected = 0
        # skew() runs every control tick; its verdict changes only when a sample is added or a peer's best sample
        # ages out, so it is kept until then: (samples version, limit, computed at, valid until, verdict)
        self._version = 0
        self._skew_memo: tuple[int, float, float, float, SkewVerdict] | None = None

    def ping(self, target_id: int, t_swarm_s: float) -> Ping:
        self._seq += 1
        return Ping(self.vehicle_id, self._seq, t_swarm_s, target_id)

    @staticmethod
    def answer(own_id: int, ping: Ping, received_s: float, t_swarm_s: float) -> Pong:
        """B's side: reply to a ping addressed to it."""
        return Pong(own_id, ping.seq, t_swarm_s, ping.vehicle_id, ping.stamp_s, received_s)

    def on_pong(self, pong: Pong, t4_s: float) -> OffsetSample | None:
        if pong.target_id != self.vehicle_id:
            return None
        t1, t2, t3, t4 = pong.ping_stamp_s, pong.received_s, pong.stamp_s, t4_s
        rtt = (t4 - t1) - (t3 - t2)
        if not (0.0 <= rtt < 5.0 and t3 >= t2 and t4 >= t1):
            self.rejected += 1  # a reply to a ping we did not send, or clocks that went backwards
            return None
        s = OffsetSample(((t2 - t1) + (t3 - t4)) / 2.0, rtt, t4)
        q = self._samples.setdefault(pong.vehicle_id, deque(maxlen=self.window))
        # each sample puts the true offset within +-rtt/2 of its own: one whose interval misses the newest's was
        # taken before a clock stepped (the window's best would otherwise hide a step for up to max_age_s)
        kept = [o for o in q if abs(o.offset_s - s.offset_s) <= (o.rtt_s + s.rtt_s) / 2.0]
        if len(kept) != len(q):
            q.clear()
            q.extend(kept)
        q.append(s)
        self._version += 1
        return s

    def best(self, peer: int, now_s: float) -> OffsetSample | None:
        q = self._samples.get(peer)
        if not q:
            return None
        fresh = [s for s in q if now_s - s.at_s <= self.max_age_s]
        return min(fresh, key=lambda s: s.rtt_s) if fresh else None

    def offsets(self, now_s: float) -> dict[int, OffsetSample]:
        return {p: b for p in self._samples if (b := self.best(p, now_s)) is not None}

    def bound_s(self, now_s: float, verdict: SkewVerdict | None = None) -> float:
        """Largest |offset| + rtt/2 over peers with fresh samples (0 with no peers, inf never); with ``verdict``,
        what is left of each offset once the skew it names is compensated."""
        return self._bound(self.offsets(now_s), verdict)

    @staticmethod
    def _bound(best: dict[int, OffsetSample], verdict: SkewVerdict | None) -> float:
        return max((abs(b.offset_s - (verdict.correction_s(p) if verdict else 0.0)) + b.rtt_s / 2.0
                    for p, b in best.items()), default=0.0)

    def skew(self, now_s: float, limit_s: float) -> SkewVerdict:
        """Whose clock is beyond ``limit_s`` (module docstring). A peer is beyond it when |offset| - rtt / 2 is."""
        memo = self._skew_memo
        if memo is not None and memo[0] == self._version and memo[1] == limit_s and memo[2] <= now_s <= memo[3]:
            return memo[4]  # no sample since, and every best sample still fresh (time ran forward): the same verdict
        best = self.offsets(now_s)
        verdict = self._skew_of(best, limit_s)
        until = min((b.at_s + self.max_age_s for b in best.values()), default=math.inf)
        self._skew_memo = (self._version, limit_s, now_s, until, verdict)
        return verdict

    def _skew_of(self, best: dict[int, OffsetSample], limit_s: float) -> SkewVerdict:
        off = {p: b.offset_s for p, b in best.items()}
        beyond = frozenset(p for p, b in best.items() if abs(b.offset_s) - b.rtt_s / 2.0 > limit_s)
        if not beyond:
            v = SkewVerdict(offsets_s=off)
        elif len(best) >= 2 and 2 * len(beyond) > len(best):
            vals = sorted(off.values())
            mid = len(vals) // 2
            median = vals[mid] if len(vals) % 2 else 0.5 * (vals[mid - 1] + vals[mid])
            v = SkewVerdict(own_offset_s=-median, offsets_s=off)
        else:
            v = SkewVerdict(skewed_peers=beyond, offsets_s=off)
        return dataclasses.replace(v, bound_s=self._bound(best, v))

    def takeoff_allowed(self, now_s: float, limit_s: float = 0.020) -> tuple[bool, str]:
        b = self.bound_s(now_s)
        if b > limit_s or math.isnan(b):
            worst = max(self.offsets(now_s).items(), key=lambda kv: abs(kv[1].offset_s) + kv[1].rtt_s / 2)
            return False, (f"swarm-clock offset bound {1000 * b:.1f} ms exceeds {1000 * limit_s:.0f} ms "
                           f"(peer {worst[0]}: offset {1000 * worst[1].offset_s:+.1f} ms, "
                           f"rtt {1000 * worst[1].rtt_s:.1f} ms)")
        return True, f"swarm-clock offset bound {1000 * b:.1f} ms"
