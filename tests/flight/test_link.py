import asyncio
import math
import os
import struct

import numpy as np
import pytest

from flight.io import LinkUrl, LinkUrlError, MavTransport
from flight.link import LinkConfig, Px4Link, unsafe_params
from flight.mavlink_io import Encoder, StreamParser, mavlink

M = mavlink


def px4_bytes(enc: Encoder, msg) -> bytes:
    return enc.pack(msg)


def test_urls_parse_and_bad_ones_say_why():
    assert LinkUrl.parse("udpin://127.0.0.1:14540") == LinkUrl("udpin", "127.0.0.1", 14540)
    assert LinkUrl.parse("udpout://10.0.0.2:14580").scheme == "udpout"
    u = LinkUrl.parse("serial:///dev/ttyACM0?baud=57600")
    assert (u.device, u.baud) == ("/dev/ttyACM0", 57600)
    for bad in ("tcp://x:1", "udpin://127.0.0.1", "serial://", "serial:///dev/x?baud=123", "serial:///dev/x?baud=a"):
        with pytest.raises(LinkUrlError):
            LinkUrl.parse(bad)


def test_odometry_is_placed_in_the_swarm_frame_and_foreign_systems_ignored():
    link = Px4Link(LinkConfig(sysid=3, origin_ned_m=(10.0, -2.0, 0.0)))
    px4 = Encoder(3, 1)
    q = [0.7044, 0.0616, 0.0616, 0.7044]
    odo = M.MAVLink_odometry_message(0, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_NED, 1.0, 2.0, -3.0, q,
                                     0.5, 0.0, -0.1, 0.01, 0.02, 0.03, [math.nan] * 21, [math.nan] * 21, 0, 0, 100)
    link.receive(px4_bytes(px4, odo), 5.0)
    st = link.state
    np.testing.assert_allclose(st.pos_ned_m, [11.0, 0.0, -3.0])
    np.testing.assert_allclose(st.vel_ned_mps, [0.5, 0.0, -0.1])
    assert st.stamp_s == 5.0
    other = Encoder(4, 1)
    link.receive(px4_bytes(other, odo), 6.0)
    assert link.state.stamp_s == 5.0 and link.counters["foreign"] == 1


def test_int32_parameters_are_decoded_by_type_and_unsafe_ones_named():
    link = Px4Link(LinkConfig(sysid=1))
    px4 = Encoder(1, 1)
    as_float = struct.unpack("<f", struct.pack("<i", 4))[0]  # PX4 copies INT32 bytes into the float
    link.receive(px4_bytes(px4, M.MAVLink_param_value_message(b"COM_OBL_RC_ACT", as_float,
                                                                M.MAV_PARAM_TYPE_INT32, 3, 0)), 0.0)
    assert link.params["COM_OBL_RC_ACT"] == 4
    assert unsafe_params({"COM_OBL_RC_ACT": 4, "COM_OF_LOSS_T": 1.0, "MPC_THR_HOVER": 0.49}) == []
    probs = unsafe_params({"COM_OBL_RC_ACT": 0, "COM_OF_LOSS_T": 10.0})
    assert any("COM_OBL_RC_ACT = 0" in p for p in probs) and any("COM_OF_LOSS_T" in p for p in probs)
    assert any("MPC_THR_HOVER unknown" in p for p in probs)


def test_commands_are_retried_until_acknowledged_then_time_out():
    link = Px4Link(LinkConfig(sysid=1, command_retry_s=0.1, command_retries=3))
    first = link.arm(0.0)
    assert first
    resent = [d for t in (0.1, 0.2, 0.3) for d in link.poll(t) if len(d) > 20]
    assert len(resent) >= 3
    link.poll(0.45)
    kinds = [e.kind for e in link.events()]
    assert "command_timeout" in kinds
    link.set_offboard(1.0)
    px4 = Encoder(1, 1)
    ev = link.receive(px4_bytes(px4, M.MAVLink_command_ack_message(M.MAV_CMD_DO_SET_MODE, 0)), 1.05)
    assert [e.kind for e in ev] == ["command_result"]
    assert link.receive(px4_bytes(px4, M.MAVLink_command_ack_message(M.MAV_CMD_DO_SET_MODE, 0)), 1.06) == []


def test_setpoints_refuse_non_finite_or_out_of_range_values():
    link = Px4Link()
    with pytest.raises(ValueError):
        link.attitude_setpoint(0.0, np.array([1.0, 0, 0, 0]), math.nan)
    with pytest.raises(ValueError):
        link.rates_setpoint(0.0, np.zeros(3), 1.5)
    data = link.attitude_setpoint(0.0, np.array([1.0, 0, 0, 0]), 0.5)
    m = mavlink.MAVLink(None).parse_buffer(data)[0]
    assert m.get_type() == "SET_ATTITUDE_TARGET" and m.type_mask == 7 and m.get_srcComponent() == 191


def test_signing_key_signs_outgoing_frames():
    key = "11" * 32
    link = Px4Link(LinkConfig(signing_key_hex=key))
    data = link.attitude_setpoint(0.0, np.array([1.0, 0, 0, 0]), 0.5)
    assert data[2] & 0x01  # MAVLINK_IFLAG_SIGNED
    with pytest.raises(ValueError):
        LinkConfig(signing_key_hex="abc")


def test_stream_parser_joins_frames_split_across_serial_reads():
    enc = Encoder(1, 1)
    frames = b"".join(enc.pack(M.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)) for _ in range(3))
    p = StreamParser()
    got = []
    for i in range(0, len(frames), 7):
        got += p.parse(frames[i:i + 7]).messages
    assert [m.get_type() for m in got] == ["HEARTBEAT"] * 3


def test_serial_transport_over_a_pty_carries_mavlink_both_ways():
    master, slave = os.openpty()
    name = os.ttyname(slave)
    received = []

    async def go():
        tr = MavTransport(LinkUrl.parse(f"serial://{name}?baud=115200"))
        await tr.open(lambda data, now: received.append(data))
        link = Px4Link()
        assert tr.send(link.attitude_setpoint(0.0, np.array([1.0, 0, 0, 0]), 0.3))
        await asyncio.sleep(0.05)
        out = os.read(master, 4096)
        enc = Encoder(1, 1)
        os.write(master, enc.pack(M.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)))
        await asyncio.sleep(0.1)
        tr.close()
        return out

    out = asyncio.run(go())
    assert mavlink.MAVLink(None).parse_buffer(out)[0].get_type() == "SET_ATTITUDE_TARGET"
    parsed = StreamParser().parse(b"".join(received)).messages
    assert [m.get_type() for m in parsed] == ["HEARTBEAT"]
    os.close(master)
    os.close(slave)
