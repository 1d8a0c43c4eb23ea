"""One vehicle's control step, sans-I/O: reference, neighbours, ECBF-NMPC, failure ladder, setpoint.

:meth:`FlightController.tick` takes the newest vehicle state, the neighbours, the local
monotonic time and the swarm-clock time, and returns the attitude (or body-rate) and
normalized-thrust setpoint to send, the ladder rung and the events of this tick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from flight import check_rate_hz
from flight import quaternion as quat
from flight.airframe import SIH_QUADX, Airframe
from flight.braking import closing_allowance_mps, min_max_closing_accel
from flight.ladder import FailureLadder, LadderConfig, Rung
from flight.model import POS, QUAT, RATE, VEL
from flight.neighbours import NeighbourMode, NeighbourState
from flight.nmpc import LANDING_RAMP_MPS2, EcbfNmpc, NmpcConfig, NmpcResult
from flight.profile import NO_PROFILE
from flight.reference import MinJerk
from flight.safety import SafetyConfig, design, keep_out, right_hand_offset, safety_set

DISTURBANCE_SLOW_S = 1.0  # the low-pass that separates a persistent disturbance from the observer's transients
# and the one that separates a steady wind from gusts (the simulator's: 2 s correlated), for the crawl's tilt bound
DISTURBANCE_STEADY_S = 10.0


# the largest velocity correction per tick, 2 w dt, the observer runs at: up to 1 both poles of its discrete update
# stay real and positive (no ringing); 0.8 was chosen on 20 validation runs (0.5 slowed the zone by 5.9 s)
OBSERVER_SANE_GAIN = 0.8
# a lost neighbour's envelope (its predicted stop, radius grown to its cap) may not be keepable, most of all for a
# vehicle already inside it when the neighbour went silent; the stage's one slack then relaxes every row it is in,
# the live neighbours' too. Its rows take the slack this many times over, so keeping clear of a live neighbour
# stays the expensive part (a partition run had two vehicles on the same side meet at 0.13 m; with 10, a kill run
# squeezed between a live neighbour and the dead one's edge came to 0.50 m, with 100 to 0.52 m on its seed)
LOST_SLACK_SCALE = 100.0
# a state older than this is not a slow link's, even if its beacons arrive (they carry a stale estimate): lost
LATE_MAX_S = 1.0
# how fast the pace (docs/flight.md#pace) may come back up once the neighbours' states are fresh again, per second
PACE_RECOVER_PER_S = 1.0
# a live neighbour's radius (d_eff + its age margin) falls no faster than this: the age is a sawtooth (it grows
# until the next beacon lands), and a radius that followed it (1.68 -> 2.01 m each beacon at 0.6 s late) made the
# barrier jerk a vehicle between three neighbours to 4 m/s, into one of them (docs/flight.md#pace)
RADIUS_RELEASE_MPS = 0.5
AT_REST_SPEED_MPS = 0.3  # a non-cooperating neighbour slower than this is a static obstacle for the reference


@dataclass(frozen=True)
class ControllerConfig:
    output: Literal["attitude", "rates"] = "attitude"
    rate_hz: float = 100.0  # control rate; the ECBF design pays one period of setpoint hold
    lookahead_s: float = 0.2  # the setpoint is the prediction this far ahead (PX4's loops lag it)
    v_max_mps: float = 2.0
    a_ref_mps2: float = 3.0
    t_min_s: float = 0.5
    yaw_rad: float = 0.0
    hover_thrust_norm: float = 0.0  # 0: the airframe's (or PX4's MPC_THR_HOVER once read)
    observer_bandwidth_radps: float = 14.0  # at rates where that is sane; see observer_bandwidth_radps_at_rate
    disturbance_max_mps2: float = 5.0
    filter_velocity: bool = True
    telemetry_latency_s: float = 0.0  # added to the state's age for the forward prediction
    fence_lo_ned_m: tuple[float, float, float] = (-1e3, -1e3, -120.0)
    fence_hi_ned_m: tuple[float, float, float] = (1e3, 1e3, 1e3)
    future_stamp_tolerance_s: float = 0.05  # a neighbour stamped further ahead than this is rejected
    # a neighbour state older than this is *lost*: kept as an obstacle with full responsibility, predicted as
    # PX4's offboard-loss Hold flies it, with a radius growing with its age (capped), never dropped for its age
    neighbour_stale_s: float = 0.3
    # beyond neighbour_stale_s the mission reference slows to neighbour_stale_s / age of its oldest live neighbour,
    # down to this (docs/flight.md#pace): a swarm that sees itself late flies as if it saw itself at the stale age
    pace_min: float = 0.25
    symmetry_clear_m: float = 2.0  # encounters predicted closer than this are resolved to the right
    symmetry_horizon_s: float = 3.0
    symmetry_gain_m: float = 1.5
    symmetry_filter_s: float = 0.5
    # the reference is kept this far outside a static obstacle's radius (a lost neighbour stopped in Hold, a
    # landed one): a goal it sits on would otherwise pull against the barrier (docs/flight.md#lost-neighbours)
    keep_out_margin_m: float = 0.2
    brake_mps2: float = 3.0
    # a frozen companion leaves PX4 on its last setpoint for COM_OF_LOSS_T plus PX4's failover delay (0.66 s
    # measured at 0.5 s), then PX4's Hold stops the vertical motion: outside a landing no setpoint may let the
    # vehicle lose more than sink_budget_m that way (docs/flight.md#frozen-companion)
    sink_budget_m: float = 0.4
    sink_hold_s: float = 0.75  # how long PX4 may hold it: COM_OF_LOSS_T 0.5 s + failover (0.16 s measured)
    hold_brake_mps2: float = 1.0  # how hard PX4's Hold stops a descent (the simulator's Hold: ~1.2 m/s^2)
    brake_horizon_s: float = 0.2  # the braking fallback minimises the closing speeds this far ahead
    brake_solve_every: int = 5  # while braking, attempt a solve every this many ticks
    land_speed_mps: float = 0.5
    nmpc: NmpcConfig = field(default_factory=NmpcConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    ladder: LadderConfig = field(default_factory=LadderConfig)

    def __post_init__(self) -> None:
        check_rate_hz(self.rate_hz, "controller.rate_hz")
        if self.output not in ("attitude", "rates"):
            raise ValueError("controller.output must be 'attitude' or 'rates'")
        if not 0.0 <= self.lookahead_s <= self.nmpc.horizon_s / 2:
            raise ValueError("controller.lookahead_s must be in [0, horizon/2]")
        if not 0.1 <= self.sink_budget_m <= 5.0:
            raise ValueError("controller.sink_budget_m must be in [0.1, 5] m")
        if not 0.2 <= self.hold_brake_mps2 <= 9.81:
            raise ValueError("controller.hold_brake_mps2 must be in [0.2, 9.81]")
        if not 0.1 <= self.sink_hold_s <= 5.0:
            raise ValueError("controller.sink_hold_s must be in [0.1, 5] s")
        if not 0.0 <= self.keep_out_margin_m <= 2.0:
            raise ValueError("controller.keep_out_margin_m must be in [0, 2] m")
        if not 0.01 <= self.brake_horizon_s <= 2.0:
            raise ValueError("controller.brake_horizon_s must be in [0.01, 2]")
        if not 0.05 <= self.pace_min <= 1.0:
            raise ValueError("controller.pace_min must be in [0.05, 1]")
        if any(lo >= hi for lo, hi in zip(self.fence_lo_ned_m, self.fence_hi_ned_m)):
            raise ValueError("controller fence: every lower bound must be below its upper bound")


    @property
    def observer_bandwidth_radps_at_rate(self) -> float:
        """The observer's bandwidth at this control rate: the configured one, capped where its discrete update
        would ring (2 w dt > OBSERVER_SANE_GAIN). At 20 Hz 14 rad/s gives a correction gain of 1.4 per tick, and the
        disturbance estimate rang at +-4 m/s^2 horizontally: the NMPC planned against a phantom push, spent its
        barrier slack and flew a vehicle into a neighbour (0.43 m, a zone run of the lockstep harness)."""
        return min(self.observer_bandwidth_radps, OBSERVER_SANE_GAIN / 2.0 * self.rate_hz)


@dataclass(frozen=True)
class Setpoint:
    kind: Literal["attitude", "rates"]
    q_nb: np.ndarray
    rates_frd_radps: np.ndarray
    thrust_norm: float
    rung: Rung
    solved: bool  # the setpoint comes from a solve completed in this tick
    solve_s: float


@dataclass(frozen=True)
class ControlEvent:
    t_s: float
    kind: str
    text: str


class DisturbanceObserver:
    """Second-order velocity observer: v_hat' = a_model + d_hat, both corrected by v_meas - v_hat."""

    def __init__(self, bandwidth_radps: float, limit_mps2: float) -> None:
        self.w = bandwidth_radps
        self.limit = limit_mps2
        self.v_hat: np.ndarray | None = None
        self.d_hat = np.zeros(3)

    def update(self, v_meas: np.ndarray, a_model: np.ndarray, dt_s: float) -> np.ndarray:
        if self.v_hat is None or dt_s <= 0 or dt_s > 0.2:
            self.v_hat = v_meas.copy()
            return self.d_hat
        self.v_hat = self.v_hat + (a_model + self.d_hat) * dt_s
        e = v_meas - self.v_hat
        self.v_hat = self.v_hat + 2.0 * self.w * dt_s * e
        self.d_hat = np.clip(self.d_hat + self.w * self.w * dt_s * e, -self.limit, self.limit)
        return self.d_hat


