"""One vehicle's PX4 commander: arming, modes, failsafes, land detection (sans-I/O).

Semantics follow PX4 v1.16 (docs/design.md §7): mode changes are always allowed while
disarmed; in the air OFFBOARD needs a setpoint younger than COM_OF_LOSS_T; a failsafe is
an overlay on the user's intended mode, cleared by a mode change or by disarming; modes
that prevent arming (Land) do not become the mode shown after disarming, so after an
offboard flight ends with a landing HEARTBEAT shows OFFBOARD again.
"""

from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass, field

from flight.mavlink_io import (
    PX4_MAIN_AUTO,
    PX4_MAIN_MANUAL,
    PX4_MAIN_OFFBOARD,
    PX4_MAIN_POSCTL,
    PX4_SUB_AUTO_LAND,
    PX4_SUB_AUTO_LOITER,
    mavlink,
)
from sim.land_detector import LandDetector, LandDetectorParams, LandInputs

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
TEMPORARILY_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = mavlink.MAV_RESULT_DENIED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
FAILED = mavlink.MAV_RESULT_FAILED
# PX4 v1.16 SIH switched to Hold 0.58 s after a companion froze at COM_OF_LOSS_T = 0.2 s and 0.66 s at 0.5 s
# (tools/px4_freeze.py, HEARTBEAT at 50 Hz): its failsafe takes this much beyond the timeout (0.16-0.38 s)
OFFBOARD_FAILOVER_DELAY_S = 0.25



class NavState(enum.Enum):
    POSCTL = "POSCTL"
    OFFBOARD = "OFFBOARD"
    AUTO_LOITER = "AUTO_LOITER"
    AUTO_LAND = "AUTO_LAND"
    TERMINATION = "TERMINATION"


# (main_mode, sub_mode) for HEARTBEAT.custom_mode; termination reports MANUAL as PX4 does.
CUSTOM_MODE = {
    NavState.POSCTL: (PX4_MAIN_POSCTL, 0),
    NavState.OFFBOARD: (PX4_MAIN_OFFBOARD, 0),
    NavState.AUTO_LOITER: (PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER),
    NavState.AUTO_LAND: (PX4_MAIN_AUTO, PX4_SUB_AUTO_LAND),
    NavState.TERMINATION: (PX4_MAIN_MANUAL, 0),
}
PREVENTS_ARMING = {NavState.AUTO_LAND, NavState.TERMINATION}


def nav_state_from_custom(main_mode: int, sub_mode: int) -> NavState | None:
    if main_mode == PX4_MAIN_POSCTL:
        return NavState.POSCTL
    if main_mode == PX4_MAIN_OFFBOARD:
        return NavState.OFFBOARD
    if main_mode == PX4_MAIN_AUTO and sub_mode == PX4_SUB_AUTO_LOITER:
        return NavState.AUTO_LOITER
    if main_mode == PX4_MAIN_AUTO and sub_mode == PX4_SUB_AUTO_LAND:
        return NavState.AUTO_LAND
    return None


class Control(enum.Enum):
    """What the inner loops fly this step."""

    OFF = "off"  # disarmed or terminated: motors stopped
    IDLE = "idle"  # armed on the ground outside offboard: motors at zero thrust
    OFFBOARD = "offboard"
    HOLD = "hold"
    LAND = "land"


# COM_OBL_RC_ACT values (PX4 v1.16): 0 Position (needs RC), 1 Altitude, 2 Manual, 3 Return, 4 Land, 5 Hold,
# 6 Terminate, 7 Disarm. PX4's default is 0; a swarm without RC needs 4 or 5, set like a user sets it.
PX4_ACTIONS = {"px4-default": 0, "land": 4, "hold": 5}
PARAM_INT32 = mavlink.MAV_PARAM_TYPE_INT32
PARAM_REAL32 = mavlink.MAV_PARAM_TYPE_REAL32


