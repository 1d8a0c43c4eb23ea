"""One vehicle's flight session, sans-I/O: PX4 link + controller + the offboard lifecycle.

boot -> link up -> preflight (streams set, parameters read and checked) -> ready ->
streaming (>= 1 s of setpoints at the tick rate) -> offboard -> armed -> takeoff -> flying
-> landing -> landed. A vehicle found armed and in the air at link-up is *observe-only*:
nothing is sent to it but the heartbeat until :meth:`take_control` is called explicitly.
The session never re-arms or re-enters OFFBOARD in the air on its own: when PX4 leaves
OFFBOARD (failsafe, pilot), the session goes to ``external`` and stays there.
"""

from __future__ import annotations

import enum
import logging
import math
from dataclasses import dataclass

import numpy as np

from flight import quaternion as quat
from flight.controller import FlightController, Setpoint
from flight.ladder import Rung
from flight.link import LandedState, Px4Link, mavlink, unsafe_params
from flight.mavlink_io import PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER
from flight.neighbours import NeighbourMode, NeighbourState

M = mavlink
log = logging.getLogger("swarmd.vehicle")


class Phase(enum.Enum):
    BOOT = "boot"
    PREFLIGHT = "preflight"
    PREFLIGHT_FAILED = "preflight_failed"
    READY = "ready"
    STREAMING = "streaming"
    OFFBOARD = "offboard"
    ARMING = "arming"
    TAKEOFF = "takeoff"
    FLYING = "flying"
    LANDING = "landing"
    LANDED = "landed"
    OBSERVE_ONLY = "observe_only"
    EXTERNAL = "external"  # PX4 is flying the vehicle (Hold/Land failsafe, pilot); we only watch
    ESTOP = "estop"


@dataclass(frozen=True)
class SessionConfig:
    stream_before_offboard_s: float = 1.2  # PX4 needs >= 1 s of setpoints before OFFBOARD
    takeoff_tolerance_m: float = 0.2
    takeoff_settle_mps: float = 0.3  # and slower than this: a re-plan from a fast climb overshoots the altitude
    land_below_ground_m: float = 0.3  # the landing reference ends this far below the takeoff point
    touchdown_alt_m: float = 0.15  # below this height a landing vehicle sinks at 0.6 hover thrust
    state_fresh_s: float = 0.1  # a state estimate younger than this counts as present

    def __post_init__(self) -> None:
        if self.stream_before_offboard_s < 1.0:
            raise ValueError("session.stream_before_offboard_s must be >= 1.0 (PX4's requirement)")


@dataclass(frozen=True)
class SessionEvent:
    t_s: float
    kind: str
    text: str


