import asyncio
import math
import os
import struct

import numpy as np
import pytest

from flight.io import LinkUrl, LinkUrlError, MavTransport
from flight.link import LinkConfig, Px4Link, unsafe_params
from flight.mavlink_io import DatagramParser, Encoder, StreamParser, mavlink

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
    assert unsafe_params({"COM_OBL_RC_ACT": 5, "COM_OF_LOSS_T": 0.5, "MPC_THR_HOVER": 0.49}) == []
    # Land on offboard loss descends onto whatever is below; PX4's default 1 s lets a frozen companion's
    # last attitude setpoint fly too long (a sinking vehicle): both refused with the fix in the reason
    probs = unsafe_params({"COM_OBL_RC_ACT": 4, "COM_OF_LOSS_T": 1.0, "MPC_THR_HOVER": 0.49})
    assert len(probs) == 2 and all("--set-px4-params swarm" in p for p in probs)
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
    check = mavlink.MAVLink(None)  # pymavlink's own signature check accepts it
    check.signing.secret_key = bytes.fromhex(key)
    assert check.parse_buffer(data)[0].get_type() == "SET_ATTITUDE_TARGET" and check.signing.goodsig_count == 1
    with pytest.raises(ValueError):
        LinkConfig(signing_key_hex="abc")


ATTQ = (mavlink.MAVLink_attitude_quaternion_message, 1, 1.0, 0.0, 0.0, 0.0, 0.1, 0.2, 0.3, [0.0] * 4)
NOW_UNIX_S = 1.8e9  # 2027


def test_signed_frames_checked_as_px4_does_fast_and_robust_paths():
    """The MAVLink C library's check (which PX4 runs), on the fast numeric path and on pymavlink's byte-wise
    path (a string message): a frame once, never its replay, never another key's, never an unsigned one but
    HEARTBEAT; without a key, signed frames pass unchecked as on PX4 v1.16."""
    from flight.mavlink_io import new_signing

    key = b"\x07" * 32
    vehicle = Encoder(1, 1, new_signing(key, 0, NOW_UNIX_S))
    rx = DatagramParser(new_signing(key, 1, NOW_UNIX_S))
    fast, robust = vehicle.pack_fields(*ATTQ), vehicle.pack(mavlink.MAVLink_statustext_message(6, b"hello"))
    for frame, name in ((fast, "ATTITUDE_QUATERNION"), (robust, "STATUSTEXT")):
        first = rx.parse(frame)
        assert [m.get_type() for m in first.messages] == [name] and not first.refused
        again = rx.parse(frame)
        assert again.messages == [] and again.refused == {"replay": 1} and again.bad_frames == 0
    other = Encoder(1, 1, new_signing(b"\x08" * 32, 0, NOW_UNIX_S))
    for frame in (other.pack_fields(*ATTQ), other.pack(mavlink.MAVLink_statustext_message(6, b"x"))):
        assert rx.parse(frame).refused == {"bad_signature": 1}
    plain = Encoder(1, 1)
    assert rx.parse(plain.pack_fields(*ATTQ)).refused == {"unsigned": 1}
    assert rx.parse(plain.pack(mavlink.MAVLink_statustext_message(6, b"x"))).refused == {"unsigned": 1}
    hb = rx.parse(plain.pack(plain.mav.heartbeat_encode(2, 12, 0, 0, 0)))
    assert [m.get_type() for m in hb.messages] == ["HEARTBEAT"] and not hb.refused  # PX4's allowlist
    assert [m.get_type() for m in DatagramParser().parse(vehicle.pack_fields(*ATTQ)).messages] == [
        "ATTITUDE_QUATERNION"]


def test_a_forged_frame_does_not_lock_out_the_stream_and_restarts_are_not_replays():
    """pymavlink records a stream's timestamp before it checks the signature; PX4 (the C library) does not. A
    sender restarted later starts from the wall clock, so it is a new, later stream, not a replay; one whose
    clock is more than a minute behind what the receiver has seen is refused (stale_stream)."""
    from flight.mavlink_io import new_signing

    key = b"\x09" * 32
    rx = DatagramParser(new_signing(key, 1, NOW_UNIX_S))
    good = Encoder(1, 1, new_signing(key, 0, NOW_UNIX_S))
    assert rx.parse(good.pack_fields(*ATTQ)).messages
    forged = bytearray(good.pack_fields(*ATTQ))
    forged[-12:-6] = (2 ** 47).to_bytes(6, "little")  # a timestamp far ahead, with a signature that cannot match
    assert rx.parse(bytes(forged)).refused == {"bad_signature": 1}
    assert rx.parse(good.pack_fields(*ATTQ)).messages  # the stream goes on
    restarted = Encoder(1, 1, new_signing(key, 0, NOW_UNIX_S + 5.0))
    assert rx.parse(restarted.pack_fields(*ATTQ)).messages
    behind = Encoder(1, 1, new_signing(key, 7, NOW_UNIX_S - 120.0))  # a new link id: a new stream
    assert rx.parse(behind.pack_fields(*ATTQ)).refused == {"stale_stream": 1}


