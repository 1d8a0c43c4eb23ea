import math

import numpy as np
import pytest

from flight import quaternion as quat
from flight.airframe import SIH_QUADX
from flight.mavlink_io import DatagramParser, Encoder, decode_px4_custom_mode, mavlink, px4_custom_mode
from flight.neighbours import FeedError, NeighbourState, decode_truth_feed, encode_truth_feed


def test_quaternion_conventions():
    q = quat.from_euler(math.radians(10), 0.0, math.radians(90))
    assert np.allclose(q, [0.7044, 0.0616, 0.0616, 0.7044], atol=1e-4)
    # q_nb maps body vectors to NED: body x (nose) with yaw 90 deg points east
    assert np.allclose(quat.rotate(quat.from_euler(0, 0, math.pi / 2), np.array([1.0, 0, 0])), [0, 1, 0], atol=1e-12)
    r = quat.to_dcm(q)
    assert np.allclose(quat.from_dcm(r), q)
    assert np.allclose(quat.to_euler(q), [math.radians(10), 0, math.radians(90)], atol=1e-9)


def test_from_two_vectors_antiparallel():
    q = quat.from_two_vectors(np.array([[0.0, 0, 1]]), np.array([[0.0, 0, -1]]))
    assert np.allclose(quat.rotate(q, np.array([[0.0, 0, 1]])), [[0, 0, -1]], atol=1e-9)


def test_airframe_mixer_and_hover():
    mix = SIH_QUADX.mixer_matrix()
    assert mix.shape == (4, 4)
    assert np.allclose(mix[0], 5.0)
    assert SIH_QUADX.hover_thrust_norm == pytest.approx(0.49, abs=0.001)


def test_px4_custom_mode_roundtrip():
    assert px4_custom_mode(4, 6) == (4 << 16) | (6 << 24)
    assert decode_px4_custom_mode(px4_custom_mode(4, 3)) == (4, 3)


def test_datagram_parser_multiple_and_truncated():
    enc = Encoder(3, 191)
    a = enc.pack(mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 0, 3))
    b = enc.pack(mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 0, 3))
    p = DatagramParser()
    res = p.parse(a + b)
    assert len(res.messages) == 2 and res.messages[0].get_srcSystem() == 3
    res = p.parse(a + b[:5])
    assert len(res.messages) == 1 and res.truncated_bytes == 5
    res = p.parse(b)  # the cut frame did not poison the next datagram
    assert len(res.messages) == 1 and res.bad_frames == 0


def test_truth_feed_roundtrip_and_rejection():
    ids = np.array([0, 1])
    pos = np.array([[1.0, 2.0, -3.0], [4.0, 5.0, -6.0]])
    vel = np.zeros((2, 3))
    data = encode_truth_feed(123.5, ids, pos, vel)
    stamp, states = decode_truth_feed(data)
    assert stamp == 123.5 and states[1].pos_ned_m == (4.0, 5.0, -6.0)
    with pytest.raises(FeedError):
        decode_truth_feed(data[:-3])
    with pytest.raises(FeedError):
        decode_truth_feed(b"XXXX" + data[4:])
    bad = encode_truth_feed(1.0, ids, np.array([[np.nan, 0, 0], [0, 0, 0]]), vel)
    with pytest.raises(FeedError):
        decode_truth_feed(bad)
    with pytest.raises(ValueError):
        NeighbourState(0, (math.inf, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0)


from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

_FLOATS = st.floats(allow_nan=True, allow_infinity=True, width=32)


@settings(max_examples=200, deadline=None)
@given(q=st.lists(_FLOATS, min_size=4, max_size=4), rates=st.lists(_FLOATS, min_size=3, max_size=3),
       thrust=_FLOATS, mask=st.integers(0, 255), seq=st.integers(0, 255), cut=st.integers(0, 80),
       flip=st.integers(-1, 60))
def test_fast_parser_agrees_with_pymavlink(q, rates, thrust, mask, seq, cut, flip):
    enc = Encoder(7, 191)
    enc.mav.seq = seq
    frame = bytearray(enc.pack(mavlink.MAVLink_set_attitude_target_message(1, 1, 1, mask, q, *rates, thrust)))
    frame += Encoder(7, 191).pack(mavlink.MAVLink_heartbeat_message(18, 8, 0, 0, 0, 3))
    if 0 <= flip < len(frame):
        frame[flip] ^= 0x5A  # damage one byte
    data = bytes(frame[: max(1, len(frame) - cut)]) if cut < 70 else bytes(frame)
    ours = DatagramParser().parse(data)
    ref = mavlink.MAVLink(None)
    ref.robust_parsing = True
    try:
        theirs = [m for m in (ref.parse_buffer(data) or []) if not isinstance(m, mavlink.MAVLink_bad_data)]
    except Exception:
        theirs = []
    assert [str(m) for m in ours.messages] == [str(m) for m in theirs]
    assert [(m.get_srcSystem(), m.get_seq()) for m in ours.messages] == [(m.get_srcSystem(), m.get_seq())
                                                                          for m in theirs]
