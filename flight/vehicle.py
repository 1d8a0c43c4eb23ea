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
from flight.counting import worth_logging
from flight.ladder import Rung
from flight.landing import ContactProbe, Crawl, GroundContact, LandingConfig, LandStage, TouchdownDetector, spool_thrust
from flight.link import LandedState, Px4Link, mavlink, signing_problems, unsafe_params
from flight.mavlink_io import PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER
from flight.model import VEL as VEL_SLICE
from flight.neighbours import NeighbourMode, NeighbourState
from flight.position_fault import EstimateCheck, PositionFaultConfig, VelocityDescent
from flight.profile import NO_PROFILE
from flight.velocity_bias import VelocityBias

M = mavlink
log = logging.getLogger("swarmd.vehicle")
LANDING_SPEED_MARGIN_MPS = 0.15  # the landing plan's down-speed bound above its stage's speed (_landing_speed_cap)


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
    takeoff_tolerance_m: float = 0.2  # under the take-off altitude; any height above it counts (see _fly)
    takeoff_settle_mps: float = 0.3  # vertical speed under this: a re-plan from a fast climb overshoots the altitude
    state_fresh_s: float = 0.1  # a state estimate younger than this counts as present
    fence_tolerance_m: float = 0.3  # further outside the geofence than this is a breach: hold, then land
    fence_hold_s: float = 2.0  # how long the breach hold lasts before the landing
    # at take-off the estimate's height is re-referenced to the ground the vehicle stands on (the origin's d,
    # Px4Link.zero_down): PX4 SIH's EKF2 drifted 0.2-0.65 m on the pad before arming and the beacon carried it,
    # which put the 3-D error p99 over the 1.0 m budget in 12 of 48 flights; zeroed, 0 of 48 (docs/px4.md)
    zero_height_on_ground: bool = True
    # an estimate further than this off the ground on the pad is not drift but a wrong origin or a broken
    # estimator: the take-off is refused rather than the error folded into the frame
    zero_height_max_m: float = 1.5
    landing: LandingConfig = LandingConfig()
    position_fault: PositionFaultConfig = PositionFaultConfig()

    def __post_init__(self) -> None:
        if self.stream_before_offboard_s < 1.0:
            raise ValueError("session.stream_before_offboard_s must be >= 1.0 (PX4's requirement)")