def test_a_signed_link_tells_why_preflight_cannot_pass():
    """A daemon with a key facing a vehicle that does not sign (PX4 v1.16, or no SETUP_SIGNING yet), or signs
    with another key: preflight fails in one line, instead of waiting for parameters that never come."""
    from flight.link import signing_problems
    from flight.mavlink_io import new_signing

    key = "0a" * 32
    link = Px4Link(LinkConfig(signing_key_hex=key))
    plain = Encoder(1, 1)
    link.receive(plain.pack(plain.mav.heartbeat_encode(2, 12, 0, 0, 0)), 0.0)
    assert link.state.heartbeat_s == 0.0  # HEARTBEAT passes unsigned, as on PX4
    for k in range(25):
        link.receive(plain.pack_fields(*ATTQ), 0.01 * k)
    assert link.counters["unsigned"] == 25
    assert "not signed" in signing_problems(link.counters, link.params_ready)[0]
    other = Px4Link(LinkConfig(signing_key_hex=key))
    wrong = Encoder(1, 1, new_signing(b"\x01" * 32, 0))
    for _ in range(25):
        other.receive(wrong.pack_fields(*ATTQ), 0.0)
    assert "another key" in signing_problems(other.counters, other.params_ready)[0]
    assert signing_problems(link.counters, True) == []  # parameters came: the link works
    keyless = Px4Link(LinkConfig())
    for _ in range(25):
        keyless.receive(wrong.pack_fields(*ATTQ), 0.0)
    assert "signs its MAVLink frames" in signing_problems(keyless.counters, keyless.params_ready)[0]


def test_stream_parser_joins_frames_split_across_serial_reads():
    enc = Encoder(1, 1)
    frames = b"".join(enc.pack(M.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)) for _ in range(3))
    p = StreamParser()
    got = []
    for i in range(0, len(frames), 7):
        got += p.parse(frames[i:i + 7]).messages
    assert [m.get_type() for m in got] == ["HEARTBEAT"] * 3


def test_udp_transport_reads_a_whole_backlog_at_once_and_answers_its_peer():
    """asyncio's datagram transport reads one datagram per loop iteration: a backlog after a stall drained over
    several ticks, each flying on an old sample stamped as just received. The transport reads until empty."""
    import socket

    px4 = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    px4.bind(("127.0.0.1", 0))
    port = px4.getsockname()[1]
    enc = Encoder(1, 1)
    received: list[tuple[bytes, float]] = []

    async def go():
        tr = MavTransport(LinkUrl.parse(f"udpout://127.0.0.1:{port}"))
        await tr.open(lambda data, now: received.append((data, now)))
        assert tr.send(b"hello")  # udpout: PX4 learns our port from this
        data, addr = px4.recvfrom(100)
        assert data == b"hello"
        for k in range(50):  # a backlog: 50 datagrams queued while the loop does not run
            px4.sendto(enc.pack(M.MAVLink_heartbeat_message(2, 12, 0, k, 3, 3)), addr)
        for _ in range(3):  # three loop iterations: one readiness callback drains them all (asyncio's read 3)
            await asyncio.sleep(0)
        n_first = len(received)
        tr.poll()
        tr.close()
        tr.close()  # closing twice is harmless
        return n_first

    n_first = asyncio.run(go())
    assert n_first == 50 and len(received) == 50
    msgs = [DatagramParser().parse(d).messages[0] for d, _ in received]
    assert [m.custom_mode for m in msgs] == list(range(50))
    px4.close()

    free = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    free.bind(("127.0.0.1", 0))
    free_port = free.getsockname()[1]
    free.close()

    async def udpin():  # udpin answers whoever sent last, and has no one to answer before that
        tr = MavTransport(LinkUrl.parse(f"udpin://127.0.0.1:{free_port}"))
        await tr.open(lambda data, now: None)
        assert not tr.send(b"x")
        tr.close()

    asyncio.run(udpin())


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


