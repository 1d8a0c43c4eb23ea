"""Neighbour states as the flight stack consumes them, and the sources that supply them.

A :class:`NeighbourSource` yields the latest state of every other vehicle it knows.
The first implementation is the simulator's ground-truth feed (a loopback datagram,
:func:`encode_truth_feed` / :func:`decode_truth_feed`); the transport issue adds one over
Zenoh beacons. Records carry a swarm-clock stamp so consumers can compute their age.
"""

from __future__ import annotations

import asyncio
import enum
import math
import struct
from dataclasses import dataclass
from typing import Protocol

import numpy as np

FEED_MAGIC = b"SWGT"
FEED_VERSION = 1
_HEADER = struct.Struct("<4sBHd")  # magic, version, count, swarm stamp (s)
_ROW = np.dtype([("id", "<u2"), ("mode", "u1"), ("pos", "<f8", 3), ("vel", "<f8", 3)])
MAX_FEED_VEHICLES = 1024


class NeighbourMode(enum.IntEnum):
    """Mode flag carried with a neighbour state (docs/design.md §9)."""

    UNKNOWN = 0
    MISSION = 1
    FALLBACK = 2
    LANDING = 3
    OBSERVE_ONLY = 4
    GROUND_TRUTH = 5  # from the simulator: the vehicle's controller state is not known
    DOWN = 6  # landed and disarmed: no longer an obstacle in the air
    POSITION_FAULT = 7  # its estimate froze or jumped: the beacon is its last good state, descending blind


@dataclass(frozen=True)
class NeighbourState:
    vehicle_id: int
    pos_ned_m: tuple[float, float, float]
    vel_ned_mps: tuple[float, float, float]
    stamp_s: float  # swarm clock
    mode: NeighbourMode = NeighbourMode.UNKNOWN
    # when (swarm clock) it arrived: a state that is old but still arriving is a late neighbour, not a silent one
    # (nan: not known, judged by its stamp)
    received_s: float = math.nan

    def __post_init__(self) -> None:
        vals = (*self.pos_ned_m, *self.vel_ned_mps, self.stamp_s)
        if len(self.pos_ned_m) != 3 or len(self.vel_ned_mps) != 3 or not all(map(math.isfinite, vals)):
            raise ValueError(f"neighbour {self.vehicle_id}: non-finite or malformed state")


class NeighbourSource(Protocol):
    def latest(self) -> dict[int, NeighbourState]:
        """Newest known state per vehicle id (excluding the caller's own vehicle)."""
        ...


class FeedError(ValueError):
    pass


def encode_truth_feed(stamp_s: float, ids: np.ndarray, pos_ned_m: np.ndarray, vel_ned_mps: np.ndarray) -> bytes:
    n = len(ids)
    rows = np.zeros(n, dtype=_ROW)
    rows["id"] = ids
    rows["mode"] = NeighbourMode.GROUND_TRUTH
    rows["pos"] = pos_ned_m
    rows["vel"] = vel_ned_mps
    return _HEADER.pack(FEED_MAGIC, FEED_VERSION, n, stamp_s) + rows.tobytes()


def decode_truth_feed(data: bytes) -> tuple[float, list[NeighbourState]]:
    """Validate and decode one feed datagram; raises :class:`FeedError` on anything malformed."""
    if len(data) < _HEADER.size:
        raise FeedError("feed datagram too short")
    magic, version, n, stamp = _HEADER.unpack_from(data)
    if magic != FEED_MAGIC or version != FEED_VERSION:
        raise FeedError("not a swarmd ground-truth feed datagram (magic/version)")
    if n > MAX_FEED_VEHICLES or len(data) != _HEADER.size + n * _ROW.itemsize:
        raise FeedError("feed datagram length does not match its vehicle count")
    if not math.isfinite(stamp):
        raise FeedError("non-finite stamp")
    rows = np.frombuffer(data, dtype=_ROW, offset=_HEADER.size, count=n)
    if not (np.all(np.isfinite(rows["pos"])) and np.all(np.isfinite(rows["vel"]))):
        raise FeedError("non-finite state in feed")
    states = [
        NeighbourState(int(r["id"]), tuple(map(float, r["pos"])), tuple(map(float, r["vel"])), stamp,
                       NeighbourMode(int(r["mode"])) if int(r["mode"]) in NeighbourMode._value2member_map_
                       else NeighbourMode.UNKNOWN)
        for r in rows
    ]
    return stamp, states


class TruthFeedReceiver(asyncio.DatagramProtocol):
    """NeighbourSource over the simulator's ground-truth feed (one UDP port per vehicle)."""

    def __init__(self, own_id: int) -> None:
        self.own_id = own_id
        self._latest: dict[int, NeighbourState] = {}
        self.rejected = 0
        self.received = 0

    def datagram_received(self, data: bytes, addr) -> None:
        try:
            _, states = decode_truth_feed(data)
        except FeedError:
            self.rejected += 1
            return
        self.received += 1
        for s in states:
            if s.vehicle_id != self.own_id:
                old = self._latest.get(s.vehicle_id)
                if old is None or s.stamp_s >= old.stamp_s:
                    self._latest[s.vehicle_id] = s

    def latest(self) -> dict[int, NeighbourState]:
        return dict(self._latest)

    @classmethod
    async def open(cls, own_id: int, host: str, port: int) -> tuple[asyncio.DatagramTransport, TruthFeedReceiver]:
        loop = asyncio.get_running_loop()
        transport, proto = await loop.create_datagram_endpoint(lambda: cls(own_id), local_addr=(host, port))
        return transport, proto
