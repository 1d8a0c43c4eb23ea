"""Conformance of the built-in simulator to PX4's MAVLink behaviour (docs/design.md §7),
over real UDP datagrams on 127.0.0.1 from a companion that speaks pymavlink bytes."""

import math
import os
import struct
import time

import numpy as np
import pytest

from flight import quaternion as quat
from flight.mavlink_io import mavlink as M
from sim.commander import OFFBOARD_FAILOVER_DELAY_S
from tests.mavclient import ATT_MASK, RATE_MASK, MavClient, custom_main, custom_sub, level_q

OFFBOARD = 6
AUTO = 4


@pytest.fixture
def one(sim_factory):
    sim = sim_factory(vehicles=1)
    c = MavClient(sim.server.cfg)
    yield sim, c
    c.close()


def fly_to_hover(sim, c, thrust=None):
    """OFFBOARD + arm after >1 s of setpoints, climb briefly, then hover thrust."""
    h = sim.world.airframe.hover_thrust_norm
    c.setpoint = (ATT_MASK, level_q(), (0, 0, 0), 0.0)
    c.stream_setpoints(50)
    time.sleep(1.1)
    assert c.set_offboard() == M.MAV_RESULT_ACCEPTED
    assert c.arm() == M.MAV_RESULT_ACCEPTED
    c.setpoint = (ATT_MASK, level_q(), (0, 0, 0), 0.6)
    time.sleep(0.8)
    c.setpoint = (ATT_MASK, level_q(), (0, 0, 0), h if thrust is None else thrust)
    return h


def test_heartbeat_content_with_pymavlink_mavutil(sim_factory):
    from pymavlink import mavutil

    sim = sim_factory(vehicles=1)
    cfg = sim.server.cfg
    conn = mavutil.mavlink_connection(f"udpin:{cfg.host}:{cfg.send_base_port}", source_system=255)
    try:
        hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=3)
        assert hb is not None
        assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
        assert hb.type == M.MAV_TYPE_QUADROTOR and hb.autopilot == M.MAV_AUTOPILOT_PX4
        assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        assert custom_main(hb) == AUTO and custom_sub(hb) == 3  # Hold at boot, as PX4 v1.16 SITL without RC
        assert hb.system_status == M.MAV_STATE_STANDBY
        assert hb.get_header().mlen if hasattr(hb.get_header(), "mlen") else True
        assert conn.WIRE_PROTOCOL_VERSION == "2.0" or os.environ.get("MAVLINK20") == "1"
    finally:
        conn.close()


def test_stream_rates_match_design(one):
    sim, c = one
    # 7 s: three HOME_POSITIONs (0.5 Hz) fit whatever the phase, with a second to spare for a late
    # emission (6 s failed once on a loaded host: the third came 0.19 s after the window)
    span = 7.0
    msgs = c.recv_timed(span)
    counts = {}
    for _, m in msgs:
        counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
    expected = {"ATTITUDE_QUATERNION": 50, "LOCAL_POSITION_NED": 30, "ODOMETRY": 30, "ATTITUDE": 100,
                "EXTENDED_SYS_STATE": 5, "SYS_STATUS": 5}
    for name, hz in expected.items():
        assert counts.get(name, 0) / span == pytest.approx(hz, rel=0.10), name
    for name, hz in {"HEARTBEAT": 1.0, "HOME_POSITION": 0.5}.items():
        # slow streams: +-0.2 Hz, measured from first-to-last spacing
        times = [t for t, m in msgs if m.get_type() == name]
        assert len(times) >= 3, name
        rate = (len(times) - 1) / (times[-1] - times[0])
        assert rate == pytest.approx(hz, abs=0.2), name


