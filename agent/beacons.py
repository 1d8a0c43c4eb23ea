"""Pose beacons over the transport, and the flight stack's NeighbourSource built on them.

The flight stack (flight.neighbours.NeighbourSource) reads neighbour states; this is its
implementation over Zenoh (or any backend): every vehicle publishes a Beacon on
``swarmd/<swarm>/beacon/<id>``; the source drains them from the loop, validates them
(the wire decoder), keeps the newest per vehicle, and rejects stamps from the future.
"""

from __future__ import annotations

import dataclasses
import logging
import math

from flight.neighbours import NeighbourMode, NeighbourState
from transport import keys
from transport.counters import RejectCounter
from transport.wire import Beacon, WireError, decode, encode

log = logging.getLogger("swarmd.beacons")
FUTURE_TOLERANCE_S = 0.05  # a stamp further ahead than this (beyond the clock bound) is refused


class BeaconPublisher:
    def __init__(self, backend, swarm: str, vehicle_id: int) -> None:
        self.backend = backend
        self.key = keys.key(swarm, "beacon", vehicle_id)
        self.vehicle_id = vehicle_id
        self.seq = 0

    def publish(self, stamp_s: float, pos_ned_m, vel_ned_mps, mode: NeighbourMode, heard=(),
                alt_m: float | None = None) -> None:
        self.seq += 1
        self.backend.publish(self.key, encode(Beacon(self.vehicle_id, self.seq, stamp_s, tuple(map(float, pos_ned_m)),
                                                     tuple(map(float, vel_ned_mps)), int(mode),
                                                     tuple(sorted(heard)), alt_m)))


class BeaconNeighbourSource:
    def __init__(self, backend, swarm: str, own_id: int, clock_bound_s=lambda: 0.0, skew=lambda: None) -> None:
        self.own_id = own_id
        # the clock verdict (agent.clock.SkewVerdict or None): a skewed peer's stamps are read on this clock and
        # it is flagged FALLBACK (the controller gives it full responsibility); a skewed own clock reads all
        self._skew = skew
        self._sub = backend.subscribe(keys.all_of(swarm, "beacon"), capacity=1024)
        self._latest: dict[int, NeighbourState] = {}
        self._seq: dict[int, int] = {}
        self._heard: dict[int, frozenset[int]] = {}  # what each neighbour said it hears, with its newest beacon
        self._alt_m: dict[int, float | None] = {}  # each neighbour's height above its own take-off ground, likewise
        self._cleared_s: dict[int, float] = {}  # vehicles cleared as down, and when (swarm clock)
        self._bound = clock_bound_s
        self.rejected = RejectCounter(f"vehicle {own_id} beacons", log)

    def poll(self, t_swarm_s: float) -> int:
        """Drain pending beacons; returns how many were accepted."""
        n = 0
        verdict = self._skew()
        for key, payload in self._sub.drain():
            try:
                _, _, ident = keys.parse(key)
                b = decode(payload, expected=Beacon, key_id=ident)
            except (WireError, ValueError) as e:
                self.rejected.add(getattr(e, "kind", "bad_key"), t_swarm_s, key)
                continue
            if b.vehicle_id == self.own_id:
                continue
            corr = verdict.correction_s(b.vehicle_id) if verdict is not None else 0.0
            if corr:
                b = dataclasses.replace(b, stamp_s=b.stamp_s - corr)
            if b.stamp_s > t_swarm_s + FUTURE_TOLERANCE_S + self._bound():
                self.rejected.add("future_stamp", t_swarm_s, f"vehicle {b.vehicle_id}")
                continue
            if b.stamp_s <= self._cleared_s.get(b.vehicle_id, -math.inf):
                continue  # from before an operator cleared it as down
            last = self._latest.get(b.vehicle_id)
            if last is not None and b.seq <= self._seq.get(b.vehicle_id, -1) and b.stamp_s <= last.stamp_s:
                continue  # older than what we have (reordered)
            mode = NeighbourMode(b.mode) if b.mode in NeighbourMode._value2member_map_ else NeighbourMode.UNKNOWN
            if verdict is not None and b.vehicle_id in verdict.skewed_peers and mode is NeighbourMode.MISSION:
                mode = NeighbourMode.FALLBACK  # its clock is off: its ECBF's inputs are not to be relied on
            self._latest[b.vehicle_id] = NeighbourState(b.vehicle_id, b.pos_ned_m, b.vel_ned_mps, b.stamp_s, mode,
                                                        t_swarm_s)
            self._seq[b.vehicle_id] = b.seq
            self._heard[b.vehicle_id] = frozenset(b.heard)
            self._alt_m[b.vehicle_id] = b.alt_m
            n += 1
        return n

    def latest(self) -> dict[int, NeighbourState]:
        return dict(self._latest)

    def received_s(self) -> dict[int, float]:
        """When each neighbour's newest beacon arrived (swarm clock): a delayed beacon is late, not silent."""
        return {v: s.received_s for v, s in self._latest.items()}

    def altitude_m(self, vehicle_id: int) -> float | None:
        """A neighbour's height above its own take-off ground, from its newest beacon (None: it sent none)."""
        return self._alt_m.get(vehicle_id)

    def heard_by(self, vehicle_id: int) -> frozenset[int]:
        """The ids a neighbour said, in its newest beacon, that it hears."""
        return self._heard.get(vehicle_id, frozenset())

    def clear(self, vehicle_id: int, t_swarm_s: float) -> bool:
        """The vehicle is known to be down (an operator's clear, docs/design.md §9): it stops being an obstacle.
        Only a beacon stamped after ``t_swarm_s`` brings it back (it was alive after all); its older beacons, late
        or replayed, do not. False if it was not known."""
        self._cleared_s[vehicle_id] = t_swarm_s
        self._heard.pop(vehicle_id, None)
        self._alt_m.pop(vehicle_id, None)
        return self._latest.pop(vehicle_id, None) is not None