def _px4_param(px4, name: str, value, ptype=M.MAV_PARAM_TYPE_REAL32):
    wire = struct.unpack("<f", struct.pack("<i", int(value)))[0] if ptype == M.MAV_PARAM_TYPE_INT32 else value
    return px4_bytes(px4, M.MAVLink_param_value_message(name.encode(), wire, ptype, 3, 0))


def _sent(packets, msg_type):
    from flight.mavlink_io import DatagramParser

    return [m for p in packets for m in DatagramParser().parse(p).messages if m.get_type() == msg_type]


def test_set_px4_params_reads_the_type_sets_and_reads_back():
    """--set-px4-params: read (to learn PX4's type), PARAM_SET with that type, done only once read back."""
    from flight.link import SWARM_PX4_PARAMS

    link = Px4Link(LinkConfig(sysid=1, set_params=SWARM_PX4_PARAMS))
    px4 = Encoder(1, 1)
    link.receive(px4_bytes(px4, M.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)), 0.0)
    link.receive(_px4_param(px4, "COM_OBL_RC_ACT", 0, M.MAV_PARAM_TYPE_INT32), 0.1)
    for name, v in (("COM_OF_LOSS_T", 1.0), ("MPC_THR_HOVER", 0.5)):
        link.receive(_px4_param(px4, name, v), 0.1)
    assert not link.params_ready
    sets = _sent(link.poll(1.0), "PARAM_SET")
    by_name = {m.param_id: m for m in sets}
    assert set(by_name) == {"COM_OBL_RC_ACT", "COM_OF_LOSS_T"}
    rc = by_name["COM_OBL_RC_ACT"]
    assert rc.param_type == M.MAV_PARAM_TYPE_INT32 and struct.unpack("<i", struct.pack("<f", rc.param_value))[0] == 5
    link.receive(_px4_param(px4, "COM_OBL_RC_ACT", 5, M.MAV_PARAM_TYPE_INT32), 1.1)
    link.receive(_px4_param(px4, "COM_OF_LOSS_T", 0.5), 1.1)
    assert link.params_ready and not link.param_set_failed


def test_a_parameter_px4_will_not_take_is_given_up_on_and_named():
    link = Px4Link(LinkConfig(sysid=1, set_params=(("COM_OF_LOSS_T", 0.5),)))
    px4 = Encoder(1, 1)
    link.receive(px4_bytes(px4, M.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)), 0.0)
    for name, v in (("COM_OBL_RC_ACT", 5), ("COM_OF_LOSS_T", 1.0), ("MPC_THR_HOVER", 0.5)):
        link.receive(_px4_param(px4, name, v, M.MAV_PARAM_TYPE_INT32 if name == "COM_OBL_RC_ACT" else
                                M.MAV_PARAM_TYPE_REAL32), 0.1)
    for k in range(20):  # PX4 keeps answering 1.0
        link.receive(px4_bytes(px4, M.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)), 1.0 + k)
        link.poll(1.0 + k)
        link.receive(_px4_param(px4, "COM_OF_LOSS_T", 1.0), 1.05 + k)
    assert link.param_set_failed == ["COM_OF_LOSS_T"] and link.params_ready


@pytest.mark.parametrize("text", ["COM_OBL_RC_ACT", "X=1,=2", "A=nan", "", "BAD-NAME=1"])
def test_set_px4_params_syntax_errors(text):
    from flight.link import parse_px4_params

    with pytest.raises(ValueError):
        parse_px4_params(text)


def test_message_interval_zero_means_off_and_ends_the_requests():
    """PX4 answers interval_us = 0 for a stream it has switched off: the link must accept it, not re-send
    SET/GET_MESSAGE_INTERVAL for the whole flight."""
    link = Px4Link(LinkConfig(sysid=1))
    px4 = Encoder(1, 1)
    link.receive(px4_bytes(px4, M.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3)), 0.0)
    first = _sent(link.poll(0.0), "COMMAND_LONG")
    assert first
    answers = {M.MAVLINK_MSG_ID_ODOMETRY: 10000, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 200000,
               M.MAVLINK_MSG_ID_SYS_STATUS: 200000, M.MAVLINK_MSG_ID_ATTITUDE: 0,
               M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 0, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: -1}
    for mid, us in answers.items():
        link.receive(px4_bytes(px4, M.MAVLink_message_interval_message(mid, us)), 0.1)
    later = [m for t in (1.0, 2.0, 3.0) for m in _sent(link.poll(t), "COMMAND_LONG")
             if m.command in (M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_CMD_GET_MESSAGE_INTERVAL)]
    assert later == [] and link.streams_ready