class FlightController:
    def __init__(self, cfg: ControllerConfig = ControllerConfig(), airframe: Airframe = SIH_QUADX, *,
                 nmpc: EcbfNmpc | None = None, compile: bool = True) -> None:
        self.cfg = cfg
        self.af = airframe
        self.prof = NO_PROFILE  # flight.profile: the runner's, when it profiles (swarmd bench tick)
        self.nmpc = nmpc or EcbfNmpc(airframe, cfg.nmpc, compile=compile)
        self.ecbf = design(cfg.safety, v_max_mps=cfg.v_max_mps, horizon_s=cfg.nmpc.horizon_s,
                           tilt_max_deg=cfg.nmpc.tilt_max_deg, control_period_s=1.0 / cfg.rate_hz)
        self.ladder = FailureLadder(cfg.ladder)
        self.observer = DisturbanceObserver(cfg.observer_bandwidth_radps_at_rate, cfg.disturbance_max_mps2)
        self.hover_norm = cfg.hover_thrust_norm or airframe.hover_thrust_norm
        self.fence_lo = np.asarray(cfg.fence_lo_ned_m, dtype=float)
        self.fence_hi = np.asarray(cfg.fence_hi_ned_m, dtype=float)
        self.reference: MinJerk | None = None
        self.pace = 1.0  # how fast the mission reference runs against real time (docs/flight.md#pace)
        self._ref_clock_s: float | None = None  # the paced reference's own clock; None: the reference runs on now_s
        self.events: list[ControlEvent] = []
        self.last: NmpcResult | None = None
        self._last_ok_s = -math.inf
        self._last_tick_s: float | None = None
        self._last_thrust_n = airframe.mass_kg * airframe.gravity_mps2
        self._motor_thrust_n = self._last_thrust_n  # what the motors give now (the observer's model of them)
        self._brake_hold: np.ndarray | None = None
        self._offset = np.zeros(3)
        self.descend_speed_mps = cfg.land_speed_mps  # the braking descent's speed (a landing sets its crawl)
        self._descend_int = 0.0
        self._descend_last_s: float | None = None
        self._last_neighbours = (np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0))
        self._static = (np.zeros((0, 3)), np.zeros(0))  # static obstacles' centres and radii (keep_out)
        self._held_radius: dict[int, tuple[float, float]] = {}  # vehicle id -> (radius, at now_s): the peak hold
        self.own_pos_std_m = math.nan  # the estimator's own reported 1-sigma (set per tick by the session)
        self.inject_failures = 0  # tests: the next n solves count as failed
        self.stats = {"ticks": 0, "solved": 0, "failed": 0, "fallback_ticks": 0, "slack_ticks": 0,
                      "neighbours_rejected": 0, "overruns": 0, "subgoals_rejected": 0, "subgoals_clipped": 0,
                      "faults": 0, "sink_limited": 0, "reference_kept_out": 0, "paced_ticks": 0}
        self.sink_limit_on = True  # the session turns it off while landing
        self.v_down_max_mps = math.inf  # the plan's down-speed bound; the session sets its landing's stage speed
        self.v_planar_max_mps = math.inf  # the plan's north/east speed bound; the session sets its crawl's
        self.v_up_max_mps = math.inf  # the plan's up-speed bound; the session sets its crawl's
        # neighbours as vertical cylinders (the barrier only horizontal): the session sets it while landing
        self.planar_neighbours = False
        self.tilt_max_deg = math.inf  # a tighter tilt bound than the NMPC's own; the session sets its crawl's
        # a bound on the setpoint's vertical thrust (normalized): the session's contact probe lowers it while a
        # crawl stands still (flight.landing.ContactProbe); the horizontal part stays the plan's
        self.vertical_thrust_cap_norm = math.inf
        # fly level: the setpoint's vertical thrust and none sideways; the session sets it while its crawl stands on
        # the ground (flight.landing.GroundContact)
        self.fly_level = False
        self.d_slow = np.zeros(3)
        self.d_steady = np.zeros(3)
        # None: a solve takes the time it took (measured). The lockstep harness sets a model of that time
        # (stress/compute.py), so that overruns follow simulated time, not the host's load
        self.solve_time_model = None
        self.failed_by_status: dict[str, int] = {}  # why solves failed (MAX_ITER, RESIDUAL, ...): for the report

    # --- commands ---------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the flight so far (called at takeoff): observer, solver warm start, ladder."""
        self.observer = DisturbanceObserver(self.cfg.observer_bandwidth_radps_at_rate, self.cfg.disturbance_max_mps2)
        self.nmpc.w_bar = None
        self.ladder = FailureLadder(self.cfg.ladder)
        self.reference = None
        self.pace, self._ref_clock_s = 1.0, None
        self.last = None
        self._last_tick_s = None
        self._brake_hold = None
        self._descend_int, self._descend_last_s = 0.0, None
        self._offset = np.zeros(3)
        self._held_radius = {}
        self.d_steady = np.zeros(3)  # a wind read before this take-off (or on the ground) is not this flight's

    def _event(self, now_s: float, kind: str, text: str) -> None:
        self.events.append(ControlEvent(now_s, kind, text))

    def set_fence(self, lo_ned_m, hi_ned_m) -> None:
        self.fence_lo = np.asarray(lo_ned_m, dtype=float)
        self.fence_hi = np.asarray(hi_ned_m, dtype=float)

    def set_hover_thrust(self, hover_norm: float) -> None:
        if 0.05 <= hover_norm <= 0.95:
            self.hover_norm = float(hover_norm)

    def set_reference(self, reference) -> None:
        """Fly a reference planned elsewhere (anything with MinJerk's ``sample``/``end_s``, e.g. a landing
        crawl); it is not clipped to the geofence. It runs on real time, never paced."""
        self.reference = reference
        self._ref_clock_s = None

    def set_subgoal(self, goal_ned_m, now_s: float, state_vec: np.ndarray, *, v_max_mps: float | None = None,
                    paced: bool = False) -> bool:
        """Re-plan the minimum-jerk reference from the current state to ``goal_ned_m``.

        Non-finite goals are rejected and goals outside the geofence are clipped into it;
        both are reported as events. Returns whether a new reference was planned. ``paced``: the mission's
        references run on the pace's clock (slower while the neighbours' states are late); the landing's, the
        take-off's and the braking stops run on real time.
        """
        g = np.asarray(goal_ned_m, dtype=float).reshape(-1)
        if g.shape != (3,) or not np.all(np.isfinite(g)):
            self.stats["subgoals_rejected"] += 1
            self._event(now_s, "subgoal_rejected", f"non-finite or malformed subgoal {goal_ned_m!r}")
            return False
        clipped = np.clip(g, self.fence_lo, self.fence_hi)
        if not np.allclose(clipped, g):
            self.stats["subgoals_clipped"] += 1
            self._event(now_s, "subgoal_clipped", f"subgoal {np.round(g, 2).tolist()} outside the geofence, "
                                                  f"clipped to {np.round(clipped, 2).tolist()}")
        a0 = np.zeros(3)
        t_ref = self.reference_time_s(now_s)
        if self.reference is not None:
            a0 = self.reference.sample(t_ref)[2][0]
        if not paced:
            t_ref = now_s
        self._ref_clock_s = t_ref if paced else None
        self.reference = MinJerk.plan(t_ref, state_vec[POS], state_vec[VEL], a0, clipped,
                                      v_max_mps=v_max_mps or self.cfg.v_max_mps, a_ref_mps2=self.cfg.a_ref_mps2,
                                      t_min_s=self.cfg.t_min_s)
        return True

    def reference_time_s(self, now_s: float) -> float:
        return now_s if self._ref_clock_s is None else self._ref_clock_s

    def update_pace(self, slots: list, elapsed_s: float) -> None:
        """docs/flight.md#pace: a neighbour whose state is ``age`` old, beyond the stale age, may have flown
        anything its attitude loop allows since, and its deviation from the constant-velocity prediction grows
        with its acceleration times age squared. Slowing the reference by stale / age slows the swarm's own
        manoeuvres (accelerations scale with the pace squared) so that the deviation stays what it is at the
        stale age, where the age margin covers it. Lost neighbours (predicted to a stop, age 0) do not count."""
        stale = self.cfg.neighbour_stale_s
        oldest = max((float(sl[2]) for sl in slots), default=0.0)
        target = 1.0 if oldest <= stale else max(self.cfg.pace_min, stale / oldest)
        # slower at once, faster gradually: an age that flickers around the threshold must not jerk the reference
        self.pace = target if target < self.pace else min(target, self.pace + PACE_RECOVER_PER_S * max(0.0, elapsed_s))
        if self.pace < 1.0:
            self.stats["paced_ticks"] += 1
        if self._ref_clock_s is not None:
            self._ref_clock_s += max(0.0, elapsed_s) * self.pace

    # --- neighbours -------------------------------------------------------------------
    def neighbour_slots(self, own: np.ndarray, neighbours: dict[int, NeighbourState], swarm_now_s: float,
                        now_s: float) -> tuple[list, np.ndarray, np.ndarray]:
        """The NMPC's neighbour slots (pos, vel, age, share, d_eff), nearest first, and the predicted positions
        and velocities. docs/design.md §9: a neighbour that is not running its ECBF (fallback, landing,
        observe-only, lost) gets full responsibility; one whose state is older than ``neighbour_stale_s`` is
        predicted braking to a stop (PX4's Hold on offboard loss) with a growing, capped radius, unless its
        last word was "down" (disarmed): then it is a static obstacle where it stopped."""
        cfg, sc = self.cfg, self.cfg.safety
        # the estimator's reported error may only enlarge the budget (PX4 reported 0.17 m where truth was 0.64 m)
        extra = max(0.0, 2.58 * self.own_pos_std_m - sc.estimate_error_self_m) if self.own_pos_std_m > 0 else 0.0
        valid = []  # (state, age, position and velocity predicted to now, share, d_eff), in id order
        at_rest = []  # per entry of valid: a static obstacle (lost and stopped, or down)
        for nb in sorted(neighbours.values(), key=lambda n: n.vehicle_id):
            age = swarm_now_s - nb.stamp_s
            if age < -cfg.future_stamp_tolerance_s:
                self.stats["neighbours_rejected"] += 1
                self._event(now_s, "neighbour_rejected",
                            f"vehicle {nb.vehicle_id}: state from the future (age {age * 1e3:.0f} ms)")
                continue
            age = max(0.0, age)
            p, v = np.asarray(nb.pos_ned_m, dtype=float), np.asarray(nb.vel_ned_mps, dtype=float)
            if nb.mode is NeighbourMode.DOWN and age > cfg.neighbour_stale_s:
                valid.append((p, np.zeros(3), 0.0, 1.0, self.ecbf.d_eff_m))  # disarmed, silent: on the ground
                at_rest.append(True)
            elif age > cfg.neighbour_stale_s and not (swarm_now_s - nb.received_s <= cfg.neighbour_stale_s
                                                      and age <= LATE_MAX_S
                                                      and nb.mode is not NeighbourMode.POSITION_FAULT):
                # silent (its beacons stopped arriving; nan: judged by the stamp alone), or arriving with a state
                # too old to be a slow link's (a stale estimate, a position fault's last good sample): lost.
                # PX4 flies its last setpoint
                # until the offboard-loss failover (coasting, as far as we know), then its Hold brakes (a freeze
                # found the stop 1.27 m beyond a braking-only prediction)
                speed = float(np.linalg.norm(v))
                coast = min(age, sc.lost_hold_s)
                t = min(age - coast, speed / sc.lost_brake_mps2)
                v_hat = v / speed if speed > 1e-9 else np.zeros(3)
                p_now = p + v * (coast + t) - 0.5 * sc.lost_brake_mps2 * t * t * v_hat
                v_now = v - sc.lost_brake_mps2 * t * v_hat
                # the radius grows with the silence, but never over this vehicle: one already inside (it was near
                # the neighbour when that one went silent) is kept from closing in, not thrown out of it (a
                # partition run threw vehicles out of their silent neighbours' envelopes at 4 m/s, into each other)
                r_lost = self.ecbf.lost_radius_m(age, sc, cfg.v_max_mps)
                r_lost = min(r_lost, max(self.ecbf.d_eff_m, float(np.linalg.norm(own[POS] - p_now))))
                valid.append((p_now, v_now, 0.0, 1.0, r_lost, LOST_SLACK_SCALE))
                at_rest.append(age - coast >= speed / sc.lost_brake_mps2)  # its predicted Hold has stopped it
            else:
                # fresh, or late but still arriving (a slow link: 0.6 s beacon delay): a live neighbour, predicted at
                # constant velocity over its age with the margin that age needs; stale: full responsibility
                share = sc.share if nb.mode in (NeighbourMode.MISSION, NeighbourMode.GROUND_TRUTH) \
                    and age <= cfg.neighbour_stale_s else 1.0
                r = self.ecbf.d_eff_m + self.ecbf.age_margin_m(age, sc)
                held = self._held_radius.get(nb.vehicle_id)
                if held is not None and now_s >= held[1]:
                    r = max(r, held[0] - RADIUS_RELEASE_MPS * (now_s - held[1]))
                self._held_radius[nb.vehicle_id] = (r, now_s)
                valid.append((p, v, age, share, r))
                # one that does not run its ECBF and hovers (PX4's Hold after a lost link) will not make way: the
                # reference stays out of it too (a goal it held on pulled a neighbour to 0.47 m of it)
                at_rest.append(share == 1.0 and float(np.linalg.norm(v)) < AT_REST_SPEED_MPS)
        self._static = (np.zeros((0, 3)), np.zeros(0))
        if not valid:
            return [], np.zeros((0, 3)), np.zeros((0, 3))
        pred = np.array([s[0] + s[1] * s[2] for s in valid])
        # planar (landing): a landing vehicle makes way sideways, never down (with a neighbour above it, a 3-D
        # barrier pushed one into the ground at 1.8 m/s, beacons 0.6 s late). The NMPC's barriers then measure
        # horizontal distance (neighbour_rows(planar=True)); the safety set and the reference's keep-out do too
        near = pred.copy()
        if self.planar_neighbours:
            near[:, 2] = own[POS][2]
        chosen = safety_set(own[POS], near, self.ecbf.sensing_radius_m, cfg.nmpc.max_neighbours)
        slots = [valid[k] if extra == 0.0 else (*valid[k][:4], valid[k][4] + extra, *valid[k][5:]) for k in chosen]
        vel = np.array([valid[k][1] for k in chosen]).reshape(-1, 3)
        # lost and stopped by its predicted Hold, or down: the reference stays out of it (keep_out)
        static = [j for j, k in enumerate(chosen) if at_rest[k]]
        if static:
            self._static = (np.array([near[chosen[j]] if self.planar_neighbours else slots[j][0] for j in static]),
                            np.array([slots[j][4] + cfg.keep_out_margin_m for j in static]))
        return slots, pred[chosen].reshape(-1, 3), vel

    # --- the control tick ---------------------------------------------------------------
    def tick(self, now_s: float, state_vec: np.ndarray, state_stamp_s: float,
             neighbours: dict[int, NeighbourState], swarm_now_s: float, budget_s: float = math.inf) -> Setpoint:
        """``budget_s``: time left in this tick's slot; a solve that does not fit (or a tick that starts
        late, budget <= 0) is an overrun, which the ladder treats like a solver failure."""
        cfg, af = self.cfg, self.af
        self.stats["ticks"] += 1
        elapsed = 0.0 if self._last_tick_s is None else now_s - self._last_tick_s
        self._last_tick_s = now_s
        age = now_s - state_stamp_s
        x = np.array(state_vec, dtype=float)
        if np.isfinite(age) and age >= 0:  # predict the position to now at constant velocity
            x[POS] += x[VEL] * (age + cfg.telemetry_latency_s)
        # the observer sees the thrust commanded on the previous tick, as the motors' lag delivers it
        # (docs/flight.md#observer-motor-lag)
        thrust_n = self._motor_thrust_over(elapsed)
        a_model = af.gravity_mps2 * np.array([0, 0, 1.0]) - thrust_n / af.mass_kg * quat.body_z_ned(
            x[QUAT]) - af.drag_linear_n_per_mps / af.mass_kg * x[VEL]
        d_hat = self.observer.update(x[VEL], a_model, elapsed)
        # the persistent part of the disturbance (a hover thrust that is not the configured one, steady lift):
        # what a held setpoint keeps meeting, unlike the observer's transients (docs/flight.md#frozen-companion)
        self.d_slow += (d_hat - self.d_slow) * min(1.0, max(elapsed, 0.0) / DISTURBANCE_SLOW_S)
        self.d_steady += (d_hat - self.d_steady) * min(1.0, max(elapsed, 0.0) / DISTURBANCE_STEADY_S)
        if cfg.filter_velocity and self.observer.v_hat is not None:
            x[VEL] = self.observer.v_hat  # the observer's velocity: the model-based filter of a noisy estimate
        if self.reference is None:
            self.reference = MinJerk.hold(now_s, x[POS])
        prof = self.prof
        prof.mark("state")
        slots, nb_pos, nb_vel = self.neighbour_slots(x, neighbours, swarm_now_s, now_s)
        self._last_neighbours = (nb_pos, nb_vel, np.array([s[4] for s in slots]))
        self.update_pace(slots, elapsed)
        prof.mark("neighbours")
        solved, result, solve_s = False, None, 0.0
        can_solve = self.ladder.rung is not Rung.HOLD and age <= cfg.ladder.stale_s
        late = budget_s <= 0.0
        # braking sheds load (a starved CPU is a common cause): it retries a solve every few ticks
        shed = self.ladder.rung is Rung.BRAKING and self.stats["ticks"] % cfg.brake_solve_every != 0
        if can_solve and not late and not shed:
            result = self._solve(now_s, x, slots, nb_pos, nb_vel, d_hat, elapsed)
            solve_s = result.solve_s if self.solve_time_model is None else float(self.solve_time_model(result))
            solved = result.ok and self.inject_failures <= 0
            if self.inject_failures > 0:
                self.inject_failures -= 1
            if solved and solve_s > budget_s:
                self.stats["overruns"] += 1
                self.last, self._last_ok_s = result, now_s  # late but valid: the shifted fallback uses it
                solved = False
        elif can_solve and late:
            self.stats["overruns"] += 1
        prof.mark("nmpc")
        # a tick that sheds its solve while braking attempted nothing: it neither fails nor breaks the run of
        # good solves that brings the vehicle back (with it counted as a failure, braking could never recover)
        attempted = can_solve and not (shed and not late)
        rung = self.ladder.update(now_s, state_age_s=age, solve_ok=solved if attempted else None)
        for ev in self.ladder.take_events():
            self._event(ev.t_s, "ladder", f"{ev.old.value} -> {ev.new.value}: {ev.reason}")
        if solved:
            self.stats["solved"] += 1
            self.last = result
            self._last_ok_s = now_s
            if result.slack_max > 1e-3:
                self.stats["slack_ticks"] += 1
        elif result is not None and not result.ok:
            self.stats["failed"] += 1
            self.failed_by_status[result.status] = self.failed_by_status.get(result.status, 0) + 1
        if rung is Rung.NOMINAL and solved:
            sp = self._from_solution(result, cfg.lookahead_s, rung, True, solve_s)
        elif rung is Rung.SHIFTED and self.last is not None:
            sp = self._from_solution(self.last, now_s - self._last_ok_s + cfg.lookahead_s, rung, False, solve_s)
        elif rung is Rung.HOLD:
            sp = self._level(rung, solve_s, x)  # not sent: the session commands PX4 Hold
        else:
            sp = self._brake(x, *self._last_neighbours, rung, solve_s, descend=rung is Rung.LANDING, now_s=now_s)
        sp = self.cap_vertical_thrust(self.limit_sink(sp, x), x)
        if self.fly_level:
            sp = self.levelled(sp, x)
        if not sp.solved:
            self.stats["fallback_ticks"] += 1
        self._last_thrust_n = sp.thrust_norm / self.hover_norm * af.mass_kg * af.gravity_mps2
        return sp

    def _motor_thrust_over(self, elapsed_s: float) -> float:
        """The thrust the motors gave, on average, since the last tick: the command sent then, through the
        motors' first-order lag (the airframe's time constant) from where they were."""
        tau = self.af.motor_time_constant_s
        t0, tc = self._motor_thrust_n, self._last_thrust_n
        if not (elapsed_s > 0.0 and elapsed_s <= 0.2) or tau <= 0.0:
            self._motor_thrust_n = tc
            return tc
        e = math.exp(-elapsed_s / tau)
        self._motor_thrust_n = tc + (t0 - tc) * e
        return tc + (t0 - tc) * tau / elapsed_s * (1.0 - e)

    def fault_setpoint(self, now_s: float, state_vec: np.ndarray) -> Setpoint:
        """An internal error in this tick (docs/design.md §9): a failed solve for the ladder, and its braking fallback
        against the last neighbours seen; if even that is not finite, level at hover thrust (what PX4 would
        hold), which can always be sent."""
        self.stats["faults"] += 1
        self.stats["fallback_ticks"] += 1
        try:
            rung = self.ladder.update(now_s, state_age_s=0.0, solve_ok=False)
            for ev in self.ladder.take_events():
                self._event(ev.t_s, "ladder", f"{ev.old.value} -> {ev.new.value}: {ev.reason}")
            rung = Rung.BRAKING if rung in (Rung.NOMINAL, Rung.SHIFTED) else rung
            x = np.array(state_vec, dtype=float)
            sp = self.limit_sink(self._brake(x, *self._last_neighbours, rung, 0.0, descend=rung is Rung.LANDING,
                                             now_s=now_s), x)
            vals = [*sp.q_nb, float(sp.thrust_norm)]
            if all(map(math.isfinite, vals)) and 0.0 <= sp.thrust_norm <= 1.0:
                self._last_thrust_n = sp.thrust_norm / self.hover_norm * self.af.mass_kg * self.af.gravity_mps2
                return sp
        except Exception:  # noqa: BLE001 - the last line of defence must not raise
            pass
        yaw = 0.0
        try:
            yaw = float(quat.to_euler(np.asarray(state_vec, dtype=float)[QUAT])[2])
            yaw = yaw if math.isfinite(yaw) else 0.0
        except Exception:  # noqa: BLE001
            pass
        return Setpoint("attitude", quat.from_euler(0.0, 0.0, yaw), np.zeros(3), self.hover_norm, Rung.BRAKING,
                        False, 0.0)

    def sink_allowed_mps2(self, v_down_mps: float) -> float:
        """The largest net downward acceleration a setpoint may produce, held for sink_hold_s, with the vehicle
        now sinking at ``v_down_mps``, so that it loses at most sink_budget_m before PX4's Hold has stopped it:
        with v1 = v0 + a T the loss is (v0 + v1) T / 2 + v1^2 / (2 b). Negative: the descent must slow."""
        T, H, b = self.cfg.sink_hold_s, self.cfg.sink_budget_m, self.cfg.hold_brake_mps2
        c = H - 0.5 * v_down_mps * T
        v1 = b * (-T / 2 + math.sqrt(T * T / 4 + 2 * c / b)) if c > 0 else 0.0
        return (v1 - v_down_mps) / T

    def sink_disturbance_z_mps2(self) -> float:
        """The vertical disturbance the sink limit is judged with: the observer's estimate where it runs at its
        configured bandwidth (100 Hz), else its slow part: at lower rates its bandwidth is capped
        (observer_bandwidth_radps_at_rate) and its transients are noise that a held setpoint does not meet."""
        sane = self.cfg.observer_bandwidth_radps_at_rate == self.cfg.observer_bandwidth_radps
        return float(self.observer.d_hat[2] if sane else self.d_slow[2])

    def sink_envelope_mps(self, v_down_mps: float, d_plan_z_mps2: float | None = None) -> np.ndarray:
        """The fastest down speed at each NMPC stage 1..N that the sink limiter lets the vehicle reach from
        ``v_down_mps`` now (sink_allowed_mps2 at each step), and no lower than the present speed tightening at
        LANDING_RAMP_MPS2 (a vehicle sinking faster now is slowed, not stopped at once). The plan keeps to it:
        otherwise it plans a thrust cut the limiter will not fly (a cut while tilting, flown at the limiter's
        thrust, accelerated a vehicle sideways at 7 m/s^2 into a neighbour: docs/flight.md#dense-crossings).
        ``d_plan_z_mps2``: the vertical disturbance the plan is made with; where the limiter judges with a larger
        one (its slow part, at low rates), the envelope is that much tighter, so the planned thrust meets the limit
        as the limiter sees it (at 25 Hz in gusts the limiter otherwise raised 44 % of hovering ticks)."""
        dt = self.nmpc.cfg.dt_s
        out = np.empty(self.nmpc.cfg.nodes)
        gap = 0.0 if d_plan_z_mps2 is None else max(0.0, self.sink_disturbance_z_mps2() - d_plan_z_mps2)
        v = v_down_mps
        for k in range(len(out)):
            v = v + (self.sink_allowed_mps2(v) - gap) * dt
            out[k] = v
        return np.maximum(out, v_down_mps - LANDING_RAMP_MPS2 * dt * np.arange(1, len(out) + 1))

    def limit_sink(self, sp: Setpoint, x: np.ndarray) -> Setpoint:
        """Raise the thrust so that the setpoint, held as it is, loses at most sink_budget_m of height before
        PX4's Hold stops the vehicle (sink_allowed_mps2). The sink is judged with the observer's vertical
        disturbance, or at low control rates, where the observer's transients are noise that a held setpoint
        does not meet, with its part low-passed over DISTURBANCE_SLOW_S. Off while ``sink_limit_on`` is False
        (landing, where thrust must fall to idle). Rates setpoints are judged at the present attitude: PX4
        holding body rates keeps rotating, which no thrust bound can make safe (attitude is the default)."""
        if not self.sink_limit_on:
            return sp
        z_b = quat.body_z_ned(sp.q_nb if sp.kind == "attitude" else x[QUAT])
        cos_tilt = float(z_b[2])  # R33: the body z axis's down component
        g = self.af.gravity_mps2
        need = max(0.0, g + self.sink_disturbance_z_mps2() - self.sink_allowed_mps2(float(x[VEL][2]))) / g \
            * self.hover_norm
        if not (sp.thrust_norm * cos_tilt < need):
            return sp
        self.stats["sink_limited"] += 1
        return self._with_vertical_thrust(sp, x, min(need, 1.0))

    def cap_vertical_thrust(self, sp: Setpoint, x: np.ndarray) -> Setpoint:
        """Lower the setpoint's vertical thrust to ``vertical_thrust_cap_norm`` where it is above, keeping its
        horizontal part (the contact probe's: a barrier's sideways push is not traded for it)."""
        cap = self.vertical_thrust_cap_norm
        if not math.isfinite(cap):
            return sp
        cos_tilt = float(quat.body_z_ned(sp.q_nb if sp.kind == "attitude" else x[QUAT])[2])
        if not sp.thrust_norm * cos_tilt > cap:
            return sp
        return self._with_vertical_thrust(sp, x, max(cap, 0.0))

    def levelled(self, sp: Setpoint, x: np.ndarray) -> Setpoint:
        """The setpoint level, at its yaw, with its thrust's vertical part (judged at the present attitude for rates
        setpoints). An attitude setpoint whatever the output: the observer then sees the level attitude, and on the
        ground unwinds the "wind" it had read against the tilt."""
        q = sp.q_nb if sp.kind == "attitude" else x[QUAT]
        vertical = max(0.0, sp.thrust_norm * float(quat.body_z_ned(q)[2]))
        return Setpoint("attitude", quat.from_euler(0.0, 0.0, quat.to_euler(q)[2]), np.zeros(3), vertical, sp.rung,
                        sp.solved, sp.solve_s)

    def barrier_clearance_m(self, pos_ned_m: np.ndarray) -> float:
        """How far the nearest neighbour's barrier is, from the last tick's neighbour slots (inf without any);
        horizontal while the barriers are (planar_neighbours)."""
        nb_pos, _, radii = self._last_neighbours
        if len(radii) == 0:
            return math.inf
        d = np.asarray(nb_pos, dtype=float) - np.asarray(pos_ned_m, dtype=float)
        if self.planar_neighbours:
            d[:, 2] = 0.0
        return float(np.min(np.linalg.norm(d, axis=1) - radii))

    def _with_vertical_thrust(self, sp: Setpoint, x: np.ndarray, vertical_norm: float) -> Setpoint:
        """The setpoint with its thrust's vertical part set to ``vertical_norm`` (normalized, <= 1). Attitude
        setpoints keep their horizontal part (what remains of full thrust, where the vertical part needs more):
        raising the thrust at the setpoint's tilt made a plan that cut its thrust while tilting accelerate
        sideways at up to 7 m/s^2, into a neighbour (0.41 m in a ten-drone swap: docs/flight.md#dense-crossings).
        Rates setpoints are judged at the present attitude: PX4 holding body rates keeps rotating, which no
        thrust bound can make safe (attitude is the default)."""
        if sp.kind != "attitude":
            cos_tilt = float(quat.body_z_ned(x[QUAT])[2])
            thrust = 1.0 if cos_tilt <= vertical_norm else min(1.0, vertical_norm / cos_tilt)
            return Setpoint(sp.kind, sp.q_nb, sp.rates_frd_radps, thrust, sp.rung, sp.solved, sp.solve_s)
        z_b = quat.body_z_ned(sp.q_nb)
        horizontal = -z_b[:2] * sp.thrust_norm  # the planned horizontal thrust, normalized like the thrust
        h_norm = float(np.linalg.norm(horizontal))
        h_max = math.sqrt(max(0.0, 1.0 - vertical_norm * vertical_norm))
        if h_norm > h_max:
            horizontal *= h_max / h_norm
        f = np.array([horizontal[0], horizontal[1], -vertical_norm])  # thrust along -z_body, NED
        thrust = float(np.linalg.norm(f))
        if thrust < 1e-9:  # nothing left to point: level at no thrust
            return Setpoint(sp.kind, quat.from_euler(0.0, 0.0, quat.to_euler(sp.q_nb)[2]), sp.rates_frd_radps, 0.0,
                            sp.rung, sp.solved, sp.solve_s)
        q = quat.from_body_z_and_yaw(-f / thrust, quat.to_euler(sp.q_nb)[2])
        return Setpoint(sp.kind, q, sp.rates_frd_radps, thrust, sp.rung, sp.solved, sp.solve_s)

    def _solve(self, now_s, x, slots, nb_pos, nb_vel, d_hat, elapsed) -> NmpcResult:
        cfg, nm = self.cfg, self.nmpc
        pace = 1.0 if self._ref_clock_s is None else self.pace
        p_ref, v_ref, _ = self.reference.sample(self.reference_time_s(now_s) + pace * nm.stage_times_s())
        v_ref = v_ref * pace
        target = np.zeros(3)
        if len(nb_pos):
            target = right_hand_offset(x[POS], x[VEL], nb_pos, nb_vel, clear_m=cfg.symmetry_clear_m,
                                       horizon_s=cfg.symmetry_horizon_s, gain_m=cfg.symmetry_gain_m)
        # low-pass: the offset must not jump when an encounter starts or ends
        self._offset += (target - self._offset) * min(1.0, elapsed / cfg.symmetry_filter_s)
        p_ref = p_ref + self._offset
        if len(self._static[1]):
            p_ref, v_ref, moved = keep_out(p_ref, v_ref, x[POS], *self._static)
            self.stats["reference_kept_out"] += moved
        n = nm.cfg.nodes
        x_ref = np.zeros((n + 1, 13))
        x_ref[:, POS] = p_ref
        x_ref[:, VEL] = v_ref
        q_ref = quat.from_euler(0.0, 0.0, cfg.yaw_rad)
        if np.dot(q_ref, x[QUAT]) < 0:
            q_ref = -q_ref
        x_ref[:, QUAT] = q_ref
        hover_n = self.af.mass_kg * max(1.0, self.af.gravity_mps2 + d_hat[2]) / 4.0
        u_ref = np.full((n, 4), hover_n)
        nb_rows = nm.neighbour_rows(slots, planar=self.planar_neighbours)
        return nm.step(x, x_ref, u_ref, nb_rows, d_hat, self.fence_lo, self.fence_hi,
                       (self.ecbf.k0, self.ecbf.k1, self.ecbf.p1), elapsed, v_down_max_mps=self.v_down_max_mps,
                       tilt_max_deg=self.tilt_max_deg, v_planar_max_mps=self.v_planar_max_mps,
                       v_up_max_mps=self.v_up_max_mps,
                       v_down_env_mps=self.sink_envelope_mps(float(x[VEL][2]), float(d_hat[2]))
                       if self.sink_limit_on else None)

    def _thrust_norm(self, thrust_n: float, hover_norm: float | None = None) -> float:
        h = self.hover_norm if hover_norm is None else hover_norm
        return float(np.clip(thrust_n / (self.af.mass_kg * self.af.gravity_mps2) * h, 0.0, 1.0))

    def _from_solution(self, res: NmpcResult, t_s: float, rung: Rung, solved: bool, solve_s: float) -> Setpoint:
        dt = self.nmpc.cfg.dt_s
        xs = res.state_at(t_s, dt)
        q = quat.normalize(xs[QUAT])
        k = min(int(max(0.0, t_s - self.cfg.lookahead_s) / dt), len(res.u_traj) - 1)
        thrust = self._thrust_norm(float(np.sum(res.u_traj[k])))
        rates = np.clip(xs[RATE], -np.asarray(self.cfg.nmpc.rate_max_radps), np.asarray(self.cfg.nmpc.rate_max_radps))
        return Setpoint(self.cfg.output, q, rates, thrust, rung, solved, solve_s)

    def _level(self, rung: Rung, solve_s: float, x: np.ndarray) -> Setpoint:
        yaw = quat.to_euler(x[QUAT])[2]
        return Setpoint("attitude", quat.from_euler(0.0, 0.0, yaw), np.zeros(3), self.hover_norm, rung, False,
                        solve_s)

    def _brake(self, x: np.ndarray, nb_pos: np.ndarray, nb_vel: np.ndarray, nb_radius_m: np.ndarray, rung: Rung,
               solve_s: float, *, descend: bool, now_s: float) -> Setpoint:
        """Analytic fallback: stop, keep away from every neighbour (full responsibility), optionally descend."""
        cfg = self.cfg
        p, v = x[POS], x[VEL]
        if self._brake_hold is None or rung is Rung.NOMINAL:
            self._brake_hold = p + v * np.linalg.norm(v) / (2 * cfg.brake_mps2)
        a = 2.0 * (self._brake_hold - p) - 3.0 * v
        if descend:
            # speed loop with an integral, as PX4's, critically damped (3 s^-1, 2.25 s^-2: at 2 and 6 the descent
            # swung between 0.3 m/s up and 0.8 m/s down in gusts at 25 Hz and touched the ground at up to 0.9 m/s).
            # Integrated over the time that passed, not the configured period: a loaded host skips slots, and at
            # 1/rate_hz a tick the thrust on the ground fell so slowly that the contact was never found (2026-12-24)
            err = self.descend_speed_mps - v[2]
            last = self._descend_last_s
            dt = 1.0 / cfg.rate_hz if last is None else min(max(now_s - last, 0.0), 0.2)
            self._descend_last_s = now_s
            int_before = self._descend_int
            self._descend_int = float(np.clip(self._descend_int + err * dt, -0.5, 1.0))
            a[2] = 3.0 * err + 2.25 * self._descend_int
        else:
            self._descend_int, self._descend_last_s = 0.0, None
        # a descent meets the disturbance the observer sees, as the NMPC does (gusts, a hover thrust that is not
        # the configured one), and on the ground the ground's support, which then takes the thrust down to what
        # the touchdown detector needs; ignoring it, the ladder's landing in the realism profile's gusts touched
        # down at up to 0.9 m/s (docs/flight.md#ladder-landing)
        d = np.array(self.observer.d_hat, dtype=float) if descend else None
        # the horizontal part: the smallest largest closing speed the tilt limit allows, nearest to braking
        # of the closing speeds, only what braking could not shed before the neighbour's radius counts
        a = min_max_closing_accel(p, v, nb_pos, nb_vel, a, self.tilt_accel_max_mps2, cfg.brake_horizon_s,
                                  closing_allowance_mps(p, nb_pos, nb_radius_m, cfg.brake_mps2))
        # and the vertical part gives way to it: the tilt disc above is level flight's, and a descent commanded
        # at 3 m/s^2 down on top of it tilted the ladder's landing to 56 degrees, sinking as it made way (beacons
        # 0.6 s late, px4-sih: touchdowns at 1.5 m/s). So the thrust's vertical part is kept at least what the
        # sideways part needs within the tilt limit: making way, the vehicle descends slower or holds its height,
        # and the sideways authority stays the barrier design's (a tighter tilt bound let pairs closer than d_safe)
        d_now = np.zeros(3) if d is None else d
        drag = self.af.drag_linear_n_per_mps / self.af.mass_kg * v
        side = float(np.hypot(d_now[0] - a[0] - drag[0], d_now[1] - a[1] - drag[1]))
        need_down = side / math.tan(math.radians(cfg.nmpc.tilt_max_deg))  # the vertical part that tilt needs
        a_down_max = self.af.gravity_mps2 + d_now[2] - drag[2] - need_down
        if a[2] > a_down_max:
            a[2] = a_down_max
            if descend:
                self._descend_int = int_before  # held back by the sideways part: the speed loop does not wind up
        return self.accel_setpoint(a, v, quat.to_euler(x[QUAT])[2], rung, solve_s, d)

    @property
    def tilt_accel_max_mps2(self) -> float:
        return self.af.gravity_mps2 * math.tan(math.radians(self.cfg.nmpc.tilt_max_deg))

    def accel_setpoint(self, a_ned_mps2: np.ndarray, v_ned_mps: np.ndarray, yaw_rad: float, rung: Rung,
                       solve_s: float = 0.0, d_ned_mps2: np.ndarray | None = None,
                       hover_norm: float | None = None) -> Setpoint:
        """The attitude and thrust that give acceleration ``a`` at velocity ``v`` under the disturbance ``d``
        (the model's: m a = m g e3 + m d - T R(q) e3 - k_dv v), with no feedback of its own; ``hover_norm``
        in place of the configured hover thrust."""
        af = self.af
        d = np.zeros(3) if d_ned_mps2 is None else np.asarray(d_ned_mps2, float)
        f = af.mass_kg * (np.array([0.0, 0.0, af.gravity_mps2]) + d - a_ned_mps2) - af.drag_linear_n_per_mps * v_ned_mps
        thrust_n = float(np.linalg.norm(f))
        q = quat.from_body_z_and_yaw(f / max(thrust_n, 1e-6), yaw_rad)
        return Setpoint("attitude", q, np.zeros(3), self._thrust_norm(max(0.0, thrust_n), hover_norm), rung, False,
                        solve_s)
