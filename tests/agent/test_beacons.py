import msgpack

from agent.beacons import BeaconNeighbourSource, BeaconPublisher
from flight.neighbours import NeighbourMode
from transport.backend import SessionConfig, open_backend
from transport.wire import WIRE_VERSION


def _source_and_sender(hub: str, own_id: int):
    """A neighbour source on swarm s1 and the backend another process publishes from."""
    a = open_backend(SessionConfig(backend="memory", hub=hub))
    b = open_backend(SessionConfig(backend="memory", hub=hub))
    return BeaconNeighbourSource(b, "s1", own_id=own_id), a


def test_neighbour_source_over_beacons_rejects_bad_ones():
    src, a = _source_and_sender("beacons-test", 0)
    pub = BeaconPublisher(a, "s1", 3)
    pub.publish(100.0, (1.0, 2.0, -2.0), (0.5, 0.0, 0.0), NeighbourMode.MISSION)
    pub.publish(100.05, (1.1, 2.0, -2.0), (0.5, 0.0, 0.0), NeighbourMode.FALLBACK, alt_m=1.6)
    BeaconPublisher(a, "s1", 4).publish(500.0, (0.0, 0.0, -1.0), (0, 0, 0), NeighbourMode.MISSION)  # future
    spoof = msgpack.packb([WIRE_VERSION, "beacon", {"id": 9, "seq": 1, "t": 100.0, "p": [0, 0, 0], "v": [0, 0, 0],
                                                    "mode": 1}])
    a.publish("swarmd/s1/beacon/5", spoof)  # id in payload differs from the key
    a.publish("swarmd/s1/beacon/6", b"\xc1garbage")
    nan = msgpack.packb([WIRE_VERSION, "beacon", {"id": 7, "seq": 1, "t": 100.0, "p": [float("nan"), 0, 0],
                                                  "v": [0, 0, 0], "mode": 1}])
    a.publish("swarmd/s1/beacon/7", nan)
    assert src.poll(100.1) == 2
    latest = src.latest()
    assert set(latest) == {3}
    assert latest[3].pos_ned_m == (1.1, 2.0, -2.0) and latest[3].mode is NeighbourMode.FALLBACK
    assert src.altitude_m(3) == 1.6 and src.altitude_m(4) is None  # its height above its own ground, as sent
    assert src.rejected.counts == {"future_stamp": 1, "id_mismatch": 1, "malformed": 1, "non_finite": 1}
    assert src.clear(3, 100.1) and not src.clear(8, 100.1)
    assert src.latest() == {}


def test_a_cleared_vehicle_stays_cleared_until_it_beacons_again():
    """An operator's clear (docs/design.md §9): the vehicle stops being an obstacle; its own older beacons, late or
    replayed, do not bring it back, and one stamped after the clear does (it was alive after all)."""
    src, a = _source_and_sender("beacons-clear", 1)
    pub = BeaconPublisher(a, "s1", 2)
    pub.publish(100.0, (1.0, 2.0, -2.0), (0.0, 0.0, 0.0), NeighbourMode.MISSION)
    assert src.poll(100.0) == 1 and 2 in src.latest()
    assert src.clear(2, 105.0)
    assert 2 not in src.latest() and src.heard_by(2) == frozenset() and src.altitude_m(2) is None
    late = BeaconPublisher(a, "s1", 2)  # a restarted daemon's sequence starts again; the stamp decides
    late.publish(104.9, (1.0, 2.0, -2.0), (0.0, 0.0, 0.0), NeighbourMode.MISSION)
    assert src.poll(105.1) == 0 and 2 not in src.latest()
    late.publish(105.2, (1.5, 2.0, -2.0), (0.0, 0.0, 0.0), NeighbourMode.MISSION)
    assert src.poll(105.3) == 1 and src.latest()[2].pos_ned_m == (1.5, 2.0, -2.0)
