"""Wire schema: round trips, limits, and fuzzed garbage that must never get through."""

import math

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from transport import keys
from transport.wire import (
    WIRE_VERSION,
    Beacon,
    Command,
    Debug,
    Embedding,
    Mission,
    Ping,
    Pong,
    Status,
    WireError,
    decode,
    encode,
)

RECORDS = [
    Beacon(3, 17, 1700000000.25, (1.0, 2.0, -3.0), (0.1, 0.0, 0.0), 1),
    Beacon(3, 18, 1700000000.3, (1.0, 2.0, -3.0), (0.1, 0.0, 0.0), 1, (1, 2, 7)),  # with the ids it hears
    Beacon(3, 19, 1700000000.35, (1.0, 2.0, -3.0), (0.1, 0.0, 0.0), 1, (), 2.45),  # and its height above ground
    Embedding(4, 120, 1, 9, 1700000000.5, np.arange(64, dtype=np.float32)),
    Status(2, 5, 12.0, "mission", {"clock_offset_bound_ms": 3.5, "armed": True}),
    Ping(1, 2, 3.0, 7),
    Pong(7, 2, 3.1, 1, 3.0, 3.05),
    Mission("m1", 1, 5.0, "circle", np.array([[1.0, 2.0], [3.0, 4.0]]), 2.0, 90.0, {"radius_m": 4.0}),
    Command(-1, 3, 9.0, "land", "operator"),
    Debug(5, 1, 9.5, (3.5, -1.25), np.array([[1.0, 2.0, -2.0], [1.5, 2.0, -2.0]]), (2, 7), 0.75),
    Debug(5, 2, 9.7, None, np.zeros((0, 3))),  # on the ground: no subgoal, no plan
]


@pytest.mark.parametrize("rec", RECORDS, ids=lambda r: type(r).__name__)
def test_round_trip(rec):
    out = decode(encode(rec), expected=type(rec))
    assert type(out) is type(rec)
    for f in rec.__dataclass_fields__:
        a, b = getattr(rec, f), getattr(out, f)
        if isinstance(a, np.ndarray):
            assert np.array_equal(a, b)
        else:
            assert a == b


def test_id_in_key_must_match_payload():
    data = encode(RECORDS[0])
    assert decode(data, key_id=3).vehicle_id == 3
    with pytest.raises(WireError) as e:
        decode(data, key_id=4)
    assert e.value.kind == "id_mismatch"


@pytest.mark.parametrize("body_patch,kind", [
    ({"p": [1.0, 2.0]}, "shape"),
    ({"p": [1.0, float("nan"), 0.0]}, "non_finite"),
    ({"t": float("inf")}, "non_finite"),
    ({"id": -5}, "range"),
    ({"id": "3"}, "malformed"),
    ({"mode": 999}, "range"),
    ({"seq": True}, "malformed"),
    ({"hd": 3}, "shape"),
    ({"hd": list(range(300))}, "shape"),
    ({"hd": [1, -2]}, "range"),
    ({"hd": [1, True]}, "range"),
    ({"al": float("nan")}, "non_finite"),
    ({"al": 1e6}, "range"),
    ({"al": "2.0"}, "malformed"),
])
def test_bad_beacons(body_patch, kind):
    body = {"id": 3, "seq": 1, "t": 1.0, "p": [0.0, 0.0, 0.0], "v": [0.0, 0.0, 0.0], "mode": 1}
    body.update(body_patch)
    with pytest.raises(WireError) as e:
        decode(msgpack.packb([WIRE_VERSION, "beacon", body]))
    assert e.value.kind == kind