class FlightSession:
    def __init__(self, link: Px4Link, controller: FlightController, cfg: SessionConfig = SessionConfig()) -> None:
        self.link = link
        self.ctrl = controller
        self.cfg = cfg
        self.phase = Phase.BOOT
        self.events: list[SessionEvent] = []
        self.preflight_problems: list[str] = []
        self._phase_since_s = 0.0
        self._ground_z: float | None = None
        self._takeoff_alt_m = 0.0
        self._target: np.ndarray | None = None
        self._disarm_sent = False
        self._need_arm = False
        self._armed_ack = False
        self._hold_sent = False
        self.last_setpoint: Setpoint | None = None
        self.missed_ticks = 0
        self.on_time_ticks = 0
        self.fallback_ticks = 0

    # --- helpers ----------------------------------------------------------------------
    def _event(self, now_s: float, kind: str, text: str) -> None:
        self.events.append(SessionEvent(now_s, kind, text))
        log.info("vehicle %d: %s: %s", self.link.cfg.sysid, kind, text)

    def _go(self, now_s: float, phase: Phase, why: str = "") -> None:
        if phase is not self.phase:
            self._event(now_s, "phase", f"{self.phase.value} -> {phase.value}" + (f" ({why})" if why else ""))
            self.phase = phase
            self._phase_since_s = now_s

    def take_events(self) -> list[SessionEvent]:
        out, self.events = self.events, []
        for e in self.ctrl.events:
            out.append(SessionEvent(e.t_s, e.kind, e.text))
        self.ctrl.events.clear()
        return out

    @property
    def state(self):
        return self.link.state

    def state_fresh(self, now_s: float) -> bool:
        return now_s - self.link.state.stamp_s <= self.cfg.state_fresh_s

    def neighbour_mode(self) -> NeighbourMode:
        if self.phase is Phase.OBSERVE_ONLY:
            return NeighbourMode.OBSERVE_ONLY
        if self.phase in (Phase.LANDING, Phase.LANDED):
            return NeighbourMode.LANDING
        if self.phase in (Phase.TAKEOFF, Phase.FLYING):
            return self.ctrl.ladder.neighbour_mode()
        if self.phase is Phase.EXTERNAL:
            return NeighbourMode.FALLBACK
        return NeighbourMode.UNKNOWN

    @property
    def ready(self) -> bool:
        return self.phase is Phase.READY

    @property
    def flying(self) -> bool:
        return self.phase in (Phase.TAKEOFF, Phase.FLYING)

    # --- commands from the caller -------------------------------------------------------------
    def takeoff(self, now_s: float, alt_m: float) -> bool:
        if self.phase is not Phase.READY:
            self._event(now_s, "refused", f"takeoff refused in phase {self.phase.value}")
            return False
        if not 0.5 <= alt_m <= 120.0:
            self._event(now_s, "refused", f"takeoff altitude {alt_m} m outside [0.5, 120] m")
            return False
        self._takeoff_alt_m = alt_m
        self._go(now_s, Phase.STREAMING, f"takeoff to {alt_m:.1f} m requested")
        return True

    def goto(self, now_s: float, target_ned_m) -> bool:
        if self.phase not in (Phase.TAKEOFF, Phase.FLYING):
            self._event(now_s, "refused", f"goto refused in phase {self.phase.value}")
            return False
        ok = self.ctrl.set_subgoal(target_ned_m, now_s, self.link.state.state_vector())
        if ok:
            self._target = np.clip(np.asarray(target_ned_m, dtype=float), self.ctrl.fence_lo, self.ctrl.fence_hi)
        return ok

    def hold(self, now_s: float) -> bool:
        if self.phase not in (Phase.TAKEOFF, Phase.FLYING):
            return False
        st = self.link.state
        v = st.vel_ned_mps
        stop = st.pos_ned_m + v * np.linalg.norm(v) / (2 * self.ctrl.cfg.brake_mps2)
        return self.goto(now_s, stop)

    def land(self, now_s: float) -> list[bytes]:
        """Land under our own control when flying; PX4's NAV_LAND when it is in charge."""
        if self.phase in (Phase.TAKEOFF, Phase.FLYING):
            ground = self._ground_z if self._ground_z is not None else self.link.state.pos_ned_m[2]
            target = self.link.state.pos_ned_m.copy()
            target[2] = ground + self.cfg.land_below_ground_m
            self.ctrl.set_subgoal(target, now_s, self.link.state.state_vector(), v_max_mps=self.ctrl.cfg.land_speed_mps)
            self._go(now_s, Phase.LANDING, "land requested")
            return []
        if self.phase in (Phase.EXTERNAL, Phase.OBSERVE_ONLY) and self.link.state.armed:
            self._event(now_s, "command", "MAV_CMD_NAV_LAND sent (PX4 in charge)")
            return [self.link.land(now_s)]
        return []

    def estop(self, now_s: float) -> list[bytes]:
        self._go(now_s, Phase.ESTOP, "emergency stop")
        return [self.link.terminate(now_s)]

    def take_control(self, now_s: float) -> bool:
        """Explicitly take over an observe-only vehicle that is flying in OFFBOARD-capable state."""
        if self.phase is not Phase.OBSERVE_ONLY:
            return False
        self._go(now_s, Phase.READY, "explicit take-control")
        return True

    # --- bytes in ---------------------------------------------------------------------------
    def receive(self, data: bytes, now_s: float, *, stream: bool = False) -> None:
        for ev in self.link.receive(data, now_s, stream=stream):
            self._on_link_event(ev, now_s)

    def _on_link_event(self, ev, now_s: float) -> None:
        if ev.kind == "heartbeat_up" and self.phase is Phase.BOOT:
            st = self.link.state
            if st.armed:
                self._go(now_s, Phase.OBSERVE_ONLY, "vehicle already armed at link-up: observe only")
            else:
                self._go(now_s, Phase.PREFLIGHT, "link up")
        elif ev.kind == "command_result":
            cmd, result = ev.detail["command"], ev.detail["result"]
            ok = result == M.MAV_RESULT_ACCEPTED
            self._event(now_s, "command", f"command {cmd} -> result {result}")
            if cmd == M.MAV_CMD_DO_SET_MODE and self.phase is Phase.OFFBOARD:
                if ok:
                    self._need_arm = True
                    self._go(now_s, Phase.ARMING, "OFFBOARD accepted")
                else:
                    self._go(now_s, Phase.READY, f"OFFBOARD refused ({result})")
            elif cmd == M.MAV_CMD_COMPONENT_ARM_DISARM and self.phase is Phase.ARMING:
                if ok:
                    self._armed_ack = True  # HEARTBEAT confirms it within a second; the ACK is enough to climb
                else:
                    self._go(now_s, Phase.READY, f"arming refused ({result})")
        elif ev.kind == "command_timeout":
            self._event(now_s, "command_timeout", f"command {ev.detail['command']} not acknowledged")
            if self.phase in (Phase.OFFBOARD, Phase.ARMING):
                self._go(now_s, Phase.READY, "no acknowledgement")
        elif ev.kind == "link_lost":
            self._event(now_s, "link_lost", f"no heartbeat for {ev.detail['silent_s']:.1f} s")

    # --- the tick -----------------------------------------------------------------------------
    def tick(self, now_s: float, swarm_now_s: float, neighbours: dict[int, NeighbourState],
             budget_s: float = math.inf) -> list[bytes]:
        out = self.link.poll(now_s)
        for ev in self.link.events():
            self._on_link_event(ev, now_s)
        st = self.link.state
        ph = self.phase
        if ph is Phase.PREFLIGHT and self.link.params_ready and self.link.streams_ready and self.state_fresh(now_s):
            self.preflight_problems = unsafe_params(self.link.params)
            if self.preflight_problems:
                self._go(now_s, Phase.PREFLIGHT_FAILED, "; ".join(self.preflight_problems))
            else:
                hover = self.link.params.get("MPC_THR_HOVER")
                if hover:
                    self.ctrl.set_hover_thrust(float(hover))
                self._go(now_s, Phase.READY, "preflight passed")
        if ph in (Phase.TAKEOFF, Phase.FLYING, Phase.LANDING) and st.armed and not st.offboard:
            self._go(now_s, Phase.EXTERNAL, f"PX4 left OFFBOARD (mode {st.main_mode}/{st.sub_mode}); not retaking")
            ph = self.phase
        if ph in (Phase.STREAMING, Phase.OFFBOARD, Phase.ARMING):
            out.append(self.link.attitude_setpoint(now_s, self._level_q(), 0.0))
            if ph is Phase.STREAMING and now_s - self._phase_since_s >= self.cfg.stream_before_offboard_s:
                out.append(self.link.set_offboard(now_s))
                self._go(now_s, Phase.OFFBOARD)
            elif ph is Phase.ARMING:
                if self._need_arm:
                    self._need_arm = False
                    out.append(self.link.arm(now_s))
                if (st.armed or self._armed_ack) and st.offboard:
                    self._start_takeoff(now_s)
                elif now_s - self._phase_since_s > 5.0:
                    self._go(now_s, Phase.READY, "not armed within 5 s")
        elif ph in (Phase.TAKEOFF, Phase.FLYING, Phase.LANDING):
            out += self._fly(now_s, swarm_now_s, neighbours, budget_s)
        return out

    def _level_q(self) -> np.ndarray:
        return quat.from_euler(0.0, 0.0, self.ctrl.cfg.yaw_rad)

    def _start_takeoff(self, now_s: float) -> None:
        st = self.link.state
        self._armed_ack = False
        self._ground_z = float(st.pos_ned_m[2])
        self.ctrl.reset()
        target = st.pos_ned_m.copy()
        target[2] = self._ground_z - self._takeoff_alt_m
        self.ctrl.set_subgoal(target, now_s, st.state_vector())
        self._target = target
        self._go(now_s, Phase.TAKEOFF, f"armed in OFFBOARD; climbing to {self._takeoff_alt_m:.1f} m")

    def _fly(self, now_s: float, swarm_now_s: float, neighbours: dict[int, NeighbourState],
             budget_s: float) -> list[bytes]:
        st = self.link.state
        out: list[bytes] = []
        if self.phase is Phase.LANDING and (st.landed is LandedState.ON_GROUND or not st.armed):
            if st.armed and not self._disarm_sent:
                out.append(self.link.disarm(now_s))
                self._disarm_sent = True
            out.append(self.link.attitude_setpoint(now_s, self._level_q(), 0.0))
            if not st.armed:
                self._go(now_s, Phase.LANDED, "touched down and disarmed")
            return out
        if self.phase is Phase.LANDING and self._ground_z is not None and \
                st.pos_ned_m[2] > self._ground_z - self.cfg.touchdown_alt_m:
            # the last few centimetres: level, a little under hover thrust, until PX4 detects the ground
            # (an NMPC pushing towards a target below the ground would cut the motors to zero on touchdown)
            out.append(self.link.attitude_setpoint(now_s, self._level_q(), 0.6 * self.ctrl.hover_norm))
            return out
        sp = self.ctrl.tick(now_s, st.state_vector(), st.stamp_s, neighbours, swarm_now_s, budget_s)
        self.last_setpoint = sp
        if sp.solved:
            self.on_time_ticks += 1
        else:
            self.fallback_ticks += 1
        if sp.rung is Rung.HOLD:
            if not self._hold_sent:
                self._hold_sent = True
                out.append(self.link.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                             PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER, now_s=now_s))
                self._go(now_s, Phase.EXTERNAL, "state estimate stale: PX4 Hold commanded")
            return out
        if sp.rung is Rung.LANDING and self.phase is not Phase.LANDING:
            self._go(now_s, Phase.LANDING, "failure ladder: landing")
        if sp.kind == "rates":
            out.append(self.link.rates_setpoint(now_s, sp.rates_frd_radps, sp.thrust_norm))
        else:
            out.append(self.link.attitude_setpoint(now_s, sp.q_nb, sp.thrust_norm))
        if self.phase is Phase.TAKEOFF and self._target is not None and \
                np.linalg.norm(st.pos_ned_m - self._target) <= self.cfg.takeoff_tolerance_m and \
                np.linalg.norm(st.vel_ned_mps) <= self.cfg.takeoff_settle_mps:
            self._go(now_s, Phase.FLYING, f"at {-st.pos_ned_m[2] + (self._ground_z or 0.0):.2f} m")
        return out

    @property
    def ground_z_ned_m(self) -> float | None:
        """NED z of the take-off point (None before the first take-off)."""
        return self._ground_z

    @property
    def target_ned_m(self) -> np.ndarray | None:
        return self._target

    def position_error_m(self) -> float:
        if self._target is None:
            return math.nan
        return float(np.linalg.norm(self.link.state.pos_ned_m - self._target))
