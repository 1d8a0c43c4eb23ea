"""PX4 offboard link, sans-I/O: MAVLink bytes in, vehicle state and events out.

The core never touches a socket or a clock. ``receive(data, now_s)`` parses one datagram
(or one chunk of a serial stream) and updates :attr:`Px4Link.state`; ``poll(now_s)``
returns the datagrams due now (heartbeat as onboard controller, stream-rate requests,
parameter reads and command retries until acknowledged). Setpoints and commands are
encoded on demand. Everything is converted to SI units and to the swarm frame here, once:
PX4 reports LOCAL_POSITION_NED/ODOMETRY relative to its own EKF origin, and the
configured origin offset places that origin in the swarm frame (docs/design.md §3).
"""

from __future__ import annotations

import enum
import logging
import math
import struct
from dataclasses import dataclass, field, replace

import numpy as np

from flight.counting import worth_logging
from flight.mavlink_io import (
    COMPANION_COMPID,
    PX4_MAIN_AUTO,
    PX4_MAIN_OFFBOARD,
    PX4_SUB_AUTO_LAND,
    DatagramParser,
    Encoder,
    StreamParser,
    decode_px4_custom_mode,
    mavlink,
    new_signing,
)
from flight.quaternion import rotate

M = mavlink
log = logging.getLogger("swarmd.link")

ATTITUDE_MASK = (M.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE | M.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                 | M.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE)  # 7
RATES_MASK = M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE  # 128
CHECKED_PARAMS = ("COM_OBL_RC_ACT", "COM_OF_LOSS_T", "MPC_THR_HOVER")
# What a swarm without RC needs from PX4 (docs/px4.md): Hold on offboard loss, and a short offboard timeout,
# since with attitude/thrust setpoints PX4 flies the last one until then (a frozen companion must not let the
# vehicle sink). ``--set-px4-params swarm`` sets these by PARAM_SET and reads them back.
SWARM_PX4_PARAMS = (("COM_OBL_RC_ACT", 5), ("COM_OF_LOSS_T", 0.5))
SIGNING_REFUSALS = ("unsigned", "bad_signature", "replay", "stale_stream")  # the link's counters for them
OFFBOARD_LOSS_MAX_S = 0.5  # the longest COM_OF_LOSS_T preflight accepts (attitude or rate setpoints)
PARAM_SET_TRIES = 6


def parse_px4_params(text: str) -> tuple[tuple[str, float], ...]:
    """``swarm`` or ``NAME=VALUE[,NAME=VALUE...]`` (the ``--set-px4-params`` syntax); ValueError with a reason."""
    text = text.strip()
    if text == "swarm":
        return SWARM_PX4_PARAMS
    out = []
    for item in filter(None, (t.strip() for t in text.split(","))):
        name, sep, value = item.partition("=")
        name = name.strip().upper()
        if not sep or not name or len(name) > 16 or not all(c.isalnum() or c == "_" for c in name):
            raise ValueError(f"--set-px4-params: {item!r} is not NAME=VALUE (or use 'swarm')")
        try:
            v = float(value)
        except ValueError:
            raise ValueError(f"--set-px4-params: {name} = {value!r} is not a number") from None
        if not math.isfinite(v):
            raise ValueError(f"--set-px4-params: {name} must be finite")
        out.append((name, v))
    if not out:
        raise ValueError("--set-px4-params: nothing to set")
    return tuple(out)
_INT32 = struct.Struct("<i")
_F32 = struct.Struct("<f")


REBOOT_BACK_S = 1.0  # an autopilot sample time this far behind the newest is a reboot, not a reordered datagram


def _attitude(q: np.ndarray, rates: np.ndarray) -> np.ndarray | None:
    """The unit quaternion of an attitude report, or None when it (or its rates) is not usable."""
    n = float(np.linalg.norm(q))
    return q / n if math.isfinite(n) and n > 0.5 and np.all(np.isfinite(rates)) else None


class SetpointError(ValueError):
    """A setpoint that must not reach PX4 (non-finite, thrust out of range): a fault for the ladder."""


class LandedState(enum.IntEnum):
    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