def test_non_finite_state_messages_are_rejected_and_counted():
    link = Px4Link(LinkConfig(sysid=1))
    px4 = Encoder(1, 1)
    nan = float("nan")
    link.receive(px4_bytes(px4, M.MAVLink_local_position_ned_message(0, nan, 0, 0, 0, 0, 0)), 1.0)
    link.receive(px4_bytes(px4, M.MAVLink_attitude_quaternion_message(0, 1, 0, 0, 0, nan, 0, 0, [0, 0, 0, 0])), 1.0)
    link.receive(px4_bytes(px4, M.MAVLink_attitude_quaternion_message(0, 0, 0, 0, 0, 0, 0, 0, [0, 0, 0, 0])), 1.0)
    assert link.counters["non_finite_state"] == 3
    assert link.state.stamp_s == -math.inf and np.all(np.isfinite(link.state.q_nb))


def _odometry(t_s: float, north_m: float, v_north_mps: float):
    return M.MAVLink_odometry_message(int(t_s * 1e6), M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_NED, north_m, 0.0,
                                      -2.0, [1.0, 0.0, 0.0, 0.0], v_north_mps, 0.0, 0.0, 0.0, 0.0, 0.0,
                                      [math.nan] * 21, [math.nan] * 21, 0, 0, 100)


def test_a_backlog_read_in_one_burst_is_checked_on_the_autopilots_sample_times():
    """Real PX4 v1.16, three daemons on a loaded 2-core host: a stalled daemon read a backlog in one burst,
    samples that its full socket had dropped skipped. On receipt times, samples 0.25 s apart in PX4's time
    looked 10 ms apart, and a vehicle flying at 2.5 m/s 'jumped' 0.63 m: a false position fault landed it
    mid-mission. The link carries PX4's sample time, and the jump test takes the gap from it."""
    from flight.position_fault import EstimateCheck

    link, enc = Px4Link(LinkConfig(sysid=1)), Encoder(1, 1)
    boot_s, delay_s, v = 100.0, 0.004, 2.5  # PX4's clock; the link's delay; northward speed

    def run(use_sample_time: bool) -> EstimateCheck:
        check = EstimateCheck()
        states = []
        for k in range(100):  # 1 s at 100 Hz, delivered with a jittered delay
            states.append((k, 0.01 * k + delay_s + 0.003 * (k % 3)))
        # the daemon stalls 0.4 s; its socket's buffer keeps the stall's first 15 samples and drops the rest; it
        # reads those 15 in one burst, 1 ms apart, and the next live sample 10 ms after the burst
        states += [(k, 1.40 + 0.001 * j) for j, k in enumerate(range(100, 115))] + [(141, 1.424)]
        for k, recv_s in states:
            t = 0.01 * k
            link.receive(px4_bytes(enc, _odometry(boot_s + t, v * t, v)), recv_s)
            st = link.state
            assert st.stamp_s == recv_s and st.sample_s == pytest.approx(boot_s + t)
            check.update(st.stamp_s, st.pos_ned_m, st.vel_ned_mps,
                         sample_s=st.sample_s if use_sample_time else math.nan)
        return check

    assert run(True).fault is None
    link = Px4Link(LinkConfig(sysid=1))
    naive = run(False)  # the same burst on receipt times: the false fault this replaced
    assert naive.fault is not None and "jumped 0.6" in naive.fault, naive.fault


def test_reordered_odometry_is_dropped_and_a_reboot_restarts_the_sample_clock():
    link, enc = Px4Link(LinkConfig(sysid=1)), Encoder(1, 1)
    link.receive(px4_bytes(enc, _odometry(50.0, 1.0, 0.0)), 10.0)
    link.receive(px4_bytes(enc, _odometry(49.99, 9.0, 0.0)), 10.001)  # an older sample, late: dropped
    assert link.state.pos_ned_m[0] == 1.0 and link.counters["out_of_order"] == 1
    link.receive(px4_bytes(enc, _odometry(2.0, 3.0, 0.0)), 10.5)  # PX4 rebooted: its clock restarted
    assert link.state.pos_ned_m[0] == 3.0 and link.state.sample_s == 2.0 and link.state.stamp_s == 10.5
    link.receive(px4_bytes(enc, _odometry(2.01, 3.1, 0.0)), 10.51)
    assert link.state.pos_ned_m[0] == pytest.approx(3.1) and link.counters["out_of_order"] == 1
    link.receive(px4_bytes(enc, _odometry(0.0, 4.0, 0.0)), 10.52)  # time_usec 0: not sent, receipt time only
    assert link.state.pos_ned_m[0] == 4.0 and math.isnan(link.state.sample_s)