def test_set_message_interval_changes_and_disables_streams(one):
    sim, c = one
    c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 100000)  # 10 Hz
    assert c.ack(M.MAV_CMD_SET_MESSAGE_INTERVAL) == M.MAV_RESULT_ACCEPTED
    c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, -1)  # off
    assert c.ack(M.MAV_CMD_SET_MESSAGE_INTERVAL) == M.MAV_RESULT_ACCEPTED
    c.recv_all(0.3)
    msgs = c.recv_all(3.0)
    n_lpos = sum(m.get_type() == "LOCAL_POSITION_NED" for m in msgs)
    assert n_lpos / 3.0 == pytest.approx(10, rel=0.15)
    assert not any(m.get_type() == "ATTITUDE" for m in msgs)
    c.command(M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
    mi = c.wait_type("MESSAGE_INTERVAL")
    assert mi.interval_us == 100000
    c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 100000)  # no such stream: PX4 answers FAILED
    assert c.ack(M.MAV_CMD_SET_MESSAGE_INTERVAL) == M.MAV_RESULT_FAILED


def test_request_message_autopilot_version_and_home(one):
    sim, c = one
    c.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert c.ack(M.MAV_CMD_REQUEST_MESSAGE) == M.MAV_RESULT_ACCEPTED
    av = c.wait_type("AUTOPILOT_VERSION")
    assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert (av.flight_sw_version >> 24, (av.flight_sw_version >> 16) & 0xFF) == (1, 16)
    c.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION)
    assert c.ack(M.MAV_CMD_REQUEST_MESSAGE) == M.MAV_RESULT_ACCEPTED
    home = c.wait_type("HOME_POSITION")
    assert home.latitude == pytest.approx(47.397742e7, abs=2) and (home.x, home.y, home.z) == (0, 0, 0)


def test_unknown_command_gets_unsupported_ack(one):
    sim, c = one
    c.command(31337)
    assert c.ack(31337) == M.MAV_RESULT_UNSUPPORTED
    assert sim.world.bad_input_counts()["unsupported_command"] == 1


def test_arming_refused_without_setpoint_stream(one):
    sim, c = one
    c.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 3, 0)  # Position mode
    assert c.ack(M.MAV_CMD_DO_SET_MODE) == M.MAV_RESULT_ACCEPTED
    assert c.arm() == M.MAV_RESULT_TEMPORARILY_REJECTED  # Position mode, no RC
    assert c.set_offboard() == M.MAV_RESULT_ACCEPTED  # mode changes are allowed while disarmed
    assert c.arm() == M.MAV_RESULT_TEMPORARILY_REJECTED  # OFFBOARD but no setpoints
    hb = c.heartbeat()
    assert custom_main(hb) == OFFBOARD and not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED


def test_mode_change_acknowledged_twice(one):
    sim, c = one
    c.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | 128, OFFBOARD, 0)  # MAVSDK sends 129
    acks = [m for m in c.recv_all(0.5) if m.get_type() == "COMMAND_ACK"]
    assert [a.result for a in acks] == [M.MAV_RESULT_ACCEPTED] * 2
    assert acks[0].target_system == 1 and acks[0].target_component == 191


def test_offboard_arm_after_setpoint_stream_and_hover_holds(one):
    sim, c = one
    fly_to_hover(sim, c)
    time.sleep(4.0)  # settle: the vertical speed decays with the drag time constant m / k_dv = 1 s
    vz = []
    for _ in range(20):
        truth, _ = sim.snapshot()
        vz.append(truth.vel_ned_mps[0, 2])
        time.sleep(0.05)
    hb = c.heartbeat()
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED and custom_main(hb) == OFFBOARD
    assert hb.system_status == M.MAV_STATE_ACTIVE
    assert max(abs(v) for v in vz) < 0.1
    assert truth.pos_ned_m[0, 2] < -0.5


def test_attitude_setpoint_tracked(one):
    sim, c = one
    h = fly_to_hover(sim, c)
    roll = math.radians(15)
    c.setpoint = (ATT_MASK, quat.from_euler(roll, 0.0, 0.0).tolist(), (0, 0, 0), h / math.cos(roll))
    time.sleep(0.6)
    truth, _ = sim.snapshot()
    c.setpoint = (ATT_MASK, level_q(), (0, 0, 0), h)
    rpy = quat.to_euler(truth.q_nb[0])
    assert math.degrees(rpy[0]) == pytest.approx(15, abs=1.0)
    assert abs(math.degrees(rpy[1])) < 1.0