@dataclass(frozen=True)
class LinkConfig:
    sysid: int = 1  # the vehicle's MAVLink system id; the companion uses it with compid 191
    origin_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the vehicle's EKF origin in the swarm frame
    odometry_hz: float = 100.0
    extended_sys_state_hz: float = 5.0
    sys_status_hz: float = 5.0
    heartbeat_timeout_s: float = 1.5
    command_retry_s: float = 0.25
    command_retries: int = 8
    # 64 hex chars: MAVLink 2 signing both ways, the vehicle's key (docs/flight.md#signing): every frame out is
    # signed, and from the vehicle only validly signed frames are taken (HEARTBEAT excepted, as PX4 does)
    signing_key_hex: str = ""
    set_params: tuple[tuple[str, float], ...] = ()  # PARAM_SET at link-up, read back before preflight passes

    def __post_init__(self) -> None:
        for item in self.set_params:
            if len(item) != 2 or not isinstance(item[0], str) or not math.isfinite(float(item[1])):
                raise ValueError(f"link.set_params: {item!r} is not (NAME, finite value)")
        if not 1 <= self.sysid <= 250:
            raise ValueError("link.sysid must be in [1, 250]")
        if not 20.0 <= self.odometry_hz <= 250.0:
            raise ValueError("link.odometry_hz must be in [20, 250]")
        if len(self.origin_ned_m) != 3 or not all(map(math.isfinite, self.origin_ned_m)):
            raise ValueError("link.origin_ned_m must be three finite numbers")
        if self.signing_key_hex and len(bytes.fromhex(self.signing_key_hex)) != 32:
            raise ValueError("link.signing_key_hex must be 64 hex characters (32 bytes)")


@dataclass(frozen=True)
class VehicleState:
    """The newest estimate, swarm frame, SI units. ``stamp_s`` is its local receipt; ``sample_s`` is when the
    autopilot sampled it, on the autopilot's own clock (ODOMETRY's time_usec; NaN when not sent). Ages are
    taken on receipt: an autopilot's clock need not run at the local clock's rate (PX4 SITL slows with its
    host). Gaps between samples are taken on the autopilot's clock, which is the one its physics ran on:
    a stalled companion reads a backlog in one burst, and with samples dropped by a full socket, receipt
    gaps of 10 ms hide 0.25 s of flight (docs/flight.md#sample-times)."""

    pos_ned_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    vel_ned_mps: np.ndarray = field(default_factory=lambda: np.zeros(3))
    q_nb: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    rates_frd_radps: np.ndarray = field(default_factory=lambda: np.zeros(3))
    stamp_s: float = -math.inf
    armed: bool = False
    landed: LandedState = LandedState.UNDEFINED
    main_mode: int = 0
    sub_mode: int = 0
    system_status: int = 0
    heartbeat_s: float = -math.inf
    battery_remaining_pct: float = math.nan
    battery_voltage_v: float = math.nan
    pos_std_m: float = math.nan  # the estimator's own 1-sigma position error (ODOMETRY's covariance), NaN if unknown
    sample_s: float = math.nan

    @property
    def offboard(self) -> bool:
        return self.main_mode == PX4_MAIN_OFFBOARD

    @property
    def landing(self) -> bool:
        return self.main_mode == PX4_MAIN_AUTO and self.sub_mode == PX4_SUB_AUTO_LAND

    @property
    def in_air(self) -> bool:
        return self.landed in (LandedState.IN_AIR, LandedState.LANDING, LandedState.TAKEOFF)

    def state_vector(self) -> np.ndarray:
        return np.concatenate([self.pos_ned_m, self.vel_ned_mps, self.q_nb, self.rates_frd_radps])


@dataclass(frozen=True)
class LinkEvent:
    kind: str  # heartbeat_up, link_lost, command_result, command_timeout, param, stream_set, rejected
    detail: dict = field(default_factory=dict)


@dataclass
class _Pending:
    cmd: int
    params: tuple
    sent_s: float
    tries: int = 0