@dataclass
class LandingProgress:
    """Where a landing stands (flight.landing's stages), for the session and its status."""

    stage: LandStage
    crawl: Crawl | None = None
    contact_s: float = 0.0
    contact_thrust_norm: float = 0.0
    disarm_sent_s: float = -math.inf
    blind: bool = False  # after a position fault: nothing the estimate says is used
    crawl_deadline_s: float = math.inf  # no contact by then: the last resort (LandingConfig.crawl_overtime_s)
    wind_tilt_deg: float = 0.0  # what the crawl's tilt bound grows by for a steady wind (_start_crawl)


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
        self.prof = NO_PROFILE  # flight.profile: the runner's, when it profiles (swarmd bench tick)
        self.phase = Phase.BOOT
        self.events: list[SessionEvent] = []
        self.preflight_problems: list[str] = []
        self._phase_since_s = 0.0
        self._ground_z: float | None = None
        self._takeoff_alt_m = 0.0
        self._target: np.ndarray | None = None
        self._landing: LandingProgress | None = None
        self._fence_breach_s: float | None = None
        self._touchdown = TouchdownDetector(cfg.landing)
        self._probe = ContactProbe(cfg.landing)
        self._ground = GroundContact(cfg.landing)
        self._ground_contacts = 0  # in this landing
        self.level_ticks = 0  # crawl ticks flown level on a ground contact (GroundContact), for status and tests
        self._px4_land_sent_s: float | None = None  # NAV_LAND handed to PX4 (last resort, or PX4 in charge)
        self._need_arm = False
        self._armed_ack = False
        self._hold_sent = False
        self.last_setpoint: Setpoint | None = None
        self.missed_ticks = 0
        self.fault_ticks = 0
        self.last_fault = ""
        self.on_time_ticks = 0
        self.fallback_ticks = 0
        # docs/design.md §9: an estimate that freezes or jumps (flight.position_fault)
        self.estimate_check = EstimateCheck(cfg.position_fault)
        self.velocity_bias = VelocityBias()  # the velocity's part its own position does not follow
        self._checked_stamp_s = -math.inf
        self._blind: VelocityDescent | None = None  # flying on the velocity alone after a position jump
        self._blind_yaw = 0.0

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
        if self.position_fault is not None:
            # even once landed and disarmed: where it came down is not known (the beacon is its last good sample),
            # so the others keep it as a lost vehicle's envelope, not a down one's small radius (a landing
            # neighbour put down 0.22 m from one that PX4 had landed 1 m from its last good sample)
            return NeighbourMode.POSITION_FAULT
        if self.link.link_up and not self.link.state.armed:
            return NeighbourMode.DOWN  # PX4 says disarmed: on the ground (or falling with motors off, estop)
        if self.phase is Phase.OBSERVE_ONLY:
            return NeighbourMode.OBSERVE_ONLY
        if self.phase is Phase.LANDING:
            return NeighbourMode.LANDING
        if self.phase in (Phase.TAKEOFF, Phase.FLYING):
            return self.ctrl.ladder.neighbour_mode()
        if self.phase is Phase.EXTERNAL:
            return NeighbourMode.FALLBACK
        return NeighbourMode.UNKNOWN

    @property
    def position_fault(self) -> str | None:
        """What the estimate check found in this flight (latched), or None."""
        return self.estimate_check.fault

    def beacon_state(self) -> tuple[float, np.ndarray, np.ndarray]:
        """(stamp, position, velocity) to beacon: the estimate, or after a position fault its last good sample
        with that sample's stamp, so that the neighbours see it age and give the vehicle a growing radius."""
        good = self.estimate_check.last_good
        if self.position_fault is not None and good is not None:
            return good.stamp_s, good.pos_ned_m, good.vel_ned_mps
        st = self.link.state
        return st.stamp_s, st.pos_ned_m, st.vel_ned_mps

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
        off_ground_m = self.link.cfg.origin_ned_m[2] - float(self.link.state.pos_ned_m[2])
        if self.cfg.zero_height_on_ground and abs(off_ground_m) > self.cfg.zero_height_max_m:
            self._event(now_s, "refused", f"takeoff refused: on the ground the estimate reads {off_ground_m:+.2f} m "
                        f"above the origin's ground (more than {self.cfg.zero_height_max_m:g} m: check "
                        "link.origin_ned_m's d and the estimator)")
            return False
        self._takeoff_alt_m = alt_m
        self.velocity_bias.reset()  # a new flight learns its own bias (nothing carried over from the last landing)
        self._go(now_s, Phase.STREAMING, f"takeoff to {alt_m:.1f} m requested")
        return True

    def goto(self, now_s: float, target_ned_m) -> bool:
        if self.phase not in (Phase.TAKEOFF, Phase.FLYING):
            self._event(now_s, "refused", f"goto refused in phase {self.phase.value}")
            return False
        if self._fence_breach_s is not None:
            return False  # the geofence failsafe holds, then lands: no new subgoals
        ok = self.ctrl.set_subgoal(target_ned_m, now_s, self.link.state.state_vector(), paced=True)
        if ok:
            self._target = np.clip(np.asarray(target_ned_m, dtype=float), self.ctrl.fence_lo, self.ctrl.fence_hi)
        return ok

    def hold(self, now_s: float) -> bool:
        if self.phase not in (Phase.TAKEOFF, Phase.FLYING):
            return False
        st = self.link.state
        v = st.vel_ned_mps
        stop = st.pos_ned_m + v * np.linalg.norm(v) / (2 * self.ctrl.cfg.brake_mps2)
        if self.phase is Phase.TAKEOFF and self._target is not None:
            # during the climb a hold stops the horizontal way, not the climb: the vehicle holds at its take-off
            # altitude, never a few centimetres over the ground. Held where it was, the take-off counted as done at
            # once: a silence hold 0.05 s into a climb declared a vehicle flying at -0.03 m, and it "flew" the
            # whole mission on the ground, its landing's contact never found (the lockstep harness, bursty loss)
            stop[2] = self._target[2]
        return self.goto(now_s, stop)

    def land(self, now_s: float) -> list[bytes]:
        """Land under our own control when flying (flight.landing); PX4's NAV_LAND when it is in charge.
        Idempotent: a landing in progress goes on."""
        if self.phase in (Phase.TAKEOFF, Phase.FLYING):
            self._begin_landing(now_s, "land requested")
            return []
        if self.phase in (Phase.EXTERNAL, Phase.OBSERVE_ONLY) and self.link.state.armed:
            return self._px4_land(now_s, "PX4 in charge")
        if self.phase in (Phase.STREAMING, Phase.OFFBOARD, Phase.ARMING):
            self._go(now_s, Phase.READY, "take-off aborted by a land request")
            if self.link.state.armed or self._armed_ack:
                self._armed_ack = False
                return [self.link.disarm(now_s)]  # still on the ground: the climb had not started
        return []

    def _px4_land(self, now_s: float, why: str) -> list[bytes]:
        self._px4_land_sent_s = now_s
        self._event(now_s, "command", f"MAV_CMD_NAV_LAND sent ({why})")
        return [self.link.land(now_s)]

    @property
    def landing_stage(self) -> LandStage | None:
        return self._landing.stage if self._landing is not None and self.phase is Phase.LANDING else None

    @property
    def px4_landing(self) -> bool:
        """PX4's own Land mode has been commanded by this session (beacons flag it non-cooperative)."""
        return self._px4_land_sent_s is not None

    def _landing_speed_cap(self) -> float:
        """The plan's down-speed bound while landing: the stage's speed plus a tracking margin. A bound at the
        stage's speed itself sits on the reference: the plan could never catch up from above, and at 20 Hz with
        the simulator's latency and noise that became a vertical limit cycle (+-0.5 m/s in a 0.2 m/s crawl,
        touchdowns 0.45-0.81 m/s for one vehicle, no neighbours; 0.29-0.46 m/s with the margin)."""
        if self.phase is not Phase.LANDING or self._landing is None:
            return math.inf
        lc = self.cfg.landing
        stage_speed = lc.crawl_speed_mps if self._landing.stage is LandStage.CRAWL else lc.descent_speed_mps
        return stage_speed + LANDING_SPEED_MARGIN_MPS

    def _ground_z_now(self) -> float:
        """The take-off point's NED z; where no take-off was flown (a taken-over vehicle), the present one."""
        return self._ground_z if self._ground_z is not None else float(self.link.state.pos_ned_m[2])

    def _begin_landing(self, now_s: float, why: str) -> None:
        st = self.link.state
        lc = self.cfg.landing
        ground = self._ground_z_now()
        self._touchdown.reset()
        self._ground_contacts = 0
        self.ctrl.descend_speed_mps = lc.crawl_speed_mps  # the ladder's braking descent crawls too
        self._go(now_s, Phase.LANDING, why)
        if st.pos_ned_m[2] >= lc.crawl_from_z(ground) - 0.05:
            self._start_crawl(now_s)
            return
        target = st.pos_ned_m.copy()
        target[2] = lc.crawl_from_z(ground)
        self._landing = LandingProgress(LandStage.DESCENT)
        self.ctrl.set_subgoal(target, now_s, st.state_vector(), v_max_mps=lc.descent_speed_mps)

    def _start_crawl(self, now_s: float) -> None:
        st = self.link.state
        lc = self.cfg.landing
        ground = self._ground_z_now()
        floor = lc.floor_z(ground)
        crawl = Crawl.plan(now_s, st.pos_ned_m, float(st.vel_ned_mps[2]), lc.crawl_speed_mps, floor)
        self.ctrl.set_reference(crawl)
        deadline = now_s + max(floor - float(st.pos_ned_m[2]), 0.0) / lc.crawl_speed_mps + lc.crawl_overtime_s
        # the crawl's tilt bound grows with the tilt a steady wind needs, past what gusts give (LandingConfig)
        d = self.ctrl.d_steady
        wind_tilt = max(0.0, math.degrees(math.atan2(math.hypot(float(d[0]), float(d[1])),
                                                     self.ctrl.af.gravity_mps2)) - lc.crawl_wind_tilt_free_deg)
        self._landing = LandingProgress(LandStage.CRAWL, crawl=crawl, crawl_deadline_s=deadline,
                                        wind_tilt_deg=wind_tilt)
        self._touchdown.reset()
        self._probe.reset()
        self._ground.reset()
        wind = f"; tilt bound {lc.crawl_tilt_max_deg + wind_tilt:.0f} deg for a steady wind" if wind_tilt > 0 else ""
        self._event(now_s, "landing", f"crawling down at {lc.crawl_speed_mps:g} m/s until the ground holds "
                                      f"the vehicle (the estimated height is not trusted){wind}")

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
        self.prof.mark("link")
        st = self.link.state
        ph = self.phase
        if ph is Phase.PREFLIGHT and (problems := signing_problems(self.link.counters, self.link.params_ready)):
            self.preflight_problems = problems
            self._go(now_s, Phase.PREFLIGHT_FAILED, problems[0])
        elif ph is Phase.PREFLIGHT and self.link.params_ready and self.link.streams_ready and self.state_fresh(now_s):
            self.preflight_problems = [f"PARAM_SET {n} = {dict(self.link.cfg.set_params)[n]:g} not taken by PX4 "
                                       f"(reads {self.link.params.get(n)})" for n in self.link.param_set_failed]
            self.preflight_problems += unsafe_params(self.link.params)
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
        # the velocity-bias observer runs from the take-off request on, so that it has learnt the bias on the ground
        # (PX4's vertical speed read 0.2-0.4 m/s off there) before the controller flies on it
        if ph in (Phase.STREAMING, Phase.OFFBOARD, Phase.ARMING, Phase.TAKEOFF, Phase.FLYING, Phase.LANDING) and \
                st.stamp_s != self._checked_stamp_s and \
                self.landing_stage not in (LandStage.SPOOL_DOWN, LandStage.ON_GROUND):
            self._checked_stamp_s = st.stamp_s
            self.velocity_bias.update(st.stamp_s, st.pos_ned_m, st.vel_ned_mps)
            if ph in (Phase.TAKEOFF, Phase.FLYING, Phase.LANDING) and self.estimate_check.update(
                    st.stamp_s, st.pos_ned_m, st.vel_ned_mps, sample_s=st.sample_s,
                    still_possible=self.landing_stage is LandStage.CRAWL):
                out += self._on_position_fault(now_s)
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
        elif ph is Phase.EXTERNAL and self._px4_land_sent_s is not None and st.armed and not st.landing and \
                now_s - self._px4_land_sent_s >= self.cfg.landing.land_command_retry_s:
            out += self._px4_land(now_s, f"vehicle still armed in mode {st.main_mode}/{st.sub_mode}")
        return out

    def _level_q(self) -> np.ndarray:
        return quat.from_euler(0.0, 0.0, self.ctrl.cfg.yaw_rad)

    def _start_takeoff(self, now_s: float) -> None:
        st = self.link.state
        self._armed_ack = False
        self.estimate_check.reset()
        self._blind = None
        self._landing = None
        if self.cfg.zero_height_on_ground:  # still on the ground, just armed (docs/flight.md#estimation)
            read_m = self.link.zero_down(self.link.cfg.origin_ned_m[2])
            self.velocity_bias.shift(np.array([0.0, 0.0, read_m]))  # z is down: reading +h above, the frame drops h
            st = self.link.state
            self._event(now_s, "estimate", f"height zeroed on the ground (the estimate read {read_m:+.2f} m)")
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
        L = self._landing if self.phase is Phase.LANDING else None
        if L is not None:
            if not st.armed:
                self._go(now_s, Phase.LANDED, "touched down and disarmed (HEARTBEAT)")
                return []
            if L.stage in (LandStage.SPOOL_DOWN, LandStage.ON_GROUND):
                return self._on_ground(now_s, L)
            if L.stage is LandStage.BLIND:
                return self._blind_step(now_s, L)
        sp, packet = self._control(now_s, swarm_now_s, neighbours, budget_s)
        self.last_setpoint = sp
        if sp.solved:
            self.on_time_ticks += 1
        else:
            self.fallback_ticks += 1
        if sp.rung is Rung.HOLD:
            if not self._hold_sent:
                self._hold_sent = True
                out = [self.link.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                         PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER, now_s=now_s)]
                self._go(now_s, Phase.EXTERNAL, "state estimate stale: PX4 Hold commanded")
                return out
            return []
        if sp.rung is Rung.LANDING and self.phase is not Phase.LANDING:
            self._begin_landing(now_s, "failure ladder: landing")
            L = self._landing
        out = [packet]
        if L is None:
            self._check_fence(now_s)
        if L is not None:
            out += self._landing_step(now_s, L, sp, neighbours, swarm_now_s)
        elif self.phase is Phase.TAKEOFF and self._target is not None and \
                float(st.pos_ned_m[2] - self._target[2]) <= self.cfg.takeoff_tolerance_m and \
                abs(float(st.vel_ned_mps[2])) <= self.cfg.takeoff_settle_mps:
            # judged on the height alone, and at or above the take-off altitude: a barrier can hold the vehicle
            # off its take-off point (a neighbour hovering beside it) or above it for good, and only a flying
            # vehicle gets the mission's subgoals. With beacons 0.6 s late, neighbours' radii grew to ~4 m
            # against spawn points ~3 m apart; the only way out was up, and vehicles hovered 4-7 m above their
            # take-off altitude in `takeoff` for the whole mission (px4-sih, beacon-delay, circle, seed 11)
            self._go(now_s, Phase.FLYING, f"at {-st.pos_ned_m[2] + (self._ground_z or 0.0):.2f} m")
        return out

    def _check_fence(self, now_s: float) -> None:
        """docs/design.md §9: outside the geofence (beyond the tolerance) is a failsafe: hold, then land."""
        p = self.link.state.pos_ned_m
        tol = self.cfg.fence_tolerance_m
        outside = bool(np.any(p < self.ctrl.fence_lo - tol) or np.any(p > self.ctrl.fence_hi + tol))
        if self._fence_breach_s is None:
            if outside:
                self._fence_breach_s = now_s
                self._event(now_s, "geofence", f"outside the geofence at {np.round(p, 2).tolist()}: holding "
                                               f"{self.cfg.fence_hold_s:g} s, then landing")
                v = self.link.state.vel_ned_mps
                stop = p + v * np.linalg.norm(v) / (2 * self.ctrl.cfg.brake_mps2)
                self.ctrl.set_subgoal(stop, now_s, self.link.state.state_vector())  # clipped into the fence
        elif now_s - self._fence_breach_s >= self.cfg.fence_hold_s:
            self._begin_landing(now_s, "geofence breach")

    def _control(self, now_s: float, swarm_now_s: float, neighbours: dict[int, NeighbourState],
                 budget_s: float) -> tuple[Setpoint, bytes]:
        """The controller's tick and its encoded setpoint. An exception, or a setpoint the link refuses to
        encode (non-finite, thrust outside [0, 1]), is a fault (docs/design.md §9): counted, logged with its cause,
        shown in status, and the ladder's fallback flies this tick."""
        st = self.link.state
        try:
            self.ctrl.own_pos_std_m = st.pos_std_m
            # a landing descends on purpose (and its thrust must fall to idle at touchdown): no sink limit there
            self.ctrl.sink_limit_on = self.phase is not Phase.LANDING
            # and no faster than its stage's speed: a barrier against a neighbour above once drove a landing vehicle
            # down at 2.3 m/s into the ground (beacons 0.6 s late, the lockstep harness); it must make way sideways.
            # The barriers stay 3-D while landing. With that bound, a neighbour above can no longer drive the vehicle
            # down, and planar ones (vertical cylinders) pushed every vehicle of a landing cluster sideways away from
            # neighbours metres above or below it. It bought the sideways push with thrust, climbing 8 m in the
            # descent, and with beacons 0.6 s late it swung at 2-5 m/s (docs/flight.md#landing-neighbours)
            self.ctrl.v_down_max_mps = self._landing_speed_cap()
            # near the ground (the crawl) a tilt sheds lift the vehicle has no height to lose (one tilted 30-40 deg
            # to make way 0.3 m up hit the ground at 1.2 m/s)
            crawling = self.phase is Phase.LANDING and self._landing is not None and \
                self._landing.stage is LandStage.CRAWL
            self.ctrl.tilt_max_deg = self.cfg.landing.crawl_tilt_max_deg + self._landing.wind_tilt_deg \
                if crawling else math.inf
            self.ctrl.v_planar_max_mps = self.cfg.landing.crawl_planar_speed_mps if crawling else math.inf
            self.ctrl.v_up_max_mps = self.cfg.landing.crawl_climb_max_mps if crawling else math.inf
            self.ctrl.vertical_thrust_cap_norm = self._probe.cap_norm if crawling else math.inf
            # standing on the ground, level: no tilt that moves nothing and winds the observer up (GroundContact),
            # unless a neighbour's barrier is near (a false contact in the air must still make way)
            self.ctrl.fly_level = crawling and self._ground.level and \
                self.ctrl.barrier_clearance_m(st.pos_ned_m) >= self.cfg.landing.ground_level_clearance_m
            if self.ctrl.fly_level:
                self.level_ticks += 1
            x = st.state_vector()
            # the controller flies on a velocity that agrees with the position (flight/velocity_bias.py). The speed
            # bounds act on it: the landing's (PX4's velocity ran 0.3-0.6 m/s off while its position stood still,
            # and the crawl flew sideways at up to 0.65 m/s to keep an estimated -0.4 m/s within +-0.25), and in
            # flight the sink limiter's and its envelope, which on a phantom sink raised the thrust: on the px4-sih
            # profile at 20 Hz vehicles strayed up to 0.75 m from their own estimated altitude and ten-drone
            # missions stopped completing (fig5 validation seeds 1000-1009: circle 0/10, zone 1/10; 6/10 and 7/10
            # on this velocity; mocap 9/10, 10/10 before and 10/10, 10/10 after)
            x[VEL_SLICE] = self.velocity_bias.corrected(st.vel_ned_mps)
            sp = self.ctrl.tick(now_s, x, st.stamp_s, neighbours, swarm_now_s, budget_s)
            return sp, self._send(now_s, sp)
        except Exception as e:  # SetpointError included: nothing escapes a control tick
            why = f"controller raised {e!r}"[:200]
        self.fault_ticks += 1
        self.last_fault = why
        if worth_logging(self.fault_ticks):
            self._event(now_s, "fault", f"{why} ({self.fault_ticks} fault ticks): failure ladder")
        sp = self.ctrl.fault_setpoint(now_s, st.state_vector())  # always sendable
        return sp, self._send(now_s, sp)

    def _send(self, now_s: float, sp: Setpoint) -> bytes:
        if sp.kind == "rates":
            return self.link.rates_setpoint(now_s, sp.rates_frd_radps, sp.thrust_norm)
        return self.link.attitude_setpoint(now_s, sp.q_nb, sp.thrust_norm)

    def _landing_step(self, now_s: float, L: LandingProgress, sp: Setpoint, neighbours: dict[int, NeighbourState],
                      swarm_now_s: float) -> list[bytes]:
        """Descent and crawl, flown by the controller: stage changes and the touchdown detector."""
        st = self.link.state
        lc = self.cfg.landing
        ground = self._ground_z_now()
        if L.stage is LandStage.DESCENT and (st.pos_ned_m[2] >= lc.crawl_from_z(ground) - 0.05
                                              or now_s >= self.ctrl.reference.end_s):
            self._start_crawl(now_s)
            return []
        at_floor = L.stage is LandStage.CRAWL and L.crawl is not None and L.crawl.reached_floor(now_s) and \
            st.pos_ned_m[2] >= L.crawl.floor_z_ned_m - 0.1
        overtime = L.stage is LandStage.CRAWL and now_s >= L.crawl_deadline_s
        if at_floor or overtime:
            # below every ground the budget allows, or crawling far longer than the way down takes, and still not
            # found supported: hover, then PX4's Land (which lands and disarms by its own detector)
            self._landing = LandingProgress(LandStage.HANDOVER)
            v = st.vel_ned_mps
            self.ctrl.set_subgoal(st.pos_ned_m + v * np.linalg.norm(v) / (2 * self.ctrl.cfg.brake_mps2), now_s,
                                  st.state_vector())
            why = "down to the floor of the crawl" if at_floor else \
                f"after crawling {lc.crawl_overtime_s:g} s longer than the way to its floor takes"
            self._event(now_s, "landing", f"no ground contact {why} ({self._touchdown.why_not()}): braking to a "
                                          f"hover to hand over to PX4's Land")
            return []
        if L.stage is LandStage.HANDOVER:
            return self._maybe_hand_over(now_s, neighbours, swarm_now_s)
        if L.stage is LandStage.CRAWL and L.crawl is not None:
            held = L.crawl.leashed(now_s, float(st.pos_ned_m[2]), lc.crawl_leash_m)
            if held is not L.crawl:
                L.crawl = held
                self.ctrl.set_reference(held)
        p_ref, v_ref, _ = self.ctrl.reference.sample(now_s)
        v_est = self.velocity_bias.corrected(st.vel_ned_mps)  # what the controller flew on
        if L.stage is LandStage.CRAWL:
            z_b = quat.body_z_ned(sp.q_nb if sp.kind == "attitude" else st.q_nb)
            was = self._probe.engaged
            self._probe.update(now_s, float(p_ref[0][2] - st.pos_ned_m[2]),
                               float(v_est[2]), sp.thrust_norm * float(z_b[2]),
                               self.ctrl.hover_norm, self._ground.level_for_s(now_s))
            if self._probe.engaged and not was:
                lc = self.cfg.landing
                held = f"level on a ground contact for {lc.ground_probe_after_s:g} s" if \
                    self._ground.level_for_s(now_s) >= lc.ground_probe_after_s else \
                    f"held at the crawl's leash for {lc.probe_after_s:g} s"
                self._event(now_s, "landing", f"{held} at thrust {sp.thrust_norm:.2f} (hover "
                                              f"{self.ctrl.hover_norm:.2f}): lowering the thrust to find the ground")
        # asked to go down: the reference descends, or it waits below the estimate (at its floor, with the
        # estimate reading high on the ground: without this the contact was found only by the ladder, 50 s late)
        descending = (float(v_ref[0][2]) >= 0.6 * lc.crawl_speed_mps or sp.rung is Rung.LANDING
                      or (L.stage is LandStage.CRAWL and float(p_ref[0][2] - st.pos_ned_m[2]) >= lc.contact_lag_m))
        if L.stage is LandStage.CRAWL:
            was = self._ground.level
            if self._ground.update(now_s, v_est, sp.thrust_norm,
                                   self.ctrl.hover_norm, descending, z_ned_m=float(st.pos_ned_m[2]),
                                   judge_thrust=sp.rung is not Rung.LANDING) \
                    and not was:
                self._ground_contacts += 1
                if worth_logging(self._ground_contacts):
                    self._event(now_s, "landing", f"standing still at thrust {sp.thrust_norm:.2f} (hover "
                                                  f"{self.ctrl.hover_norm:.2f}) while asked down: ground contact, "
                                                  f"flying level ({self._ground_contacts} in this landing)")
        if self._touchdown.update(now_s, float(v_est[2]), sp.thrust_norm,
                                  self.ctrl.hover_norm, descending):
            self._landing = LandingProgress(LandStage.SPOOL_DOWN, contact_s=now_s,
                                            contact_thrust_norm=sp.thrust_norm)
            self._event(now_s, "landing", f"ground contact (v_down {st.vel_ned_mps[2]:+.2f} m/s at thrust "
                                          f"{sp.thrust_norm:.2f}, hover {self.ctrl.hover_norm:.2f}; estimated height "
                                          f"{ground - st.pos_ned_m[2]:+.2f} m): spooling down")
        return []

    def _maybe_hand_over(self, now_s: float, neighbours: dict[int, NeighbourState],
                         swarm_now_s: float) -> list[bytes]:
        st = self.link.state
        if np.linalg.norm(st.vel_ned_mps) > self.cfg.landing.handover_speed_mps:
            return []
        d_eff = self.ctrl.ecbf.d_eff_m
        for nb in neighbours.values():
            pred = np.asarray(nb.pos_ned_m) + np.asarray(nb.vel_ned_mps) * max(0.0, swarm_now_s - nb.stamp_s)
            if np.linalg.norm(pred - st.pos_ned_m) < d_eff:
                return []  # not clear of every neighbour: keep hovering (the NMPC keeps the barriers)
        self._go(now_s, Phase.EXTERNAL, "handing over to PX4's Land from a braked hover (last resort)")
        return self._px4_land(now_s, "last resort")

    def _on_position_fault(self, now_s: float) -> list[bytes]:
        """The estimate froze or jumped (flight.position_fault): the NMPC's loop closes on the position, so it
        stops. With the velocity still live, a velocity loop descends; without, PX4's Land takes over."""
        chk = self.estimate_check
        why = chk.velocity_fault or chk.fault
        self.fault_ticks += 1
        self.last_fault = f"position fault: {why}"[:200]
        if chk.velocity_ok:
            self._event(now_s, "position_fault", f"{why}: descending on the velocity alone; the beacon carries "
                                                 "the last good estimate, flagged")
            lc = self.cfg.landing
            self._blind = VelocityDescent(self.cfg.position_fault, chk.last_good, now_s, self._ground_z_now(),
                                          descent_speed_mps=lc.descent_speed_mps, crawl_speed_mps=lc.crawl_speed_mps,
                                          crawl_height_m=lc.vertical_budget_m + lc.crawl_margin_m,
                                          floor_depth_m=lc.vertical_budget_m + lc.floor_margin_m,
                                          tilt_accel_max_mps2=self.ctrl.tilt_accel_max_mps2)
            self._blind_yaw = float(quat.to_euler(self.link.state.q_nb)[2])  # the attitude is the IMU's
            self._touchdown.reset()
            self._go(now_s, Phase.LANDING, "position fault: velocity-only descent")
            self._landing = LandingProgress(LandStage.BLIND, blind=True)
            return []
        self._event(now_s, "position_fault", f"{why}: nothing in the estimate can close a loop; PX4's Land takes "
                                             "over (its own sensors); the beacon carries the last good estimate")
        self._blind = None
        self._go(now_s, Phase.EXTERNAL, "position fault: PX4's Land")
        return self._px4_land(now_s, "position fault")

    def _blind_step(self, now_s: float, L: LandingProgress) -> list[bytes]:
        st = self.link.state
        v = st.vel_ned_mps
        a = self._blind.step(now_s, v)
        sp = self.ctrl.accel_setpoint(a, v, self._blind_yaw, Rung.LANDING)
        self.last_setpoint = sp
        self.fallback_ticks += 1  # not a solved tick (docs/design.md §6)
        if self._blind.below_floor:
            self._go(now_s, Phase.EXTERNAL, "velocity-only descent below the floor without a contact: PX4's Land")
            return [self.link.attitude_setpoint(now_s, sp.q_nb, sp.thrust_norm)] + self._px4_land(now_s, "no contact")
        # with no position held, a vehicle stalled in an updraft drifts sideways; one on the ground does not:
        # the contact needs the whole velocity still, not just its vertical part
        if self._touchdown.update(now_s, float(np.linalg.norm(v)), sp.thrust_norm, self.ctrl.hover_norm,
                                  self._blind.crawling):
            self._landing = LandingProgress(LandStage.SPOOL_DOWN, contact_s=now_s, contact_thrust_norm=sp.thrust_norm,
                                            blind=True)
            self._event(now_s, "landing", f"ground contact (v_down {v[2]:+.2f} m/s at thrust {sp.thrust_norm:.2f}) "
                                          "in the velocity-only descent: spooling down")
        return [self.link.attitude_setpoint(now_s, sp.q_nb, sp.thrust_norm)]

    def _on_ground(self, now_s: float, L: LandingProgress) -> list[bytes]:
        """Contact detected: idle thrust, level, streaming, until PX4 reports landed and disarm is confirmed."""
        st = self.link.state
        lc = self.cfg.landing
        if st.vel_ned_mps[2] > lc.fall_speed_mps:
            self._event(now_s, "landing", f"sinking at {st.vel_ned_mps[2]:.2f} m/s after the contact: not on the "
                                          "ground, " + ("descending again" if L.blind else "crawling again"))
            if L.blind:
                self._landing = LandingProgress(LandStage.BLIND, blind=True)
                self._touchdown.reset()
            else:
                self._start_crawl(now_s)
            return []
        t = now_s - L.contact_s
        thrust = spool_thrust(t, L.contact_thrust_norm, lc)
        if L.stage is LandStage.SPOOL_DOWN and t >= lc.spool_down_s:
            L.stage = LandStage.ON_GROUND
            self._event(now_s, "landing", f"idle thrust {thrust:.2f}: waiting for PX4's land detector")
        out = [self.link.attitude_setpoint(now_s, self._level_q_now(), thrust)]
        if st.landed is LandedState.ON_GROUND:
            if now_s - L.disarm_sent_s >= lc.disarm_retry_s:
                if L.disarm_sent_s > -math.inf:
                    self._event(now_s, "landing", "still armed on the ground: disarm sent again")
                L.disarm_sent_s = now_s
                out.append(self.link.disarm(now_s))
        elif t >= lc.px4_confirm_s:
            self._go(now_s, Phase.EXTERNAL, f"PX4 reports no landing {t:.1f} s after ground contact: PX4's Land "
                                            "takes over on the ground")
            out += self._px4_land(now_s, "landing not confirmed by PX4")
        return out

    def _level_q_now(self) -> np.ndarray:
        return quat.from_euler(0.0, 0.0, quat.to_euler(self.link.state.q_nb)[2])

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