def test_body_rate_setpoint_tracked(one):
    sim, c = one
    h = fly_to_hover(sim, c)
    c.setpoint = (RATE_MASK, level_q(), (0.0, 0.0, 1.0), h)  # yaw at 1 rad/s, bypassing the attitude loop
    time.sleep(1.5)
    truth, _ = sim.snapshot()
    c.setpoint = (ATT_MASK, level_q(), (0, 0, 0), h)
    assert truth.rate_frd_radps[0, 2] == pytest.approx(1.0, abs=0.1)
    assert np.abs(truth.rate_frd_radps[0, :2]).max() < 0.1


@pytest.mark.parametrize("action,main,sub", [("hold", AUTO, 3), ("land", AUTO, 6)])
def test_offboard_loss_failsafe_visible_in_heartbeat(sim_factory, action, main, sub):
    sim = sim_factory(vehicles=1, failsafe_action=action)
    c = MavClient(sim.server.cfg)
    try:
        fly_to_hover(sim, c)
        time.sleep(1.0)
        c.stop_stream()
        t_last = time.monotonic()
        hb = c.wait_type("HEARTBEAT", 3.0, lambda m: custom_main(m) == main and custom_sub(m) == sub)
        dt = time.monotonic() - t_last
        assert hb is not None
        # COM_OF_LOSS_T 1 s + PX4's failover delay, seen through a 1 Hz HEARTBEAT
        assert 1.0 + OFFBOARD_FAILOVER_DELAY_S - 0.02 <= dt <= 2.05 + OFFBOARD_FAILOVER_DELAY_S, dt
        assert hb.system_status == M.MAV_STATE_CRITICAL
        # the vehicle keeps flying safely: hold stays airborne, land descends
        time.sleep(1.0)
        truth, _ = sim.snapshot()
        if action == "hold":
            assert truth.pos_ned_m[0, 2] < -0.3
        else:
            assert truth.vel_ned_mps[0, 2] > 0.2 or truth.on_ground[0]
    finally:
        c.close()