class Px4Link:
    def __init__(self, cfg: LinkConfig = LinkConfig()) -> None:
        self.cfg = cfg
        # one signing state for both directions: its timestamp starts at the wall clock (a restarted daemon is
        # not a replay) and follows the newest one received
        signing = new_signing(bytes.fromhex(cfg.signing_key_hex), 1) if cfg.signing_key_hex else None
        self.enc = Encoder(cfg.sysid, COMPANION_COMPID, signing)
        self.parser = DatagramParser(signing)
        self.stream_parser = StreamParser(signing)
        self.state = VehicleState()
        self.params: dict[str, float | int] = {}
        # the EKF origin in the swarm frame; its d moves when the estimate is zeroed on the ground (zero_down)
        self._origin = np.asarray(cfg.origin_ned_m, dtype=float).copy()
        self._pending: dict[int, _Pending] = {}
        self._streams_wanted = {
            M.MAVLINK_MSG_ID_ODOMETRY: cfg.odometry_hz,
            M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: cfg.extended_sys_state_hz,
            M.MAVLINK_MSG_ID_SYS_STATUS: cfg.sys_status_hz,
            # the rest of the default set is not needed by the controller: switched off
            M.MAVLINK_MSG_ID_ATTITUDE: -1.0,
            M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: -1.0,
            M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: -1.0,
        }
        self._streams_set: set[int] = set()
        self._stream_sent_s: dict[int, float] = {}
        self._param_sent_s: dict[str, float] = {}
        self.param_types: dict[str, int] = {}
        self._set_wanted = dict(cfg.set_params)
        self._set_tries: dict[str, int] = {}
        self.param_set_failed: list[str] = []
        self._next_heartbeat_s = -math.inf
        self._link_up = False
        self._events: list[LinkEvent] = []
        self._t0_s: float | None = None
        self._newest_sample_s = -math.inf  # the newest ODOMETRY time_usec seen (s): an older one was reordered
        self.counters = {"messages": 0, "bad_frames": 0, "foreign": 0, "setpoints": 0, "signed_unchecked": 0,
                         "out_of_order": 0, **dict.fromkeys(SIGNING_REFUSALS, 0)}

    def zero_down(self, ground_d_m: float) -> float:
        """Re-reference the estimate's height so that the vehicle, standing on the ground, is at ``ground_d_m``
        (swarm frame) from now on; returns what the estimate had read above it (m, up positive). Only for a
        vehicle known to be on the ground (the session calls it at take-off): on PX4 SIH, EKF2's height
        drifted 0.2-0.65 m on the pad in the 10 s before arming, and a beacon carried that for the flight."""
        st = self.state
        shift = float(st.pos_ned_m[2]) - ground_d_m
        self._origin[2] -= shift
        pos = st.pos_ned_m.copy()
        pos[2] = ground_d_m
        self.state = replace(st, pos_ned_m=pos)
        return -shift

    # --- input ------------------------------------------------------------------------
    def receive(self, data: bytes, now_s: float, *, stream: bool = False) -> list[LinkEvent]:
        res = (self.stream_parser if stream else self.parser).parse(data)
        self.counters["bad_frames"] += res.bad_frames
        for why, n in res.refused.items():
            self.counters[why] += n
        for m in res.messages:
            if self.parser.signing is None and m.get_header().incompat_flags & 1:
                self.counters["signed_unchecked"] += 1  # the vehicle signs: it will refuse our unsigned frames
            self._handle(m, now_s)
        out, self._events = self._events, []
        return out

    def _handle(self, m, now_s: float) -> None:
        src = m.get_srcSystem()
        if src != self.cfg.sysid:
            self.counters["foreign"] += 1
            return
        self.counters["messages"] += 1
        t = m.get_type()
        st = self.state
        if t == "ODOMETRY":
            sample_s = m.time_usec * 1e-6 if m.time_usec > 0 else math.nan  # 0: not sent
            if sample_s < self._newest_sample_s:
                if sample_s > self._newest_sample_s - REBOOT_BACK_S:  # reordered: it would replace a newer state
                    self.counters["out_of_order"] += 1
                    return
                self._newest_sample_s = -math.inf  # the autopilot rebooted: its clock restarted
            if sample_s > self._newest_sample_s:
                self._newest_sample_s = sample_s
            pos = np.array([m.x, m.y, m.z]) + self._origin
            vel = np.array([m.vx, m.vy, m.vz])
            q = np.array(m.q, dtype=float)
            rates = np.array([m.rollspeed, m.pitchspeed, m.yawspeed])
            if m.child_frame_id == M.MAV_FRAME_BODY_FRD:  # velocity in body axes: rotate to NED
                vel = rotate(q, vel)
            q = _attitude(q, rates)
            if q is not None and np.all(np.isfinite(pos)) and np.all(np.isfinite(vel)):
                cov = m.pose_covariance
                var = max(cov[0], cov[6], cov[11]) if len(cov) >= 12 else math.nan  # x, y, z (NaN: unknown)
                self.state = replace(st, pos_ned_m=pos, vel_ned_mps=vel, q_nb=q, rates_frd_radps=rates,
                                     stamp_s=now_s, pos_std_m=math.sqrt(var) if var >= 0 else math.nan,
                                     sample_s=sample_s)
            else:
                self._reject("non_finite_state", t)
        elif t == "LOCAL_POSITION_NED":
            pos = np.array([m.x, m.y, m.z]) + self._origin
            vel = np.array([m.vx, m.vy, m.vz])
            if np.all(np.isfinite(pos)) and np.all(np.isfinite(vel)):
                # time_boot_ms counts from another epoch than ODOMETRY's time_usec may: no sample time
                self.state = replace(st, pos_ned_m=pos, vel_ned_mps=vel, stamp_s=now_s, sample_s=math.nan)
            else:
                self._reject("non_finite_state", t)
        elif t == "ATTITUDE_QUATERNION":
            rates = np.array([m.rollspeed, m.pitchspeed, m.yawspeed])
            q = _attitude(np.array([m.q1, m.q2, m.q3, m.q4]), rates)
            if q is not None:
                self.state = replace(st, q_nb=q, rates_frd_radps=rates)
            else:
                self._reject("non_finite_state", t)
        elif t == "HEARTBEAT":
            if m.get_srcComponent() != M.MAV_COMP_ID_AUTOPILOT1:
                return
            main, sub = decode_px4_custom_mode(m.custom_mode)
            armed = bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
            self.state = replace(st, armed=armed, main_mode=main, sub_mode=sub, system_status=m.system_status,
                                 heartbeat_s=now_s)
            if not self._link_up:
                self._link_up = True
                self._events.append(LinkEvent("heartbeat_up", {"armed": armed, "main_mode": main}))
        elif t == "EXTENDED_SYS_STATE":
            landed = m.landed_state if m.landed_state in LandedState._value2member_map_ else 0
            self.state = replace(st, landed=LandedState(landed))
        elif t == "SYS_STATUS":
            self.state = replace(st, battery_remaining_pct=float(m.battery_remaining),
                                 battery_voltage_v=m.voltage_battery / 1000.0)
        elif t == "COMMAND_ACK":
            p = self._pending.get(m.command)
            if m.command == M.MAV_CMD_SET_MESSAGE_INTERVAL:
                return  # acknowledged per stream below via the pending table
            if p is not None:
                del self._pending[m.command]
                self._events.append(LinkEvent("command_result", {"command": m.command, "result": m.result}))
        elif t == "PARAM_VALUE":
            name = m.param_id.rstrip("\0") if isinstance(m.param_id, str) else m.param_id.decode().rstrip("\0")
            if m.param_type == M.MAV_PARAM_TYPE_INT32:
                value: float | int = _INT32.unpack(_F32.pack(m.param_value))[0]
            else:
                value = float(m.param_value)
            if m.param_type != M.MAV_PARAM_TYPE_INT32 and not math.isfinite(value):
                self._reject("non_finite_param", name)
                return
            self.params[name] = value
            self.param_types[name] = m.param_type
            self._events.append(LinkEvent("param", {"name": name, "value": value}))
        elif t == "MESSAGE_INTERVAL":
            hz = self._streams_wanted.get(m.message_id)
            # a stream that is off answers -1 from our simulator and 0 from PX4 ("not sent"): both mean off
            if hz is not None and (m.interval_us in (-1, 0) if hz < 0 else abs(m.interval_us * hz * 1e-6 - 1.0) < 0.05):
                self._streams_set.add(m.message_id)

    def _reject(self, kind: str, what: str) -> None:
        self.counters[kind] = self.counters.get(kind, 0) + 1
        if worth_logging(self.counters[kind]):
            log.warning("vehicle %d: %s rejected (%s, %d so far)", self.cfg.sysid, what, kind, self.counters[kind])

    # --- output -----------------------------------------------------------------------
    def poll(self, now_s: float) -> list[bytes]:
        out: list[bytes] = []
        if self._t0_s is None:
            self._t0_s = now_s
        if now_s >= self._next_heartbeat_s:
            self._next_heartbeat_s = now_s + 1.0
            out.append(self.enc.pack(M.MAVLink_heartbeat_message(
                M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE, 3)))
        if self._link_up and now_s - self.state.heartbeat_s > self.cfg.heartbeat_timeout_s:
            self._link_up = False
            self._events.append(LinkEvent("link_lost", {"silent_s": now_s - self.state.heartbeat_s}))
        if self._link_up:
            out += self._poll_streams(now_s)
            out += self._poll_params(now_s)
        for p in list(self._pending.values()):
            if now_s - p.sent_s >= self.cfg.command_retry_s:
                if p.tries >= self.cfg.command_retries:
                    del self._pending[p.cmd]
                    self._events.append(LinkEvent("command_timeout", {"command": p.cmd}))
                    continue
                out.append(self._command_bytes(p.cmd, p.params, confirmation=p.tries))
                p.tries += 1
                p.sent_s = now_s
        return out

    def events(self) -> list[LinkEvent]:
        out, self._events = self._events, []
        return out

    def _poll_streams(self, now_s: float) -> list[bytes]:
        out = []
        for mid, hz in self._streams_wanted.items():
            if mid in self._streams_set:
                continue
            if now_s - self._stream_sent_s.get(mid, -math.inf) < 0.5:
                continue
            self._stream_sent_s[mid] = now_s
            interval_us = -1.0 if hz < 0 else 1e6 / hz
            out.append(self._command_bytes(M.MAV_CMD_SET_MESSAGE_INTERVAL, (mid, interval_us)))
            out.append(self._command_bytes(M.MAV_CMD_GET_MESSAGE_INTERVAL, (mid,)))
        return out

    def _poll_params(self, now_s: float) -> list[bytes]:
        out = []
        for name in (*CHECKED_PARAMS, *self._set_wanted):
            if name in self.params and not self._needs_set(name):
                continue
            if now_s - self._param_sent_s.get(name, -math.inf) < 0.5:
                continue
            self._param_sent_s[name] = now_s
            if name not in self.params:  # read first: PARAM_SET must carry the parameter's own type
                out.append(self.enc.pack(M.MAVLink_param_request_read_message(self.cfg.sysid, 1, name.encode(), -1)))
                continue
            tries = self._set_tries.get(name, 0)
            if tries >= PARAM_SET_TRIES:
                if name not in self.param_set_failed:
                    self.param_set_failed.append(name)
                continue
            self._set_tries[name] = tries + 1
            out.append(self._param_set_bytes(name, self._set_wanted[name]))
        return out

    def _needs_set(self, name: str) -> bool:
        if name not in self._set_wanted or name in self.param_set_failed:
            return False
        want, have = self._set_wanted[name], self.params[name]
        if self.param_types.get(name) == M.MAV_PARAM_TYPE_INT32:
            return int(round(want)) != int(have)
        return abs(float(want) - float(have)) > 1e-6 * max(1.0, abs(float(want)))

    def _param_set_bytes(self, name: str, value: float) -> bytes:
        ptype = self.param_types.get(name, M.MAV_PARAM_TYPE_REAL32)
        wire = _F32.unpack(_INT32.pack(int(round(value))))[0] if ptype == M.MAV_PARAM_TYPE_INT32 else float(value)
        return self.enc.pack(M.MAVLink_param_set_message(self.cfg.sysid, 1, name.encode(), wire, ptype))

    @property
    def streams_ready(self) -> bool:
        return all(mid in self._streams_set for mid, hz in self._streams_wanted.items() if hz > 0)

    @property
    def params_ready(self) -> bool:
        """Every checked parameter read, and every requested PARAM_SET read back (or given up on)."""
        return all(n in self.params for n in (*CHECKED_PARAMS, *self._set_wanted)) and \
            not any(self._needs_set(n) for n in self._set_wanted)

    @property
    def link_up(self) -> bool:
        return self._link_up

    def _command_bytes(self, cmd: int, params: tuple, confirmation: int = 0) -> bytes:
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        return self.enc.pack(M.MAVLink_command_long_message(self.cfg.sysid, 1, cmd, confirmation % 256, *p))

    def command(self, cmd: int, *params: float, now_s: float) -> bytes:
        """Encode a COMMAND_LONG and retry it from poll() until acknowledged or timed out."""
        self._pending[cmd] = _Pending(cmd, params, now_s, 1)
        return self._command_bytes(cmd, params)

    def set_offboard(self, now_s: float) -> bytes:
        return self.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN_OFFBOARD, 0,
                            now_s=now_s)

    def arm(self, now_s: float) -> bytes:
        return self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0, now_s=now_s)

    def disarm(self, now_s: float) -> bytes:
        return self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, now_s=now_s)

    def land(self, now_s: float) -> bytes:
        return self.command(M.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan, now_s=now_s)

    def terminate(self, now_s: float) -> bytes:
        return self.command(M.MAV_CMD_DO_FLIGHTTERMINATION, 1, now_s=now_s)

    def attitude_setpoint(self, now_s: float, q_nb: np.ndarray, thrust_norm: float) -> bytes:
        return self._setpoint(now_s, ATTITUDE_MASK, q_nb, (0.0, 0.0, 0.0), thrust_norm)

    def rates_setpoint(self, now_s: float, rates_frd_radps: np.ndarray, thrust_norm: float) -> bytes:
        return self._setpoint(now_s, RATES_MASK, (1.0, 0.0, 0.0, 0.0), rates_frd_radps, thrust_norm)

    def _setpoint(self, now_s: float, mask: int, q, rates, thrust: float) -> bytes:
        vals = [*map(float, q), *map(float, rates), float(thrust)]
        if not all(map(math.isfinite, vals)) or not 0.0 <= thrust <= 1.0 or \
                (mask == ATTITUDE_MASK and not 0.25 < vals[0] ** 2 + vals[1] ** 2 + vals[2] ** 2 + vals[3] ** 2 < 2.25):
            raise SetpointError(f"refusing to send a non-finite, out-of-range or non-unit setpoint: {vals}")
        self.counters["setpoints"] += 1
        t_ms = int(max(0.0, now_s - (self._t0_s or now_s)) * 1000) & 0xFFFFFFFF
        cls = M.MAVLink_set_attitude_target_message
        args = (t_ms, self.cfg.sysid, 1, mask, [float(v) for v in q], float(rates[0]), float(rates[1]),
                float(rates[2]), float(thrust))
        return self.enc.pack_fields(cls, *args)