@dataclass
class Px4Params:
    """The PX4 parameters the simulator honours, typed as PX4 types them."""

    values: dict[str, tuple[int, float | int]] = field(default_factory=dict)
    version: int = 0  # bumped by every accepted set (consumers rebuild what they derived from the values)

    @classmethod
    def defaults(cls, *, failsafe_action: str, hover_thrust_norm: float, offboard_loss_s: float = 1.0) -> Px4Params:
        return cls({
            "COM_OBL_RC_ACT": (PARAM_INT32, PX4_ACTIONS[failsafe_action]),
            "COM_OF_LOSS_T": (PARAM_REAL32, float(offboard_loss_s)),
            "MPC_THR_HOVER": (PARAM_REAL32, round(hover_thrust_norm, 4)),
            "COM_DISARM_LAND": (PARAM_REAL32, 2.0),
            "COM_DISARM_PRFLT": (PARAM_REAL32, 10.0),
            "MPC_LAND_SPEED": (PARAM_REAL32, 0.7),
            "MPC_THR_MIN": (PARAM_REAL32, 0.12),
            "MPC_MANTHR_MIN": (PARAM_REAL32, 0.08),
            "LNDMC_TRIG_TIME": (PARAM_REAL32, 1.0),
            "LNDMC_Z_VEL_MAX": (PARAM_REAL32, 0.25),
            "LNDMC_XY_VEL_MAX": (PARAM_REAL32, 1.5),
            "LNDMC_ROT_MAX": (PARAM_REAL32, 20.0),
            "MPC_TILTMAX_AIR": (PARAM_REAL32, 45.0),
            "MC_ROLLRATE_MAX": (PARAM_REAL32, 220.0),
            "MC_PITCHRATE_MAX": (PARAM_REAL32, 220.0),
            "MC_YAWRATE_MAX": (PARAM_REAL32, 200.0),
        })

    def names(self) -> list[str]:
        return list(self.values)

    def get(self, name: str) -> float | int:
        return self.values[name][1]

    def set(self, name: str, value: float | int) -> bool:
        if name not in self.values:
            return False
        ptype, _ = self.values[name]
        if ptype == PARAM_INT32:
            value = int(value)
        elif not math.isfinite(float(value)):
            return False
        self.values[name] = (ptype, value)
        self.version += 1
        return True

    def wire_value(self, name: str) -> tuple[float, int]:
        """(param_value float field, param_type): INT32 copied byte for byte, as PX4 does."""
        ptype, value = self.values[name]
        if ptype == PARAM_INT32:
            return struct.unpack("<f", struct.pack("<i", int(value)))[0], ptype
        return float(value), ptype