def test_nav_land_lands_disarms_and_heartbeat_shows_offboard_again(one):
    sim, c = one
    fly_to_hover(sim, c)
    time.sleep(0.5)
    c.command(M.MAV_CMD_NAV_LAND)
    assert c.ack(M.MAV_CMD_NAV_LAND) == M.MAV_RESULT_ACCEPTED
    hb = c.wait_type("HEARTBEAT", 2.5, lambda m: custom_main(m) == AUTO and custom_sub(m) == 6)
    assert hb is not None
    state = c.wait_type("EXTENDED_SYS_STATE", 1.0)
    assert state.landed_state in (M.MAV_LANDED_STATE_LANDING, M.MAV_LANDED_STATE_IN_AIR)
    hb = c.wait_type("HEARTBEAT", 15.0, lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
    assert hb is not None, "never disarmed after landing"
    assert custom_main(hb) == OFFBOARD  # PX4: the mode before Land is shown again
    truth, _ = sim.snapshot()
    assert truth.on_ground[0]
    assert c.wait_type("EXTENDED_SYS_STATE", 1.0).landed_state == M.MAV_LANDED_STATE_ON_GROUND


def test_disarm_in_air_refused_unless_forced_and_termination(one):
    sim, c = one
    fly_to_hover(sim, c)
    time.sleep(0.5)
    c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    assert c.ack(M.MAV_CMD_COMPONENT_ARM_DISARM) == M.MAV_RESULT_TEMPORARILY_REJECTED
    c.command(M.MAV_CMD_DO_FLIGHTTERMINATION, 1)
    assert c.ack(M.MAV_CMD_DO_FLIGHTTERMINATION) == M.MAV_RESULT_ACCEPTED
    hb = c.wait_type("HEARTBEAT", 2.5, lambda m: m.system_status == M.MAV_STATE_FLIGHT_TERMINATION)
    assert hb is not None and not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    time.sleep(0.1)
    truth, _ = sim.snapshot()
    assert np.all(truth.motor_norm[0] < 0.5)  # motors spinning down
    assert c.arm() == M.MAV_RESULT_TEMPORARILY_REJECTED


def test_auto_disarm_without_takeoff(sim_factory):
    sim = sim_factory(vehicles=1)
    c = MavClient(sim.server.cfg)
    try:
        for name, value in (("COM_DISARM_PRFLT", 1.5),):
            c.send(M.MAVLink_param_set_message(1, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32))
            assert c.wait_type("PARAM_VALUE").param_value == pytest.approx(value)
        c.setpoint = (ATT_MASK, level_q(), (0, 0, 0), 0.0)
        c.stream_setpoints(50)
        time.sleep(1.1)
        c.set_offboard()
        assert c.arm() == M.MAV_RESULT_ACCEPTED
        t0 = time.monotonic()
        hb = c.wait_type("HEARTBEAT", 4.0, lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        assert hb is not None and 1.4 <= time.monotonic() - t0 <= 2.7
    finally:
        c.close()


def test_parameters_int32_copied_byte_for_byte(sim_factory):
    sim = sim_factory(vehicles=1, failsafe_action="land")
    c = MavClient(sim.server.cfg)
    try:
        c.send(M.MAVLink_param_request_read_message(1, 1, b"COM_OBL_RC_ACT", -1))
        pv = c.wait_type("PARAM_VALUE")
        assert pv.param_type == M.MAV_PARAM_TYPE_INT32
        assert struct.unpack("<i", struct.pack("<f", pv.param_value))[0] == 4  # Land
        c.send(M.MAVLink_param_request_read_message(1, 1, b"COM_OF_LOSS_T", -1))
        pv = c.wait_type("PARAM_VALUE")
        assert pv.param_type == M.MAV_PARAM_TYPE_REAL32 and pv.param_value == pytest.approx(1.0)
        c.send(M.MAVLink_param_request_read_message(1, 1, b"MPC_THR_HOVER", -1))
        assert c.wait_type("PARAM_VALUE").param_value == pytest.approx(0.4903, abs=1e-3)
        c.send(M.MAVLink_param_request_list_message(1, 1))
        names = {m.param_id for m in c.recv_all(0.5) if m.get_type() == "PARAM_VALUE"}
        assert {"COM_OBL_RC_ACT", "COM_OF_LOSS_T", "MPC_THR_HOVER"} <= names
    finally:
        c.close()


def test_bad_input_is_counted_never_crashes(one):
    sim, c = one
    good = c.enc.pack(M.MAVLink_set_attitude_target_message(0, 1, 1, ATT_MASK, level_q(), 0, 0, 0, 0.3))
    c.send_raw(b"garbage-not-mavlink" * 3)  # malformed
    c.send_raw(good[: len(good) // 2])  # truncated
    corrupted = bytearray(good)
    corrupted[-1] ^= 0xFF
    c.send_raw(bytes(corrupted))  # bad CRC
    c.attitude_target(ATT_MASK, [math.nan, 0, 0, 0], (0, 0, 0), 0.5)
    c.attitude_target(ATT_MASK, level_q(), (0, 0, 0), math.inf)
    c.attitude_target(ATT_MASK, [0, 0, 0, 0], (0, 0, 0), 0.5)
    c.attitude_target(ATT_MASK, level_q(), (0, 0, 0), 1.7)  # clamped, still a valid setpoint
    c.attitude_target(ATT_MASK, level_q(), (0, 0, 0), 0.2, target=7)  # someone else's
    c.attitude_target(ATT_MASK | RATE_MASK, level_q(), (0, 0, 0), 0.2)  # ignores everything
    own = MavClient.__new__(MavClient)
    from flight.mavlink_io import Encoder

    own_enc = Encoder(1, 1)  # a message claiming to come from the autopilot itself
    c.send_raw(own_enc.pack(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                                           1, 21196, 0, 0, 0, 0, 0)))
    del own
    time.sleep(0.3)
    counts = sim.world.bad_input_counts()
    assert counts.get("malformed_frame", 0) >= 2
    assert counts.get("truncated_frame", 0) == 1
    assert counts.get("non_finite_setpoint", 0) == 2
    assert counts.get("invalid_quaternion", 0) == 1
    assert counts.get("thrust_out_of_range", 0) == 1
    assert counts.get("wrong_target_system", 0) == 1
    assert counts.get("unsupported_type_mask", 0) == 1
    assert counts.get("own_source_ignored", 0) == 1
    assert int(sim.world.setpoints_accepted[0]) == 1  # only the clamped one
    assert sim.world.sp_thrust[0] == 1.0
    assert not sim.world.commanders[0].armed
    truth, _ = sim.snapshot()
    assert all(np.all(np.isfinite(getattr(truth, f))) for f in ("pos_ned_m", "vel_ned_mps", "q_nb"))
    assert c.heartbeat() is not None  # still alive


def test_rejected_setpoints_do_not_refresh_offboard_timer(one):
    sim, c = one
    fly_to_hover(sim, c)
    time.sleep(0.5)
    c.setpoint = (ATT_MASK, [math.nan, 0, 0, 0], (0, 0, 0), 0.5)  # keep streaming, but invalid
    hb = c.wait_type("HEARTBEAT", 3.0, lambda m: custom_main(m) == AUTO)
    assert hb is not None, "NaN setpoints must not keep OFFBOARD alive"
    truth, _ = sim.snapshot()
    assert np.all(np.isfinite(truth.q_nb))


def test_multiple_vehicles_distinct_sysids_and_ports(sim_factory):
    sim = sim_factory(vehicles=3)
    cfg = sim.server.cfg
    clients = [MavClient(cfg, i) for i in range(3)]
    try:
        for i, c in enumerate(clients):
            hb = c.heartbeat()
            assert hb.get_srcSystem() == i + 1
            pos = c.wait_type("LOCAL_POSITION_NED")
            assert (pos.x, pos.y, pos.z) == pytest.approx((0, 0, 0), abs=1e-3)  # relative to its own spawn
        # a command for vehicle 2 on its own port arms only vehicle 2 (forced)
        clients[1].arm(force=True)
        time.sleep(0.2)
        assert [c.armed for c in sim.world.commanders] == [False, True, False]
    finally:
        for c in clients:
            c.close()


def test_overlapping_port_layout_refused():
    from agent.configtree import ConfigError
    from sim.config import load_sim_config

    with pytest.raises(ConfigError, match="overlap"):
        load_sim_config(vehicles=10, bind_base_port=20000, send_base_port=20005)
    with pytest.raises(ConfigError, match="overlap"):
        load_sim_config(vehicles=45)  # default bases 14580/14540 collide beyond 40 vehicles


def test_ground_truth_feed_with_added_age(sim_factory):
    import socket

    from flight.neighbours import decode_truth_feed

    sim = sim_factory(vehicles=2, **{"feed.added_age_s": 0.2})
    cfg = sim.server.cfg
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((cfg.host, cfg.feed.base_port + 1))
    s.settimeout(2.0)
    try:
        stamps = []
        for _ in range(10):
            data = s.recv(65536)
            stamp, states = decode_truth_feed(data)
            stamps.append((time.time(), stamp))
        assert [st.vehicle_id for st in states] == [0, 1]
        assert states[1].pos_ned_m == pytest.approx(tuple(sim.world.spawn_ned_m[1]), abs=1e-6)
        ages = [t - st for t, st in stamps]
        assert np.median(ages) == pytest.approx(0.2, abs=0.03)
        rate = (len(stamps) - 1) / (stamps[-1][1] - stamps[0][1])
        assert rate == pytest.approx(20, rel=0.15)
    finally:
        s.close()


def test_realism_noise_latency_and_battery(sim_factory):
    sim = sim_factory(vehicles=1, realism=True, **{"realism.battery_drain_scale": 1000.0})
    c = MavClient(sim.server.cfg)
    try:
        xs = [m.x for m in c.recv_all(1.0) if m.get_type() == "LOCAL_POSITION_NED"]
        assert np.std(xs) == pytest.approx(0.02, rel=0.5)  # 2 cm noise on a vehicle at rest
        truth, _ = sim.snapshot()
        assert truth.pos_ned_m[0, 0] == 0.0  # the truth itself is not noisy
        b0 = c.wait_type("SYS_STATUS").battery_remaining
        time.sleep(2.0)
        c.drain()
        b1 = c.wait_type("SYS_STATUS").battery_remaining
        bs = c.wait_type("BATTERY_STATUS", 2.0)
        assert b1 < b0 and bs.current_consumed > 0
    finally:
        c.close()


def test_bad_input_logging_is_rate_limited(caplog):
    import logging

    from sim.mavlink_endpoint import log
    from transport.counters import RejectCounter

    counter = RejectCounter("vehicle 0", log)
    with caplog.at_level(logging.WARNING, logger="swarmd.sim.mavlink"):
        for k in range(100):
            counter.add("malformed_frame", k * 0.01)  # 100 in one second
        counter.add("non_finite_setpoint", 0.5)
        counter.add("malformed_frame", 1.2)
    assert counter.counts == {"malformed_frame": 101, "non_finite_setpoint": 1}
    lines = [r.getMessage() for r in caplog.records]
    assert sum("malformed_frame" in m for m in lines) == 2
    assert sum("non_finite_setpoint" in m for m in lines) == 1


def test_nan_command_parameters_mean_defaults_as_in_px4(one):
    """Stock MAVLink SDKs send NaN for unset command parameters; PX4 reads them as defaults. Arming with
    param2..7 NaN is a normal arm (not a forced one), and every addressed command gets an ACK."""
    sim, c = one
    nan = float("nan")
    c.setpoint = (ATT_MASK, level_q(), (0, 0, 0), 0.0)
    c.stream_setpoints(50)
    time.sleep(1.1)
    assert c.set_offboard() == M.MAV_RESULT_ACCEPTED
    c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, nan, nan, nan, nan, nan, nan)
    assert c.ack(M.MAV_CMD_COMPONENT_ARM_DISARM) == M.MAV_RESULT_ACCEPTED
    assert sim.world.commanders[0].armed
    c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, nan, nan, nan, nan, nan, nan)
    assert c.ack(M.MAV_CMD_COMPONENT_ARM_DISARM) == M.MAV_RESULT_ACCEPTED
    c.command(M.MAV_CMD_DO_SET_MODE, nan, nan, nan, nan, nan, nan, nan)  # names no mode: PX4 accepts, changes nothing
    assert c.ack(M.MAV_CMD_DO_SET_MODE) == M.MAV_RESULT_ACCEPTED
    assert custom_main(c.heartbeat()) == OFFBOARD
    c.command(31999, nan, nan)
    assert c.ack(31999) == M.MAV_RESULT_UNSUPPORTED
    assert sim.world.bad_input_counts().get("handler_error", 0) == 0



def test_signing_as_px4_after_setup_signing(one):
    """PX4's MAVLink signing (mavlink_sign_control, after v1.16.0), over UDP: a SETUP_SIGNING installs the key;
    from then on the vehicle signs every frame and takes only validly signed ones (HEARTBEAT excepted): an
    unsigned, replayed or wrongly keyed command gets no ACK and is counted; only a signed SETUP_SIGNING with the
    blank key turns signing off."""
    from flight.mavlink_io import Encoder, new_signing

    sim, c = one
    key = bytes(range(32))
    assert not c.heartbeat().get_header().incompat_flags & 1  # no key at boot: unsigned, as PX4 v1.16
    c.send(M.MAVLink_setup_signing_message(1, 1, list(key), 0))  # the first key is taken unsigned, as on PX4
    time.sleep(0.3)
    c.drain()
    check = M.MAVLink(None)  # pymavlink's own check: the vehicle now signs with that key
    check.signing.secret_key = key
    check.robust_parsing = True
    for _ in range(20):
        check.parse_buffer(c.sock.recv(65536))
    assert check.signing.goodsig_count >= 20 and check.signing.badsig_count == 0 and check.signing.reject_count == 0
    c.command(31337)  # unsigned: refused, no ACK
    assert c.ack(31337, timeout_s=0.5) is None
    mine = new_signing(key, 2)
    c.enc.set_signing(mine)
    c.parser.set_signing(mine)
    c.command(31337)
    assert c.ack(31337) == M.MAV_RESULT_UNSUPPORTED  # signed: answered
    c.command(31337)
    assert c.ack(31337) == M.MAV_RESULT_UNSUPPORTED
    with c.lock:
        frame = c.enc.pack(M.MAVLink_command_long_message(1, 1, 31337, 0, 0, 0, 0, 0, 0, 0, 0))
    c.send_raw(frame)
    assert c.ack(31337) == M.MAV_RESULT_UNSUPPORTED
    c.send_raw(frame)  # the same bytes again: a replay
    assert c.ack(31337, timeout_s=0.5) is None
    stranger = Encoder(255, 190, new_signing(b"\x05" * 32, 0))
    c.send_raw(stranger.pack(M.MAVLink_command_long_message(1, 1, 31337, 0, 0, 0, 0, 0, 0, 0, 0)))
    assert c.ack(31337, timeout_s=0.5) is None
    c.send_raw(Encoder(255, 190).pack(M.MAVLink_setup_signing_message(1, 1, [0] * 32, 0)))  # unsigned blank key
    time.sleep(0.2)
    assert sim.world.endpoints[0].signing is not None
    counts = sim.world.bad_input_counts()
    assert counts["signing_unsigned"] == 2 and counts["signing_replay"] == 1 and counts["signing_bad_signature"] == 1
    c.send(M.MAVLink_setup_signing_message(1, 1, [0] * 32, 0))  # signed blank key: signing off
    time.sleep(0.2)
    assert sim.world.endpoints[0].signing is None
    c.enc.set_signing(None)
    c.parser.set_signing(None)
    c.command(31337)
    assert c.ack(31337) == M.MAV_RESULT_UNSUPPORTED


def test_a_vehicle_booting_with_a_key_flies_a_signed_daemon_link(sim_factory):
    """``mavlink_signing_key_hex`` (the key PX4 keeps from an earlier SETUP_SIGNING): the daemon's own link
    (flight.link.Px4Link) with that key reads its telemetry and gets its ACKs; the daemon without it is told why
    in one line."""
    from flight.link import LinkConfig, Px4Link, signing_problems

    key = "5a" * 32
    sim = sim_factory(vehicles=1, mavlink_signing_key_hex=key)
    c = MavClient(sim.server.cfg)
    try:
        for link_key, works in ((key, True), ("", False)):
            link = Px4Link(LinkConfig(sysid=1, signing_key_hex=link_key))
            c.drain()
            t0 = time.monotonic()
            while time.monotonic() - t0 < 2.0 and not link.params_ready:
                now = time.monotonic() - t0
                for out in link.poll(now):
                    c.send_raw(out)
                try:
                    link.receive(c.sock.recv(65536), now)
                except TimeoutError:
                    pass
            assert link.params_ready is works
            if works:
                assert link.state.stamp_s > 0 and link.counters["unsigned"] == 0
            else:
                assert "signs its MAVLink frames" in signing_problems(link.counters, link.params_ready)[0]
    finally:
        c.close()