def test_bad_embeddings_versions_types_and_commands():
    emb = {"id": 1, "round": 1, "layer": 0, "seq": 1, "t": 1.0}
    for h, kind in [(b"\x00" * 3, "shape"), (b"", "shape"), (np.full(8, np.nan, "<f4").tobytes(), "non_finite"),
                    (b"\x00" * 4 * 5000, "shape")]:
        with pytest.raises(WireError) as e:
            decode(msgpack.packb([WIRE_VERSION, "emb", {**emb, "h": h}]))
        assert e.value.kind == kind
    with pytest.raises(WireError, match="version"):
        decode(msgpack.packb([99, "beacon", {}]))
    with pytest.raises(WireError, match="unknown message type"):
        decode(msgpack.packb([WIRE_VERSION, "selfie", {}]))
    with pytest.raises(WireError, match="expected 'beacon'"):
        decode(encode(RECORDS[3]), expected=Beacon)
    with pytest.raises(WireError, match="unknown command"):
        decode(msgpack.packb([WIRE_VERSION, "cmd", {"id": 1, "seq": 1, "t": 1.0, "cmd": "selfdestruct",
                                                     "from": "x"}]))
    with pytest.raises(WireError) as e:
        decode(b"\x00" * 70000)
    assert e.value.kind == "size"


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=512))
def test_fuzzed_bytes_never_crash(data):
    try:
        rec = decode(data)
    except WireError as e:
        assert e.kind in {"malformed", "version", "type", "size", "shape", "non_finite", "range", "id_mismatch"}
    else:  # anything that decodes is a valid record
        assert type(rec) in {Beacon, Embedding, Status, Ping, Pong, Mission, Command, Debug}


_scalars = st.one_of(st.none(), st.booleans(), st.integers(-(2 ** 63), 2 ** 64 - 1), st.floats(), st.text(max_size=80),
                     st.binary(max_size=80))
_values = st.recursive(_scalars, lambda c: st.lists(c, max_size=5) | st.dictionaries(st.text(max_size=8), c,
                                                                                     max_size=5), max_leaves=20)


@settings(max_examples=300, deadline=None)
@given(type_name=st.sampled_from(["beacon", "emb", "status", "ping", "pong", "mission", "cmd", "debug"]),
       body=st.dictionaries(st.sampled_from(["id", "seq", "t", "p", "v", "mode", "round", "layer", "h", "state",
                                             "info", "to", "ts", "tr", "mid", "task", "goals", "alt", "limit",
                                             "params", "cmd", "from", "path", "nb", "sg"]), _values, max_size=12))
def test_fuzzed_structures_are_rejected_or_valid(type_name, body):
    try:
        rec = decode(msgpack.packb([WIRE_VERSION, type_name, body], use_bin_type=True))
    except WireError:
        return
    for f in rec.__dataclass_fields__:  # whatever got through is finite and well-typed
        v = getattr(rec, f)
        if isinstance(v, float):
            assert math.isfinite(v)
        if isinstance(v, np.ndarray):
            assert np.all(np.isfinite(v))


def test_keys():
    k = keys.key("alpha", "beacon", 3)
    assert k == "swarmd/alpha/beacon/3" and keys.parse(k) == ("alpha", "beacon", "3")
    assert keys.all_of("alpha", "emb") == "swarmd/alpha/emb/*"
    with pytest.raises(keys.KeyExprError):
        keys.key("bad name", "beacon", 1)
    with pytest.raises(keys.KeyExprError):
        keys.parse("swarmd/alpha/nope/3")


@pytest.mark.parametrize("patch, kind", [
    ({"path": np.full(6, np.nan, "<f4").tobytes()}, "non_finite"),
    ({"path": b"\x00" * 13}, "shape"),  # not whole (north, east, down) triples
    ({"path": np.zeros(3 * 65, "<f4").tobytes()}, "shape"),  # longer than any horizon
    ({"nb": [1, -2]}, "malformed"),
    ({"nb": list(range(65))}, "malformed"),
    ({"sg": [1.0, float("inf")]}, "non_finite"),
    ({"sg": [1.0]}, "shape"),
    ({"ms": -5.0}, "range"),
])
def test_bad_debug_records_are_rejected(patch, kind):
    body = {"id": 5, "seq": 1, "t": 1.0, "path": b"", "nb": [], "ms": -1.0, **patch}
    with pytest.raises(WireError) as e:
        decode(msgpack.packb([WIRE_VERSION, "debug", body], use_bin_type=True))
    assert e.value.kind == kind