class Commander:
    def __init__(self, params: Px4Params) -> None:
        self.detector = LandDetector(self._detector_params(params), float(params.get("MPC_THR_HOVER")))
        self._params_version = params.version
        self.params = params
        self.armed = False
        self.terminated = False
        # PX4 v1.16 SITL without RC boots showing Hold (4.3), not Position (tests/sim/fixtures/, the ACK matrix)
        self.user_mode = NavState.AUTO_LOITER
        self._after_disarm_mode = NavState.AUTO_LOITER
        self.failsafe: NavState | None = None
        self.last_setpoint_s = -math.inf
        self.armed_at_s = -math.inf
        self.took_off = False
        self.on_ground = True
        self.landed = True
        self._landed_since_s = 0.0
        self.events: list[tuple[float, str]] = []

    # --- derived state -------------------------------------------------------------
    @property
    def nav_state(self) -> NavState:
        if self.terminated:
            return NavState.TERMINATION
        return self.failsafe if self.failsafe is not None else self.user_mode

    def setpoint_fresh(self, now_s: float) -> bool:
        return now_s - self.last_setpoint_s < float(self.params.get("COM_OF_LOSS_T"))

    def control(self) -> Control:
        if self.terminated or not self.armed:
            return Control.OFF
        nav = self.nav_state
        if nav is NavState.OFFBOARD:
            return Control.OFFBOARD
        if nav is NavState.AUTO_LAND:
            return Control.LAND
        if self.landed:
            return Control.IDLE
        return Control.HOLD  # Hold, and Position mode without RC sticks

    # --- inputs --------------------------------------------------------------------
    def _event(self, now_s: float, text: str) -> None:
        self.events.append((now_s, text))

    def on_setpoint(self, now_s: float) -> None:
        self.last_setpoint_s = now_s

    def arm(self, now_s: float, *, force: bool) -> int:
        if self.armed:
            return ACCEPTED
        if self.terminated:
            self._event(now_s, "arming denied: flight terminated")
            return TEMPORARILY_REJECTED
        if not force:
            nav = self.nav_state
            reason = None
            if not self.landed:
                reason = "not landed"
            elif nav in PREVENTS_ARMING:
                reason = f"mode {nav.value} prevents arming"
            elif nav is NavState.OFFBOARD and not self.setpoint_fresh(now_s):
                reason = "no offboard setpoint stream"
            elif nav is NavState.POSCTL:
                reason = "no manual control (RC) for Position mode"
            if reason:
                self._event(now_s, f"arming denied: {reason}")
                return TEMPORARILY_REJECTED
        self.armed = True
        self.armed_at_s = now_s
        self.took_off = False
        self._event(now_s, "armed" + (" (forced)" if force else ""))
        return ACCEPTED

    def disarm(self, now_s: float, *, force: bool, reason: str = "command") -> int:
        if not self.armed:
            return ACCEPTED
        if not force and not (self.landed or self.detector.maybe_landed):
            self._event(now_s, "disarming denied: not landed")
            return TEMPORARILY_REJECTED
        self.armed = False
        self.failsafe = None
        self.took_off = False
        if not self.terminated:
            self.user_mode = self._after_disarm_mode
        self._event(now_s, f"disarmed ({reason})")
        return ACCEPTED

    def set_mode(self, now_s: float, nav: NavState) -> int:
        if self.terminated:
            return TEMPORARILY_REJECTED
        if self.armed and nav is NavState.OFFBOARD and not self.setpoint_fresh(now_s):
            self._event(now_s, "mode change to OFFBOARD denied: no setpoint stream")
            return TEMPORARILY_REJECTED
        self.user_mode = nav
        if nav not in PREVENTS_ARMING:
            self._after_disarm_mode = nav
        if self.failsafe is not None:
            self._event(now_s, f"failsafe {self.failsafe.value} cleared by mode change")
        self.failsafe = None
        self._event(now_s, f"mode {nav.value}")
        return ACCEPTED

    def land(self, now_s: float) -> int:
        return self.set_mode(now_s, NavState.AUTO_LAND)

    def terminate(self, now_s: float) -> int:
        if not self.terminated:
            self.terminated = True
            self.armed = False
            self.failsafe = None
            self._event(now_s, "flight termination")
        return ACCEPTED

    # --- periodic ------------------------------------------------------------------
    @staticmethod
    def _detector_params(p: Px4Params) -> LandDetectorParams:
        return LandDetectorParams(trig_time_s=float(p.get("LNDMC_TRIG_TIME")),
                                  z_vel_max_mps=float(p.get("LNDMC_Z_VEL_MAX")),
                                  xy_vel_max_mps=float(p.get("LNDMC_XY_VEL_MAX")),
                                  rot_max_deg=float(p.get("LNDMC_ROT_MAX")), thr_min_norm=float(p.get("MPC_THR_MIN")),
                                  manthr_min_norm=float(p.get("MPC_MANTHR_MIN")))

    def climb_rate_control(self) -> bool:
        """PX4 controls the climb rate itself (its land detector's thresholds differ): Hold and Land."""
        return self.control() in (Control.HOLD, Control.LAND)

    def update(self, now_s: float, on_ground: bool, land: LandInputs) -> None:
        """``on_ground``: the physics' contact (for take-off); ``land``: what PX4's land detector sees."""
        self.on_ground = on_ground
        was_landed = self.landed
        if self.params.version != self._params_version:  # a PARAM_SET in flight changes the thresholds
            self._params_version = self.params.version
            self.detector.configure(self._detector_params(self.params), float(self.params.get("MPC_THR_HOVER")))
        self.landed = self.detector.update(now_s, land)
        if self.landed and not was_landed:
            self._landed_since_s = now_s
            self._event(now_s, "landed")
        if not on_ground and self.armed and not self.took_off:
            self.took_off = True
            self._event(now_s, "takeoff")
        if not self.armed:
            return
        p = self.params
        disarm_land_s = float(p.get("COM_DISARM_LAND"))  # < 0 disables it, as in PX4
        if self.took_off and self.landed and disarm_land_s >= 0 and now_s - self._landed_since_s >= disarm_land_s:
            self.disarm(now_s, force=True, reason="auto-disarm after landing")
            return
        if not self.took_off and self.landed and now_s - self.armed_at_s >= float(p.get("COM_DISARM_PRFLT")):
            self.disarm(now_s, force=True, reason="auto-disarm, no takeoff")
            return
        if self.user_mode is NavState.OFFBOARD and self.failsafe is None and \
                now_s - self.last_setpoint_s >= float(p.get("COM_OF_LOSS_T")) + OFFBOARD_FAILOVER_DELAY_S:
            self._offboard_lost(now_s)

    def _offboard_lost(self, now_s: float) -> None:
        action = int(self.params.get("COM_OBL_RC_ACT"))
        # 0-2 need RC sticks (absent in a swarm): PX4 falls back to Land; RTL is not modelled.
        if action == 5:
            self.failsafe = NavState.AUTO_LOITER
        elif action == 6:
            self._event(now_s, "offboard lost: terminate")
            self.terminate(now_s)
            return
        elif action == 7:
            self._event(now_s, "offboard lost: disarm")
            self.disarm(now_s, force=True, reason="offboard-loss failsafe")
            return
        else:
            self.failsafe = NavState.AUTO_LAND
        self._event(now_s, f"failsafe: offboard lost -> {self.failsafe.value}")
