"""One simulated vehicle's MAVLink endpoint, PX4 v1.16 semantics (sans-I/O).

``receive(data, now_s)`` parses a whole datagram and acts on it; ``poll(now_s)`` returns
the datagrams due now (telemetry streams, acknowledgements), after the configured
telemetry latency. Bad input is counted per kind and logged at most once per second per
kind; it never raises and never reaches the vehicle state.
"""

from __future__ import annotations

import logging
import math
import struct
from collections import deque
from typing import Protocol

import numpy as np

from flight.mavlink_io import (
    FORCE_MAGIC,
    DatagramParser,
    Encoder,
    decode_px4_custom_mode,
    mavlink,
    new_signing,
    px4_custom_mode,
)
from sim.commander import (
    ACCEPTED,
    CUSTOM_MODE,
    DENIED,
    FAILED,
    UNSUPPORTED,
    Commander,
    NavState,
    Px4Params,
    nav_state_from_custom,
)
from transport.counters import RejectCounter

log = logging.getLogger("swarmd.sim.mavlink")

M = mavlink
MAX_DATAGRAM = 1200
PX4_VERSION = (1 << 24) | (16 << 16) | (0 << 8) | 255  # v1.16.0 official

# Default onboard-link streams (docs/design.md §7), message id -> rate in Hz.
DEFAULT_STREAMS_HZ = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
    M.MAVLINK_MSG_ID_ODOMETRY: 30.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 100.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 5.0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
}
_ZERO4 = [0.0, 0.0, 0.0, 0.0]
_RATE_BITS = (M.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE | M.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
              | M.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)
STREAM_GRID_S = 0.01  # streams are emitted on this grid: 100 Hz at most
NOISE_BLOCK = 512  # estimate noise is drawn in blocks: one RNG call per 512 samples
REQUESTABLE = set(DEFAULT_STREAMS_HZ) | {M.MAVLINK_MSG_ID_AUTOPILOT_VERSION}

_SENSORS = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL | M.MAV_SYS_STATUS_SENSOR_3D_MAG
            | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE | M.MAV_SYS_STATUS_SENSOR_GPS
            | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
            | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
            | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
            | M.MAV_SYS_STATUS_AHRS | M.MAV_SYS_STATUS_SENSOR_BATTERY | M.MAV_SYS_STATUS_PREARM_CHECK)
_CONTROL_SENSORS = (M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                    | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
                    | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS)

_AUTO_FLAGS = M.MAV_MODE_FLAG_AUTO_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED | M.MAV_MODE_FLAG_GUIDED_ENABLED
_BASE_FLAGS = {
    NavState.POSCTL: M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED,
    NavState.OFFBOARD: _AUTO_FLAGS,
    NavState.AUTO_LOITER: _AUTO_FLAGS,
    NavState.AUTO_LAND: _AUTO_FLAGS,
    NavState.TERMINATION: M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED,
}


def _u16(x: float) -> int:
    return int(min(max(x, 0.0), 65534.0))


def _i16(x: float) -> int:
    return int(min(max(x, -32767.0), 32767.0))


class OwnVehicle(Protocol):
    """What a vehicle's MAVLink endpoint sees of the world, and all it may change: its own vehicle only (the truth
    its simulated sensors read, its estimator's error, its battery, its PX4 parameters), the world's clock, and
    the two ways the autopilot acts on the world (the offboard setpoint, the arm event). sim/world.py gives each
    endpoint one; the endpoint never holds the world, nor sees another vehicle."""

    index: int
    sysid: int
    signing_key_hex: str  # the simulated PX4's signing key from its config ("": none until a SETUP_SIGNING)
    params: Px4Params
    telemetry_latency_s: float
    pos_noise_m: float
    vel_noise_mps: float
    battery_cells: int

    @property
    def now_s(self) -> float: ...
    def q_nb(self) -> np.ndarray: ...
    def euler_rpy(self) -> np.ndarray: ...
    def rates_frd(self) -> np.ndarray: ...
    def local_pos_ned(self) -> np.ndarray: ...  # relative to its spawn point (its EKF origin), as PX4 reports
    def vel_ned(self) -> np.ndarray: ...
    def estimate_error(self) -> tuple[np.ndarray, np.ndarray]: ...  # the estimator profile's (position, velocity)
    def battery(self) -> tuple[float, float, float, float]: ...  # remaining 0..1, voltage V, current A, used mAh
    def home_local_ned(self) -> np.ndarray: ...
    def local_to_geodetic(self, local_ned: np.ndarray) -> tuple[float, float, float]: ...
    def set_offboard_setpoint(self, now_s: float, q: np.ndarray | None, rates: np.ndarray, thrust: float) -> None: ...
    def on_armed(self) -> None: ...