SIGNING_REFUSALS_MAX = 20  # frames refused for signing before preflight gives up (the streams send hundreds a second)


def signing_problems(counters: dict[str, int], params_ready: bool) -> list[str]:
    """Why a signed link cannot come up (docs/flight.md#signing): the vehicle's frames keep being refused."""
    if params_ready:
        return []
    if counters.get("unsigned", 0) >= SIGNING_REFUSALS_MAX:
        return [f"the vehicle's MAVLink frames are not signed ({counters['unsigned']} refused): give it the key "
                "with SETUP_SIGNING (docs/flight.md#signing); PX4 v1.16.0 and older have no MAVLink signing"]
    if counters.get("signed_unchecked", 0) >= SIGNING_REFUSALS_MAX:
        return [f"the vehicle signs its MAVLink frames ({counters['signed_unchecked']} seen) and so refuses our "
                "unsigned ones: give link.signing_key_file its key (docs/flight.md#signing)"]
    bad = counters.get("bad_signature", 0) + counters.get("stale_stream", 0)
    if bad >= SIGNING_REFUSALS_MAX:
        return [f"the vehicle signs its MAVLink frames with another key ({bad} refused): link.signing_key_hex "
                "must be the vehicle's key"]
    return []


def unsafe_params(params: dict[str, float | int]) -> list[str]:
    """Reasons the vehicle is unsafe to arm for a swarm without RC (docs/design.md §9, docs/px4.md)."""
    out = []
    act = params.get("COM_OBL_RC_ACT")
    if act is None:
        out.append("COM_OBL_RC_ACT unknown")
    elif int(act) != 5:  # 0-3 fall back to modes that need RC; 4 (Land) descends onto whatever is below
        out.append(f"COM_OBL_RC_ACT = {int(act)}: offboard loss must hold position; set 5 (Hold), "
                   "e.g. with --set-px4-params swarm")
    loss = params.get("COM_OF_LOSS_T")
    if loss is None:
        out.append("COM_OF_LOSS_T unknown")
    elif not 0.1 <= float(loss) <= OFFBOARD_LOSS_MAX_S:
        out.append(f"COM_OF_LOSS_T = {float(loss):g} s: with attitude setpoints PX4 flies the last one this long "
                   f"after a companion stops; set 0.1-{OFFBOARD_LOSS_MAX_S:g} s, e.g. with --set-px4-params swarm")
    hover = params.get("MPC_THR_HOVER")
    if hover is None:
        out.append("MPC_THR_HOVER unknown")
    elif not 0.1 <= float(hover) <= 0.8:
        out.append(f"MPC_THR_HOVER = {hover}: outside [0.1, 0.8]")
    return out
