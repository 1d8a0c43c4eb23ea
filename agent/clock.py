"""Swarm-clock offset to each peer from ping/pong over the transport (docs/design.md §3), sans-I/O.

A pings at t1 (its swarm clock); B stamps the arrival t2 and its reply t3 (B's clock);
A receives the pong at t4. Then offset(B - A) = ((t2 - t1) + (t3 - t4)) / 2 and the round
trip is (t4 - t1) - (t3 - t2); the true offset lies within +-rtt/2 of the estimate. Per peer
the sample with the smallest round trip over a sliding window is kept (queueing only ever
adds delay). Offsets are bounded, not compensated: ``bound_s()`` = max over peers of
|offset| + rtt / 2 feeds the safety margins and the take-off check.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from transport.wire import Ping, Pong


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
        self._samples.setdefault(pong.vehicle_id, deque(maxlen=self.window)).append(s)
        return s

    def best(self, peer: int, now_s: float) -> OffsetSample | None:
        q = self._samples.get(peer)
        if not q:
            return None
        fresh = [s for s in q if now_s - s.at_s <= self.max_age_s]
        return min(fresh, key=lambda s: s.rtt_s) if fresh else None

    def offsets(self, now_s: float) -> dict[int, OffsetSample]:
        return {p: b for p in self._samples if (b := self.best(p, now_s)) is not None}

    def bound_s(self, now_s: float) -> float:
        """Largest |offset| + rtt/2 over peers with fresh samples (0 with no peers, inf never)."""
        best = self.offsets(now_s).values()
        return max((abs(b.offset_s) + b.rtt_s / 2.0 for b in best), default=0.0)

    def takeoff_allowed(self, now_s: float, limit_s: float = 0.020) -> tuple[bool, str]:
        b = self.bound_s(now_s)
        if b > limit_s or math.isnan(b):
            worst = max(self.offsets(now_s).items(), key=lambda kv: abs(kv[1].offset_s) + kv[1].rtt_s / 2)
            return False, (f"swarm-clock offset bound {1000 * b:.1f} ms exceeds {1000 * limit_s:.0f} ms "
                           f"(peer {worst[0]}: offset {1000 * worst[1].offset_s:+.1f} ms, "
                           f"rtt {1000 * worst[1].rtt_s:.1f} ms)")
        return True, f"swarm-clock offset bound {1000 * b:.1f} ms"