class VehicleEndpoint:
    def __init__(self, vehicle: OwnVehicle, commander: Commander, rng: np.random.Generator) -> None:
        self.vehicle = vehicle
        index = self.index = vehicle.index
        self.sysid = vehicle.sysid
        self.compid = M.MAV_COMP_ID_AUTOPILOT1
        self.commander = commander
        self.encoder = Encoder(self.sysid, self.compid)
        self.parser = DatagramParser()
        self.signing = None  # PX4's signing state: a key from the config (its key file) or a SETUP_SIGNING
        if key := vehicle.signing_key_hex:
            self._set_signing(bytes.fromhex(key), None)
        self.bad = RejectCounter(f"vehicle {index} (sysid {self.sysid})", log)
        self.stats = {"rx_messages": 0, "tx_messages": 0}
        self._rng = rng
        self._noise = np.zeros((NOISE_BLOCK, 6))
        self._noise_k = NOISE_BLOCK
        # ODOMETRY covariances: the diagonal of the configured noise, the rest unknown (NaN)
        self._pose_cov = [math.nan] * 21
        self._vel_cov = [math.nan] * 21
        for k in (0, 6, 11):
            self._pose_cov[k] = max(vehicle.pos_noise_m, 1e-3) ** 2
            self._vel_cov[k] = max(vehicle.vel_noise_mps, 1e-3) ** 2
        self._interval_s = {mid: 1.0 / hz for mid, hz in DEFAULT_STREAMS_HZ.items()}
        # spread first emissions so N vehicles do not all burst on the same tick
        phase = (index * 0.618034) % 1.0
        self._next_due_s = {mid: phase * iv for mid, iv in self._interval_s.items()}
        self._earliest_due_s = 0.0
        self._grid_phase_s = (index * 0.0037) % STREAM_GRID_S
        self._queue: deque[tuple[float, bytes]] = deque()
        # the estimator's bias (swarm-frame NED, m) added to every position it reports: tests set it to
        # give the estimate PX4's error against truth (a vertical drift between take-off and landing)
        self.est_bias_ned_m = np.zeros(3)
        # and a velocity error the position does not follow (PX4 SIH's horizontal velocity ran 0.3-0.6 m/s off
        # while its position stood still): tests set it
        self.est_vel_bias_ned_mps = np.zeros(3)
        # a frozen estimator (the stress harness's estimate-freeze fault): its last output, sent from then on
        self.est_frozen: tuple[np.ndarray, np.ndarray] | None = None

    def freeze_estimate(self) -> None:
        """From now on every position and velocity reported is the estimator's last output (a hung EKF that
        PX4 keeps streaming)."""
        self.est_frozen = self._estimate()

    # --- outgoing ------------------------------------------------------------------
    def _emit(self, now_s: float, msg) -> None:
        self._emit_bytes(now_s, self.encoder.pack(msg))

    def _emit_bytes(self, now_s: float, data: bytes) -> None:
        self._queue.append((now_s + self.vehicle.telemetry_latency_s, data))
        self.stats["tx_messages"] += 1

    def poll(self, now_s: float) -> list[bytes]:
        # Streams go out on a per-vehicle 100 Hz grid, so everything due in one grid cell
        # leaves in one datagram (PX4's mavlink module batches the same way).
        g = STREAM_GRID_S
        t_grid = math.floor((now_s - self._grid_phase_s) / g) * g + self._grid_phase_s + 1e-9
        if t_grid >= self._earliest_due_s:
            for mid, due in self._next_due_s.items():
                if due <= t_grid:
                    iv = self._interval_s[mid]
                    try:
                        self._emit_bytes(now_s, self._build(mid, now_s))
                    except Exception as e:  # a telemetry bug must not take the simulator down
                        self.bad.add("telemetry_error", now_s, f"message {mid}: {e!r}")
                    nxt = due + iv
                    self._next_due_s[mid] = nxt if nxt > t_grid - max(iv, g) else t_grid + iv
            self._earliest_due_s = min(self._next_due_s.values())
        out: list[bytes] = []
        chunk = bytearray()
        q = self._queue
        while q and q[0][0] <= now_s:
            b = q.popleft()[1]
            if len(chunk) + len(b) > MAX_DATAGRAM:
                out.append(bytes(chunk))
                chunk = bytearray()
            chunk += b
        if chunk:
            out.append(bytes(chunk))
        return out

    def set_interval(self, msg_id: int, interval_us: float) -> int:
        if msg_id not in DEFAULT_STREAMS_HZ:
            return FAILED  # PX4 v1.16 for a message it cannot stream (tests/sim/fixtures/px4-v1.16-ack-matrix.json)
        if interval_us == -1:
            self._interval_s[msg_id] = math.inf
            self._next_due_s[msg_id] = math.inf
        elif interval_us == 0:
            self._interval_s[msg_id] = 1.0 / DEFAULT_STREAMS_HZ[msg_id]
            self._next_due_s[msg_id] = self.vehicle.now_s
        elif interval_us > 0:
            self._interval_s[msg_id] = max(interval_us * 1e-6, STREAM_GRID_S)
            self._next_due_s[msg_id] = self.vehicle.now_s
        else:
            return DENIED
        self._earliest_due_s = min(self._next_due_s.values())
        return ACCEPTED

    def interval_us(self, msg_id: int) -> int:
        iv = self._interval_s.get(msg_id)
        if iv is None:
            return 0
        return 0 if math.isinf(iv) else int(round(iv * 1e6))  # PX4 v1.16 answers 0 for a stream it does not send

    # --- telemetry builders ----------------------------------------------------------
    def _build(self, mid: int, now_s: float) -> bytes:
        """Pack one message; the high-rate streams take the fast numeric packer."""
        v = self.vehicle
        t_ms = int(now_s * 1000) & 0xFFFFFFFF
        fast = self.encoder.pack_fields
        if mid == M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION:
            q, r = v.q_nb().tolist(), v.rates_frd().tolist()
            return fast(M.MAVLink_attitude_quaternion_message, t_ms, *q, *r, _ZERO4)
        if mid == M.MAVLINK_MSG_ID_ATTITUDE:
            return fast(M.MAVLink_attitude_message, t_ms, *v.euler_rpy().tolist(), *v.rates_frd().tolist())
        if mid == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
            p, vel = self._estimate()
            return fast(M.MAVLink_local_position_ned_message, t_ms, *p.tolist(), *vel.tolist())
        if mid == M.MAVLINK_MSG_ID_ODOMETRY:
            p, vel = self._estimate()
            return fast(M.MAVLink_odometry_message, int(now_s * 1e6), M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_NED,
                        *p.tolist(), v.q_nb().tolist(), *vel.tolist(), *v.rates_frd().tolist(),
                        self._pose_cov, self._vel_cov, 0, M.MAV_ESTIMATOR_TYPE_AUTOPILOT, 100)
        return self.encoder.pack(self._build_slow(mid, now_s))

    def _build_slow(self, mid: int, now_s: float):
        if mid == M.MAVLINK_MSG_ID_HEARTBEAT:
            return self._heartbeat()
        if mid == M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
            return M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_UNDEFINED, self._landed_state())
        if mid == M.MAVLINK_MSG_ID_SYS_STATUS:
            enabled = _SENSORS if self.commander.armed else _SENSORS & ~_CONTROL_SENSORS
            remaining, voltage_v, current_a, _ = self.vehicle.battery()
            health = _SENSORS if remaining > 0.1 else _SENSORS & ~M.MAV_SYS_STATUS_SENSOR_BATTERY
            return M.MAVLink_sys_status_message(
                _SENSORS, enabled, health, 250, _u16(voltage_v * 1000),
                _i16(current_a * 100), int(round(remaining * 100)), 0, 0, 0, 0, 0, 0)
        if mid == M.MAVLINK_MSG_ID_BATTERY_STATUS:
            remaining, voltage_v, current_a, used_mah = self.vehicle.battery()
            cells = self.vehicle.battery_cells
            cells_mv = _u16(voltage_v / cells * 1000)
            voltages = ([cells_mv] * cells + [65535] * 10)[:10]
            return M.MAVLink_battery_status_message(
                0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, 32767, voltages,
                _i16(current_a * 100), int(used_mah), -1, int(round(remaining * 100)))
        if mid == M.MAVLINK_MSG_ID_HOME_POSITION:
            return self._home()
        if mid == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            caps = (M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                    | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
                    | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT)
            return M.MAVLink_autopilot_version_message(
                caps, PX4_VERSION, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0x5157 + self.sysid)
        raise KeyError(mid)

    def _estimate(self) -> tuple[np.ndarray, np.ndarray]:
        """Position (relative to spawn) and velocity as the estimator reports them: the estimator profile's
        wandering bias and its derivative (sim/realism.py), a test's fixed offset, the white noise."""
        if self.est_frozen is not None:
            return self.est_frozen
        w = self.vehicle
        bias_m, vel_error_mps = w.estimate_error()
        p = w.local_pos_ned() + bias_m + self.est_bias_ned_m
        v = w.vel_ned() + vel_error_mps + self.est_vel_bias_ned_mps
        if w.pos_noise_m > 0 or w.vel_noise_mps > 0:
            if self._noise_k >= NOISE_BLOCK:
                self._noise = self._rng.standard_normal((NOISE_BLOCK, 6))
                self._noise_k = 0
            n = self._noise[self._noise_k]
            self._noise_k += 1
            p = p + w.pos_noise_m * n[:3]
            v = v + w.vel_noise_mps * n[3:]
        return p, v

    def _heartbeat(self):
        c = self.commander
        nav = c.nav_state
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | _BASE_FLAGS[nav]
        if c.armed:
            base |= M.MAV_MODE_FLAG_SAFETY_ARMED
        if c.terminated:
            status = M.MAV_STATE_FLIGHT_TERMINATION
        elif c.armed and c.failsafe is not None:
            status = M.MAV_STATE_CRITICAL
        elif c.armed:
            status = M.MAV_STATE_ACTIVE
        else:
            status = M.MAV_STATE_STANDBY
        return M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, base,
                                           px4_custom_mode(*CUSTOM_MODE[nav]), status, 3)

    def _landed_state(self) -> int:
        c = self.commander
        if c.landed:
            return M.MAV_LANDED_STATE_ON_GROUND
        if c.nav_state is NavState.AUTO_LAND:
            return M.MAV_LANDED_STATE_LANDING
        return M.MAV_LANDED_STATE_IN_AIR

    def _home(self):
        w = self.vehicle
        home_local = w.home_local_ned()
        lat, lon, alt = w.local_to_geodetic(home_local)
        return M.MAVLink_home_position_message(
            int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)), *map(float, home_local),
            [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, int(w.now_s * 1e6))

    # --- incoming ------------------------------------------------------------------
    def _set_signing(self, key: bytes | None, initial_timestamp: int | None) -> None:
        """PX4 (mavlink_sign_control, after v1.16.0): with a key every outgoing frame is signed and only signed
        frames are taken, HEARTBEAT and RADIO_STATUS excepted; the streams' timestamps outlive a key change."""
        streams = self.signing.stream_timestamps if self.signing is not None else {}
        if key is None:
            self.signing = None
        else:
            self.signing = new_signing(key, 0)
            if initial_timestamp:
                self.signing.timestamp = initial_timestamp
            self.signing.stream_timestamps = streams
        self.parser.set_signing(self.signing)
        self.encoder.set_signing(self.signing)

    def _on_setup_signing(self, msg, now_s: float) -> None:
        """A key, or the blank key that turns signing off. PX4 sends no reply. With signing on, this frame
        reached here only signed (the parser refuses it unsigned), which is what PX4 asks to change a key."""
        if not self._for_me(msg.target_system, msg.target_component):
            return
        key = bytes(msg.secret_key)
        if not any(key) and msg.initial_timestamp == 0:
            self._set_signing(None, None)
            log.info("vehicle %d: MAVLink signing off (SETUP_SIGNING with the blank key)", self.index)
        else:
            self._set_signing(key, msg.initial_timestamp)
            log.info("vehicle %d: MAVLink signing on (SETUP_SIGNING)", self.index)

    def receive(self, data: bytes, now_s: float) -> None:
        res = self.parser.parse(data)
        for why, n in res.refused.items():  # unsigned, bad_signature, replay, stale_stream
            self.bad.add(f"signing_{why}", now_s, f"{n} frame(s) refused")
        if res.bad_frames:
            self.bad.add("malformed_frame", now_s, f"{res.bad_frames} bad frame(s)")
        if res.truncated_bytes:
            self.bad.add("truncated_frame", now_s, f"{res.truncated_bytes} trailing byte(s)")
        for msg in res.messages:
            self.stats["rx_messages"] += 1
            try:
                self._dispatch(msg, now_s)
            except Exception as e:  # a message that decodes but breaks a handler: count, never crash
                self.bad.add("handler_error", now_s, f"{msg.get_type()}: {e!r}")

    def _dispatch(self, msg, now_s: float) -> None:
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if src == (self.sysid, self.compid):
            self.bad.add("own_source_ignored", now_s)
            return
        mid = msg.get_msgId()
        if mid == M.MAVLINK_MSG_ID_HEARTBEAT:
            pass  # a companion's or GCS's heartbeat: nothing in the simulator depends on it
        elif mid == M.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET:
            self._on_attitude_target(msg, now_s)
        elif mid == M.MAVLINK_MSG_ID_COMMAND_LONG or mid == M.MAVLINK_MSG_ID_COMMAND_INT:
            self._on_command(msg, src, now_s)
        elif mid == M.MAVLINK_MSG_ID_PARAM_REQUEST_READ:
            self._on_param_read(msg, now_s)
        elif mid == M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST:
            if self._for_me(msg.target_system, msg.target_component):
                for idx, name in enumerate(self.vehicle.params.names()):
                    self._send_param(name, idx, now_s)
        elif mid == M.MAVLINK_MSG_ID_PARAM_SET:
            self._on_param_set(msg, now_s)
        elif mid == M.MAVLINK_MSG_ID_SETUP_SIGNING:
            self._on_setup_signing(msg, now_s)
        elif mid == M.MAVLINK_MSG_ID_PING:
            if msg.target_system == 0 and msg.target_component == 0:  # a request: PX4 answers it to the sender
                self._emit(now_s, M.MAVLink_ping_message(msg.time_usec, msg.seq, src[0], src[1]))
        else:
            self.bad.add("unsupported_message", now_s, msg.get_type())

    def _for_me(self, target_system: int, target_component: int | None = None) -> bool:
        ok_sys = target_system in (0, self.sysid)
        ok_comp = target_component is None or target_component in (0, self.compid)
        return ok_sys and ok_comp

    def _on_attitude_target(self, msg, now_s: float) -> None:
        # plain Python on purpose: this runs for every setpoint (100 Hz per vehicle)
        if not self._for_me(msg.target_system):
            self.bad.add("wrong_target_system", now_s, f"target {msg.target_system}")
            return
        mask = msg.type_mask
        use_att = not (mask & M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE)
        if mask & M.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE or (not use_att and (mask & _RATE_BITS) == _RATE_BITS):
            self.bad.add("unsupported_type_mask", now_s, f"type_mask {mask}")
            return
        thrust = float(msg.thrust)
        q = [float(c) for c in msg.q]
        rates = [0.0 if mask & bit else float(r)
                 for r, bit in zip((msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate), (1, 2, 4))]
        used = [thrust, *(q if use_att else rates)]
        if not all(map(math.isfinite, used)):
            self.bad.add("non_finite_setpoint", now_s)
            return
        if use_att:
            nq = math.sqrt(sum(c * c for c in q))
            if nq < 0.5:
                self.bad.add("invalid_quaternion", now_s, f"|q| = {nq:.3g}")
                return
            q = [c / nq for c in q]
        if not 0.0 <= thrust <= 1.0:
            self.bad.add("thrust_out_of_range", now_s, f"thrust {thrust:.3g} clamped")
            thrust = min(max(thrust, 0.0), 1.0)
        self.vehicle.set_offboard_setpoint(now_s, q if use_att else None, rates, thrust)

    def _ack(self, command: int, result: int, src: tuple[int, int], now_s: float) -> None:
        self._emit(now_s, M.MAVLink_command_ack_message(command, result, 0, 0, src[0], src[1]))

    def _on_command(self, msg, src: tuple[int, int], now_s: float) -> None:
        if not self._for_me(msg.target_system, msg.target_component):
            self.bad.add("wrong_target_system", now_s, f"command {msg.command} for {msg.target_system}")
            return
        try:
            self._command(msg, src, now_s)
        except Exception as e:  # a handler error never swallows the ACK (PX4 answers every addressed command)
            self.bad.add("handler_error", now_s, f"command {msg.command}: {e!r}")
            self._ack(msg.command, FAILED, src, now_s)

    def _command(self, msg, src: tuple[int, int], now_s: float) -> None:
        cmd = msg.command
        c = self.commander
        # NaN means "unset / default" in MAVLink command parameters, as PX4 reads them (stock SDKs send it)
        p1, p2, p3 = (v if math.isfinite(v) else 0.0 for v in (float(msg.param1), float(msg.param2),
                                                                 float(msg.param3)))
        if cmd == M.MAV_CMD_COMPONENT_ARM_DISARM:
            force = int(round(p2)) == FORCE_MAGIC
            if p1 >= 0.5:
                result = c.arm(now_s, force=force)
                if result == ACCEPTED:
                    self.vehicle.on_armed()
            else:
                result = c.disarm(now_s, force=force)
            self._ack(cmd, result, src, now_s)
        elif cmd == M.MAV_CMD_DO_SET_MODE:
            nav = None
            if int(p1) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                nav = nav_state_from_custom(int(p2), int(p3))
            # PX4 v1.16 acknowledges a mode command twice: ACCEPTED on receipt, then the commander's result. A
            # command that names no mode it knows (no custom flag, NaN, an unknown custom mode) changes nothing
            # and is ACCEPTED twice (tests/sim/fixtures/px4-v1.16-ack-matrix.json)
            self._ack(cmd, ACCEPTED, src, now_s)
            self._ack(cmd, ACCEPTED if nav is None else c.set_mode(now_s, nav), src, now_s)
        elif cmd == M.MAV_CMD_NAV_LAND:
            self._ack(cmd, c.land(now_s), src, now_s)
        elif cmd == M.MAV_CMD_DO_FLIGHTTERMINATION:
            if p1 >= 0.5:
                self._ack(cmd, c.terminate(now_s), src, now_s)
            else:
                self._ack(cmd, ACCEPTED, src, now_s)
        elif cmd == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            self._ack(cmd, self.set_interval(int(p1), p2), src, now_s)
        elif cmd == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = int(p1)
            self._ack(cmd, ACCEPTED if mid in self._interval_s else UNSUPPORTED, src, now_s)
            if mid in self._interval_s:
                self._emit(now_s, M.MAVLink_message_interval_message(mid, self.interval_us(mid)))
        elif cmd == M.MAV_CMD_REQUEST_MESSAGE:
            mid = int(p1)
            if mid in REQUESTABLE:
                self._ack(cmd, ACCEPTED, src, now_s)
                self._emit_bytes(now_s, self._build(mid, now_s))
            else:
                self._ack(cmd, UNSUPPORTED, src, now_s)
        elif cmd == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._ack(cmd, ACCEPTED, src, now_s)
            self._emit_bytes(now_s, self._build(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, now_s))
        else:
            self.bad.add("unsupported_command", now_s, f"command {cmd}")
            self._ack(cmd, UNSUPPORTED, src, now_s)

    def _send_param(self, name: str, index: int, now_s: float) -> None:
        params = self.vehicle.params
        value, ptype = params.wire_value(name)
        self._emit(now_s, M.MAVLink_param_value_message(name.encode(), value, ptype, len(params.names()), index))

    def _param_name(self, raw) -> str:
        if isinstance(raw, bytes):
            raw = raw.decode("ascii", errors="replace")
        return raw.rstrip("\x00")

    def _on_param_read(self, msg, now_s: float) -> None:
        if not self._for_me(msg.target_system, msg.target_component):
            return
        params = self.vehicle.params
        names = params.names()
        if msg.param_index >= 0:
            if msg.param_index < len(names):
                self._send_param(names[msg.param_index], msg.param_index, now_s)
            else:
                self.bad.add("unknown_parameter", now_s, f"index {msg.param_index}")
            return
        name = self._param_name(msg.param_id)
        if name in names:
            self._send_param(name, names.index(name), now_s)
        else:
            self.bad.add("unknown_parameter", now_s, name)

    def _on_param_set(self, msg, now_s: float) -> None:
        if not self._for_me(msg.target_system, msg.target_component):
            return
        params = self.vehicle.params
        name = self._param_name(msg.param_id)
        if name not in params.names():
            self.bad.add("unknown_parameter", now_s, name)
            return
        ptype = params.values[name][0]
        value = msg.param_value
        if ptype == mavlink.MAV_PARAM_TYPE_INT32:
            value = struct.unpack("<i", struct.pack("<f", value))[0]
        if not params.set(name, value):
            self.bad.add("bad_parameter_value", now_s, name)
        self._send_param(name, params.names().index(name), now_s)


__all__ = ["VehicleEndpoint", "DEFAULT_STREAMS_HZ", "decode_px4_custom_mode"]
